"""``vvn cameras``: estimate the cameras of a collection from its keypoints and store them."""

from __future__ import annotations

import click

from .common import emit, json_option, overwrite_option

__all__ = ["register"]


@click.command("cameras")
@click.argument("directory", metavar="DIR", type=click.Path())
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the factorization start.")
@overwrite_option("cameras already stored in DIR")
@json_option
def cameras_command(directory: str, seed: int, overwrite: bool, as_json: bool) -> None:
    """Estimate a scaled-orthographic camera for every instance of collection DIR from its
    keypoints (and, implicitly, for its mirror image) and store them in DIR's manifest.

    With ground truth present the rotation errors are reported, after the best single global
    rotation between the estimated and the true class frames.
    """
    from ..cameras import run_cameras
    from ..collection import read_manifest
    from ..errors import VvnError

    if not overwrite and any(e.get("camera") for e in read_manifest(directory)["instances"]):
        raise VvnError(f"{directory}: already has cameras (use --overwrite to replace them)")
    emit(run_cameras(directory, seed=seed), as_json, lambda s: [
        f"cameras for {s['with_camera']} of {s['instances']} instances stored in {directory}",
        *([f"rotation error (after the best global rotation): median {s['median_rotation_error_deg']:.2f} deg, "
           f"90th percentile {s['p90_rotation_error_deg']:.2f} deg, front/back flips {100 * s['flip_share']:.1f}%"]
          if "median_rotation_error_deg" in s else []),
    ])


def register(group: click.Group) -> None:
    group.add_command(cameras_command)
