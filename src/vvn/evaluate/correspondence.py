"""Dense correspondence error of the network's matches against truth (the guide, section 5).

The paper scores alignment on a handful of keypoints. Collections made from meshes carry the true
surface of every image, so EVERY grid point of a test object can be scored: this is the quantity that
decides whether the matches carry depth (issue 13: matches biased towards the 2D warp flatten the
reconstruction).

Truth correspondence of a test grid point in a network object
-------------------------------------------------------------
For a test grid point u at image position ``x_u`` (test object t, model A) and a network object j
(model B, or the mirror of a model):

1. ``X_u``: the true surface point of A seen at ``x_u`` (object frame, bilinear between pixel
   centres as in :mod:`vvn.evaluate.reconstruction`).
2. Carry it into B's frame with a per-axis scale and translation fitted by least squares on the 3D
   keypoints both models have (``Y = s * X_u + c``, s and c (3,), one pair of values per axis; the
   models of a class share one canonical, upright frame, so no rotation is fitted; at least 3 shared
   keypoints, else the pair is not scored). A mirrored network object has the mirrored frame and
   keypoint names (:func:`vvn.collection.mirror_instance`): the same fit applies.
3. The truth match is the pixel of j's image whose visible surface point is nearest to Y (the
   nearest VISIBLE surface point of B in j's view, projected by j's true camera, which is its pixel),
   in j's resized (150-px) frame. ``hidden`` marks points whose carried Y is farther than
   ``visible_tol`` (share of B's surface bounding-box diagonal) from every visible point: they
   project to j's silhouette nearest to where they would be, and are scored separately.

Metrics (pixels of the network object's 150-px-tall frame)
-----------------------------------------------------------
Per pair (t, j): the error of each matched test point, ``||m_u - g_u||`` (m: network match,
g: truth match), summarised by its median; pairs are binned by the TRUE viewpoint difference
(30-degree bins, :data:`vvn.evaluate.protocol.BINS_DEG`). Per bin:

* ``median_error``: mean over pairs of the per-pair median error (every point); ``median_error_visible``
  the same over points that are visible in j;
* ``mean_error``: mean over all matched points;
* ``tps_error``: mean error of the 2D-warp prediction ``w_u = g_ij(x_u)`` (the matching cost's TPS
  prior fitted on the keypoints the two images share, box affine map when fewer than 3; test
  keypoints serve only this diagnostic) against the truth;
* ``warp_coefficient`` beta: least squares of the error vectors ``e_u = m_u - g_u`` on the warp's
  ``w_u - g_u`` (pooled over the bin); 0 = the matches do not follow the warp, 1 = they are the warp;
* ``warp_share``: the share of the squared error that the warp explains,
  ``1 - sum ||e - beta (w - g)||^2 / sum ||e||^2`` (an R^2).

Truth is used only to score and bin; nothing here feeds a method.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from ..collection import Collection, Instance
from ..errors import VvnError
from ..parallel import DEFAULT_WORKERS
from .protocol import BINS_DEG, DEFAULT_SPLIT_SEED, DEFAULT_TEST_FRACTION, bin_index
from .reconstruction import _surface_at

__all__ = [
    "KeypointFit",
    "PairCorrespondence",
    "fit_keypoints_3d",
    "VisibleSurface",
    "pair_correspondence",
    "summarise_pairs",
    "evaluate_correspondence",
    "run_correspondence_experiment",
]


@dataclass(frozen=True)
class KeypointFit:
    """Per-axis scale and translation carrying model A's frame into model B's: ``Y = scale * X + shift``.

    Attributes
    ----------
    scale, shift : (3,) float64.
    n_keypoints : shared keypoints the fit used.
    """

    scale: np.ndarray
    shift: np.ndarray
    n_keypoints: int

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X, np.float64) * self.scale + self.shift


def fit_keypoints_3d(src: np.ndarray, dst: np.ndarray, min_keypoints: int = 3) -> KeypointFit | None:
    """Least-squares per-axis scale and translation ``dst ~ scale * src + shift`` on shared keypoints.

    Parameters
    ----------
    src, dst : (Z, 3) 3D keypoints of two models in the class frame, NaN where missing.
    min_keypoints : fewer shared keypoints give None.

    Returns
    -------
    The fit, or None when too few keypoints are shared or an axis does not vary among them.

    >>> a = np.array([[0.0, 0, 0], [1, 2, 0], [2, 0, 1], [0, 1, 3]])
    >>> f = fit_keypoints_3d(a, a * [2.0, 1.0, 0.5] + [1.0, 0.0, -1.0])
    >>> f.scale.tolist(), f.shift.tolist()
    ([2.0, 1.0, 0.5], [1.0, 0.0, -1.0])
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise VvnError(f"3D keypoints must both have shape (Z, 3), got {src.shape} and {dst.shape}")
    both = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
    if both.sum() < max(2, min_keypoints):
        return None
    a, b = src[both], dst[both]
    am, bm = a.mean(0), b.mean(0)
    var = ((a - am) ** 2).sum(0)
    if not (var > 1e-12 * max(1.0, float(var.max()))).all():
        return None
    scale = ((a - am) * (b - bm)).sum(0) / var
    return KeypointFit(scale, bm - scale * am, int(both.sum()))


