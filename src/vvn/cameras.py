"""Cameras of a collection from its keypoints alone (after Vicente et al., "Reconstructing PASCAL
VOC", CVPR 2014).

Every instance and its mirrored copy (``Collection.mirrored``, id ``"<id>~m"``) gets a scaled
orthographic camera ``x = s R[:2] X + t`` (conventions of :mod:`vvn.geometry.rotations`) in one
consistent class frame, by structure from motion of the class's *mean keypoint shape*:

1. **Frames.** Each instance with at least ``min_factorize`` visible keypoints is a frame, and so
   is its mirrored copy (keypoints permuted by the left/right pairs, x -> W - 1 - x): by bilateral
   symmetry a mirrored image is another view of the same mean shape. Pixel coordinates are divided
   by the diagonal of the instance's mask bounding box, so every instance counts alike whatever its
   size in pixels.
2. **Start.** :func:`vvn.geometry.factorization.factorize` (Marques & Costeira, with its robust
   start from the most completely observed frames) on the 2(2N) x Z matrix of all frames, missing
   keypoints as missing entries.
3. **Class frame.** The fitted shape is symmetric up to the factorization's gauge
   (``S[:, perm] = H S`` for a reflection ``H``, found by orthogonal Procrustes); its mirror plane
   (the -1 eigenvector of ``H``) becomes x = 0, so that a mirrored view's camera is exactly
   ``F R M`` (``F = M = diag(-1, 1, 1)``, as in :meth:`vvn.collection.Camera.mirrored`). The up axis z is
   the mean image-up direction of all frames (photos are mostly upright), made orthogonal to x; the
   sign of x puts the first (left) members of the mirror pairs on average at x < 0 (the PASCAL3D+
   CAD convention); y = z x x. Keypoints without a mirror partner are taken to lie on the mirror
   plane. A class without any mirror pair is fitted without the symmetry (no mirrored frames).
4. **Refinement, an outer robust loop** of ``rounds`` rounds (stopping early once the shape moves
   by less than ``shape_tol`` of its size):

   * Every frame's camera is fitted to the mean shape by damped Gauss-Newton with a per-instance
     *aspect* ``diag(a) X`` (three axis scales of the class frame with product 1, Gaussian prior of
     standard deviation ``aspect_sd`` on their logarithms, MAP): objects of a class differ mostly
     in their proportions (long or short sofas, tall or flat cars), and a rigid mean shape turns
     that difference into rotation error. The reported camera is the rotation, scale and
     translation; the aspect only serves the fit (:attr:`ClassCameras.aspects`).
   * Each frame is also fitted from its *depth-reversed twin* about the plane of its visible
     keypoints (the two-fold ambiguity of near-planar or 3-point views). The hypothesis with the
     higher score wins: data log-likelihood ``-n r^2 / sigma^2`` plus an up prior
     ``kappa mu . R e_z`` (a von Mises-Fisher density of the object's up axis as seen by the
     camera, fitted on the confidently decided frames). In the first round, before any prior,
     near-ties are decided by visibility: missing keypoints should lie behind visible ones.
   * Frames are reweighted by a Cauchy function of their residual (scale ``robust_scale`` times the
     median), so instances whose shape departs from the mean, or bad annotations, pull less.
   * The mean shape is re-estimated by weighted least squares over all frames and their mirrors
     (cameras tied by ``F R M``), which keeps it exactly symmetric; the update is over-relaxed by
     ``relax`` (the alternation otherwise converges slowly along shape/camera trade-offs).
5. **Depth reversal.** The whole solution and its depth reversal (shape mirrored front to back,
   every camera flipped) fit the keypoints equally well. It is decided once for the collection by
   the visibility cue summed over all frames (missing keypoints on the whole farther from the
   camera than visible ones), or, when no keypoint is ever missing, by the elevation prior (most
   photos are taken from above). Pass ``reference`` cameras to decide it (and the global frame)
   from known cameras instead.
6. **Sides from names.** When the collection's ``meta["keypoint_sides"]`` is ``"object"`` (the
   names give the object's own left and right, e.g. the COCO car parts), each start is also
   refined *untwisted* (:func:`_untwist`); among the solutions within 5% of the lowest robust
   cost, the one whose frames best agree with the visibility cue wins.

7. **Hidden keypoints inside the mask** (collections of renders, ``hidden_keypoints``). A frame
   with fewer than ``min_factorize`` visible keypoints is barely determined by them (four
   keypoints on one side of a sofa fit a side view and a view 35 degrees away about equally
   well). The keypoints it does not see must still project inside its mask's convex hull: where
   the fitted camera puts them outside by more than ``hidden_margin`` (of the mask box's
   diagonal), the camera is searched again within 45 degrees of azimuth, 15 of elevation and 6
   in-plane (a grid, then Nelder-Mead) on the data term ``n r^2 / sigma^2`` of the rigid mean
   shape in the frame's proportions plus the squared excess distances over ``sigma^2``
   (``sigma``: the median residual of the frames that shape the mean), and the better camera kept
   (:func:`_hold_hidden_keypoints`).

Instances with fewer than ``min_visible`` (default 3) visible keypoints cannot be resected: their
camera is ``None`` (so is their mirror's). Instances with ``min_visible`` to ``min_factorize - 1``
(default 5) visible keypoints do not shape the mean but are fitted to it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .collection import Camera, Collection, Instance, is_rendered, load_collection, mirror_id, update_cameras
from .errors import VvnError
from .geometry.factorization import (
    _orthonormalize,
    _rodrigues,
    complete_rotations,
    factorize,
    project_scaled_stiefel,
)
from .geometry.rotations import MIRROR, project_to_so3, rotation_angle_deg, rotation_to_viewpoint

__all__ = [
    "CameraSettings",
    "ClassCameras",
    "fit_class_cameras",
    "estimate_cameras",
    "camera_errors",
    "run_cameras",
    "hidden_keypoints_on",
    "HIDDEN_KEYPOINTS",
]

#: ``CameraSettings.hidden_keypoints`` values.
HIDDEN_KEYPOINTS = ("auto", "on", "off")

_FLIPX = np.diag([-1.0, 1.0, 1.0])  # F: image x -> -x (as a camera-frame rotation factor)
_D = np.diag([1.0, 1.0, -1.0])  # depth reversal in the camera frame
_YFLIP = np.diag([1.0, -1.0, 1.0])  # front/back reflection of the class frame


@dataclass(frozen=True)
class CameraSettings:
    """Settings of :func:`fit_class_cameras` (see the module docstring for their roles).

    Attributes
    ----------
    min_visible : instances with fewer visible keypoints get camera None (>= 3).
    min_factorize : instances need this many visible keypoints to shape the mean (>= min_visible);
        lowered one keypoint at a time (down to min_visible) when fewer than 3 instances have it.
        5: a frame with 4 keypoints has 8 coordinates for its 6 camera and 2 aspect unknowns, so it
        says little about the shape and brings its two-fold ambiguity into it (at 12 views per CAD
        car model, 4 gave a median error of 19.7 degrees and 16.7% flips, 5 gives 5.0 and none).
    rounds : maximum refinement rounds of the outer robust loop (>= 1).
    robust_scale : Cauchy reweighting scale in multiples of the median residual; 0 disables it.
    aspect_sd : prior standard deviation of the per-instance log axis scales; 0 = rigid mean shape.
    min_aspect : instances with fewer visible keypoints keep the mean proportions (rigid fit).
    up_prior : decide the twins with the fitted up prior (else residual and visibility only).
    relax : over-relaxation factor of the mean-shape updates (1 = plain alternation).
    shape_tol : the loop stops when the shape moves less than this fraction of its size.
    symmetric : use the mirror pairs (mirrored frames, symmetric shape); needs >= 1 pair.
    starts : factorization variants to start from (``"mc"``: Marques-Costeira projection steps,
        ``"exact"``: motions polished to constrained least squares); with several, the refined
        solution with the lowest robust (Cauchy) cost wins.
    max_iter, tol : of the start factorization (the refinement does the fine work).
    hidden_keypoints : "on": frames that do not shape the mean (fewer than ``min_factorize``
        visible keypoints: 8 coordinates for 6 camera and 2 proportion unknowns at 4) are checked
        against their mask: the keypoints they do not see must still project inside the convex hull
        of the mask (the mask is the image of the whole object, hidden parts included). A camera
        that puts them outside by more than ``hidden_margin`` of the mask box's diagonal is searched
        again nearby (step 7 of the module docstring). Session 15 (docs/fidelity.md section 2o): on
        the CAD tuning sofa's 3-4-keypoint frames the median error 15.7 -> 6.7 degrees, on the
        chair's 4.6 -> 5.2 (mean 6.3 -> 5.1). "off": the keypoint fit alone. "auto" (default): on
        for collections of renders (``meta["source"]`` "cad" or "procedural"), whose masks are the
        whole object's image; off for photographs, whose masks miss what other objects and the
        image border hide (on the car photos the check would turn all 35 of their 3-4-keypoint
        frames, by 44 degrees at the median, with no truth to say whether for the better).
    hidden_margin : see ``hidden_keypoints``.
    """

    min_visible: int = 3
    min_factorize: int = 5
    rounds: int = 12
    robust_scale: float = 2.5
    aspect_sd: float = 0.3
    min_aspect: int = 3
    up_prior: bool = True
    relax: float = 1.5
    shape_tol: float = 1e-3
    symmetric: bool = True
    starts: tuple[str, ...] = ("mc",)
    max_iter: int = 500
    tol: float = 1e-4
    hidden_keypoints: str = "auto"
    hidden_margin: float = 0.02

    def __post_init__(self) -> None:
        if self.min_visible < 3:
            raise VvnError(f"cameras: min_visible must be >= 3, got {self.min_visible}")
        if self.min_factorize < self.min_visible:
            raise VvnError(f"cameras: min_factorize ({self.min_factorize}) must be >= min_visible ({self.min_visible})")
        if self.rounds < 1:
            raise VvnError(f"cameras: rounds must be >= 1, got {self.rounds}")
        if self.robust_scale < 0 or self.aspect_sd < 0 or not (0 < self.relax < 2):
            raise VvnError("cameras: robust_scale and aspect_sd must be >= 0 and relax in (0, 2)")
        if self.hidden_keypoints not in HIDDEN_KEYPOINTS:
            raise VvnError(f"cameras: hidden_keypoints must be one of {', '.join(HIDDEN_KEYPOINTS)}, "
                           f"got {self.hidden_keypoints!r}")
        if not (np.isfinite(self.hidden_margin) and self.hidden_margin >= 0):
            raise VvnError(f"cameras: hidden_margin must be >= 0, got {self.hidden_margin!r}")
        bad = [s for s in self.starts if s not in ("mc", "exact")]
        if bad or not self.starts:
            raise VvnError(f"cameras: starts must be a non-empty subset of ('mc', 'exact'), got {self.starts!r}")


@dataclass(frozen=True)
class ClassCameras:
    """Result of :func:`fit_class_cameras`.

    Attributes
    ----------
    cameras : {id: Camera or None} for every instance id and its mirror ``"<id>~m"``.
    shape : (Z, 3) mean keypoint shape in the class frame (bounding-box diagonal 1, symmetric about
        x = 0), NaN for keypoints never seen.
    aspects : {instance id: (3,) axis scales (product 1) of the instance's fitted proportions}
        (see :meth:`instance_shape`); NaN when it has no camera.
    residuals : {instance id: RMS reprojection error / mask bounding-box diagonal}, NaN when no camera.
    weights : {instance id: final robust weight in [0, 1]} (0 for instances not shaping the mean).
    reversal_score : the collection's visibility score (> 0: missing keypoints lie behind visible
        ones), or the median sine of the elevation when no keypoint is missing.
    frame_rotation : (3, 3) rotation G applied to the estimated class frame to match ``reference``
        cameras (identity without references); the aspects act along the axes of the frame before G.
    hidden_moved : ids of the instances whose camera the hidden-keypoint check replaced (step 7).
    """

    cameras: dict[str, Camera | None]
    shape: np.ndarray
    aspects: dict[str, np.ndarray] = field(default_factory=dict)
    residuals: dict[str, float] = field(default_factory=dict)
    weights: dict[str, float] = field(default_factory=dict)
    reversal_score: float = 0.0
    frame_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    hidden_moved: list[str] = field(default_factory=list)

    def instance_shape(self, instance_id: str) -> np.ndarray:
        """(Z, 3) the mean shape with the instance's fitted proportions: the shape its camera sees."""
        G = self.frame_rotation
        return ((self.shape @ G.T) * self.aspects[instance_id]) @ G


