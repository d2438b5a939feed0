"""Shape error of reconstructions against ground truth (the project guide, ../shared/GUIDE.md, section 5).

Collections made from meshes carry the true visible surface of every image
(``Truth.visible_points``), so shape error can be measured, which the paper could not do.

Truth of a reconstruction
-------------------------
Everything is compared in the target's TRUE camera frame ``(s R[:2] X + t, s (R X)_z)`` (pixels of
the original image, depth in the same units):

* a target grid point's true 3D point is the visible surface at its (sub-pixel) position:
  interpolated bilinearly between the four surrounding pixel centres when all four are on the
  object, else the nearest pixel's point. (On an analytic object with self-occlusion this is within
  0.08 px of the ray-cast truth on average, nearest-pixel 0.75 px: the raster's limit, tests/evaluate);
* a mirror grid point at ``(x', y')`` of the mirrored image shows, for a bilaterally symmetric
  object, the mirror image ``M X`` (``M = diag(-1, 1, 1)``) of the point X visible at the target
  pixel ``(W - 1 - x', y')``: the hidden side, seen through symmetry;
* the reference surface is the visible surface V together with its mirror image M V: what an
  image and its mirror can show. (For an object that is not exactly symmetric M V is only close to
  its hidden side; that is the best truth the protocol has.)

Fit
---
The reconstruction's frame matches the true camera frame up to the factorization's gauge: a global
scale (the estimated camera's scale vs the true one) and a translation (depth is only known up to an
offset). Both are fitted by least squares on the target points, whose truth is exact:
``min_{sigma, tau} sum_i ||sigma p_i + tau - q_i||^2``, and applied to every point.

Tilt and depth scale
--------------------
A similarity fit reports depth compression as rotation. So the truth is fitted INTO the
reconstruction's frame with a rotation, a scale, a separate scale of depth and a translation
(:func:`fit_rotation_depth_scale`)::

    min_{R, a, b, tau} sum_i || p_i - (D(a, b) R q_i + tau) ||^2,   D(a, b) = diag(a, a, b)

on the target points (p reconstructed, q true; both in the target camera frame, depth along z).
``depth_scale = b / a`` is the reconstruction's depth over the true depth once rotation is free
(1 = true depth, 0 = flat, 0.5 = squashed to half), and ``rotation_deg`` is the angle of R: the tilt
that remains once depth may scale on its own. (For fixed R, a and b are closed-form least squares;
R is found by Gauss-Newton over its rotation vector from the identity and from the similarity's
rotation, keeping the better.) ``similarity_rotation_deg`` is the rotation of a plain similarity
fit on the same pairs, which mixes the two.

``depth_scale`` is a regression slope (reconstructed depth on true depth), so it is below 1 for two
different reasons: a depth that is compressed (every point's depth times 0.6: scaling it back is the
cure) and a depth that is only partly right (a shrunk estimate, e.g. a class prior's depth plus part
of the object's own; scaling it up makes the error larger). ``depth_correlation`` tells them apart:
the Pearson correlation of the target points' reconstructed depth with their true depth turned by R
(1 for any compression, lower as the depth's shape departs from the truth's, 0 for a flat shape).

Metrics (all lengths divided by the diagonal of the reference surface's bounding box)
-----------------------------------------------------------------------------------
* ``chamfer``: symmetric Chamfer distance between all reconstructed points and the reference
  surface V u M V, the mean of the two directed mean nearest-neighbour distances;
* ``chamfer_visible``: the same between the target's own points and V only;
* ``depth_error``: mean absolute depth error of the target's own points;
* ``point_error``: mean 3D distance of every point (target and mirror) to its own true point.
"""

from __future__ import annotations