class VisibleSurface:
    """Nearest visible surface point of one image, returned as its pixel (original frame).

    Parameters
    ----------
    inst : an instance with truth (``visible_points`` (H, W, 3), object frame).
    """

    def __init__(self, inst: Instance):
        if inst.truth is None:
            raise VvnError(f"instance {inst.id}: no ground truth (dense correspondence needs the true surface)")
        vp = np.asarray(inst.truth.visible_points, np.float64)
        ok = np.isfinite(vp).all(2)
        ys, xs = np.nonzero(ok)
        if len(xs) == 0:
            raise VvnError(f"instance {inst.id}: truth has no visible surface points")
        self.pixels = np.stack([xs, ys], 1).astype(np.float64)
        pts = vp[ys, xs]
        self.tree = cKDTree(pts)
        samples = np.asarray(inst.truth.surface_samples, np.float64)
        ref = samples if len(samples) else pts
        self.diagonal = float(np.linalg.norm(ref.max(0) - ref.min(0)))
        self.keypoints_3d = np.asarray(inst.truth.keypoints_3d, np.float64)
        self.R = np.asarray(inst.truth.camera.R, np.float64)

    def nearest(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(pixels (K, 2), distances (K,))`` of the visible surface point nearest to each Y (K, 3)."""
        d, i = self.tree.query(np.asarray(Y, np.float64))
        return self.pixels[i], d


@dataclass(frozen=True)
class PairCorrespondence:
    """Dense errors of one test/network object pair (pixels of the network object's resized frame).

    Attributes
    ----------
    test_id, object_id : the pair; bin : viewpoint-difference bin of the TRUE cameras.
    error : (K,) match error of each scored test point (matched, with a truth match).
    warp_error : (K, 2) ``w - g``, the 2D warp's prediction minus the truth match.
    match_error : (K, 2) ``m - g``, the match minus the truth match.
    hidden : (K,) bool, the carried point is not visible in the network object.
    """

    test_id: str
    object_id: str
    bin: int
    error: np.ndarray
    warp_error: np.ndarray
    match_error: np.ndarray
    hidden: np.ndarray


def pair_correspondence(
    test_surface_points: np.ndarray,
    test_truth_R: np.ndarray,
    test_keypoints_3d: np.ndarray,
    positions: np.ndarray,
    test_keypoints: np.ndarray,
    test_box: np.ndarray,
    matches: np.ndarray,
    obj: VisibleSurface,
    obj_keypoints: np.ndarray,
    obj_box: np.ndarray,
    obj_scale: float,
    obj_offset: np.ndarray,
    *,
    test_id: str = "test",
    object_id: str = "object",
    visible_tol: float = 0.03,
) -> PairCorrespondence | None:
    """Dense errors of one pair (see the module docstring); None when the models share < 3 3D keypoints.

    Parameters
    ----------
    test_surface_points : (T, 3) true surface point of each test grid point (test model frame), NaN off it.
    test_truth_R : (3, 3) the test image's true rotation; test_keypoints_3d : (Z, 3) its model's keypoints.
    positions : (T, 2) test grid points, test resized frame; test_keypoints : (Z, 2) same frame, NaN missing.
    test_box, obj_box : (4,) bounding boxes in the two resized frames (the warp's affine fallback).
    matches : (T, 2) matched locations in the object's resized frame, NaN where unmatched.
    obj : the network object's visible surface; obj_keypoints : (Z, 2) its keypoints, resized frame.
    obj_scale, obj_offset : the object's ``resized = (original - offset) * scale``.
    """
    from ..geometry.warps import fit_keypoint_warp

    fit = fit_keypoints_3d(test_keypoints_3d, obj.keypoints_3d)
    if fit is None:
        return None
    X = np.asarray(test_surface_points, np.float64)
    m = np.asarray(matches, np.float64)
    ok = np.isfinite(X).all(1) & np.isfinite(m).all(1)
    pix, dist = obj.nearest(fit(X[ok]))
    g = (pix - np.asarray(obj_offset, np.float64)) * float(obj_scale)
    warp = fit_keypoint_warp(test_keypoints, obj_keypoints, test_box, obj_box)
    w = warp(np.asarray(positions, np.float64)[ok])
    e = m[ok] - g
    return PairCorrespondence(test_id, object_id, bin_index(test_truth_R, obj.R), np.linalg.norm(e, axis=1), w - g, e,
                              dist > visible_tol * obj.diagonal)


def summarise_pairs(pairs: Sequence[PairCorrespondence]) -> dict:
    """Per-bin summary of pairs (see the module docstring): ``{bins_deg, pairs, points, median_error,
    median_error_visible, mean_error, tps_error, warp_coefficient, warp_share, hidden_share}``, lists
    over :data:`BINS_DEG` (None for an empty bin), and ``overall`` (the same over all pairs)."""
    keys = ("pairs", "points", "median_error", "median_error_visible", "mean_error", "tps_error",
            "warp_coefficient", "warp_share", "hidden_share")

    def one(ps):
        ps = [p for p in ps if len(p.error)]
        if not ps:
            return {k: None for k in keys} | {"pairs": 0, "points": 0}
        err = np.concatenate([p.error for p in ps])
        e = np.concatenate([p.match_error for p in ps])
        w = np.concatenate([p.warp_error for p in ps])
        hid = np.concatenate([p.hidden for p in ps])
        ww = float((w * w).sum())
        beta = float((e * w).sum() / ww) if ww > 0 else None  # None (not NaN): strict JSON
        ee = float((e * e).sum())
        share = 1.0 - float(((e - beta * w) ** 2).sum()) / ee if (ee > 0 and beta is not None) else None
        vis = [float(np.median(p.error[~p.hidden])) for p in ps if (~p.hidden).any()]
        return {
            "pairs": len(ps),
            "points": int(len(err)),
            "median_error": float(np.mean([np.median(p.error) for p in ps])),
            "median_error_visible": float(np.mean(vis)) if vis else None,
            "mean_error": float(err.mean()),
            "tps_error": float(np.linalg.norm(w, axis=1).mean()),
            "warp_coefficient": beta,
            "warp_share": share,
            "hidden_share": float(hid.mean()),
        }

    per_bin = [one([p for p in pairs if p.bin == b]) for b in range(len(BINS_DEG))]
    out = {"bins_deg": [list(b) for b in BINS_DEG]}
    for k in keys:
        out[k] = [r[k] for r in per_bin]
    out["overall"] = one(list(pairs))
    return out


def evaluate_correspondence(
    collection: Collection,
    net,
    split: Sequence[str] | object,
    *,
    pose: str = "estimated",
    originals_only: bool = False,
    max_instances: int | None = None,
    visible_tol: float = 0.03,
    progress: bool = True,
    settings=None,
) -> dict:
    """Dense correspondence error of the network's matches for every test instance (module docstring).

    Parameters
    ----------
    collection : the loaded collection with truth, holding the test and the network's instances.
    net : a network directory or an open :class:`vvn.network.align.Aligner`.
    split : test instance ids, or a :class:`vvn.evaluate.protocol.Split` (its ``test``).
    pose : "estimated" (keypoint camera, the paper's setting) or "truth": the camera that docks a test object.
    originals_only : score only the network's originals (not its mirrored copies).
    max_instances : score the first n test instances only.
    settings : a :class:`vvn.reconstruct.ReconstructionSettings` whose match treatment (cycle check,
        warp de-biasing: :func:`vvn.reconstruct.pipeline.treat_matches`) is applied to the matches
        before scoring, as the reconstruction sees them; None = the aligner's matches.

    Returns
    -------
    :func:`summarise_pairs`' dictionary plus ``instances``, ``failures`` and ``pose``.
    """
    from ..network.align import Aligner, feature_box

    if pose not in ("estimated", "truth"):
        raise VvnError(f"pose setting must be estimated or truth, got {pose!r}")
    aligner = net if isinstance(net, Aligner) else Aligner(net)
    network = aligner.network
    by_id = {i.id: i for i in collection.instances}
    test_ids = list(getattr(split, "test", split))
    leak = set(test_ids) & set(network.instance_ids)
    if leak:
        raise VvnError(f"test instance {sorted(leak)[0]!r} is in the network: split by model")
    if max_instances is not None:
        test_ids = test_ids[: int(max_instances)]
    surfaces: dict[int, VisibleSurface] = {}
    for j, iid in enumerate(network.instance_ids):
        if originals_only and network.mirrored[j]:
            continue
        if iid not in by_id:
            raise VvnError(f"network instance {iid!r} is not in collection {collection.path or collection.class_name}")
        inst = by_id[iid]
        surfaces[j] = VisibleSurface(collection.mirrored(inst) if network.mirrored[j] else inst)
    pairs: list[PairCorrespondence] = []
    failures: dict[str, str] = {}
    n_scored = 0
    bar = tqdm(test_ids, desc="dense", unit="obj", disable=not (progress and sys.stderr.isatty()))
    for iid in bar:
        inst = by_id.get(iid)
        if inst is None:
            raise VvnError(f"test instance {iid!r} is not in the collection")
        if inst.truth is None:
            raise VvnError(f"instance {iid}: no ground truth to score against")
        cam = inst.truth.camera if pose == "truth" else inst.camera
        if cam is None:
            failures[iid] = "no estimated camera"
            continue
        f = aligner.features(inst.image, inst.mask)
        box = feature_box(f, inst.mask)
        a = aligner.align_features(f.positions, f.descriptors, box, cam.R, test_id=iid)
        loc = a.location
        if settings is not None:
            from ..reconstruct.pipeline import treat_matches

            loc = treat_matches(network, a, loc, settings)
        orig = np.asarray(f.positions, np.float64) / f.scale + np.asarray(f.offset, np.float64)
        X = _surface_at(np.asarray(inst.truth.visible_points, np.float64), orig)
        kp = f.to_resized(inst.keypoints)
        for j, surf in surfaces.items():
            p = pair_correspondence(X, inst.truth.camera.R, inst.truth.keypoints_3d, f.positions, kp, box,
                                    loc[j], surf, network.keypoints[j], network.boxes[j],
                                    float(network.feature_scales[j]), network.feature_offsets[j], test_id=iid,
                                    object_id=network.object_ids[j], visible_tol=visible_tol)
            if p is not None:
                pairs.append(p)
        n_scored += 1
    rep = summarise_pairs(pairs)
    rep.update({"instances": n_scored, "failures": failures, "pose": pose, "visible_tol": visible_tol,
                "originals_only": originals_only})
    return rep


def run_correspondence_experiment(
    collection: str | os.PathLike,
    out: str | os.PathLike,
    build=None,
    *,
    test_fraction: float = DEFAULT_TEST_FRACTION,
    seed: int = DEFAULT_SPLIT_SEED,
    workers: int = DEFAULT_WORKERS,
    max_instances: int | None = None,
    progress: bool = True,
    dock_objects: int | None = None,
    dock_prior: str | None = None,
    overwrite: bool = False,
    dock_weight: float | None = None,
) -> dict:
    """``vvn eval dense``: cameras, split by model and training network as in ``vvn eval recon``
    (:func:`vvn.evaluate.setup.prepare_network`, ``build`` a :class:`vvn.network.build.BuildSettings`,
    default the paper's), then :func:`evaluate_correspondence` of every test object docked with its
    keypoint-estimated camera. The report is written to ``out/dense.json``; a network of other
    settings in ``out/net`` is rebuilt when ``overwrite``, else refused. ``dock_objects``,
    ``dock_prior``, ``dock_weight``: :class:`vvn.network.dock.DockSettings` ``objects``, ``prior``,
    ``alpha_scale`` (None: its defaults); the report records the prior and the weight resolved
    against the network."""
    from ..io import write_json
    from ..network.build import BuildSettings
    from ..network.model import read_network_settings
    from .setup import prepare_network, require_truth

    require_truth(collection, "dense correspondence evaluation")
    prep = prepare_network(collection, out, build if build is not None else BuildSettings(),
                           test_fraction=test_fraction, seed=seed, workers=workers, progress=progress,
                           overwrite=overwrite)
    from ..network.align import Aligner
    from ..network.depth_prior import network_prior_summary
    from ..network.dock import dock_settings

    dock = dock_settings(dock_objects, dock_prior, dock_weight)
    aligner = Aligner(prep.net_dir, dock)
    rep = evaluate_correspondence(prep.collection, aligner, prep.split, pose="estimated",
                                  max_instances=max_instances, progress=progress)
    rep["dock_objects"] = dock.objects
    rep["dock_prior"] = aligner.dock_settings.prior  # "auto" resolved against the network
    rep["dock_weight"] = aligner.dock_settings.weight
    rep.update(network_prior_summary(aligner.network.settings))
    rep["class"] = prep.collection.class_name
    rep["backend"] = read_network_settings(prep.net_dir)["backend"]
    rep["split"] = {"train_models": prep.split.train_sources, "test_models": prep.split.test_sources}
    write_json(Path(out) / "dense.json", rep)
    return rep