def _norm_frame(inst: Instance) -> tuple[np.ndarray, float]:
    """Origin (2,) and length that normalise an instance's pixel coordinates: the centre and the
    diagonal of its mask's bounding box (the whole image when the mask is empty)."""
    ys, xs = np.nonzero(inst.mask)
    if ys.size:
        x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
    else:
        x0, x1, y0, y1 = 0, inst.width - 1, 0, inst.height - 1
    return np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0]), float(np.hypot(x1 - x0 + 1, y1 - y0 + 1))


# ----------------------------------------------------------------------------------------------
# frames


@dataclass
class _Frames:
    """Normalised keypoints of the originals (first N frames) and their mirrors (last N)."""

    x: np.ndarray  # (2N, Z, 2), NaN where missing or where the keypoint is never seen twice
    obs: np.ndarray  # (2N, Z) bool, restricted to known keypoints
    known: np.ndarray  # (Z,) keypoints seen in >= 2 core frames
    usable: np.ndarray  # (N,) >= min_visible keypoints
    core: np.ndarray  # (N,) >= min_factorize keypoints
    origin: np.ndarray  # (N, 2)
    diag: np.ndarray  # (N,)
    perm: np.ndarray  # (Z,) mirror permutation
    pairs_idx: list[tuple[int, int]]
    symmetric: bool


