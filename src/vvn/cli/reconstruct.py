"""``vvn reconstruct``: reconstruct an object from one image with a virtual view network."""

from __future__ import annotations

import click

from .common import LibraryChoice, emit, json_option, overwrite_option

from ..geometry.rotations import parse_viewpoint

__all__ = ["register"]


@click.command("reconstruct")
@click.argument("net", metavar="NET", type=click.Path())
@click.option("--image", "image_path", type=click.Path(dir_okay=False), required=True, help="RGB image of the object.")
@click.option("--mask", "mask_path", type=click.Path(dir_okay=False), required=True, help="Foreground mask (white = object).")
@click.option("--viewpoint", required=True, help="AZ,EL,THETA of the object in degrees (PASCAL3D+ convention).")
@click.option("--out", "out", type=click.Path(file_okay=False), required=True, help="Output directory.")
@click.option("--mirror/--no-mirror", default=True, show_default=True, help="Use the mirrored image as a second view.")
@click.option("--inliers/--no-inliers", default=True, show_default=True, help="Synthetic inlier extrapolation.")
@click.option("--resampling/--no-resampling", default=True, show_default=True, help="Weight the target and its neighbours.")
@click.option("--snapping", type=click.Choice(["auto", "on", "off"]), default="auto", show_default=True,
              help="xy-snapping (auto: off for aeroplane and bicycle).")
@click.option("--solver", type=LibraryChoice("vvn.reconstruct.recon", "SOLVERS"), default="anchored", show_default=True,
              help="anchored: network cameras held at their estimates; factorize: plain Marques-Costeira.")
@click.option("--class", "class_name", default=None, help="Override the network's class (snapping default).")
@click.option("--ascii-ply", is_flag=True, help="Write the PLY as ASCII instead of binary.")
@overwrite_option("--out")
@json_option
def reconstruct_cmd(net, image_path, mask_path, viewpoint, out, mirror, inliers, resampling, snapping, solver,
                    class_name, ascii_ply, overwrite, as_json):
    """Reconstruct the object in IMAGE (with MASK, seen at VIEWPOINT) using the network NET.

    Writes DIR/reconstruction.ply (coloured points, target camera frame: x, y pixels, z depth),
    reconstruction.png and reconstruction_views.png (renders from several azimuths and elevations),
    reconstruction.html (offline interactive viewer) and reconstruction.json (summary).
    """
    from pathlib import Path

    from ..collection import load_image_and_mask
    from ..reconstruct import ReconstructionSettings, reconstruct
    from ..io import check_output
    from ..viz.pointcloud import save_reconstruction

    check_output(out, overwrite)
    vp = parse_viewpoint(viewpoint)
    image, mask = load_image_and_mask(image_path, mask_path)
    st = ReconstructionSettings(inliers=inliers, resampling=resampling, mirror=mirror, solver=solver,
                                snapping=None if snapping == "auto" else snapping == "on")
    rec = reconstruct(net, image, mask, viewpoint=vp, settings=st, class_name=class_name,
                      test_id=Path(image_path).stem)
    paths = save_reconstruction(rec, out, image=image, binary_ply=not ascii_ply, overwrite=overwrite)
    summary = rec.summary()
    summary["files"] = {k: str(v) for k, v in paths.items()}
    emit(summary, as_json, lambda s: [
        f"reconstructed {s['points']} points ({s['target_points']} from the image, "
        f"{s['mirror_points']} from its mirror), residual {s['residual_px']:.2f} px",
        *(f"  {k}: {v}" for k, v in s["files"].items()),
    ])


def register(group: click.Group) -> None:
    """Add ``vvn reconstruct`` to the CLI group."""
    group.add_command(reconstruct_cmd)
