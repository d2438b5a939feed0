"""Features of a whole collection, cached per instance in the collection directory.

Layout::

    DIR/features/<backend>-s<stride>/settings.json   the settings record and its digest
    DIR/features/<backend>-s<stride>/<id>.npz        one instance (ids "<id>~m" are mirrored copies)

Each ``.npz`` holds ``positions`` (M, 2) float64, ``descriptors`` (M, D) float32, ``scale`` (),
``offset`` (2,), ``size`` (2,) int64, and the strings ``instance_id``, ``digest`` (SHA-256 of the
settings record: backend, stride, height, backend settings, weights SHA-256, format version) and
``source`` (a hash of the image and mask it was computed from). An instance is recomputed only when
its file is missing or either hash differs, so changing a setting recomputes everything, adding
instances computes only those, and an interrupted run resumes where it stopped. Files are written
under a temporary name and renamed, so a reader never sees a partial file. Files of instances no
longer in the collection are removed.

Mirrors: by default every instance's horizontally mirrored copy (``Collection.mirrored``, id
``<id>~m``) is included, because the network and the reconstruction use both.
"""

from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .. import io as vio
from ..collection import Collection, Instance, is_rendered, load_collection, read_image, read_manifest
from ..errors import VvnError
from ..parallel import process_pool
from ..progress import bar as progress_bar
from .extract import DEFAULT_BACKEND, RENDER_STRIDE, FeatureConfig, _extract, collection_stride, make_config
from .grid import GridFeatures, grid_size

__all__ = [
    "FeatureUpdate",
    "features_dir",
    "compute_collection_features",
    "update_collection_features",
    "load_features",
    "load_collection_features",
    "cached_config",
    "default_stride",
    "object_points",
]

_SETTINGS_FILE = "settings.json"


@dataclass(frozen=True)
class FeatureUpdate:
    """What :func:`update_collection_features` did.

    Attributes
    ----------
    path : the features directory ``DIR/features/<backend>-s<stride>``.
    computed : instance ids computed in this run.
    reused : number of cached instances kept.
    removed : number of stale files removed (instances no longer in the collection).
    """

    path: Path
    computed: tuple[str, ...]
    reused: int
    removed: int


def features_dir(path: str | os.PathLike, backend: str = DEFAULT_BACKEND, stride: int | None = None) -> Path:
    """``DIR/features/<backend>-s<stride>`` (``stride`` None: the collection's default, :func:`default_stride`)."""
    if stride is None:
        stride = default_stride(path)
    return Path(path) / "features" / f"{backend}-s{int(stride)}"


def _digest(record: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()


def _source_hash(inst: Instance) -> str:
    h = hashlib.blake2b(digest_size=16)
    for a in (np.ascontiguousarray(inst.image, dtype=np.uint8), np.ascontiguousarray(inst.mask, dtype=bool)):
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _items(col: Collection, mirrors: bool) -> Iterator[Instance]:
    ids = {i.id for i in col.instances}
    for inst in col.instances:
        yield inst
    if mirrors:
        for inst in col.instances:
            m = col.mirrored(inst)
            if m.id not in ids:  # the collection may already hold some mirrors
                ids.add(m.id)
                yield m


def _save(path: Path, iid: str, feats: GridFeatures, digest: str, source: str) -> None:
    vio.write_npz(
        path,
        positions=feats.positions,
        descriptors=feats.descriptors,
        scale=np.float64(feats.scale),
        offset=feats.offset,
        size=np.array(feats.size, np.int64),
        instance_id=np.array(iid),
        digest=np.array(digest),
        source=np.array(source),
    )


def _cached_ok(path: Path, digest: str, source: str) -> bool:
    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z["digest"]) == digest and str(z["source"]) == source
    except Exception:  # missing, partial or corrupt: recompute
        return False


# worker processes ------------------------------------------------------------------------------

_WORKER_CONFIG: FeatureConfig | None = None


def _init_worker(config: FeatureConfig) -> None:
    global _WORKER_CONFIG
    _WORKER_CONFIG = config


def _work(iid: str, image: np.ndarray, mask: np.ndarray) -> tuple[str, GridFeatures]:
    assert _WORKER_CONFIG is not None
    return iid, _extract(image, mask, _WORKER_CONFIG)


# public ------------------------------------------------------------------------------------------