def _frames(collection: Collection, st: CameraSettings) -> _Frames:
    insts = collection.instances
    N, Z = len(insts), len(collection.keypoint_names)
    if N == 0:
        raise VvnError(f"cameras: collection {collection.class_name!r} has no instances")
    perm = collection.mirror_permutation()
    name_idx = {n: k for k, n in enumerate(collection.keypoint_names)}
    pairs_idx = [(name_idx[a], name_idx[b]) for a, b in collection.mirror_pairs if a in name_idx and b in name_idx]
    symmetric = st.symmetric and bool(pairs_idx)
    origin = np.zeros((N, 2))
    diag = np.zeros(N)
    x = np.full((2 * N, Z, 2), np.nan)
    for i, inst in enumerate(insts):
        kp = np.asarray(inst.keypoints, dtype=np.float64)
        if kp.shape != (Z, 2):
            raise VvnError(f"cameras: instance {inst.id}: keypoints shape {kp.shape}, expected ({Z}, 2)")
        if np.isinf(kp).any():
            raise VvnError(f"cameras: instance {inst.id}: infinite keypoint coordinates")
        o, dg = _norm_frame(inst)
        origin[i], diag[i] = o, dg
        x[i] = (kp - o) / dg
        # the mirrored copy: keypoints permuted, x -> W - 1 - x and the origin mirrored likewise,
        # so in normalised coordinates it is x -> -x of the permuted keypoints
        xm = x[i][perm].copy()
        xm[:, 0] *= -1.0
        x[N + i] = xm
    obs = np.isfinite(x).all(2)
    nvis = obs[:N].sum(1)
    usable = nvis >= st.min_visible
    # frames with few keypoints barely constrain the mean shape and bring their own two-fold
    # (near-planar) ambiguity into it: only well-observed frames shape it, unless too few are
    core = nvis >= st.min_factorize
    for thr in range(st.min_factorize - 1, st.min_visible - 1, -1):
        if core.sum() >= 3:
            break
        core = nvis >= thr
    if core.sum() < 3:
        raise VvnError(
            f"cameras: only {int(core.sum())} instance(s) of {collection.class_name!r} have >= "
            f"{st.min_visible} visible keypoints; need at least 3"
        )
    core2 = np.concatenate([core, core if symmetric else np.zeros(N, bool)])
    known = obs[core2].sum(0) >= 2  # closed under the mirror permutation when symmetric
    if known.sum() < 4:
        raise VvnError(
            f"cameras: only {int(known.sum())} keypoint(s) of {collection.class_name!r} are visible in 2 or more "
            "instances; need at least 4"
        )
    x = np.where(known[None, :, None], x, np.nan)
    return _Frames(x, obs & known[None], known, usable, core, origin, diag, perm, pairs_idx, symmetric)


def _symmetrize(X: np.ndarray, fr: _Frames) -> np.ndarray:
    """Centre the known keypoints and, for a symmetric class, average X with its mirror M X[perm]."""
    X = X.copy()
    k = fr.known
    X[k] -= X[k].mean(0)
    if fr.symmetric:
        X[k] = 0.5 * (X[k] + (X[fr.perm][k] @ MIRROR))  # perm maps known keypoints to known ones
    return X


def _class_frame(R: np.ndarray, X: np.ndarray, fr: _Frames) -> np.ndarray:
    """Rotation Q (3, 3) of the object frame (new X = Q X): x = mirror-plane normal (or, without
    symmetry, the shape's main horizontal axis), z = mean image up, y = z x x."""
    k = np.flatnonzero(fr.known)
    Xk = X[k] - X[k].mean(0)
    up = -R[:, 1].mean(0)  # image up (-y of the camera) in object coordinates, averaged
    if fr.symmetric:
        pos = {int(j): i for i, j in enumerate(k)}
        pk = np.array([pos[int(fr.perm[j])] for j in k])
        # the reflection H with X[perm] ~ H X (det H = -1): orthogonal Procrustes
        U, _, Vt = np.linalg.svd(Xk[pk].T @ Xk)
        H = U @ np.diag([1.0, 1.0, -np.linalg.det(U @ Vt)]) @ Vt
        _, V = np.linalg.eigh(0.5 * (H + H.T))
        xa = V[:, 0]
    else:
        u = up / max(np.linalg.norm(up), 1e-12)
        Xh = Xk - np.outer(Xk @ u, u)
        xa = np.linalg.eigh(Xh.T @ Xh)[1][:, -1]
    up = up - xa * (xa @ up)
    if np.linalg.norm(up) < 1e-9:  # no preferred up: any axis orthogonal to x
        up = np.cross(xa, np.eye(3)[np.argmin(np.abs(xa))])
    za = up / np.linalg.norm(up)
    if fr.symmetric:
        sx = sum((X[a] - X[b]) @ xa for a, b in fr.pairs_idx if fr.known[a] and fr.known[b])
        if sx > 0:
            xa = -xa
    return np.stack([xa, np.cross(za, xa), za])


# ----------------------------------------------------------------------------------------------
# per-frame fits


def _aspect(d: np.ndarray) -> np.ndarray:
    """(F, 2) log aspect parameters -> (F, 3) axis scales ``exp(a), exp(b), exp(-a - b)`` (product 1)."""
    return np.exp(np.stack([d[:, 0], d[:, 1], -d[:, 0] - d[:, 1]], axis=1))


_E = np.array(
    [[[0, 0, 0], [0, 0, -1], [0, 1, 0]], [[0, 0, 1], [0, 0, 0], [-1, 0, 0]], [[0, -1, 0], [1, 0, 0], [0, 0, 0]]],
    dtype=np.float64,
)  # [e_k]x