import os
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .. import io as vio
from ..collection import Collection, Instance, Truth, load_collection
from ..progress import bar as progress_bar
from ..errors import VvnError
from ..geometry.rotations import MIRROR, project_to_so3, rotation_angle_deg, rotation_to_viewpoint
from ..network.align import POSES, Aligner
from ..network.build import BuildSettings
from ..network.model import read_network_settings
from ..network.depth_prior import network_prior_summary
from ..network.dock import dock_settings
from ..parallel import DEFAULT_WORKERS
from .protocol import DEFAULT_SPLIT_SEED, DEFAULT_TEST_FRACTION
from ..reconstruct import (
    METHODS,
    Reconstruction,
    ReconstructionSettings,
    flat_reconstruction,
    method_settings,
    reconstruct_from_alignment,
)
from ..reconstruct.target_camera import refine_target_camera
from ..viz.pointcloud import save_reconstruction
from ..viz.report import reconstruction_report
from .crosscams import cameras_in_frame, remap_keypoints, training_shape
from .setup import prepare_full_network, prepare_network

__all__ = [
    "ShapeScore",
    "METRICS",
    "true_points",
    "reference_surface",
    "fit_scale_translation",
    "fit_rotation_depth_scale",
    "depth_correlation",
    "chamfer_distance",
    "score_points",
    "score_reconstruction",
    "evaluate_reconstruction",
    "network_test_ids",
]

#: Metric names of :class:`ShapeScore` averaged by :func:`evaluate_reconstruction`.
METRICS = ("chamfer", "chamfer_visible", "depth_error", "point_error", "rotation_deg", "depth_scale",
           "depth_correlation", "tilt_x_deg", "tilt_y_deg", "tilt_z_deg", "similarity_rotation_deg", "scale")


@dataclass(frozen=True)
class ShapeScore:
    """Shape error of one reconstruction (see the module docstring).

    Attributes
    ----------
    chamfer, chamfer_visible, depth_error, point_error : errors over the reference bounding-box diagonal.
    rotation_deg : angle (degrees) of the rotation once depth may scale on its own
        (:func:`fit_rotation_depth_scale`).
    depth_scale : reconstructed depth over true depth (1 = true, 0 = flat).
    depth_correlation : correlation of the target points' reconstructed depth with their true depth
        in the same fit (:func:`depth_correlation`; 1 = right up to a depth scale, 0 = flat or unrelated).
    tilt_x_deg, tilt_y_deg, tilt_z_deg : the signed components (degrees) of that rotation's rotation
        vector in the target camera frame (x right, y down, z depth; the rotation takes the true
        shape into the reconstruction's frame): ``tilt_x_deg`` is a pitch (depth
        changing along the image vertical), ``tilt_y_deg`` a yaw (along the horizontal), ``tilt_z_deg``
        an in-plane turn. Their means over test objects show a systematic tilt that the unsigned
        ``rotation_deg`` hides.
    similarity_rotation_deg : angle (degrees) of a plain similarity fitted on the target points.
    scale : the fitted scale sigma.
    n_points, n_target : number of points scored, and of target points among them.
    diagonal : the reference bounding-box diagonal (pixels).
    """

    chamfer: float
    chamfer_visible: float
    depth_error: float
    point_error: float
    rotation_deg: float
    depth_scale: float
    depth_correlation: float
    tilt_x_deg: float
    tilt_y_deg: float
    tilt_z_deg: float
    similarity_rotation_deg: float
    scale: float
    n_points: int
    n_target: int
    diagonal: float

    def to_json(self) -> dict:
        return asdict(self)


def true_points(positions: np.ndarray, mirror: np.ndarray, truth: Truth) -> np.ndarray:
    """(P, 3) true camera-frame point of each grid point, NaN where its pixel is background.

    Parameters
    ----------
    positions : (P, 2) grid positions in their own view's original frame (target or mirrored image).
    mirror : (P,) bool, True for points of the mirrored image.
    truth : the target image's truth.
    """
    vp = np.asarray(truth.visible_points, np.float64)
    H, W = vp.shape[:2]
    pos = np.asarray(positions, np.float64).copy()
    m = np.asarray(mirror, bool)
    pos[m, 0] = W - 1 - pos[m, 0]
    X = _surface_at(vp, pos)
    X[m] = X[m] @ MIRROR  # M X (M is diagonal)
    return truth.camera.to_camera_frame(X)


