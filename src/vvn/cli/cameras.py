"""``vvn cameras``: estimate the cameras of a collection from its keypoints and store them."""

from __future__ import annotations

import click
import numpy as np

from .common import LibraryChoice, emit, json_option, overwrite_option

__all__ = ["register"]


@click.command("cameras")
@click.argument("directory", metavar="DIR", type=click.Path())
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the factorization start.")
@click.option("--sheet", type=click.Path(dir_okay=False), default=None,
              help="Also draw the collection sorted by estimated azimuth (PNG contact sheet).")
@click.option("--sheet-max", type=click.IntRange(min=1), default=96, show_default=True,
              help="Instances on the sheet (evenly spaced in the azimuth order).")
@click.option("--hidden-keypoints", type=LibraryChoice("vvn.cameras", "HIDDEN_KEYPOINTS"), default="auto",
              show_default=True,
              help="Hold the hidden keypoints of frames with fewer than 5 visible ones inside the convex hull "
                   "of their mask (session 15): on, off (the keypoint fit alone), or auto: on for collections "
                   "of renders (cad, procedural), off for photographs.")
@overwrite_option("cameras already stored in DIR")
@json_option
def cameras_command(directory: str, seed: int, sheet: str | None, sheet_max: int, hidden_keypoints: str,
                    overwrite: bool, as_json: bool) -> None:
    """Estimate a scaled-orthographic camera for every instance of collection DIR from its
    keypoints (and, implicitly, for its mirror image) and store them in DIR's manifest.

    With ground truth present the rotation errors are reported, after the best single global
    rotation between the estimated and the true class frames.
    """
    from ..cameras import CameraSettings, run_cameras
    from ..collection import read_manifest
    from ..errors import VvnError

    if not overwrite and any(e.get("camera") for e in read_manifest(directory)["instances"]):
        raise VvnError(f"{directory}: already has cameras (use --overwrite to replace them)")
    summary = run_cameras(directory, CameraSettings(hidden_keypoints=hidden_keypoints), seed=seed)
    if sheet is not None:
        from ..collection import load_collection
        from ..evaluate.camera_checks import azimuth_order
        from ..viz.sheets import contact_sheet, save_png

        col = load_collection(directory, with_truth=False)
        order = azimuth_order(col)
        pick = [order[int(k)] for k in np.unique(np.linspace(0, len(order) - 1, min(sheet_max, len(order))).round())]
        save_png(contact_sheet(col, [col[i] for i, _ in pick], columns=12, max_instances=len(pick),
                               labels=[f"az {a:5.1f} {i}" for i, a in pick]), sheet)
        summary["sheet"] = sheet
    emit(summary, as_json, _lines(directory))


def _lines(directory):
    def text(s):
        out = [f"cameras for {s['with_camera']} of {s['instances']} instances stored in {directory}"]
        if "median_rotation_error_deg" in s:
            out.append(f"rotation error (after the best global rotation): median {s['median_rotation_error_deg']:.2f} deg, "
                       f"90th percentile {s['p90_rotation_error_deg']:.2f} deg, front/back flips {100 * s['flip_share']:.1f}%")
        h = s.get("hidden_keypoints")
        if h and h["on"] and h["moved"]:
            out.append(f"cameras of {h['moved']} instance(s) with fewer than 5 visible keypoints searched again: "
                       "their hidden keypoints fell outside the mask")
        c = s.get("checks")
        if c:
            rp, mp, vis = c["reprojection"], c["mirror_pairs"], c["visibility"]
            if rp["median_px150"] is not None:
                out.append(f"reprojection error (no truth): median {rp['median_px150']:.1f} px, 90th percentile "
                           f"{rp['p90_px150']:.1f} px (150-px frame)")
            if mp["flip_rate"] is not None:
                out.append(f"left/right order of mirror pairs swapped by the camera: {100 * mp['flip_rate']:.1f}% of "
                           f"{mp['pairs_checked']} pairs, {mp['instances_with_flip']} of {mp['instances_checked']} instances")
            if vis["inverted_share"] is not None:
                out.append(f"instances whose missing keypoints lie in front of the visible ones: "
                           f"{100 * vis['inverted_share']:.1f}% of {vis['instances_checked']}")
            out.append("instances per 45-degree azimuth sector (0, 45, ...): " + " ".join(map(str, c["azimuth_sectors"])))
        if s.get("sheet"):
            out.append(f"sorted by azimuth: {s['sheet']}")
        return out

    return text


def register(group: click.Group) -> None:
    group.add_command(cameras_command)