def update_collection_features(
    path: str | os.PathLike,
    config: FeatureConfig | None = None,
    *,
    mirrors: bool = True,
    workers: int = 1,
    progress: bool = True,
) -> FeatureUpdate:
    """Compute (or reuse) the features of every instance of the collection at ``path``.

    Parameters
    ----------
    path : collection directory.
    config : the feature configuration (:func:`vvn.features.make_config`; default: the defaults at the
        collection's stride, :func:`default_stride`).
    mirrors : also compute the mirrored copies (ids ``<id>~m``).
    workers : worker processes (1 = in this process). Each builds its own backend once.
    progress : show a progress bar on stderr (only when it is a terminal).

    Returns
    -------
    FeatureUpdate
    """
    if config is None:
        config = make_config(stride=default_stride(path))
    if not isinstance(config, FeatureConfig):
        raise TypeError(f"config must be a FeatureConfig (vvn.features.make_config), got {type(config).__name__}")
    if config.learned is not None:
        raise VvnError("learned descriptors are not cached per collection (the projection lives in a network): "
                       "cache the base features, config.base()")
    if int(workers) != workers or workers < 1:
        raise VvnError(f"workers must be an integer >= 1, got {workers!r}")
    col = load_collection(path, with_truth=False)
    out = features_dir(path, config.backend, config.stride)
    with vio.os_errors(out):
        out.mkdir(parents=True, exist_ok=True)
    vio.remove_stale_temps(out)
    record = config.record()
    digest = _digest(record)
    spath = out / _SETTINGS_FILE
    meta = {"record": record, "digest": digest}
    try:
        current = json.loads(spath.read_text())
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        current = None
    if current != meta:
        vio.write_bytes(spath, json.dumps(meta, indent=1, sort_keys=True).encode())

    items = list(_items(col, mirrors))
    todo: list[tuple[Instance, str]] = []
    reused = 0
    for inst in items:
        src = _source_hash(inst)
        if _cached_ok(out / f"{inst.id}.npz", digest, src):
            reused += 1
        else:
            todo.append((inst, src))

    keep = {f"{inst.id}.npz" for inst in items}
    removed = 0
    for f in out.glob("*.npz"):
        if f.name not in keep:
            f.unlink(missing_ok=True)
            removed += 1

    bar = progress_bar(total=len(todo), desc=f"features {config.backend}-s{config.stride}", unit="img", progress=progress)
    sources = {inst.id: src for inst, src in todo}
    computed: list[str] = []
    try:
        if workers == 1 or len(todo) <= 1:
            for inst, src in todo:
                feats = _extract(inst.image, inst.mask, config)
                _save(out / f"{inst.id}.npz", inst.id, feats, digest, src)
                computed.append(inst.id)
                bar.update(1)
        else:
            # spawn (vvn.parallel): no fork after native thread pools (TFLite, OpenCV) exist
            with process_pool(int(workers), initializer=_init_worker, initargs=(config,)) as ex:
                futs = [ex.submit(_work, inst.id, inst.image, inst.mask) for inst, _ in todo]
                for fut in as_completed(futs):
                    iid, feats = fut.result()
                    _save(out / f"{iid}.npz", iid, feats, digest, sources[iid])
                    computed.append(iid)
                    bar.update(1)
    finally:
        bar.close()
    return FeatureUpdate(out, tuple(computed), reused, removed)


def compute_collection_features(
    path: str | os.PathLike,
    config: FeatureConfig | None = None,
    *,
    mirrors: bool = True,
    workers: int = 1,
    progress: bool = True,
) -> Path:
    """As :func:`update_collection_features`; returns the features directory."""
    return update_collection_features(path, config, mirrors=mirrors, workers=workers, progress=progress).path


#: Instances whose masks :func:`object_points` reads (evenly spaced over the manifest).
POINT_SAMPLE = 48


def object_points(path: str | os.PathLike, stride: int = RENDER_STRIDE, sample: int = POINT_SAMPLE) -> float | None:
    """The median number of grid points of step ``stride`` per object of the collection at ``path``,
    over ``sample`` instances evenly spaced in its manifest (their masks only; all when fewer); None
    for a collection without instances. Remembered per manifest (path, size and modification time)."""
    mpath = Path(path) / "manifest.json"
    try:
        st = mpath.stat()
    except OSError:
        st = None
    key = (str(Path(path).resolve()), None if st is None else (st.st_size, st.st_mtime_ns), int(stride), int(sample))
    if key not in _POINTS:
        _POINTS[key] = _object_points(Path(path), int(stride), int(sample))
    return _POINTS[key]


_POINTS: dict[tuple, float | None] = {}


def _object_points(root: Path, stride: int, sample: int) -> float | None:
    entries = read_manifest(root)["instances"]
    if not entries:
        return None
    picks = np.unique(np.linspace(0, len(entries) - 1, min(len(entries), max(1, sample))).round().astype(int))
    counts = []
    for n in picks:
        e = entries[int(n)]
        where = f"{root / 'manifest.json'}: instance #{int(n)}"
        if not isinstance(e, dict) or not isinstance(e.get("mask"), str):
            raise VvnError(f"{where}: missing or bad 'mask'")
        mask = read_image(root / e["mask"], "L") > 127
        if not mask.any():
            raise VvnError(f"{root / e['mask']}: the mask is empty")
        counts.append(grid_size(mask, stride))
    return float(np.median(counts))


