"""``vvn align``: align a test object (a collection instance or an image) to a network."""

from __future__ import annotations

import time

import click
import numpy as np

from .common import LibraryChoice, dock_prior_option, dock_weight_option, emit, json_option, overwrite_option, pose_choice_options

from ..geometry.rotations import parse_viewpoint

__all__ = ["register"]


@click.command("align")
@click.argument("net", metavar="NET", type=click.Path(file_okay=False))
@click.option("--collection", "collection", metavar="DIR", type=click.Path(file_okay=False), default=None,
              help="Collection holding the test instance.")
@click.option("--instance", "instance", metavar="I", default=None, help="Test instance id in --collection.")
@click.option("--pose", type=LibraryChoice("vvn.network.align", "POSES"), default="estimated", show_default=True,
              help="Camera of the instance used for docking: its keypoint-estimated camera, or its true "
                   "camera (only when asked).")
@click.option("--image", "image", metavar="IMG", type=click.Path(dir_okay=False), default=None, help="Test image.")
@click.option("--mask", "mask", metavar="MASK", type=click.Path(dir_okay=False), default=None,
              help="Foreground mask of --image (white = object) [default: GrabCut in --box or with a border prior].")
@click.option("--box", default=None, metavar="X,Y,W,H", help="Object box in --image (GrabCut inside it when no --mask).")
@click.option("--viewpoint", metavar="AZ,EL,THETA", default=None,
              help="Viewpoint of --image in degrees [default: the network's pose classifier].")
@pose_choice_options
@click.option("--docking-objects", type=click.IntRange(min=1), default=5, show_default=True,
              help="Docking objects nearest in pose (the paper's 10 is a setting).")
@click.option("--dock-rule", type=LibraryChoice("vvn.network.dock", "DOCK_RULES"), default="cheapest_incoming",
              show_default=True, help="Keep only each docking point's cheapest incoming edge, or all edges.")
@dock_prior_option
@dock_weight_option
@click.option("--mirror/--no-mirror", default=True, show_default=True, help="Also align the mirrored test image.")
@click.option("--out", "out", type=click.Path(dir_okay=False), required=True, help="Output .npz of matches.")
@click.option("--figure", type=click.Path(dir_okay=False), default=None, help="Also draw the alignment figure (PNG).")
@overwrite_option("--out / --figure")
@json_option
def align_command(net, collection, instance, pose, image, mask, box, viewpoint, hypotheses, choice, docking_objects,
                  dock_rule, dock_prior, dock_weight, mirror, out, figure, overwrite, as_json):
    """Align a test object to every object of network NET by network geodesics.

    Either --collection DIR --instance I, or --image IMG [--mask MASK] [--box X,Y,W,H]
    [--viewpoint AZ,EL,THETA]: without a mask GrabCut segments the photo, without a viewpoint the
    network's pose classifier proposes --hypotheses viewpoints, each is reconstructed, and the best
    by the --choice rule is kept (said in the output).
    """
    from ..io import atomic_files, check_output
    from ..network.align import Aligner, align_instance, save_alignment
    from ..network.dock import DockSettings

    for p in (out, figure):
        if p is not None:
            check_output(p, overwrite)

    by_instance = collection is not None or instance is not None
    by_image = image is not None or mask is not None or viewpoint is not None or box is not None
    if by_instance == by_image:
        raise click.UsageError("give either --collection and --instance, or --image (with optional --mask, --box, "
                               "--viewpoint)")
    t0 = time.perf_counter()
    photo_report = None
    aligner = Aligner(net, DockSettings(objects=docking_objects, rule=dock_rule, prior=dock_prior, alpha_scale=dock_weight))
    if by_instance:
        if collection is None or instance is None:
            raise click.UsageError("--collection and --instance go together")
        from ..collection import load_collection

        col = load_collection(collection)
        res = align_instance(aligner, col, instance, pose=pose, mirror=mirror)
        img = col[instance].image
    else:
        if image is None:
            raise click.UsageError("--mask, --box and --viewpoint need --image")
        from ..photo import load_photo, parse_box, run_photo
        from ..reconstruct import ReconstructionSettings

        photo = load_photo(image, mask, parse_box(box))
        pr = run_photo(aligner, photo, viewpoint=parse_viewpoint(viewpoint) if viewpoint is not None else None,
                       hypotheses=hypotheses, settings=ReconstructionSettings(mirror=mirror), reconstruct=False,
                       choice=choice)
        res, img, photo_report = pr.alignment, photo.image, pr.report()
    with atomic_files(out, figure) as (tmp_out, tmp_figure):  # both files appear, or neither
        save_alignment(tmp_out, res)
        if figure is not None:
            from ..viz.alignment import alignment_figure

            alignment_figure(res, tmp_figure, test_image=img, network=aligner.network)
    path = out
    a = res.original
    finite = np.isfinite(a.cost)
    extra = {}
    if photo_report is not None:
        extra = {"mask_source": photo_report["mask_source"], "pose": photo_report["pose"]}
    emit({
        **extra,
        "out": str(path),
        "test": a.test_id,
        "objects": a.num_objects,
        "points": a.num_points,
        "unmatched_points": int(a.unmatched().sum()),
        "mirror": res.mirror is not None,
        "dock_prior": aligner.dock_settings.prior,
        "dock_weight": aligner.dock_settings.weight,
        "median_cost": float(np.median(a.cost[finite])) if finite.any() else None,
        "figure": figure,
        "seconds": round(time.perf_counter() - t0, 3),
    }, as_json, lambda r: [
        f"aligned {r['test']} ({r['points']} points{' and its mirror' if r['mirror'] else ''}) to {r['objects']} "
        f"network objects: {r['unmatched_points']} point(s) unmatched, median cost {r['median_cost']}",
        f"  matches: {r['out']}" + (f"; figure: {r['figure']}" if r['figure'] else ""),
    ])


def register(group: click.Group) -> None:
    group.add_command(align_command)
