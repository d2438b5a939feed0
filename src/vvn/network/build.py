"""Build the virtual view network (paper sec. 3.1) from a collection and store it on disk.

Nodes
-----
The nodes are the grid points of every collection instance and of its mirrored copy (bilateral
symmetry makes the mirror a valid instance of the class). Objects are ordered as in the collection,
each instance followed by its mirror (``"<id>~m"``); the nodes of object ``j`` are
``offsets[j]:offsets[j+1]``, in the order of the features' grid. Node positions are in the
features' *resized* frame (150 px tall by default): ``resized = (original - offset) * scale``.

The links (pose kNN), alpha and the argmin edges are :mod:`vvn.network.edges`; the data model and
the files in ``NET/`` are :mod:`vvn.network.model`. :func:`build_network` computes (or reuses) the
features, builds the graph, writes it atomically, then computes the geodesic table chunk by chunk
(resumable: running the build again with the same settings reuses the graph and finishes the
missing chunks).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .. import io as vio
from ..collection import Instance, base_id, load_collection, mirror_instance, read_manifest
from ..errors import VvnError
from ..features import cached_config, compute_collection_features, load_features
from ..features.extract import DEFAULT_BACKEND, DEFAULT_STRIDE, FeatureConfig
from ..features.learned import LEARNED_FILE, LearnedSettings, learn_projection, load_projection
from ..geometry.rotations import rotation_to_viewpoint
from ..geometry.warps import COLLINEAR_TOL, DUPLICATE_TOL, mask_box
from ..pose import POSE_FILE, train_network_pose
from ..progress import bar as progress_bar
from ..reconstruct.depth_transfer import BANK_FILE, write_depth_bank
from .depth_prior import HULL_FILE, PRIORS, DepthPriorSettings, build_depth_prior, network_surface, resized_mask
from .edges import (
    DEFAULT_ALPHA_SCALE,
    DEFAULT_K,
    build_edges,
    default_alpha,
    median_descriptor_distance,
    pose_neighbours,
)
from .model import (
    NETWORK_FORMAT,
    NETWORK_VERSION,
    TABLE_DIR,
    Network,
    NetworkObject,
    load_network,
    read_network_settings,
    save_network,
)
from .precompute import precompute_table

__all__ = [
    "BuildSettings",
    "NetworkMismatch",
    "build_graph",
    "collection_objects",
    "build_network",
    "precompute_network",
]


class NetworkMismatch(VvnError):
    """``out`` already holds a network of another collection state or other settings (and the build
    was not asked to overwrite it)."""


@dataclass(frozen=True)
class BuildSettings:
    """Settings of the network build.

    Attributes
    ----------
    k : pose neighbours per object (paper: 30).
    alpha : warp weight; None -> ``alpha_scale * median descriptor distance / height``.
    alpha_scale : the constant c of the default alpha (see the module docstring).
    features : the grid features' configuration (:func:`vvn.features.make_config`); None: the one
        the collection's cached default-backend features at its default stride were made with, else
        the defaults at that stride (:func:`vvn.features.cached_config`; the stride is 6 for renders,
        3 for renders of thin objects and the paper's 8 for photographs,
        :func:`vvn.features.collection_stride`).
    median_samples : random node pairs for the median descriptor distance.
    seed : seed of that sample.
    duplicate_tol, collinear_tol : TPS degeneracy tests (``vvn.geometry.warps``).
    learned : train a learned projection of the descriptors (:mod:`vvn.features.learned`) on the
        truth correspondences of the collection being built (its TRAINING models; needs truth) and
        match with it; None (default): the paper's descriptors.
    learned_from : instead, use the projection trained with another network (its NET directory or
        its ``descriptor.npz``), e.g. on another class; its base features must be these.
    prior : the edges' warp prior: ``"depth"`` (beyond the paper), grid points lifted to 3D through
        the keypoint shape, the class's vote hull and the estimated cameras
        (:mod:`vvn.network.depth_prior`), ``"tps"``, the paper's 2D thin-plate spline on the shared
        keypoints, or ``"auto"`` (default, session 16): ``"tps"`` where the reconstruction's automatic
        learned depth serves the collection (the packaged class prior, its gate measured on the
        collection's images: :func:`vvn.reconstruct.learned_depth.prior_serves_collection`), docked
        with the depth prior's keypoint lift; else, on renders of at least four models, the one of
        the two that reconstructs held-out TRAINING models of the collection better
        (:mod:`vvn.network.prior_choice`, session 17; a TPS so chosen docks as above); else
        ``"depth"``. Where the learned depth gives the visible depth the edges need not carry it, and
        the TPS, exact at the keypoints, aligns better (procedural tuning cars, docs/fidelity.md
        section 2q); elsewhere neither wins a class (section 2r: on splits of the CAD tuning sets
        the winner follows the held-out models), so the collection's own training models decide;
        photographs keep the depth prior, chosen on a tuning split of training photos
        (docs/real-photos.md). :func:`build_graph`, given objects and no collection, takes "auto"
        as "depth".
    depth_prior : settings of the ``"depth"`` prior (its vote threshold, None by default, is set by
        :func:`build_network` from the collection's kind: renders or photographs).
    """

    k: int = DEFAULT_K
    alpha: float | None = None
    alpha_scale: float = DEFAULT_ALPHA_SCALE
    features: FeatureConfig | None = None
    median_samples: int = 20000
    seed: int = 0
    duplicate_tol: float = DUPLICATE_TOL
    collinear_tol: float = COLLINEAR_TOL
    learned: LearnedSettings | None = None
    learned_from: str | None = None
    prior: str = "auto"
    depth_prior: DepthPriorSettings = DepthPriorSettings()

    def __post_init__(self) -> None:
        if self.prior not in PRIORS:
            raise VvnError(f"prior must be one of {', '.join(PRIORS)}, got {self.prior!r}")
        if not isinstance(self.depth_prior, DepthPriorSettings):
            raise VvnError(f"depth_prior must be a DepthPriorSettings, got {self.depth_prior!r}")
        if int(self.k) != self.k or self.k < 1:
            raise VvnError(f"k must be a positive integer, got {self.k!r}")
        if self.alpha is not None and not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise VvnError(f"alpha must be >= 0, got {self.alpha!r}")
        if not (np.isfinite(self.alpha_scale) and self.alpha_scale >= 0):
            raise VvnError(f"alpha_scale must be >= 0, got {self.alpha_scale!r}")
        if self.features is not None and not isinstance(self.features, FeatureConfig):
            raise VvnError(f"features must be a FeatureConfig (vvn.features.make_config), got {self.features!r}")
        if self.median_samples < 1:
            raise VvnError(f"median_samples must be >= 1, got {self.median_samples!r}")
        if self.learned is not None and not isinstance(self.learned, LearnedSettings):
            raise VvnError(f"learned must be a LearnedSettings, got {self.learned!r}")
        if self.learned is not None and self.learned_from is not None:
            raise VvnError("give either a learned descriptor to train (learned) or one to use (learned_from), not both")
        if self.features is not None and self.features.learned is not None:
            raise VvnError("features must be the base configuration; the learned projection comes from the "
                           "learned / learned_from settings")



def _check_objects(objects: Sequence[NetworkObject]) -> None:
    if len(objects) < 2:
        raise VvnError(f"a network needs at least 2 objects, got {len(objects)}")
    D = None
    Z = None
    seen = set()
    for o in objects:
        if o.object_id in seen:
            raise VvnError(f"duplicate network object {o.object_id!r}")
        seen.add(o.object_id)
        M = len(o.positions)
        if M == 0:
            raise VvnError(f"object {o.object_id}: no grid points (mask too small for the stride?)")
        if np.shape(o.positions) != (M, 2) or np.shape(o.descriptors)[0] != M:
            raise VvnError(f"object {o.object_id}: positions {np.shape(o.positions)} and descriptors {np.shape(o.descriptors)} disagree")
        if D is None:
            D = np.shape(o.descriptors)[1]
            Z = np.shape(o.keypoints)[0]
        if np.shape(o.descriptors)[1] != D:
            raise VvnError(f"object {o.object_id}: descriptor size {np.shape(o.descriptors)[1]}, expected {D}")
        if np.shape(o.keypoints) != (Z, 2):
            raise VvnError(f"object {o.object_id}: keypoints shape {np.shape(o.keypoints)}, expected ({Z}, 2)")


def build_graph(objects: Sequence[NetworkObject], settings: BuildSettings = BuildSettings(), *, progress: bool = True,
                threads: int | None = None, extra_settings: dict[str, Any] | None = None, prior=None) -> Network:
    """Build a network in memory from its objects (pose links, alpha, argmin edges).

    Parameters
    ----------
    objects : the N network objects (at least 2), in node order.
    settings : build settings.
    threads : worker threads of :func:`build_edges` (default: the CPU count, at most 8; the result
        does not depend on it).
    extra_settings : merged into ``Network.settings`` (e.g. the collection path).
    prior : the :class:`vvn.network.depth_prior.DepthPrior` of these objects when ``settings.prior``
        is ``"depth"`` (made from the objects when None; its vote hull needs their masks).
    """
    _check_objects(objects)
    if settings.prior == "auto":  # no collection to judge by (build_network_dir resolves it)
        settings = replace(settings, prior="depth")
    sizes = np.array([len(o.positions) for o in objects], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    descriptors = np.concatenate([np.asarray(o.descriptors, np.float32) for o in objects], axis=0)
    rotations = np.stack([np.asarray(o.rotation, np.float64) for o in objects])
    heights = np.array([float(o.size[0]) for o in objects])
    med = median_descriptor_distance(descriptors, offsets, settings.median_samples, settings.seed)
    if settings.alpha is None:
        alpha = default_alpha(med, float(np.median(heights)), settings.alpha_scale)
        alpha_source = "alpha_scale * median_descriptor_distance / height"
    else:
        alpha = float(settings.alpha)
        alpha_source = "given"
    pairs = pose_neighbours(rotations, settings.k)
    if threads is None:
        threads = min(os.cpu_count() or 1, 8)
    if settings.prior != "depth":
        prior = None
    elif prior is None:
        prior = build_depth_prior(objects, settings.depth_prior, duplicate_tol=settings.duplicate_tol,
                                  collinear_tol=settings.collinear_tol)
    src, dst, cost, stats = build_edges(
        objects, pairs, alpha, duplicate_tol=settings.duplicate_tol, collinear_tol=settings.collinear_tol,
        threads=threads, progress=progress, prior=prior,
    )
    st: dict[str, Any] = {
        "format": NETWORK_FORMAT,
        "version": NETWORK_VERSION,
        "k": int(settings.k),
        "alpha": alpha,
        "alpha_source": alpha_source,
        "alpha_scale": float(settings.alpha_scale),
        "median_descriptor_distance": med,
        "height": float(np.median(heights)),
        "median_samples": int(settings.median_samples),
        "seed": int(settings.seed),
        "backend": None if settings.features is None else settings.features.backend,
        "stride": None if settings.features is None else settings.features.stride,
        "duplicate_tol": float(settings.duplicate_tol),
        "collinear_tol": float(settings.collinear_tol),
        "objects": len(objects),
        "nodes": int(offsets[-1]),
        "pairs": int(len(pairs)),
        "edges": int(len(src)),
        "warps": stats,
        "prior": _prior_record(settings),
    }
    if prior is not None:  # the surface the depth prior used ("auto" resolved) and the hull's fit
        st["prior_surface"] = prior.settings.surface
        if prior.hull_hit is not None:
            st["hull_hit"] = float(prior.hull_hit)
    if extra_settings:
        st.update(extra_settings)
    return Network(
        settings=st,
        object_ids=tuple(o.object_id for o in objects),
        instance_ids=tuple(o.instance_id for o in objects),
        mirrored=np.array([bool(o.mirrored) for o in objects]),
        offsets=offsets,
        positions=np.concatenate([np.asarray(o.positions, np.float64) for o in objects], axis=0),
        descriptors=descriptors,
        rotations=rotations,
        camera_scales=np.array([float(o.camera_scale) for o in objects]),
        camera_t=np.stack([np.asarray(o.camera_t, np.float64).reshape(2) for o in objects]),
        viewpoints=np.array([rotation_to_viewpoint(R) for R in rotations]),
        boxes=np.stack([np.asarray(o.box, np.float64).reshape(4) for o in objects]),
        keypoints=np.stack([np.asarray(o.keypoints, np.float64) for o in objects]),
        feature_scales=np.array([float(o.feature_scale) for o in objects]),
        feature_offsets=np.stack([np.asarray(o.feature_offset, np.float64).reshape(2) for o in objects]),
        sizes=np.stack([np.asarray(o.size, np.int64).reshape(2) for o in objects]),
        pairs=pairs,
        edge_src=src,
        edge_dst=dst,
        edge_cost=cost,
    )


# ----------------------------------------------------------------------------------------------
# from a collection


def collection_objects(
    collection,
    *,
    backend: str = DEFAULT_BACKEND,
    stride: int = DEFAULT_STRIDE,
    cameras: dict | None = None,
    mirrors: bool = True,
    missing_cameras: str = "error",
    progress: bool = True,
) -> tuple[list[NetworkObject], list[str]]:
    """The network objects of a collection whose features are already computed.

    Parameters
    ----------
    collection : a :class:`vvn.collection.Collection` loaded from disk (``collection.path`` set).
    cameras : optional ``{id: Camera}`` overriding the stored estimated cameras (keys as returned by
        ``vvn.cameras.estimate_cameras``: instance ids and ``"<id>~m"``); mirrors missing from it get
        the mirrored camera of their original.
    mirrors : include the mirrored copy of every instance.
    missing_cameras : "error" (VvnError naming the instance) or "skip" (leave the instance and its
        mirror out of the network).

    Returns
    -------
    objects : the network objects, each instance followed by its mirror.
    skipped : ids of the instances left out for lack of a camera.
    """
    if missing_cameras not in ("error", "skip"):
        raise VvnError(f"missing_cameras must be 'error' or 'skip', got {missing_cameras!r}")

    if collection.path is None:
        raise VvnError("the collection must be stored on disk (its features live there)")
    perm = collection.mirror_permutation()
    ids = {inst.id for inst in collection.instances}
    items: list[Instance] = []
    skipped: list[str] = []
    for inst in collection.instances:
        cam = inst.camera
        if cameras is not None and inst.id in cameras:
            cam = cameras[inst.id]
        if cam is None:
            if missing_cameras == "skip":
                skipped.append(inst.id)
                continue
            raise VvnError(f"instance {inst.id} has no estimated camera: run `vvn cameras {collection.path}` first")
        inst = Instance(inst.id, inst.image, inst.mask, inst.keypoints, inst.source_id, cam, None, inst.mirrored)
        items.append(inst)
        if mirrors:
            m = mirror_instance(inst, perm)
            if m.id in ids:
                continue  # the collection already holds this mirror
            if cameras is not None and m.id in cameras:
                m = Instance(m.id, m.image, m.mask, m.keypoints, m.source_id, cameras[m.id], None, m.mirrored)
            items.append(m)
    objects = []
    for inst in progress_bar(items, desc="network objects", unit="obj", progress=progress):
        f = load_features(collection.path, inst.id, backend=backend, stride=stride)
        box = mask_box(inst.mask)
        box_r = f.to_resized(box.reshape(2, 2)).reshape(4)
        base = base_id(inst.id) if inst.mirrored else inst.id
        objects.append(
            NetworkObject(
                object_id=inst.id,
                instance_id=base,
                mirrored=bool(inst.mirrored),
                positions=np.asarray(f.positions, np.float64),
                descriptors=np.asarray(f.descriptors, np.float32),
                keypoints=f.to_resized(inst.keypoints),
                box=box_r,
                rotation=inst.camera.R,
                camera_scale=inst.camera.s,
                camera_t=inst.camera.t,
                feature_scale=float(f.scale),
                feature_offset=np.asarray(f.offset, np.float64),
                size=np.asarray(f.size, np.int64),
                mask=resized_mask(inst.mask, float(f.scale), np.asarray(f.offset, np.float64), f.size),
            )
        )
    return objects, skipped


# ----------------------------------------------------------------------------------------------
# the stage


_KEY_FIELDS = ("k", "alpha_given", "alpha_scale", "backend", "stride", "collection", "collection_sha256",
               "cameras_sha256", "mirrors", "median_samples", "seed", "features", "weights", "learned", "prior")


def _prior_record(settings: BuildSettings, auto: bool = False) -> dict[str, Any] | None:
    """None for the paper's TPS prior (networks built before the depth prior have no record); TPS
    chosen by ``prior="auto"`` is recorded as such (it docks with the depth prior's keypoint lift)."""
    if settings.prior == "tps":
        return {"kind": "tps", "auto": True} if auto else None
    return {"kind": settings.prior, **settings.depth_prior.to_json()}


def resolve_prior(settings: BuildSettings, collection: str | os.PathLike, class_name: str,
                  known: dict | None = None, work_dir: str | os.PathLike | None = None,
                  progress: bool = False, workers: int = 1) -> tuple[BuildSettings, dict | None]:
    """``settings`` with ``prior="auto"`` resolved for ``collection`` (the network's training
    collection) and the record of the choice (``{"chose", "why", "rule", ...}``; None for other
    priors): "tps" where the packaged learned depth serves it
    (:func:`vvn.reconstruct.learned_depth.prior_serves_collection`), else the winner of the held-out
    check on its training models (:func:`vvn.network.prior_choice.choose_prior`; renders with at least
    four models), else "depth". ``known``: the ``prior_choice`` an existing network recorded for the
    same collection state, taken as it is when made by the same rule (the checks read 64 images
    through the net and build two small networks). ``work_dir``: where the check's networks go;
    ``workers``: its worker processes."""
    from .prior_choice import RULE, choose_prior

    if settings.prior != "auto":
        return settings, None
    if known and known.get("chose") in ("tps", "depth") and known.get("rule") == RULE:
        return replace(settings, prior=known["chose"]), dict(known)
    from ..reconstruct.learned_depth import prior_serves_collection

    serves, why = prior_serves_collection(collection, class_name)
    if serves:
        return replace(settings, prior="tps"), {"chose": "tps", "why": why, "rule": RULE}
    check = choose_prior(collection, replace(settings, prior="depth"), work_dir=work_dir, workers=workers,
                         progress=progress)
    if check is None:
        return replace(settings, prior="depth"), {"chose": "depth", "why": f"{why}; no held-out check (photographs, "
                                                  f"or fewer than 4 models)", "rule": RULE}
    rec = check.to_json()
    rec["why"] = f"{why}; {rec['why']}"
    return replace(settings, prior=check.chose), rec


def _auto_keeps_hull(old: dict[str, Any], key: dict[str, Any], out: Path) -> bool:
    """Whether a network built with the vote hull before ``surface="auto"`` existed (its record
    says ``"hull"``, no ``prior_surface``) is the one ``key`` (``"auto"``, otherwise the same) would
    build: its stored hull meets :data:`vvn.network.depth_prior.HULL_MIN_HIT` of its own lines of
    sight, so ``"auto"`` keeps the hull and the same edges. Then it is reused, not refused."""
    from .depth_prior import HULL_MIN_HIT, hull_hit_share, network_depth_prior
    from .model import load_network

    rec, want = (old.get("prior") or {}), (key.get("prior") or {})
    if old.get("prior_surface") or rec.get("surface") != "hull" or want.get("surface") != "auto":
        return False
    if _settings_key(json.loads(json.dumps({**old, "prior": {**rec, "surface": "auto"}}))) != json.loads(json.dumps(key)):
        return False
    if not (out / HULL_FILE).is_file():
        return False
    prior = network_depth_prior(load_network(out, mmap=True))  # its settings, its stored hull
    return hull_hit_share(prior.hull, prior.views, prior.aspects) >= HULL_MIN_HIT


def _settings_key(st: dict[str, Any]) -> dict[str, Any]:
    key = {k: st.get(k) for k in _KEY_FIELDS}
    if isinstance(key["features"], dict):  # compare the base features; "learned" says how it was learned
        key["features"] = {k: v for k, v in key["features"].items() if k != "learned"}
    return key


def _learned_key(settings: BuildSettings) -> dict[str, Any] | None:
    if settings.learned is not None:
        return {"train": settings.learned.to_json()}
    if settings.learned_from is not None:
        p = Path(settings.learned_from)
        p = p / LEARNED_FILE if p.is_dir() else p
        if not p.is_file():
            raise VvnError(f"{settings.learned_from}: no learned descriptor there (a NET built with --learned, "
                           f"or its {LEARNED_FILE})")
        return {"from": str(p.resolve()), "sha256": _file_sha256(p)}
    return None


def _file_sha256(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except FileNotFoundError:
        raise VvnError(f"{path}: missing (not a vvn collection)") from None


def _cameras_sha256(cameras: dict | None) -> str | None:
    if cameras is None:
        return None

    h = hashlib.sha256()
    for key in sorted(cameras):
        c = cameras[key]
        h.update(key.encode())
        if c is not None:
            h.update(np.ascontiguousarray(c.R, np.float64).tobytes())
            h.update(np.float64(c.s).tobytes())
            h.update(np.ascontiguousarray(c.t, np.float64).tobytes())
    return h.hexdigest()


def build_network(
    collection: str | os.PathLike,
    out: str | os.PathLike,
    settings: BuildSettings = BuildSettings(),
    *,
    cameras: dict | None = None,
    mirrors: bool = True,
    workers: int = 1,
    scheduler: str | None = None,
    precompute: bool = True,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Build the network of a collection, store it in ``out`` and precompute its geodesic table.

    Computes (or reuses, cached) the collection's grid features, builds the graph, writes it
    atomically, trains the 24-bin pose classifier on the network's objects and rotations
    (``NET/pose.npz``, :func:`vvn.pose.train_network_pose`: photo-only test time uses it), stores
    the training objects' true depth when the collection has truth (``NET/depth_bank.npz``,
    :func:`vvn.reconstruct.depth_transfer.write_depth_bank`; ``ReconstructionSettings.depth_transfer``
    reads it), then runs
    the exact multi-source precompute (``vvn.network.precompute``) with a
    local process pool of ``workers`` or on the Dask cluster at ``scheduler``. Running it again with
    the same settings on an existing ``out`` (same collection manifest, cameras and settings) reuses
    the graph and only finishes the table (resume after an interruption).

    Parameters
    ----------
    collection : the collection directory (cameras estimated: ``vvn cameras``).
    out : the network directory NET.
    settings : build settings (k, alpha, the feature configuration, the warp prior; a depth prior's
        vote threshold left None is set here from the collection's source, and recorded).
    cameras : optional camera override (see :func:`collection_objects`).
    mirrors : add the mirrored copy of every instance (the paper's network; default).
    workers, scheduler : parallelism of the feature extraction and the prior check (workers) and of
        the precompute.
    precompute : False to stop after writing the graph.
    overwrite : replace an existing ``out`` built with other settings.

    Returns
    -------
    The NET path.
    """
    cpath = Path(collection).resolve()
    out = Path(out)
    if scheduler is not None and precompute:
        from ..parallel import check_scheduler

        check_scheduler(scheduler)  # before any work: a bad address is reported at once
    manifest = read_manifest(cpath)
    if not manifest["instances"]:
        raise VvnError(f"{cpath}: the collection has no instances")
    config = settings.features if settings.features is not None else cached_config(cpath)
    settings = replace(settings, features=config)
    # the vote hull's threshold by the collection's kind (renders 0.85, photographs 0.5)
    settings = replace(settings, depth_prior=settings.depth_prior.for_collection(manifest.get("meta")))
    auto = settings.prior == "auto"
    known = None
    if auto and out.is_dir() and (out / "settings.json").exists():  # the choice recorded for this collection state
        try:
            old_st = read_network_settings(out)
        except VvnError:
            old_st = {}
        if old_st.get("collection_sha256") == _file_sha256(cpath / "manifest.json"):
            known = old_st.get("prior_choice")
    settings, prior_rec = resolve_prior(settings, cpath, str(manifest.get("class", "")), known,
                                        work_dir=out.parent, progress=progress, workers=workers)
    record = config.record()
    key = {
        "k": int(settings.k),
        "alpha_given": settings.alpha,
        "alpha_scale": float(settings.alpha_scale),
        "backend": config.backend,
        "stride": config.stride,
        "collection": str(cpath),
        "collection_sha256": _file_sha256(cpath / "manifest.json"),
        "cameras_sha256": _cameras_sha256(cameras),
        "mirrors": bool(mirrors),
        "median_samples": int(settings.median_samples),
        "seed": int(settings.seed),
        "features": record,
        "weights": None if config.weights is None else str(Path(config.weights).resolve()),
        "learned": _learned_key(settings),
        "prior": _prior_record(settings, auto=auto),
    }
    reuse = False
    if out.exists() and not overwrite and (out / "settings.json").exists():
        old = read_network_settings(out)
        if _settings_key(json.loads(json.dumps(old))) != json.loads(json.dumps(key)) and not _auto_keeps_hull(old, key, out):
            raise NetworkMismatch(f"{out}: holds a network of another collection state or other settings "
                                  "(use --overwrite to replace it)")
        reuse = True
        if prior_rec is not None and old.get("prior_choice") != prior_rec:  # made again by today's rule
            try:
                raw = json.loads((out / "settings.json").read_text())
                vio.write_json(out / "settings.json", dict(raw, prior_choice=prior_rec))
            except (OSError, VvnError):  # a read-only network: used as it is, its record left
                pass
        if key["learned"] is not None and not (out / LEARNED_FILE).is_file():
            raise VvnError(f"{out}: the learned descriptor {LEARNED_FILE} is missing (use --overwrite to rebuild)")
        if network_surface(old) not in (None, "keypoints") and not (out / HULL_FILE).is_file():
            raise VvnError(f"{out}: the depth prior's vote hull {HULL_FILE} is missing (use --overwrite to rebuild)")
    if not reuse:
        col = load_collection(cpath, with_truth=False)
        compute_collection_features(cpath, config, mirrors=mirrors, workers=workers, progress=progress)
        objects, skipped = collection_objects(col, backend=config.backend, stride=config.stride,
                                              cameras=cameras, mirrors=mirrors, missing_cameras="skip",
                                              progress=progress)
        if len(objects) < 2:
            raise VvnError(f"{cpath}: fewer than 2 instances have cameras (run `vvn cameras {cpath}` first)")
        extra = dict(key)
        extra["class"] = col.class_name
        extra["keypoint_names"] = list(col.keypoint_names)
        extra["mirror_pairs"] = [list(p) for p in col.mirror_pairs]
        extra["skipped_instances"] = skipped
        if prior_rec is not None:  # what BuildSettings.prior = "auto" chose, and why
            extra["prior_choice"] = prior_rec
        got = load_features(cpath, objects[0].object_id, config.backend, config.stride).settings
        if json.loads(json.dumps(got)) != json.loads(json.dumps(record)):
            raise VvnError(f"{cpath}: cached features have settings {got}, expected {record}")
        projection = None
        if key["learned"] is not None:
            if settings.learned is not None:  # truth of this (training) collection only
                tcol = load_collection(cpath, with_truth=True)
                feats = {o.object_id: load_features(cpath, o.object_id, config.backend, config.stride)
                         for o in objects}
                keep = {o.instance_id for o in objects}
                tcol = replace(tcol, instances=[i for i in tcol.instances if i.id in keep])
                projection = learn_projection(tcol, feats, record, settings.learned, mirrors=mirrors)
            else:
                projection = load_projection(settings.learned_from)
            lconfig = replace(config, learned=projection)  # VvnError when trained on other base features
            objects = [replace(o, descriptors=projection.apply(o.descriptors)) for o in objects]
            extra["features"] = lconfig.record()
            extra["learned_info"] = projection.info
        prior = None
        if settings.prior == "depth":
            prior = build_depth_prior(objects, settings.depth_prior, duplicate_tol=settings.duplicate_tol,
                                      collinear_tol=settings.collinear_tol)
        net = build_graph(objects, settings, progress=progress, extra_settings=extra, prior=prior)

        def extra_files(tmp: Path) -> None:  # written with the graph, atomically
            if projection is not None:
                projection.save(tmp / LEARNED_FILE)
            if prior is not None and prior.hull is not None:
                prior.hull.save(tmp / HULL_FILE)

        save_network(net, out, overwrite=overwrite, extra=extra_files)
    if not (out / POSE_FILE).exists():  # the 24-bin pose classifier of photo-only test time
        train_network_pose(out, seed=settings.seed)
    if not (out / BANK_FILE).exists():  # rendered collections: the training truth depth transfer reads
        write_depth_bank(out, cpath)
    if precompute:
        precompute_network(out, workers=workers, scheduler=scheduler, progress=progress)
    return out


def precompute_network(net_dir: str | os.PathLike, *, workers: int = 1, scheduler: str | None = None,
                       progress: bool = True):
    """Run (or resume) the exact point-to-point precompute of a stored network into ``NET/table``.

    Calls :func:`vvn.network.precompute.precompute_table` with the network's graph and node
    positions; returns its :class:`~vvn.network.precompute.PrecomputeResult`.
    """
    net_dir = Path(net_dir)
    net = load_network(net_dir, mmap=True, edges=True)
    return precompute_table(net.graph(), net_dir / TABLE_DIR, workers=workers, scheduler=scheduler,
                            positions=np.asarray(net.positions), progress=progress)
