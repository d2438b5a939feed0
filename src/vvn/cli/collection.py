"""``vvn collection``: make, inspect and draw collections."""

from __future__ import annotations

import click

from .common import emit, json_option, overwrite_option, quiet_option

__all__ = ["register"]


@click.group("collection")
def collection_group() -> None:
    """Make, inspect and draw image collections."""


@collection_group.group("make")
def make_group() -> None:
    """Make a collection from a source (synthetic with full truth, or real photos)."""


@make_group.command("procedural")
@click.argument("class_name", metavar="CLASS")
@click.option("--instances", "-n", type=click.IntRange(min=1), default=100, show_default=True)
@click.option("--views-per-model", type=click.IntRange(min=1), default=1, show_default=True,
              help="Images per procedural model (1 = every image a different object).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", "out", type=click.Path(file_okay=False), required=True)
@overwrite_option("--out")
@json_option
@quiet_option
def make_procedural(class_name: str, instances: int, views_per_model: int, seed: int, out: str, overwrite: bool,
                    as_json: bool, quiet: bool) -> None:
    """Procedural objects of CLASS (built in, no files needed)."""
    from ..collection import save_collection
    from ..io import check_output
    from ..sources.procedural import make_procedural_collection

    check_output(out, overwrite)
    col = make_procedural_collection(class_name, instances, seed=seed, views_per_model=views_per_model,
                                     progress=not quiet)
    save_collection(col, out, overwrite=overwrite)
    _made(col, out, as_json)


@make_group.command("cad")
@click.argument("mesh_path", metavar="MESH_DIR", type=click.Path())
@click.option("--class", "class_name", required=True, help="Object class, e.g. car.")
@click.option("--views", type=click.IntRange(min=1), default=60, show_default=True, help="Views per model.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", "out", type=click.Path(file_okay=False), required=True)
@overwrite_option("--out")
@json_option
@quiet_option
def make_cad(mesh_path: str, class_name: str, views: int, seed: int, out: str, overwrite: bool, as_json: bool,
             quiet: bool) -> None:
    """Renders of CAD models with named 3D keypoints (PASCAL3D+ JSON dir or CAD/<class>.mat)."""
    from ..collection import save_collection
    from ..io import check_output
    from ..sources.cad import make_cad_collection

    check_output(out, overwrite)
    col = make_cad_collection(mesh_path, class_name, views, seed=seed, progress=not quiet)
    save_collection(col, out, overwrite=overwrite)
    _made(col, out, as_json)


@make_group.command("pascal")
@click.argument("annotations", metavar="ANNOTATIONS_DIR", type=click.Path())
@click.option("--voc", "voc", type=click.Path(), required=True, help="VOC year folder with JPEGImages/ (and SegmentationObject/).")
@click.option("--class", "class_name", required=True, help="Object class, e.g. car.")
@click.option("--margin", type=click.FloatRange(min=0), default=0.05, show_default=True, help="Crop margin (fraction of the box).")
@click.option("--out", "out", type=click.Path(file_okay=False), required=True)
@overwrite_option("--out")
@json_option
def make_pascal(annotations: str, voc: str, class_name: str, margin: float, out: str, overwrite: bool,
                as_json: bool) -> None:
    """Real PASCAL VOC objects with the Berkeley keypoint annotations (no truth)."""
    from ..collection import save_collection
    from ..io import check_output
    from ..sources.pascal import make_pascal_collection

    check_output(out, overwrite)
    col = make_pascal_collection(voc, annotations, class_name, margin=margin)
    save_collection(col, out, overwrite=overwrite)
    _made(col, out, as_json)


def _made(col, out: str, as_json: bool) -> None:
    emit({"out": str(out), "class": col.class_name, "instances": len(col), "models": len(col.source_ids)}, as_json,
         lambda r: [f"wrote {r['instances']} instances of {r['models']} {r['class']} models to {r['out']}"])


@make_group.command("coco")
@click.argument("annotations", metavar="ANNOTATIONS", type=click.Path(dir_okay=False))
@click.option("--images", "images", type=click.Path(file_okay=False), required=True, help="Folder of the images.")
@click.option("--class", "class_name", required=True, help="Keypoint category (standard COCO) or part-rule class, e.g. car.")
@click.option("--margin", type=click.FloatRange(0, 1, max_open=True), default=0.05, show_default=True,
              help="Crop margin (fraction of the silhouette box).")
@click.option("--max-cut", type=click.FloatRange(0, 1), default=0.25, show_default=True,
              help="Drop objects with more than this share of their box perimeter on the image border.")
@click.option("--min-keypoints", type=click.IntRange(min=0), default=3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="GrabCut seed.")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Read only the first N annotated images.")
@click.option("--split", type=click.Choice(["train", "test"]), default=None,
              help="Only one side of a seeded split by image (--test-fraction, --split-seed).")