def _fit_frames(
    x: np.ndarray, obs: np.ndarray, X: np.ndarray, R: np.ndarray, d: np.ndarray, prior: np.ndarray, iters: int = 25
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame cameras ``x = s R[:2] diag(aspect(d)) X + t`` by damped Gauss-Newton.

    Minimises ``sum_p ||x_p - s R2 D X_p - t||^2 + prior * |d|^2`` over the rotation (3), the log
    scale (1) and, where ``prior`` is finite, the log aspect ``d`` (2); ``prior = inf`` keeps
    ``d`` at 0 (rigid). The translation is eliminated on the visible centroids and the scale is
    re-optimised in closed form after every step, so an iteration only needs each frame's
    sufficient statistics (C = sum X X^T, G = sum x X^T). Frames stop iterating once converged.

    Parameters
    ----------
    x : (F, P, 2) keypoints, obs (F, P) visible (>= 3 per frame), X (P, 3) mean shape (finite).
    R : (F, 3, 3) start rotations (NaN: start from the scaled-Stiefel projection of the affine
        least-squares camera); d : (F, 2) start log aspects; prior : (F,) >= 0 or inf.

    Returns
    -------
    R (F, 3, 3), s (F,), t (F, 2), d (F, 2), rms (F,) RMS reprojection error per visible point.
    """
    F = x.shape[0]
    free = np.isfinite(prior)
    pr = np.where(free, prior, 0.0)
    c = obs.astype(np.float64)
    n = np.maximum(c.sum(1), 1.0)
    x0 = np.where(obs[..., None], x, 0.0)
    xm = x0.sum(1) / n[:, None]
    xc = (x0 - xm[:, None]) * c[..., None]
    Xm0 = (c @ X) / n[:, None]  # (F, 3) centroid of the visible mean-shape points
    Xc0 = (X[None] - Xm0[:, None]) * c[..., None]  # (F, P, 3)
    C0 = np.swapaxes(Xc0, 1, 2) @ Xc0
    G0 = np.swapaxes(xc, 1, 2) @ Xc0
    xx = (xc * xc).sum((1, 2))
    R = np.array(R, dtype=np.float64)
    d = np.where(free[:, None], d, 0.0)
    start = ~np.isfinite(R).all(axis=(1, 2))
    if start.any():
        Q, _ = project_scaled_stiefel(G0[start] @ np.linalg.pinv(C0[start]))
        R[start] = complete_rotations(Q)
        d[start] = 0.0

    def evaluate(R, d, C0, G0, xx, pr):
        a = _aspect(d)
        B = R[:, :2] * a[:, None, :]  # R2 D
        num = (B * G0).sum((1, 2))
        den = np.maximum(((B @ C0) * B).sum((1, 2)), 1e-300)
        s = np.maximum(num / den, 1e-12)
        cost = np.maximum(xx - 2 * s * num + s * s * den, 0.0) + pr * (d * d).sum(1)
        return s, cost, a

    # starts that see the points upside down get turned by 180 degrees about the viewing axis
    neg = ((R[:, :2] * _aspect(d)[:, None, :]) * G0).sum((1, 2)) < 0
    R[neg] = np.diag([-1.0, -1.0, 1.0]) @ R[neg]
    s, cost, a = evaluate(R, d, C0, G0, xx, pr)
    lam = np.full(F, 1e-3)
    npar = 6 if free.any() else 4
    idx = np.arange(npar)
    act = np.arange(F)  # frames still iterating
    for _ in range(iters):
        if act.size == 0:
            break
        Ra, sa, aa, da, Ca, Ga = R[act], s[act], a[act], d[act], C0[act], G0[act]
        pra, fra, la = pr[act], free[act], lam[act]
        R2 = Ra[:, :2]
        A = sa[:, None, None] * R2 * aa[:, None, :]
        J = np.empty((act.size, 2, 3, npar))  # d vec(A) / d params
        for k in range(3):  # d A / d delta_k = s R2 [e_k]x D   (R <- R exp([delta]x))
            J[..., k] = sa[:, None, None] * (R2 @ _E[k]) * aa[:, None, :]
        J[..., 3] = A  # d A / d log s
        if npar == 6:
            J[..., 4] = A * np.array([1.0, 0.0, -1.0])  # d D / d a = D diag(1, 0, -1)
            J[..., 5] = A * np.array([0.0, 1.0, -1.0])
            J[~fra, :, :, 4:] = 0.0
        Jt = np.swapaxes(J, 2, 3)  # (f, 2, npar, 3)
        H = (Jt @ Ca[:, None] @ J).sum(1)  # sum over the two rows a of J_a^T C J_a
        g = (Jt @ (Ga - A @ Ca)[..., None]).sum(1)[..., 0]
        if npar == 6:
            H[:, 4, 4] += pra
            H[:, 5, 5] += pra
            g[:, 4:] -= pra[:, None] * da
            H[~fra, 4, 4] = H[~fra, 5, 5] = 1.0
        H[:, idx, idx] = H[:, idx, idx] * (1.0 + la[:, None]) + 1e-300
        step = np.linalg.solve(H, g[..., None])[..., 0]
        step[:, :3] /= np.maximum(np.sqrt((step[:, :3] ** 2).sum(1)) / 0.5, 1.0)[:, None]  # <= 0.5 rad
        if npar == 6:
            step[:, 4:] = np.clip(step[:, 4:], -0.5, 0.5)
        Rn = Ra @ _rodrigues(step[:, :3])
        dn = da + step[:, 4:6] if npar == 6 else da
        sn, cn, an = evaluate(Rn, dn, Ca, Ga, xx[act], pra)
        acc = cn < cost[act]
        rel = np.where(acc, (cost[act] - cn) / np.maximum(cost[act], 1e-300), 0.0)
        ia = act[acc]
        R[ia], d[ia], s[ia], a[ia], cost[ia] = Rn[acc], dn[acc], sn[acc], an[acc], cn[acc]
        lam[act] = np.clip(np.where(acc, la * 0.1, la * 10.0), 1e-9, 1e9)
        done = (acc & (rel < 1e-9)) | (~acc & (lam[act] > 1e5))
        act = act[~done]
    R = _orthonormalize(R)
    s, cost, a = evaluate(R, d, C0, G0, xx, pr)
    B = R[:, :2] * a[:, None, :]
    t = xm - s[:, None] * np.einsum("fij,fj->fi", B, Xm0)
    res = xc - s[:, None, None] * (Xc0 @ np.swapaxes(B, 1, 2))
    rms = np.sqrt((res * res).sum((1, 2)) / n)
    return R, s, t, d, rms


def _visibility_score(
    R: np.ndarray, X: np.ndarray, obs: np.ndarray, known: np.ndarray, a: np.ndarray | None = None
) -> np.ndarray:
    """(F,) mean depth of the missing known keypoints minus that of the visible ones (NaN when none
    is missing); depths ``(R diag(a) X)_z`` of each frame's own shape (``a`` (F, 3), default 1)."""
    X0 = np.where(known[:, None], X, 0.0)
    r3 = R[:, 2] if a is None else R[:, 2] * a
    depth = r3 @ X0.T  # (F, P)
    miss = ~obs & known[None]
    nm = miss.sum(1)
    dm = np.where(miss, depth, 0.0).sum(1) / np.maximum(nm, 1)
    do = np.where(obs, depth, 0.0).sum(1) / np.maximum(obs.sum(1), 1)
    return np.where(nm > 0, dm - do, np.nan)


def _reversed_twin(R: np.ndarray, X: np.ndarray, obs: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Per frame ``D R H_n``: the rotation that sees the best-fit plane (normal n) of the frame's
    visible points (of its own shape ``diag(a) X``) reversed in depth; it reproduces the projections
    of points on that plane exactly, so it is the other solution of a near-planar view."""
    Xf = X[None] * a[:, None, :]
    cnt = np.maximum(obs.sum(1), 1)[:, None]
    mean = np.where(obs[..., None], Xf, 0.0).sum(1) / cnt
    Xc = np.where(obs[..., None], Xf - mean[:, None], 0.0)
    _, V = np.linalg.eigh(np.swapaxes(Xc, 1, 2) @ Xc)
    nrm = V[:, :, 0]  # smallest principal axis
    Hn = np.eye(3)[None] - 2.0 * nrm[:, :, None] * nrm[:, None, :]
    return _D[None] @ R @ Hn


def _fit_with_twins(
    x: np.ndarray,
    obs: np.ndarray,
    X: np.ndarray,
    known: np.ndarray,
    R0: np.ndarray,
    d0: np.ndarray,
    prior: np.ndarray,
    up: tuple[np.ndarray, float] | None,
    sigma2: float | None,
    twin: np.ndarray | None = None,
):
    """Fit every frame from R0 and (where ``twin``, default everywhere) from its reversed twin, and
    keep the more probable hypothesis (see the module docstring, step 4).

    Returns R, s, t, d, rms, the score margin (F,) between the two hypotheses and the margin of
    their data terms alone (both inf where no twin was fitted).
    """
    X0 = np.where(known[:, None], X, 0.0)
    out = list(_fit_frames(x, obs, X0, R0, d0, prior))
    margin = np.full(x.shape[0], np.inf)
    tw = np.flatnonzero(np.ones(x.shape[0], bool) if twin is None else twin)
    if tw.size == 0:
        return (*out, margin, margin.copy())
    Ra, sa, ta, da, ra = (v[tw] for v in out)
    Rb, sb, tb, db, rb = _fit_frames(x[tw], obs[tw], X0, _reversed_twin(Ra, X0, obs[tw], _aspect(da)), da, prior[tw])
    n = obs[tw].sum(1)
    if sigma2 is None:
        sigma2 = float(np.median(np.minimum(ra, rb) ** 2)) + 1e-12
    score_a = -n * ra**2 / sigma2
    score_b = -n * rb**2 / sigma2
    if up is not None:
        mu, kappa = up
        score_a = score_a + kappa * (Ra[:, :, 2] @ mu)
        score_b = score_b + kappa * (Rb[:, :, 2] @ mu)
        pick_b = score_b > score_a
    else:
        va = _visibility_score(Ra, X, obs[tw], known, _aspect(da))
        vb = _visibility_score(Rb, X, obs[tw], known, _aspect(db))
        clear = np.abs(ra - rb) > 0.15 * np.maximum(np.maximum(ra, rb), 1e-12)
        pick_b = np.where(clear, rb < ra, False)
        by_vis = ~clear & np.isfinite(va) & np.isfinite(vb) & (va != vb)
        pick_b = np.where(by_vis, vb > va, pick_b)
    for k, (va_, vb_) in enumerate(zip((Ra, sa, ta, da, ra), (Rb, sb, tb, db, rb))):
        sel = pick_b.reshape((-1,) + (1,) * (va_.ndim - 1))
        out[k] = out[k].copy()
        out[k][tw] = np.where(sel, vb_, va_)
    margin[tw] = np.abs(score_b - score_a)
    data_margin = np.full(x.shape[0], np.inf)
    data_margin[tw] = n * np.abs(ra**2 - rb**2) / sigma2
    return (*out, margin, data_margin)


def _up_prior(R: np.ndarray, weight: np.ndarray, symmetric: bool) -> tuple[np.ndarray, float] | None:
    """von Mises-Fisher fit (mean direction mu (3,), concentration kappa) of the object's up axis
    in camera coordinates, ``R e_z``, over frames (and their mirrors: x component negated)."""
    if R.shape[0] < 3:
        return None
    u = R[:, :, 2]
    w = weight
    if symmetric:
        u = np.concatenate([u, u * np.array([-1.0, 1.0, 1.0])])
        w = np.concatenate([w, w])
    m = (w[:, None] * u).sum(0) / max(w.sum(), 1e-12)
    rbar = float(np.linalg.norm(m))
    if rbar < 1e-9:
        return None
    rbar = min(rbar, 0.999)
    kappa = rbar * (3.0 - rbar**2) / (1.0 - rbar**2)  # Banerjee et al. (2005) approximation
    return m / np.linalg.norm(m), float(kappa)


def _shape_ls(x: np.ndarray, obs: np.ndarray, A: np.ndarray, t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted least-squares points (P, 3) for affine cameras A (F, 2, 3), t (F, 2); x (F, P, 2)."""
    AtA = (np.swapaxes(A, 1, 2) @ A).reshape(-1, 9)
    c = obs * w[:, None]
    H = (c.T @ AtA).reshape(-1, 3, 3)  # (P, 3, 3)
    r = np.where(obs[..., None], x - t[:, None], 0.0)  # (F, P, 2)
    b = np.einsum("fp,fai,fpa->pi", c, A, r)
    ok = np.linalg.det(H) > 1e-12 * np.maximum(np.trace(H, axis1=1, axis2=2), 1e-300) ** 3
    X = np.full((obs.shape[1], 3), np.nan)
    X[ok] = np.linalg.solve(H[ok], b[ok][..., None])[..., 0]
    return X


# ----------------------------------------------------------------------------------------------
# the fit


def _start(fr: _Frames, st: CameraSettings, variant: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Start (mean shape (Z, 3), rotations of the originals (N, 3, 3), NaN where not core), class frame."""
    N = fr.core.size
    frames = np.concatenate([fr.core, fr.core if fr.symmetric else np.zeros(N, bool)])
    cf = np.flatnonzero(frames)
    Wm = fr.x[cf][:, fr.known].transpose(0, 2, 1).reshape(2 * cf.size, -1)
    fac = factorize(Wm, max_iter=st.max_iter, tol=st.tol, seed=seed, motion_iters=2 if variant == "exact" else 0)
    X = np.full((fr.known.size, 3), np.nan)
    X[fr.known] = fac.shape.T
    Q = _class_frame(fac.rotations, np.where(fr.known[:, None], X, 0.0), fr)
    X = _symmetrize(X @ Q.T, fr)
    R = np.full((2 * N, 3, 3), np.nan)
    R[cf] = fac.rotations @ Q.T
    return X, R[:N]


def _untwist(X: np.ndarray, fr: _Frames) -> np.ndarray | None:
    """The start shape with every mirror pair whose left member lies at x > 0 reflected (x -> -x),
    or None when none does.

    Used when the keypoint names give the object's own sides (collection meta ``keypoint_sides``
    = ``"object"``, as the COCO car parts): the left member of every pair is then on the object's
    left, x < 0. A factorization start can be *twisted*: views that see only one end of the
    object (rear views of cars) do not tie that end's left-right order to the other end's, and a
    start with the rear mirrored lets those views be fitted from the wrong side. Refining from the
    untwisted start as well, and keeping the lowest robust cost, avoids that minimum.
    """
    X = X.copy()
    bad = [(a, b) for a, b in fr.pairs_idx if fr.known[a] and fr.known[b] and X[a, 0] > 0]
    if not bad:
        return None
    for a, b in bad:
        X[a, 0], X[b, 0] = -X[a, 0], -X[b, 0]
    return X


def _refine(fr: _Frames, st: CameraSettings, X: np.ndarray, R0: np.ndarray):
    """The outer robust loop (module docstring, step 4).

    Returns X (Z, 3), R (N, 3, 3), s (N,), t (N, 2), d (N, 2) log aspects, res (N,), w (N,).
    """
    N = fr.core.size
    ou = np.flatnonzero(fr.usable)
    R = np.full((N, 3, 3), np.nan)
    R[ou] = R0[ou]
    s, t, d = np.ones(N), np.zeros((N, 2)), np.zeros((N, 2))
    res = np.full(N, np.nan)
    w = np.where(fr.core, 1.0, 0.0)
    x, obs, known = fr.x, fr.obs, fr.known
    prior = np.full(ou.size, np.inf)  # the first round is rigid
    up = None
    sigma2 = None
    margin = np.zeros(ou.size)
    dmargin = np.zeros(ou.size)
    last = False
    for it in range(st.rounds):
        last = last or it >= st.rounds - 1
        # the twins are re-examined in the first rounds, the last one, and wherever undecided
        twin = None if (it < 3 or last) else margin < 20.0
        Ru, su, tu, du, ru, margin_new, dmargin_new = _fit_with_twins(
            x[ou], obs[ou], X, known, R[ou], d[ou], prior, up, sigma2, twin
        )
        margin = np.where(np.isfinite(margin_new), margin_new, margin)
        dmargin = np.where(np.isfinite(dmargin_new), dmargin_new, dmargin)
        R[ou], s[ou], t[ou], d[ou], res[ou] = Ru, su, tu, du, ru
        med = float(np.median(res[fr.core])) + 1e-12
        sigma2 = med**2
        if st.robust_scale > 0:
            w = np.where(fr.core, 1.0 / (1.0 + (res / (st.robust_scale * med)) ** 2), 0.0)
        if st.up_prior:
            # fitted on the frames the data decide by themselves (a prior fitted on frames that the
            # prior decided would only confirm itself), when there are enough of them
            conf = dmargin > 2.0
            up = None
            if conf.sum() >= max(10, 0.05 * ou.size):
                up = _up_prior(R[ou][conf], w[ou][conf] + 1e-12, fr.symmetric)
        if st.aspect_sd > 0:
            # MAP weight of the Gaussian prior on the log aspects: noise variance / prior variance
            prior = np.where(obs[ou].sum(1) >= st.min_aspect, (med / st.aspect_sd) ** 2, np.inf)
        if last:
            break
        if st.aspect_sd > 0:  # gauge: the mean log aspect of the core frames goes into the shape
            dbar = (w[:, None] * d).sum(0) / max(w.sum(), 1e-12)
            X = X * _aspect(dbar[None])[0]
            d[ou] -= dbar
        # the mean shape from the frames (and their mirrors: cameras tied by F R M, t mirrored)
        A = s[ou, None, None] * R[ou, :2] * _aspect(d[ou])[:, None, :]
        if fr.symmetric:
            Am = _FLIPX[None, :2, :2] @ A @ MIRROR[None]
            tm = t[ou] * np.array([-1.0, 1.0])
            X_new = _shape_ls(
                np.concatenate([x[ou], x[N + ou]]),
                np.concatenate([obs[ou], obs[N + ou]]),
                np.concatenate([A, Am]),
                np.concatenate([t[ou], tm]),
                np.concatenate([w[ou], w[ou]]),
            )
        else:
            X_new = _shape_ls(x[ou], obs[ou], A, t[ou], w[ou])
        X_new = np.where((known & np.isfinite(X_new).all(1))[:, None], X_new, X)
        X_new = _symmetrize(X + st.relax * (X_new - X) if it > 0 else X_new, fr)
        ext = float(np.linalg.norm(X_new[known].max(0) - X_new[known].min(0)))
        change = float(np.abs(X_new[known] - X[known]).max()) / max(ext, 1e-12)
        X = X_new
        if it >= 2 and change < st.shape_tol:
            last = True  # converged: one final round of camera fits
    return X, R, s, t, d, res, w


def fit_class_cameras(
    collection: Collection,
    settings: CameraSettings = CameraSettings(),
    *,
    seed: int = 0,
    reference: dict[str, Camera] | None = None,
) -> ClassCameras:
    """Cameras of every instance of ``collection`` and of its mirror, from keypoints alone.

    Parameters
    ----------
    collection : the instances (their ``keypoints``, ``mask`` and ``width`` are used; an instance
        whose mirror id is itself in the collection gets no separate mirror camera).
    settings : :class:`CameraSettings`.
    seed : seed of the start factorization.
    reference : optional {instance id: Camera}; when given, the depth reversal and the global class
        frame are chosen to agree with these cameras (best global rotation, chordal L2) instead of
        by the visibility cue and the frame conventions of the module docstring.

    Returns
    -------
    ClassCameras

    Raises
    ------
    VvnError
        When fewer than 3 instances have ``min_factorize`` visible keypoints, fewer than 4
        keypoints are seen in 2 instances, the keypoints have rank < 3 (all coplanar), or no
        ``reference`` camera matches an instance.
    """
    st = settings
    insts = list(collection.instances)
    ids = {i.id for i in insts}
    fr = _frames(collection, st)
    ou = np.flatnonzero(fr.usable)
    known, obs = fr.known, fr.obs

    sols = []
    sides_by_name = collection.meta.get("keypoint_sides") == "object"
    for variant in st.starts:
        X0, R0 = _start(fr, st, variant, seed)
        sols.append(_refine(fr, st, X0, R0))
        if sides_by_name:
            Xu = _untwist(X0, fr)
            if Xu is not None:
                sols.append(_refine(fr, st, Xu, np.full_like(R0, np.nan)))
    if len(sols) > 1:  # the lowest robust (Cauchy) cost, at a common scale
        c = st.robust_scale * min(float(np.median(sol[5][fr.core])) for sol in sols) + 1e-12
        costs = [float(np.log1p((sol[5][fr.core] / c) ** 2).sum()) for sol in sols]
        best = int(np.argmin(costs))
        if sides_by_name:
            # the untwisted and the raw solutions often fit the keypoints about equally well (the
            # twist is the ambiguity): among those within 5% of the lowest cost, the one whose frames
            # agree best with the visibility cue (missing keypoints behind the visible ones, up to
            # the global depth reversal decided below) wins
            def agree(sol):
                v = _visibility_score(sol[1][ou], sol[0], obs[ou], known, _aspect(sol[4][ou]))
                v = v[np.isfinite(v)]
                return max(float(np.mean(v > 0)), float(np.mean(v < 0))) if v.size else 0.0

            near = [k for k in range(len(sols)) if costs[k] <= 1.05 * costs[best]]
            best = max(near, key=lambda k: (agree(sols[k]), -costs[k]))
        X, R, s, t, d, res, w = sols[best]
    else:
        X, R, s, t, d, res, w = sols[0]
    R = R.copy()

    # --- global depth reversal (and, with references, the global frame)
    vis = _visibility_score(R[ou], X, obs[ou], known, _aspect(d[ou]))
    fin = np.isfinite(vis)
    if fin.any():
        score = float(np.sum(vis[fin] * (w[ou][fin] + 1e-12)))
    else:
        score = float(np.median(-R[ou][:, 2, 2]))  # median c_z = sin(elevation): the elevation prior
    G = np.eye(3)
    if reference is not None:
        ref = [(i, reference[inst.id].R) for i, inst in enumerate(insts) if fr.usable[i] and inst.id in reference]
        if not ref:
            raise VvnError("cameras: no reference camera matches an instance with a camera")
        idx = np.array([i for i, _ in ref])
        Ref = np.stack([r for _, r in ref])
        best = None
        for flip in (False, True):
            Rc = _D @ R[idx] @ _YFLIP if flip else R[idx]
            Gc = project_to_so3(np.einsum("fji,fjk->ik", Rc, Ref))
            cost = float(((Rc @ Gc - Ref) ** 2).sum())
            if best is None or cost < best[0]:
                best = (cost, flip, Gc)
        _, flip, G = best
    else:
        flip = score < 0
    if flip:  # (D R Y, Y X): every camera and the shape reversed front to back; aspects unchanged
        R[ou] = _D @ R[ou] @ _YFLIP
        X = X @ _YFLIP
        score = -score
    R[ou] = R[ou] @ G
    X = X @ G  # X_new = G^T X in row-vector form

    # gauge: shape bounding-box diagonal 1
    ext = float(np.linalg.norm(X[known].max(0) - X[known].min(0)))
    X = X / ext
    s = s * ext

    cams: dict[str, Camera | None] = {}
    aspects: dict[str, np.ndarray] = {}
    residuals: dict[str, float] = {}
    weights: dict[str, float] = {}
    asp = _aspect(d)
    for i, inst in enumerate(insts):
        mid = mirror_id(inst.id)
        if not fr.usable[i]:
            cam = None
            aspects[inst.id] = np.full(3, np.nan)
            residuals[inst.id] = float("nan")
            weights[inst.id] = 0.0
        else:
            cam = Camera(R[i], float(s[i] * fr.diag[i]), t[i] * fr.diag[i] + fr.origin[i])
            aspects[inst.id] = asp[i].copy()
            residuals[inst.id] = float(res[i])
            weights[inst.id] = float(w[i])
        cams[inst.id] = cam
        if mid not in ids:
            cams[mid] = cam.mirrored(inst.width) if cam is not None else None
    out = ClassCameras(cams, X, aspects, residuals, weights, score, G)
    if hidden_keypoints_on(st, collection.meta):
        sigma = float(np.median(res[fr.core & fr.usable])) + 1e-12
        for i, inst in enumerate(insts):
            if not fr.usable[i] or fr.core[i]:
                continue
            hidden = known & ~obs[i]
            if not hidden.any() or not np.asarray(inst.mask, bool).any():
                continue
            new_cam, r = _hold_hidden_keypoints(inst.keypoints, inst.mask, cams[inst.id], out.instance_shape(inst.id),
                                                obs[i], hidden, sigma, st.hidden_margin, float(fr.diag[i]))
            if new_cam is not cams[inst.id]:
                out.hidden_moved.append(inst.id)
                cams[inst.id] = new_cam
                residuals[inst.id] = r
                mid = mirror_id(inst.id)
                if mid not in ids:
                    cams[mid] = new_cam.mirrored(inst.width)
    return out


def hidden_keypoints_on(settings: CameraSettings, meta: dict | None) -> bool:
    """Whether step 7 (hidden keypoints inside the mask) runs for a collection with manifest
    ``meta``: ``settings.hidden_keypoints`` "on", or "auto" and the collection is of renders."""
    if settings.hidden_keypoints != "auto":
        return settings.hidden_keypoints == "on"
    return is_rendered(meta)


def _hull_outside_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) distance (pixels) of every pixel to the convex hull of the mask (0 inside it)."""
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import ConvexHull, Delaunay, QhullError

    pts = np.argwhere(mask)[:, ::-1].astype(np.float64)
    try:
        region = Delaunay(pts[ConvexHull(pts).vertices])
    except (QhullError, ValueError):  # a degenerate mask (a line, a few pixels): the mask itself
        return distance_transform_edt(~np.asarray(mask, bool))
    gy, gx = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    inside = region.find_simplex(np.stack([gx.ravel(), gy.ravel()], 1)).reshape(mask.shape) >= 0
    return distance_transform_edt(~inside)


def _hold_hidden_keypoints(keypoints: np.ndarray, mask: np.ndarray, cam: Camera, X: np.ndarray, visible: np.ndarray,
                           hidden: np.ndarray, sigma: float, margin: float, diag: float) -> tuple[Camera, float]:
    """Step 7 of the module docstring for one frame: ``(camera, residual)``, the given camera (the
    same object) when its hidden keypoints project inside the mask's convex hull (within
    ``margin`` of the box diagonal ``diag``) or no other camera nearby scores better.

    keypoints : (Z, 2) the frame's keypoints (pixels; NaN where not visible); mask : (H, W) bool.
    X : (Z, 3) the frame's shape (the mean in its proportions, final frame); visible, hidden :
    (Z,) bool keypoints it sees and known keypoints it does not; sigma : the residual scale
    (normalised units, as :attr:`ClassCameras.residuals`).
    """
    from scipy.optimize import minimize
    from scipy.spatial.transform import Rotation

    from .geometry.rotations import viewpoint_to_rotation

    out = _hull_outside_distance(np.asarray(mask, bool))
    H, W = out.shape
    x = np.asarray(keypoints, np.float64)[visible]
    Xv, Xh = X[visible], X[hidden]
    n = float(visible.sum())

    def fit(R):
        P = Xv @ R[:2].T
        Pm, xm = P.mean(0), x.mean(0)
        den = float(((P - Pm) ** 2).sum())
        sc = float(((P - Pm) * (x - xm)).sum() / den) if den > 0 else 0.0
        t = xm - sc * Pm
        r = float(np.sqrt(((sc * P + t - x) ** 2).sum(1).mean())) / diag
        q = sc * Xh @ R[:2].T + t
        qi = np.clip(np.rint(q).astype(np.int64), 0, [W - 1, H - 1])
        beyond = np.hypot(np.maximum(0, np.maximum(-q[:, 0], q[:, 0] - (W - 1))),
                          np.maximum(0, np.maximum(-q[:, 1], q[:, 1] - (H - 1))))
        d = np.maximum((out[qi[:, 1], qi[:, 0]] + beyond) / diag - margin, 0.0)
        excess = float((d * d).sum())
        cost = (n * r * r + excess) / (sigma * sigma) if sc > 0 else np.inf
        return cost, excess, sc, t, r

    cost0, excess0, *_ = fit(cam.R)
    if excess0 == 0.0:
        return cam, float("nan")
    a0, e0, t0 = rotation_to_viewpoint(cam.R)
    best_cost, best_R = cost0, np.asarray(cam.R, np.float64)
    for da in np.arange(-45.0, 45.1, 3.0):
        for de in np.arange(-15.0, 15.1, 3.0):
            for dt in (-6.0, 0.0, 6.0):
                R = viewpoint_to_rotation(a0 + da, float(np.clip(e0 + de, -90.0, 90.0)), t0 + dt)
                c = fit(R)[0]
                if c < best_cost:
                    best_cost, best_R = c, R
    R1 = best_R
    sol = minimize(lambda w: fit(Rotation.from_rotvec(w).as_matrix() @ R1)[0], np.zeros(3), method="Nelder-Mead",
                   options={"xatol": 1e-4, "fatol": 1e-6, "initial_simplex": np.vstack([np.zeros(3), np.eye(3) * np.deg2rad(2.0)])})
    if np.isfinite(sol.fun) and sol.fun < best_cost:
        best_cost, best_R = float(sol.fun), Rotation.from_rotvec(sol.x).as_matrix() @ R1
    if not best_cost < cost0:
        return cam, float("nan")
    _, _, sc, t, r = fit(best_R)
    return Camera(project_to_so3(best_R), sc, t), r


def estimate_cameras(
    collection: Collection, settings: CameraSettings = CameraSettings(), *, seed: int = 0
) -> dict[str, Camera | None]:
    """{id: Camera or None} for every instance and its mirror ``"<id>~m"``; see :func:`fit_class_cameras`."""
    return fit_class_cameras(collection, settings, seed=seed).cameras


# ----------------------------------------------------------------------------------------------
# evaluation


def _global_rotation(Rt: np.ndarray, Re: np.ndarray, iters: int = 20) -> np.ndarray:
    """Object-frame rotation G with ``Re_i ~ Rt_i G``: chordal L2 start, then IRLS towards the
    geodesic L1 (median-like) fit with weights 1 / max(angle_i, 1 deg), so gross failures (flips)
    do not drag the alignment."""
    G = project_to_so3(np.einsum("fji,fjk->ik", Rt, Re))
    for _ in range(iters):
        err = np.deg2rad(rotation_angle_deg(np.einsum("fij,jk,flk->fil", Rt, G, Re)))
        wt = 1.0 / np.maximum(err, np.deg2rad(1.0))
        Gn = project_to_so3(np.einsum("f,fji,fjk->ik", wt, Rt, Re))
        if np.abs(Gn - G).max() < 1e-12:
            break
        G = Gn
    return G


def camera_errors(collection: Collection, cameras: dict[str, Camera | None], *, include_mirrors: bool = False) -> dict[str, Any]:
    """Rotation errors of estimated cameras against the truth, after the best global rotation.

    The estimated class frame is arbitrary, so the errors are taken after the single object-frame
    rotation ``G`` that best maps the true frames onto the estimated ones (``R_est ~ R_true G``),
    fitted robustly (see :func:`_global_rotation`). The error of an instance is the angle of
    ``R_est G^T R_true^T`` in degrees. A *front/back flip* is an instance whose aligned estimated
    azimuth differs from the true one by more than 90 degrees (the camera put on the wrong side).

    Parameters
    ----------
    collection : instances with truth.
    cameras : {id: Camera or None}; instances missing from it or with None count as ``missing``.
    include_mirrors : also score the mirrored copies ("<id>~m") against their mirrored truth.

    Returns
    -------
    dict with ``instances`` (scored), ``missing``, ``median_rotation_error_deg``,
    ``p90_rotation_error_deg``, ``mean_rotation_error_deg``, ``flip_share`` (front/back flips),
    ``share_over_30_deg``, ``global_rotation`` (3 x 3 list) and ``errors_deg`` {id: error}.

    Raises
    ------
    VvnError if no instance has both truth and a camera.
    """
    pairs = []
    missing = 0
    for inst in collection.instances:
        if inst.truth is None:
            continue
        todo = [inst]
        if include_mirrors:
            todo.append(collection.mirrored(inst))
        for it in todo:
            cam = cameras.get(it.id)
            if cam is None:
                missing += 1
                continue
            pairs.append((it.id, it.truth.camera.R, cam.R, it.truth.azimuth))
    if not pairs:
        raise VvnError("camera errors: no instance has both truth and an estimated camera")
    Rt = np.stack([p[1] for p in pairs])
    Re = np.stack([p[2] for p in pairs])
    G = _global_rotation(Rt, Re)
    Ra = Re @ G.T
    err = rotation_angle_deg(np.einsum("fij,fkj->fik", Ra, Rt))
    az_est = np.array([rotation_to_viewpoint(r)[0] for r in Ra])
    az_true = np.array([p[3] for p in pairs])
    daz = np.abs((az_est - az_true + 180.0) % 360.0 - 180.0)
    return {
        "instances": len(pairs),
        "missing": missing,
        "median_rotation_error_deg": float(np.median(err)),
        "p90_rotation_error_deg": float(np.percentile(err, 90)),
        "mean_rotation_error_deg": float(np.mean(err)),
        "flip_share": float(np.mean(daz > 90.0)),
        "share_over_30_deg": float(np.mean(err > 30.0)),
        "global_rotation": G.tolist(),
        "errors_deg": {p[0]: float(e) for p, e in zip(pairs, err)},
    }


def run_cameras(path: str | Path, settings: CameraSettings = CameraSettings(), *, seed: int = 0) -> dict[str, Any]:
    """The ``vvn cameras`` stage: estimate cameras of the collection at ``path`` and store them.

    Cameras of the collection's instances are written to its manifest
    (:func:`vvn.collection.update_cameras`); mirrored cameras are derivable
    (``Collection.mirrored``) and not stored. Returns a summary: ``instances``, ``with_camera``,
    ``hidden_keypoints`` (whether step 7 ran, and how many cameras it moved) and,
    when every instance has truth, the errors of :func:`camera_errors` (without the per-instance list),
    else ``checks``: the truth-free checks of :func:`vvn.evaluate.camera_checks.camera_checks`.
    """
    col = load_collection(path)
    fit = fit_class_cameras(col, settings, seed=seed)
    own = {i.id: fit.cameras[i.id] for i in col.instances}
    update_cameras(path, own)
    out: dict[str, Any] = {
        "instances": len(col),
        "with_camera": int(sum(c is not None for c in own.values())),
        "hidden_keypoints": {"on": hidden_keypoints_on(settings, col.meta), "moved": len(fit.hidden_moved)},
    }
    if not col.has_truth:  # real photos: what can be checked without truth
        from .evaluate.camera_checks import camera_checks

        out["checks"] = camera_checks(col, fit)
    if col.has_truth:
        errs = camera_errors(col, own)
        errs.pop("errors_deg")
        errs.pop("global_rotation")
        out.update({k: v for k, v in errs.items() if k != "instances"})
        out["instances"] = len(col)
        out["scored"] = errs["instances"]
    return out
