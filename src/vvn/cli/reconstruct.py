"""``vvn reconstruct``: reconstruct an object from one image with a virtual view network."""

from __future__ import annotations

import click

from .common import (LibraryChoice, depth_transfer_option, dock_prior_option, dock_weight_option, emit, json_option, learned_depth_option,
                     match_loss_options, match_loss_settings, overwrite_option, pose_choice_options, silhouette_option)

from ..geometry.rotations import parse_viewpoint

__all__ = ["register"]


@click.command("reconstruct")
@click.argument("net", metavar="NET", type=click.Path())
@click.option("--image", "image_path", type=click.Path(dir_okay=False), required=True, help="RGB image of the object.")
@click.option("--mask", "mask_path", type=click.Path(dir_okay=False), default=None,
              help="Foreground mask (white = object) [default: GrabCut in --box, or in the whole image with a border prior].")
@click.option("--box", default=None, metavar="X,Y,W,H", help="Object box in pixels (GrabCut inside it when no --mask).")
@click.option("--viewpoint", default=None,
              help="AZ,EL,THETA of the object in degrees (PASCAL3D+ convention) [default: the network's pose classifier].")
@pose_choice_options
@dock_prior_option
@dock_weight_option
@click.option("--out", "out", type=click.Path(file_okay=False), required=True, help="Output directory.")
@click.option("--mirror/--no-mirror", default=True, show_default=True, help="Use the mirrored image as a second view.")
@click.option("--inliers/--no-inliers", default=True, show_default=True, help="Synthetic inlier extrapolation.")
@click.option("--resampling/--no-resampling", default=True, show_default=True, help="Weight the target and its neighbours.")
@click.option("--snapping", type=click.Choice(["auto", "on", "off"]), default="auto", show_default=True,
              help="xy-snapping (auto: off for aeroplane and bicycle).")
@click.option("--solver", type=LibraryChoice("vvn.reconstruct.recon", "SOLVERS"), default="anchored", show_default=True,
              help="anchored: network cameras held at their estimates; factorize: plain Marques-Costeira.")
@match_loss_options
@silhouette_option
@depth_transfer_option
@learned_depth_option
@click.option("--class", "class_name", default=None, help="Override the network's class (snapping default).")
@click.option("--ascii-ply", is_flag=True, help="Write the PLY as ASCII instead of binary.")
@overwrite_option("--out")
@json_option
def reconstruct_cmd(net, image_path, mask_path, box, viewpoint, hypotheses, choice, dock_prior, dock_weight, out, mirror, inliers,
                    resampling, snapping, solver, robust_scale, match_quantile, silhouette, depth_transfer, learned_depth,
                    learned_depth_mirror, class_name, ascii_ply, overwrite, as_json):
    """Reconstruct the object in IMAGE using the network NET.

    Without --mask the object is segmented by GrabCut (in --box, or in the whole image with a border
    prior); without --viewpoint the network's pose classifier proposes --hypotheses viewpoints, each
    is aligned and reconstructed, and the best by the --choice rule is kept (reported in pose.json
    and the summary, with every hypothesis's probability, residual and score).

    Writes DIR/reconstruction.ply (coloured points, target camera frame: x, y pixels, z depth),
    reconstruction.png and reconstruction_views.png (renders from several azimuths and elevations),
    reconstruction.html (offline interactive viewer), reconstruction.json (summary), pose.json (the
    mask source and the pose hypotheses with their residuals) and mask.png.
    """
    from pathlib import Path

    from ..io import check_output, write_json, write_png
    from ..network.align import Aligner
    from ..network.dock import DockSettings
    from ..photo import load_photo, parse_box, run_photo
    from ..reconstruct import ReconstructionSettings
    from ..viz.pointcloud import save_reconstruction

    check_output(out, overwrite)
    vp = parse_viewpoint(viewpoint) if viewpoint is not None else None
    photo = load_photo(image_path, mask_path, parse_box(box))
    st = ReconstructionSettings(inliers=inliers, resampling=resampling, mirror=mirror, solver=solver,
                                snapping=None if snapping == "auto" else snapping == "on", silhouette=silhouette,
                                depth_transfer=depth_transfer, learned_depth=learned_depth, learned_depth_mirror=learned_depth_mirror,
                                **match_loss_settings(robust_scale, match_quantile))
    aligner = Aligner(net, DockSettings(prior=dock_prior, alpha_scale=dock_weight))
    res = run_photo(aligner, photo, viewpoint=vp, hypotheses=hypotheses, settings=st, class_name=class_name, choice=choice)
    rec = res.reconstruction
    paths = save_reconstruction(rec, out, image=photo.image, binary_ply=not ascii_ply, overwrite=overwrite)
    report = res.report()
    paths["pose"] = write_json(Path(out) / "pose.json", report)
    paths["mask"] = write_png(Path(out) / "mask.png", photo.mask.astype("uint8") * 255, "L")
    summary = rec.summary()
    summary.update(report)
    summary["docking"] = {"prior": aligner.dock_settings.prior, "weight": aligner.dock_settings.weight}
    summary["files"] = {k: str(v) for k, v in paths.items()}
    emit(summary, as_json, lambda s: [
        f"reconstructed {s['points']} points ({s['target_points']} from the image, "
        f"{s['mirror_points']} from its mirror; {s['silhouette_held_points']} moved into the mask), "
        f"residual {s['residual_px']:.2f} px",
        f"  mask: {s['mask_source']}; " + _pose_line(s),
        f"  learned depth: share {s['learned_depth']['weight']:.2f}"
        + (f" ({s['learned_depth']['source']})" if s["learned_depth"]["source"] else ""),
        *(f"  {k}: {v}" for k, v in s["files"].items()),
    ])


def _pose_line(report: dict) -> str:
    """One line on the viewpoint used: given, or which classifier hypothesis was kept and why."""
    pose = report["pose"]
    h = pose["hypotheses"][pose["chosen"]]
    az, el, th = h["viewpoint"]
    if h["source"] == "given":
        return f"viewpoint given ({az:g}, {el:g}, {th:g})"
    tried = ", ".join(f"bin {x['bin']} (p {x['probability']:.2f}, "
                      + ("failed" if x["residual_px"] is None else f"{x['residual_px']:.2f} px") + ")"
                      for x in pose["hypotheses"])
    return (f"viewpoint from the pose classifier: kept hypothesis {pose['chosen'] + 1} of {len(pose['hypotheses'])} "
            f"(bin {h['bin']}, azimuth {az:.0f}; rule {pose['rule']}); tried {tried}")


def register(group: click.Group) -> None:
    """Add ``vvn reconstruct`` to the CLI group."""
    group.add_command(reconstruct_cmd)