@click.option("--test-fraction", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=0.2, show_default=True)
@click.option("--split-seed", type=int, default=0, show_default=True)
@click.option("--out", "out", type=click.Path(file_okay=False), required=True)
@overwrite_option("--out")
@json_option
@quiet_option
def make_coco(annotations: str, images: str, class_name: str, margin: float, max_cut: float, min_keypoints: int,
              seed: int, limit: int | None, split: str | None, test_fraction: float, split_seed: int, out: str,
              overwrite: bool, as_json: bool, quiet: bool) -> None:
    """Real photos from a COCO JSON file: standard keypoints or named part outlines (no truth)."""
    from ..collection import save_collection
    from ..io import check_output
    from ..segment import GrabCutSettings
    from ..sources.coco import CocoSettings, make_coco_collection

    check_output(out, overwrite)
    st = CocoSettings(margin=margin, max_cut=max_cut, min_keypoints=min_keypoints, grabcut=GrabCutSettings(seed=seed))
    col = make_coco_collection(annotations, images, class_name, st, limit=limit, split=split, test_fraction=test_fraction,
                               seed=split_seed, progress=not quiet)
    save_collection(col, out, overwrite=overwrite)
    emit({"out": str(out), "class": class_name, "instances": len(col), "dropped": len(col.meta["dropped"])}, as_json,
         lambda r: [f"wrote {r['instances']} {r['class']} instances to {r['out']} ({r['dropped']} dropped)"])


def collection_summary(path: str) -> dict:
    """Summary dict of a collection (class, counts, keypoint names, truth, cameras, the default grid
    step: ``stride``, and for renders ``points_per_object``, the median grid points per object at
    :data:`vvn.features.RENDER_STRIDE` that chooses between it and :data:`vvn.features.THIN_STRIDE`)."""
    from ..collection import is_rendered, read_manifest
    from ..features import RENDER_STRIDE, collection_stride, object_points

    m = read_manifest(path)
    inst = m["instances"]
    rendered = is_rendered(m.get("meta"))
    points = object_points(path, RENDER_STRIDE) if rendered else None  # as default_stride, on this manifest
    grid = {"stride": collection_stride(m.get("meta"), points),
            "kind": "renders" if rendered else "photographs or unknown origin", "points_per_object": points}
    return {
        "class": m["class"],
        "instances": len(inst),
        "models": len({e["source_id"] for e in inst}),
        "keypoint_names": m["keypoint_names"],
        "mirror_pairs": m["mirror_pairs"],
        "has_truth": bool(inst) and all(e.get("truth") for e in inst),
        "has_cameras": bool(inst) and all(e.get("camera") for e in inst),
        "mean_visible_keypoints": (sum(sum(k is not None for k in e["keypoints"]) for e in inst) / len(inst)) if inst else 0.0,
        "meta": m.get("meta", {}),
        "grid": grid,
    }


def _grid_line(g: dict) -> str:
    from ..features import RENDER_STRIDE, THIN_POINTS

    if g["points_per_object"] is None:
        return f"  grid: every {g['stride']} px by default ({g['kind']})"
    return (f"  grid: every {g['stride']} px by default ({g['kind']}; {g['points_per_object']:.0f} grid points per "
            f"object at {RENDER_STRIDE} px, finer below {THIN_POINTS})")


@collection_group.command("info")
@click.argument("path", metavar="DIR", type=click.Path())
@json_option
def info(path: str, as_json: bool) -> None:
    """Summarise a collection."""
    emit(collection_summary(path), as_json, lambda s: [
        f"{path}: {s['class']}, {s['instances']} instances of {s['models']} models",
        f"  keypoints ({len(s['keypoint_names'])}): {', '.join(s['keypoint_names'])}",
        f"  mean visible keypoints: {s['mean_visible_keypoints']:.1f}",
        f"  truth: {'yes' if s['has_truth'] else 'no'}, cameras: {'yes' if s['has_cameras'] else 'no'}",
        _grid_line(s["grid"]),
    ])


@collection_group.command("show")
@click.argument("path", metavar="DIR", type=click.Path())
@click.option("--out", "out", type=click.Path(dir_okay=False), required=True, help="PNG to write.")
@click.option("--max", "max_instances", type=click.IntRange(min=1), default=48, show_default=True)
@click.option("--columns", type=click.IntRange(min=1), default=8, show_default=True)
@click.option("--mirrored", is_flag=True, help="Show every instance's mirrored copy next to it.")
@overwrite_option("--out")
@json_option
def show(path: str, out: str, max_instances: int, columns: int, mirrored: bool, overwrite: bool, as_json: bool) -> None:
    """Contact sheet: images with mask outline and keypoints coloured by name."""
    from ..collection import load_collection
    from ..io import check_output
    from ..viz.sheets import contact_sheet, save_png

    check_output(out, overwrite)
    col = load_collection(path, with_truth=False)
    insts = col.instances[:max_instances]
    if mirrored:
        insts = [x for i in insts[: max(1, max_instances // 2)] for x in (i, col.mirrored(i))]
    save_png(contact_sheet(col, insts, columns=columns, max_instances=max_instances), out)
    emit({"out": str(out), "instances": len(insts)}, as_json, lambda r: [f"wrote {r['out']} ({r['instances']} images)"])


def register(group: click.Group) -> None:
    group.add_command(collection_group)