def default_stride(path: str | os.PathLike) -> int:
    """The default grid step for the collection at ``path``: :func:`vvn.features.extract.collection_stride`
    of its manifest (the paper's 8 for photographs; 6 for renders, 3 for renders of thin objects,
    whose masks hold few grid points: :func:`object_points`, read only for renders)."""
    meta = read_manifest(path).get("meta")
    if not is_rendered(meta):
        return collection_stride(meta)
    return collection_stride(meta, object_points(path))


def cached_config(
    path: str | os.PathLike,
    backend: str = DEFAULT_BACKEND,
    stride: int | None = None,
    weights: str | os.PathLike | None = None,
) -> FeatureConfig:
    """The configuration the collection's cached ``backend`` stride-``stride`` features were made with.

    The backend's default settings when nothing is cached there (so that a build after
    ``vvn features DIR --sift-size 7`` reuses those features instead of recomputing them). ``stride``
    None is the collection's default (:func:`default_stride`).
    """
    if stride is None:
        stride = default_stride(path)
    fdir = features_dir(path, backend, stride)
    if not (fdir / _SETTINGS_FILE).exists():
        return make_config(backend, stride, weights)
    meta = _read_settings(fdir, Path(path), backend, int(stride))
    return FeatureConfig.from_record(meta["record"], weights)


def _read_settings(fdir: Path, collection: Path, backend: str, stride: int) -> dict[str, Any]:
    spath = fdir / _SETTINGS_FILE
    try:
        meta = json.loads(spath.read_text())
        meta["digest"], meta["record"]
    except FileNotFoundError:
        raise VvnError(
            f"{collection}: no {backend} features at stride {stride} (run: vvn features {collection} "
            f"--backend {backend} --stride {stride})"
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise VvnError(f"{spath}: corrupt feature settings ({exc!r})") from None
    return meta


def _load_one(fpath: Path, iid: str, meta: dict[str, Any], backend: str, stride: int, collection: Path) -> GridFeatures:
    try:
        with np.load(fpath, allow_pickle=False) as z:
            if str(z["digest"]) != meta["digest"]:
                raise VvnError(
                    f"{fpath}: computed with other settings than {fpath.parent / _SETTINGS_FILE} "
                    f"(rerun: vvn features {collection} --backend {backend} --stride {stride})"
                )
            return GridFeatures(
                positions=z["positions"],
                descriptors=z["descriptors"],
                scale=float(z["scale"]),
                offset=z["offset"],
                size=tuple(int(v) for v in z["size"]),
                backend=backend,
                stride=stride,
                settings=meta["record"],
            )
    except FileNotFoundError:
        raise VvnError(
            f"{collection}: no {backend} stride-{stride} features for instance {iid!r} "
            f"(run: vvn features {collection} --backend {backend} --stride {stride})"
        ) from None
    except VvnError:
        raise
    except Exception as exc:
        raise VvnError(f"{fpath}: unreadable features ({exc!r})") from None


def load_features(
    path: str | os.PathLike, instance_id: str, backend: str = DEFAULT_BACKEND, stride: int | None = None
) -> GridFeatures:
    """Cached features of one instance (``instance_id`` may end in ``~m`` for a mirrored copy; ``stride``
    None: the collection's default, :func:`default_stride`)."""
    if not instance_id or "/" in instance_id or instance_id.startswith("."):
        raise VvnError(f"bad instance id {instance_id!r}")
    if stride is None:
        stride = default_stride(path)
    fdir = features_dir(path, backend, stride)
    meta = _read_settings(fdir, Path(path), backend, int(stride))
    return _load_one(fdir / f"{instance_id}.npz", instance_id, meta, backend, int(stride), Path(path))


def load_collection_features(
    path: str | os.PathLike, backend: str = DEFAULT_BACKEND, stride: int | None = None, ids: list[str] | None = None
) -> dict[str, GridFeatures]:
    """Cached features of many instances: ``ids`` (default: every cached file), by id (``stride`` None:
    the collection's default, :func:`default_stride`)."""
    if stride is None:
        stride = default_stride(path)
    fdir = features_dir(path, backend, stride)
    meta = _read_settings(fdir, Path(path), backend, int(stride))
    if ids is None:
        ids = sorted(f.name[: -len(".npz")] for f in fdir.glob("*.npz") if not f.name.startswith("."))
    return {i: _load_one(fdir / f"{i}.npz", i, meta, backend, int(stride), Path(path)) for i in ids}