def _surface_at(vp: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """(K, 3) visible surface point at sub-pixel image positions (K, 2): bilinear, else nearest."""
    H, W = vp.shape[:2]
    x = np.round(pos[:, 0]).astype(np.int64)
    y = np.round(pos[:, 1]).astype(np.int64)
    inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
    X = np.full((len(pos), 3), np.nan)
    X[inside] = vp[y[inside], x[inside]]
    x0 = np.floor(pos[:, 0]).astype(np.int64)
    y0 = np.floor(pos[:, 1]).astype(np.int64)
    ok = (x0 >= 0) & (x0 + 1 < W) & (y0 >= 0) & (y0 + 1 < H)
    idx = np.flatnonzero(ok)
    if len(idx):
        c = np.stack([vp[y0[idx] + dy, x0[idx] + dx] for dy in (0, 1) for dx in (0, 1)], 1)  # (k, 4, 3)
        smooth = np.isfinite(c).all((1, 2))
        fx = (pos[idx, 0] - x0[idx])[:, None]
        fy = (pos[idx, 1] - y0[idx])[:, None]
        bil = (c[:, 0] * (1 - fx) + c[:, 1] * fx) * (1 - fy) + (c[:, 2] * (1 - fx) + c[:, 3] * fx) * fy
        X[idx[smooth]] = bil[smooth]
    return X


def reference_surface(truth: Truth, mirror: bool = True) -> np.ndarray:
    """(K, 3) the true visible surface V (and, with ``mirror``, its mirror image M V), camera frame."""
    vp = np.asarray(truth.visible_points, np.float64).reshape(-1, 3)
    V = vp[np.isfinite(vp).all(1)]
    if len(V) == 0:
        raise VvnError("truth has no visible surface points")
    pts = [V, V @ MIRROR] if mirror else [V]
    return truth.camera.to_camera_frame(np.concatenate(pts))


def fit_scale_translation(p: np.ndarray, q: np.ndarray) -> tuple[float, np.ndarray]:
    """Least-squares ``sigma, tau`` of ``sigma p + tau ~ q`` for pairs p, q (K, 3); sigma may be any sign."""
    p = np.asarray(p, np.float64)
    q = np.asarray(q, np.float64)
    pm, qm = p.mean(0), q.mean(0)
    den = float(((p - pm) ** 2).sum())
    sigma = float(((p - pm) * (q - qm)).sum() / den) if den > 0 else 1.0
    return sigma, qm - sigma * pm


def _similarity_rotation(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) of the least-squares similarity q ~ c R p + tau (Umeyama)."""
    C = (q - q.mean(0)).T @ (p - p.mean(0))
    return project_to_so3(C)


def _depth_fit(p: np.ndarray, q: np.ndarray, R: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Closed-form ``a, b`` and residual (3K,) of ``p ~ diag(a, a, b) R q + tau`` (p, q centred)."""
    r = q @ R.T
    den_xy = float((r[:, :2] ** 2).sum())
    den_z = float((r[:, 2] ** 2).sum())
    a = float((p[:, :2] * r[:, :2]).sum() / den_xy) if den_xy > 0 else 0.0
    b = float((p[:, 2] * r[:, 2]).sum() / den_z) if den_z > 0 else 0.0
    res = p - r * np.array([a, a, b])
    return a, b, res.ravel()


def fit_rotation_depth_scale(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Fit ``p ~ diag(a, a, b) R q + tau`` (see the module docstring): the tilt and depth scale of p.

    Parameters
    ----------
    p : (K, 3) reconstructed points, camera frame (depth = z).
    q : (K, 3) their true points, same frame.

    Returns
    -------
    R : (3, 3) rotation; depth_scale : ``b / a``; a : the scale of the x and y axes.

    >>> rng = np.random.default_rng(0)
    >>> q = rng.normal(size=(200, 3))
    >>> R, d, a = fit_rotation_depth_scale(q * [2.0, 2.0, 1.0], q)  # depth squashed to half
    >>> round(d, 6), round(a, 6), round(float(rotation_angle_deg(R)), 6)
    (0.5, 2.0, 0.0)
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    p = np.asarray(p, np.float64)
    q = np.asarray(q, np.float64)
    p = p - p.mean(0)
    q = q - q.mean(0)

    def fun(w):
        return _depth_fit(p, q, Rotation.from_rotvec(w).as_matrix())[2]

    best = None
    for R0 in (np.eye(3), _similarity_rotation(p, q)):
        w0 = Rotation.from_matrix(R0).as_rotvec()
        sol = least_squares(fun, w0, method="lm", xtol=1e-12, ftol=1e-12)
        cost = float(sol.fun @ sol.fun)
        if best is None or cost < best[0] - 1e-12:
            best = (cost, sol.x)
    R = Rotation.from_rotvec(best[1]).as_matrix()
    a, b, _ = _depth_fit(p, q, R)
    return R, (b / a if a != 0 else float("nan")), a


def depth_correlation(p: np.ndarray, q: np.ndarray, R: np.ndarray) -> float:
    """Pearson correlation of the depths of p (K, 3) with those of R q (the fit's rotation; both in
    the target camera frame, depth = z); 0 when either has no depth variation.

    >>> q = np.random.default_rng(0).normal(size=(100, 3))
    >>> round(depth_correlation(q * [1.0, 1.0, 0.3], q, np.eye(3)), 6)  # compressed: still 1
    1.0
    """
    zp = np.asarray(p, np.float64)[:, 2]
    zq = (np.asarray(q, np.float64) @ np.asarray(R, np.float64).T)[:, 2]
    zp, zq = zp - zp.mean(), zq - zq.mean()
    den = float(np.sqrt((zp @ zp) * (zq @ zq)))
    return float(zp @ zq / den) if den > 1e-12 * max(1.0, float(zq @ zq)) else 0.0


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance: mean of the two directed mean nearest-neighbour distances."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    dab = cKDTree(b).query(a)[0].mean()
    dba = cKDTree(a).query(b)[0].mean()
    return float(0.5 * (dab + dba))


def score_points(points: np.ndarray, positions: np.ndarray, mirror: np.ndarray, target: np.ndarray,
                 truth: Truth) -> ShapeScore:
    """Score camera-frame points (P, 3) of a reconstruction against truth (see the module docstring).

    Parameters
    ----------
    points : (P, 3) reconstructed points in the target camera frame (original pixels).
    positions : (P, 2) their grid positions in their own views' original frames.
    mirror : (P,) bool mirror points; target : (P,) bool the target image's own points.
    truth : the target image's truth.
    """
    pts = np.asarray(points, np.float64)
    mirror = np.asarray(mirror, bool)
    target = np.asarray(target, bool)
    ok_rec = np.isfinite(pts).all(1)
    tru = true_points(positions, mirror, truth)
    ok = ok_rec & np.isfinite(tru).all(1)
    fit = ok & target
    if fit.sum() < 3:
        raise VvnError("fewer than 3 target points have a true surface point: cannot score")
    sigma, tau = fit_scale_translation(pts[fit], tru[fit])
    aligned = sigma * pts + tau
    R = _similarity_rotation(pts[fit], tru[fit])
    Rd, depth_scale, _ = fit_rotation_depth_scale(pts[fit], tru[fit])
    tilt = np.degrees(Rotation.from_matrix(Rd).as_rotvec())  # (3,) pitch, yaw, in-plane
    ref = reference_surface(truth, mirror=True)
    vis = reference_surface(truth, mirror=False)
    diag = float(np.linalg.norm(ref.max(0) - ref.min(0)))
    return ShapeScore(
        chamfer=chamfer_distance(aligned[ok_rec], ref) / diag,
        chamfer_visible=chamfer_distance(aligned[ok_rec & target], vis) / diag,
        depth_error=float(np.abs(aligned[fit, 2] - tru[fit, 2]).mean()) / diag,
        point_error=float(np.linalg.norm(aligned[ok] - tru[ok], axis=1).mean()) / diag,
        rotation_deg=float(rotation_angle_deg(Rd)),
        depth_scale=float(depth_scale),
        depth_correlation=depth_correlation(pts[fit], tru[fit], Rd),
        tilt_x_deg=float(tilt[0]),
        tilt_y_deg=float(tilt[1]),
        tilt_z_deg=float(tilt[2]),
        similarity_rotation_deg=float(rotation_angle_deg(R)),
        scale=sigma,
        n_points=int(ok_rec.sum()),
        n_target=int((ok_rec & target).sum()),
        diagonal=diag,
    )


def score_reconstruction(rec, truth: Truth) -> ShapeScore:
    """Score a :class:`vvn.reconstruct.Reconstruction` against the target's truth."""
    return score_points(rec.points, rec.positions, rec.mirror, rec.target, truth)


def truthless_scores(rec) -> dict:
    """What a reconstruction of a real photo shows without a true surface: the factorization's
    residual (px of the 150-px frames), the point counts, the depth extent of the target's own
    points (5th-95th percentile depth range over the diagonal of their image box; 0 for a flat
    shape, the typical failure) and the share of points the silhouette hold moved."""
    t = rec.target
    z = rec.points[t, 2]
    xy = rec.points[t, :2]
    diag = float(np.linalg.norm(xy.max(0) - xy.min(0))) if t.any() else float("nan")
    ext = float(np.percentile(z, 95) - np.percentile(z, 5)) / diag if t.sum() > 2 and diag > 0 else float("nan")
    return {"residual_px": float(rec.residual), "points": int(len(rec)), "target_points": int(t.sum()),
            "depth_extent": ext, "silhouette_held_share": rec.held_share}


def _mean_scores(rows: list[dict]) -> dict:
    keys = list(METRICS) if rows and all(k in rows[0] for k in METRICS) else []
    keys += [k for r in rows for k in r if k not in keys]
    keys = list(dict.fromkeys(keys)) or list(METRICS)
    out = {}
    for k in keys:
        v = [float(r[k]) for r in rows if isinstance(r.get(k), (int, float)) and np.isfinite(r[k])]
        out[k] = float(np.mean(v)) if v else None
    return out


def network_test_ids(collection: Collection, network) -> list[str]:
    """Ids of the instances of ``collection`` whose models are not in ``network`` (mirrors excluded):
    the test objects when no split is given (the network holds the training models only)."""
    by_id = {i.id: i for i in collection.instances}
    net_sources = {by_id[i].source_id for i in network.instance_ids if i in by_id}
    return [i.id for i in collection.instances if i.source_id not in net_sources and not i.mirrored]


def _refit_summary(mode: str, refits: list) -> dict:
    """The report's ``depth_camera``: how many scored test cameras were refitted with the learned
    depth (:func:`vvn.reconstruct.target_camera.refine_target_camera`), their mean turn, and why the
    others were not."""
    done = [r for r in refits if not r.why_off]
    why = sorted({r.why_off for r in refits if r.why_off})
    return {"mode": mode, "refitted": len(done), "of": len(refits),
            "mean_turned_deg": float(np.mean([r.turned_deg for r in done])) if done else None, "why_off": why}


def _check_pose(pose: str) -> None:
    if pose not in POSES:
        raise VvnError(f"pose setting must be one of {', '.join(POSES)}, got {pose!r}")


def evaluate_reconstruction(
    collection: str | os.PathLike | Collection,
    net: str | os.PathLike | object,
    split: Sequence[str] | object | None = None,
    methods: Sequence[str] = ("full", "no_inliers", "no_resampling", "no_snapping", "no_mirror", "flat"),
    *,
    settings=None,
    pose: str = "estimated",
    max_instances: int | None = None,
    progress: bool = True,
    on_reconstruction: Callable[[Instance, Reconstruction], None] | None = None,
) -> dict:
    """Reconstruct every test instance with every method and score it against truth.

    Parameters
    ----------
    collection : the collection (directory or loaded, with truth) holding the test instances.
    net : the network directory built on the training split, or an open
        :class:`vvn.network.align.Aligner`.
    split : the test instance ids, or a :class:`vvn.evaluate.protocol.Split` (its ``test``), or None:
        every instance whose source (model) has no image in the network.
    methods : from :data:`vvn.reconstruct.METHODS`. "flat" is scored on the "full" reconstruction's
        target points put at their mean depth (computed even if "full" is not asked for); "snapping"
        (not in the default list) forces xy-snapping on, to measure it for aeroplane and bicycle.
    settings : base :class:`vvn.reconstruct.ReconstructionSettings` (default: the paper's).
    pose : which camera docks a test object: "estimated" (its keypoint-estimated camera, paper
        section 5.2; the collection must hold cameras) or "truth". Truth is otherwise used only to score.
    max_instances : score only the first n test instances (in collection order).
    progress : progress bar on stderr (vvn.progress: a bar on a terminal, a line now and then in a log).
    on_reconstruction : called with (instance, reconstruction) for the first method's reconstruction
        of every scored instance (e.g. to save examples).

    Returns
    -------
    dict with ``class``, ``instances`` (number scored), ``methods`` ({method: {metric: mean}}),
    ``per_class`` ({class: {method: {metric: mean}}}), ``per_instance`` ({id: {method: {metric:
    value}}}), ``failures`` ({id: message} of instances that could not be reconstructed, excluded
    from every mean), ``metrics`` (their names) and ``settings``.
    """
    methods = list(methods)
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise VvnError(f"unknown reconstruction method(s) {bad} (choose from {', '.join(METHODS)})")
    _check_pose(pose)
    base = settings if settings is not None else ReconstructionSettings()
    col = collection if isinstance(collection, Collection) else load_collection(collection, with_truth=True)
    aligner = net if isinstance(net, Aligner) else Aligner(net)
    network = aligner.network
    if split is None:
        test_ids = network_test_ids(col, network)
    else:
        test_ids = list(getattr(split, "test", split))
    net_ids = set(network.instance_ids)
    leak = [i for i in test_ids if i in net_ids]
    if leak:
        raise VvnError(f"test instance {leak[0]!r} is in the network: split by model")
    if max_instances is not None:
        test_ids = test_ids[: int(max_instances)]
    if not test_ids:
        raise VvnError(f"{col.path or col.class_name}: no test instances to reconstruct")
    per_instance: dict[str, dict] = {}
    failures: dict[str, str] = {}
    sources: dict[str, set] = {}
    refits: dict = {}
    bar = progress_bar(test_ids, desc="reconstruct", unit="obj", progress=progress)
    for iid in bar:
        inst = col[iid]
        if inst.truth is None and pose == "truth":
            raise VvnError(f"instance {iid}: no ground truth to dock with")
        cam = inst.truth.camera if pose == "truth" else inst.camera
        if cam is None:  # too few keypoints for a camera: reported, excluded from the means
            failures[iid] = "no estimated camera (fewer than 3 visible keypoints)"
            continue
        want_mirror = any(method_settings(m, base).mirror for m in methods if m != "flat") or "flat" in methods
        refit = None
        if pose != "truth":  # the keypoint camera refitted with the learned depth (settings.depth_camera)
            try:
                refit = refine_target_camera(network, inst.image, inst.mask, inst.keypoints, cam,
                                             mode=base.depth_camera, class_name=col.class_name,
                                             depth_prior=lambda: aligner.depth_prior)
            except VvnError as exc:  # reported, excluded from the means
                failures[iid] = f"camera refit: {exc}"
                continue
            refits[iid] = refit
            cam = refit.camera if refit.docks else cam
        alignment, descs = aligner.align_views(inst.image, inst.mask, cam.R, test_id=iid, mirror=want_mirror)
        scores: dict[str, dict] = {}
        try:
            recs, by_settings = {}, {}
            for m in [m for m in methods if m != "flat"] + (["full"] if "flat" in methods else []):
                st = method_settings(m, base)
                # methods whose settings coincide (e.g. full and no_snapping for aeroplane) share one run
                key = (st, st.snap(col.class_name))
                if key not in by_settings:
                    by_settings[key] = reconstruct_from_alignment(network, alignment, inst.image, st, descriptors=descs,
                                                                  class_name=col.class_name, method=m, mask=inst.mask,
                                                                  camera_refit=refit)
                recs[m] = by_settings[key]
            if "flat" in methods:
                recs["flat"] = flat_reconstruction(recs["full"])
            for m in methods:
                if inst.truth is not None:
                    scores[m] = score_reconstruction(recs[m], inst.truth).to_json()
                    scores[m]["residual_px"] = float(recs[m].residual)
                    scores[m]["silhouette_held_share"] = recs[m].held_share
                else:  # real photos: what can be said without a true surface
                    scores[m] = truthless_scores(recs[m])
                scores[m]["learned_depth_weight"] = float(recs[m].learned_depth_weight)
                scores[m]["camera_refit_deg"] = 0.0 if refit is None else float(refit.turned_deg)
                if recs[m].learned_depth_source:
                    sources.setdefault(m, set()).add(recs[m].learned_depth_source)
        except VvnError as exc:
            failures[iid] = str(exc)
            continue
        per_instance[iid] = scores
        if on_reconstruction is not None:
            on_reconstruction(inst, recs[methods[0]])
    rows = list(per_instance.values())
    means = {m: _mean_scores([r[m] for r in rows]) for m in methods}
    truthless = sum(1 for iid in per_instance if col[iid].truth is None)
    return {
        "class": col.class_name,
        "instances": len(rows),
        "methods": means,
        "per_class": {col.class_name: means},
        "per_instance": per_instance,
        "failures": failures,
        "metrics": list(METRICS),
        "pose": pose,
        "instances_without_truth": truthless,
        "learned_depth_source": {m: sorted(v) for m, v in sources.items()},
        "depth_camera": _refit_summary(base.depth_camera, [refits[i] for i in per_instance if i in refits]),
        "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(base).items()},
    }


def run_reconstruction_experiment(
    collection: str | os.PathLike,
    out: str | os.PathLike,
    build: BuildSettings = BuildSettings(),
    *,
    test_fraction: float = DEFAULT_TEST_FRACTION,
    seed: int = DEFAULT_SPLIT_SEED,
    workers: int = DEFAULT_WORKERS,
    methods: Sequence[str] = ("full", "no_inliers", "no_resampling", "no_snapping", "no_mirror", "flat"),
    max_instances: int | None = None,
    examples: int = 2,
    test: str | os.PathLike | None = None,
    progress: bool = True,
    dock_objects: int | None = None,
    overwrite: bool = False,
    dock_prior: str | None = None,
    pose: str = "estimated",
    settings: ReconstructionSettings | None = None,
    dock_weight: float | None = None,
) -> dict:
    """``vvn eval recon``: the paper's section 5.2 protocol on a collection with truth.

    With ``test`` the network is built on the whole ``collection`` and the objects of ``test`` are
    reconstructed, docked with cameras resected from their keypoints against the training
    collection's mean shape (:mod:`vvn.evaluate.crosscams`). Test objects without truth (real
    photos) get what can be measured without a surface (:func:`truthless_scores`) and no flat row.

    Cameras are estimated from keypoints when absent, the collection is split by model, the network
    is built on the training split with the estimated cameras (:func:`vvn.evaluate.setup.prepare_network`),
    and every test object, docked with its keypoint-estimated camera, is reconstructed with each
    method and scored against its true surface. The report is written to ``out/report.json`` and,
    with the first ``examples`` reconstructions (``out/examples/<id>/``), to ``out/report.html``; an
    existing report is refused unless ``overwrite`` (the training split and network in ``out`` are
    reused when their settings match; a network of other settings is rebuilt with ``overwrite``, else
    refused). A folder ``out`` made by a failing run is removed again.
    ``dock_objects``, ``dock_prior``, ``dock_weight``: docking objects, prior and the prior's weight
    (:class:`vvn.network.dock.DockSettings` ``objects``, ``prior``, ``alpha_scale``; None: its defaults;
    the paper's are 10, "box" and 1; the report records the prior and weight resolved against the network). ``pose``: "estimated" (default, the paper's setting) or "truth" (an
    oracle: every test object docked with its TRUE camera, to measure how much of the error is the
    camera's; recorded in the report). ``settings``: the base reconstruction settings of every method
    (default :class:`vvn.reconstruct.ReconstructionSettings`).
    """
    _check_pose(pose)
    if pose == "truth" and test is not None:
        raise VvnError(f"{test}: a separate test collection's true cameras are in its own frame, not the "
                       "network's: --pose truth needs the test objects in DIR")
    vio.check_output(Path(out) / "report.json", overwrite)
    with vio.work_dir(out):
        return _run_experiment(collection, out, build, test_fraction, seed, workers, methods, max_instances, examples,
                               progress, dock_settings(dock_objects, dock_prior, dock_weight), test, pose, settings,
                               overwrite)


def _run_experiment(collection, out, build, test_fraction, seed, workers, methods, max_instances, examples, progress,
                    dock, test=None, pose="estimated", settings=None, overwrite=False) -> dict:
    if test is None:
        prep = prepare_network(collection, out, build, test_fraction=test_fraction, seed=seed, workers=workers,
                               progress=progress, overwrite=overwrite)
        tcol, split = prep.collection, prep.split
    else:
        prep = prepare_full_network(collection, out, build, workers=workers, progress=progress, overwrite=overwrite)
        traw = load_collection(test)
        tcol = remap_keypoints(traw, prep.collection.keypoint_names)
        cams = cameras_in_frame(tcol, training_shape(prep.collection, seed=seed))["cameras"]
        tcol.instances = [replace(i, camera=cams[i.id]) for i in tcol.instances]
        split = [i.id for i in tcol.instances]
    if not tcol.has_truth:
        methods = [m for m in methods if m != "flat"]  # a flat baseline needs a surface to be scored on
    clouds: dict[str, tuple] = {}

    def keep(inst: Instance, rec: Reconstruction) -> None:
        if len(clouds) < examples:
            save_reconstruction(rec, Path(out) / "examples" / inst.id, image=inst.image, overwrite=True)
            clouds[inst.id] = (rec.points, rec.colours, rec.mirror)

    if settings is not None and settings.learned_depth_share > 0:
        from ..reconstruct.learned_depth import DepthNet, check_unseen, ensure_depth_net

        f = ensure_depth_net(prep.net_dir, progress=progress)  # trained once per network (needs PyTorch)
        if test is not None:
            check_unseen(DepthNet.load(f), traw, str(test))
    aligner = Aligner(prep.net_dir, dock)
    if (settings or ReconstructionSettings()).learned_depth_auto and test is not None:
        from ..reconstruct.learned_depth import auto_depth_net, check_unseen

        auto = auto_depth_net(aligner.network)
        if auto.net is not None:
            try:
                check_unseen(auto.net, traw, str(test))
            except VvnError as exc:  # the automatic learned depth steps aside; a fixed share would refuse
                print(f"warning: {exc}; the learned depth is off", file=sys.stderr)
                settings = replace(settings or ReconstructionSettings(), learned_depth=0.0)
    rep = evaluate_reconstruction(tcol, aligner, split=split, methods=methods, settings=settings,
                                  pose=pose, max_instances=max_instances, progress=progress,
                                  on_reconstruction=keep)
    rep["pose"] = pose
    rep["dock_objects"] = dock.objects
    rep["dock_prior"] = aligner.dock_settings.prior  # "auto" resolved against the network
    rep["dock_weight"] = aligner.dock_settings.weight
    rep.update(network_prior_summary(aligner.network.settings))
    rep["split"] = ({"train_models": prep.split.train_sources, "test_models": prep.split.test_sources} if test is None
                    else {"train_collection": str(collection), "test_collection": str(test),
                          "test_cameras": "resected against the training collection's mean shape (its frame)"})
    rep["backend"] = read_network_settings(prep.net_dir)["backend"]
    vio.write_json(Path(out) / "report.json", rep, default=float, nonfinite_as_null=True)
    viewpoints = {i.id: (i.truth.azimuth if i.truth is not None else rotation_to_viewpoint(i.camera.R)[0])
                  for i in tcol.instances if i.id in rep["per_instance"]}
    reconstruction_report(out, rep, viewpoints=viewpoints, examples=list(clouds), clouds=clouds)
    return rep
