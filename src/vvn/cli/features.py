"""``vvn features``: dense grid features of a collection, cached in the collection directory."""

from __future__ import annotations

import click

from .common import LibraryChoice, backend_option, resolve_stride, stride_option, emit, json_option, quiet_option

__all__ = ["register"]


@click.command("features")
@click.argument("collection", metavar="DIR", type=click.Path(file_okay=False))
@backend_option
@stride_option
@click.option("--weights", type=click.Path(dir_okay=False), default=None,
              help="MobileNetV2 .tflite file (default: $VVN_MOBILENET_WEIGHTS).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Worker processes.")
@click.option("--height", type=click.IntRange(16, 1024), default=150, show_default=True, help="Object height after resizing.")
@click.option("--sift-size", type=click.FloatRange(min=0, min_open=True), default=None,
              help="SIFT keypoint size (a bin is 1.5 x size px) [default: 12].")
@click.option("--sift-norm", type=LibraryChoice("vvn.features.sift", "NORMS"), default=None,
              help="SIFT normalisation [default: l2].")
@click.option("--sampling", type=LibraryChoice("vvn.features.mobilenet", "SAMPLINGS"), default=None,
              help="MobileNet grid sampling [default: interpolate].")
@click.option("--mirrors/--no-mirrors", default=True, show_default=True, help="Also the mirrored copies (ids <id>~m).")
@json_option
@quiet_option
def features_command(collection, backend, stride, weights, workers, height, sift_size, sift_norm, sampling, mirrors,
                     as_json, quiet):
    """Compute SIFT or MobileNetV2 features on a stride grid inside every mask of DIR.

    Features go to DIR/features/<backend>-s<stride>/; cached instances are kept unless a setting
    (or the instance's image) changed.
    """
    from ..features import make_config, update_collection_features

    settings: dict = {"height": height}
    given = {"--sift-size": sift_size, "--sift-norm": sift_norm, "--sampling": sampling}
    wrong = [k for k, v in given.items() if v is not None and (k == "--sampling") != (backend == "mobilenet")]
    if wrong:
        raise click.UsageError(f"{', '.join(wrong)} does not apply to --backend {backend}")
    if backend == "sift":
        settings.update({k: v for k, v in (("size", sift_size), ("norm", sift_norm)) if v is not None})
    elif sampling is not None:
        settings["sampling"] = sampling
    if weights is not None and backend != "mobilenet":
        raise click.UsageError("--weights applies to --backend mobilenet only")
    config = make_config(backend, resolve_stride(stride, collection), weights, **settings)
    res = update_collection_features(collection, config, mirrors=mirrors, workers=workers, progress=not quiet)
    emit({"path": str(res.path), "computed": len(res.computed), "cached": res.reused, "stale_removed": res.removed},
         as_json, lambda r: [f"{r['path']}: {r['computed']} computed, {r['cached']} cached, {r['stale_removed']} stale removed"])


def register(group: click.Group) -> None:
    group.add_command(features_command)
