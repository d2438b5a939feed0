"""Shared set-up of the evaluations: cameras, the split by model, the network on the training split."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path

from ..cameras import run_cameras
from ..collection import Collection, load_collection, read_manifest, save_collection
from ..errors import VvnError
from ..io import os_errors
from ..network.build import BuildSettings, NetworkMismatch, build_network
from ..parallel import DEFAULT_WORKERS
from .protocol import DEFAULT_SPLIT_SEED, DEFAULT_TEST_FRACTION, Split, split_by_source

__all__ = ["Prepared", "prepare_network", "prepare_full_network", "require_truth"]


def require_truth(collection: str | os.PathLike, what: str) -> None:
    """VvnError unless every instance of the collection directory has ground truth."""
    m = read_manifest(collection)
    if not m["instances"] or not all(e.get("truth") for e in m["instances"]):
        raise VvnError(f"{collection}: {what} needs ground truth (a procedural or CAD collection)")


@dataclass(frozen=True)
class Prepared:
    """What an evaluation runs on.

    Attributes
    ----------
    collection : the whole collection, with estimated cameras.
    split : the split by source model.
    train : the training sub-collection (instances with a camera), saved under ``out/train``.
    net_dir : the network built on ``train`` (with mirrors) and precomputed.
    """

    collection: Collection
    split: Split
    train: Collection
    net_dir: Path


def prepare_network(
    collection: str | os.PathLike,
    out: str | os.PathLike,
    build: BuildSettings = BuildSettings(),
    *,
    test_fraction: float = DEFAULT_TEST_FRACTION,
    seed: int = DEFAULT_SPLIT_SEED,
    workers: int = DEFAULT_WORKERS,
    progress: bool = True,
    overwrite: bool = False,
) -> Prepared:
    """Estimate cameras when absent (``vvn cameras``), split by model, build the training network.

    The test objects' keypoint cameras come from the same estimation (the paper's setting); the
    true cameras are not used here. Re-running with the same settings reuses ``out/train`` and the
    network (the build resumes its precompute); a network of other settings in ``out/net`` (another
    ``--stride``, ``--k``, prior or features) is rebuilt when ``overwrite`` (the evaluations'
    ``--overwrite``), else refused. ``build.k`` is clipped to the training objects (``2 * instances
    - 1`` with mirrors).
    """

    cpath = Path(collection)
    out = Path(out)
    col = load_collection(cpath)  # before anything is written: a bad input leaves no output
    with os_errors(out):
        out.mkdir(parents=True, exist_ok=True)
    if any(i.camera is None for i in col.instances):
        if progress:
            print(f"[eval] estimating cameras of {cpath}", file=sys.stderr, flush=True)
        run_cameras(cpath)
        col = load_collection(cpath)
    split = split_by_source(col, test_fraction, seed)
    by_id = {i.id: i for i in col.instances}
    train_ids = [i for i in split.train if by_id[i].camera is not None]
    if len(train_ids) < 2:
        raise VvnError(f"{cpath}: fewer than 2 training instances with a camera")
    split_key = {"parent": str(cpath.resolve()), "seed": seed, "test_fraction": test_fraction,
                 "test_models": split.test_sources}
    train = col.subset([by_id[i] for i in train_ids], split="train", split_key=split_key)
    train_dir = out / "train"
    if (train_dir / "manifest.json").exists():
        old = read_manifest(train_dir).get("meta", {}).get("split_key")
        if old != split_key:
            raise VvnError(f"{train_dir}: made for another split or collection (seed, test fraction or models differ); "
                           f"use another --out")
    else:
        save_collection(train, train_dir)
    build = replace(build, k=min(build.k, 2 * len(train_ids) - 1))
    net_dir = _build_or_rebuild(train_dir, out / "net", build, workers, progress, overwrite)
    return Prepared(col, split, train, Path(net_dir))


def _build_or_rebuild(train_dir: Path, net: Path, build: BuildSettings, workers: int, progress: bool,
                      overwrite: bool) -> Path:
    """The build, reusing a network of the same settings; one of other settings is rebuilt only when
    ``overwrite``, else refused naming the evaluation's own ``--overwrite``."""
    try:
        return build_network(train_dir, net, build, workers=workers, progress=progress)
    except NetworkMismatch:
        if not overwrite:
            raise VvnError(f"{net}: holds a network built with other settings or for another collection state "
                           "(another --stride, --k, --prior or features?); rerun with --overwrite to rebuild it, "
                           "or use another --out") from None
        return build_network(train_dir, net, build, workers=workers, progress=progress, overwrite=True)


def prepare_full_network(
    collection: str | os.PathLike,
    out: str | os.PathLike,
    build: BuildSettings = BuildSettings(),
    *,
    workers: int = DEFAULT_WORKERS,
    progress: bool = True,
    overwrite: bool = False,
) -> Prepared:
    """The network on a WHOLE training collection (``--test`` evaluations: the test objects come from
    another collection). Cameras are estimated when absent; the network goes to ``out/net`` (one of
    other settings there is rebuilt when ``overwrite``, else refused, as in :func:`prepare_network`)."""
    cpath = Path(collection)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    col = load_collection(cpath)
    if any(i.camera is None for i in col.instances):
        from ..cameras import run_cameras

        if progress:
            print(f"[eval] estimating cameras of {cpath}", flush=True)
        run_cameras(cpath)
        col = load_collection(cpath)
    ids = [i.id for i in col.instances if i.camera is not None]
    if len(ids) < 2:
        raise VvnError(f"{cpath}: fewer than 2 training instances with a camera")
    split = Split(ids, [], sorted({i.source_id for i in col.instances if i.camera is not None}), [])
    build = replace(build, k=min(build.k, 2 * len(ids) - 1))
    net_dir = _build_or_rebuild(cpath, out / "net", build, workers, progress, overwrite)
    return Prepared(col, split, col, Path(net_dir))
