"""A warp prior that carries depth: grid points lifted to 3D through the keypoints (beyond the paper).

The paper's matching cost (eq. 1) pulls a match towards ``g_ij(x_u)``, a thin-plate spline on the
keypoints the two images share. A 2D warp has no depth: between views far apart in viewpoint it
predicts where a point would be if the object were flat, and the network's edges follow that
prediction wherever the descriptors cannot beat it by a wide margin (docs/fidelity.md). This module
gives the edges a prior that knows the class's 3D keypoint shape and the estimated cameras:

1. **Keypoint shape.** The class's mean 3D keypoint shape ``X`` (Z, 3) is triangulated by linear
   least squares from every network object's annotated keypoints and its *estimated* camera
   (``vvn cameras``, scaled orthographic, object frame = class frame): keypoint z minimises
   ``sum_j ||s_j R_j[:2] X_z + t_j - x_jz||^2`` over the objects that see it. Mirrored objects are
   views of the same (symmetric) shape with their names swapped, so they take part as they are.
2. **Object proportions.** Each object's shape is ``diag(a_j) X`` with axis scales ``a_j`` (3,)
   fitted to its own keypoints by ridge least squares (noise ``noise_px``, prior standard deviation
   ``aspect_sd`` on ``a - 1``), as ``vvn cameras`` models proportions: the axis along the line of
   sight is not seen and stays at the mean.
3. **Lifting.** A grid point ``u`` of object i gets a depth from the depths of i's *visible*
   keypoints (their positions in the image, the depths of ``diag(a_i) X`` in camera i): a
   thin-plate spline of depth over the image plane, clamped to the depth range of the whole
   keypoint shape (1 or 2 visible keypoints: their mean depth; none: the shape's centre). Back
   through camera i this gives ``P_u`` (3,) in i's object frame.
4. **Transfer.** ``g3_ij(u)`` projects ``diag(a_j / a_i) P_u`` with camera j. Then, as the paper's
   warp, the prior is made exact at the keypoints both images see: a thin-plate spline
   ``c_ij`` maps ``g3_ij(L_i)`` onto ``L_j`` on those keypoints (when at least three usable ones are
   shared, see :func:`vvn.geometry.warps.usable_control_points`; else ``c_ij`` is the identity) and
   ``g_ij = c_ij o g3_ij``.

Everything it uses is the collection's annotation (keypoints) and the cameras estimated from it,
the same inputs the paper's TPS prior and pose links use; no truth, and nothing of a test image
(docking keeps the box prior). Frames: points are in each object's resized feature frame
(``resized = (original - offset) * scale``); a camera ``x = s R[:2] X + t`` in original pixels is
``s * scale`` and ``(t - offset) * scale`` there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.interpolate import RBFInterpolator

from ..errors import VvnError
from ..geometry.warps import COLLINEAR_TOL, DUPLICATE_TOL, ThinPlateSplineWarp, usable_control_points
from .model import NetworkObject

__all__ = [
    "DepthPriorSettings",
    "DepthPrior",
    "PRIORS",
    "resized_camera",
    "triangulate_keypoint_shape",
    "fit_aspect",
    "lift_points",
    "build_depth_prior",
]

#: The warp priors of the network build: the paper's 2D keypoint TPS, or this module's.
PRIORS = ("tps", "depth")


@dataclass(frozen=True)
class DepthPriorSettings:
    """Settings of the keypoint-depth prior.

    Attributes
    ----------
    noise_px : keypoint noise (resized px) of the proportion fit.
    aspect_sd : prior standard deviation of each axis scale around 1 (0: the mean shape as it is).
    correct : make the prior exact at the shared keypoints (step 4); False (default): ``g3`` alone.
    """

    noise_px: float = 3.0
    aspect_sd: float = 0.15
    correct: bool = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise_px) and self.noise_px > 0):
            raise VvnError(f"noise_px must be > 0, got {self.noise_px!r}")
        if not (np.isfinite(self.aspect_sd) and self.aspect_sd >= 0):
            raise VvnError(f"aspect_sd must be >= 0, got {self.aspect_sd!r}")

    def to_json(self) -> dict:
        return {"noise_px": float(self.noise_px), "aspect_sd": float(self.aspect_sd), "correct": bool(self.correct)}


def resized_camera(obj: NetworkObject) -> tuple[np.ndarray, float, np.ndarray]:
    """``(R (3, 3), s, t (2,))`` of the object's camera in its resized frame."""
    fs = float(obj.feature_scale)
    t = (np.asarray(obj.camera_t, np.float64).reshape(2) - np.asarray(obj.feature_offset, np.float64).reshape(2)) * fs
    return np.asarray(obj.rotation, np.float64), float(obj.camera_scale) * fs, t


def triangulate_keypoint_shape(objects: Sequence[NetworkObject]) -> np.ndarray:
    """(Z, 3) mean keypoint shape by linear least squares over the objects that see each keypoint.

    NaN rows for keypoints seen by no object, or only from views too close to fix their depth (the
    3x3 normal matrix is ill-conditioned).
    """
    Z = np.shape(objects[0].keypoints)[0]
    H = np.zeros((Z, 3, 3))
    g = np.zeros((Z, 3))
    for o in objects:
        R, s, t = resized_camera(o)
        A = s * R[:2]  # (2, 3)
        kp = np.asarray(o.keypoints, np.float64)
        vis = np.isfinite(kp).all(1)
        H[vis] += A.T @ A
        g[vis] += (kp[vis] - t) @ A
    X = np.full((Z, 3), np.nan)
    for z in range(Z):
        ev = np.linalg.eigvalsh(H[z])
        if ev[-1] > 0 and ev[0] > 1e-6 * ev[-1]:
            X[z] = np.linalg.solve(H[z], g[z])
    return X


def fit_aspect(obj: NetworkObject, shape: np.ndarray, settings: DepthPriorSettings = DepthPriorSettings()) -> np.ndarray:
    """(3,) axis scales ``a`` of the object's shape ``diag(a) X``: ridge least squares on its keypoints."""
    R, s, t = resized_camera(obj)
    kp = np.asarray(obj.keypoints, np.float64)
    ok = np.isfinite(kp).all(1) & np.isfinite(shape).all(1)
    if settings.aspect_sd == 0 or not ok.any():
        return np.ones(3)
    # x_z - t = s R[:2] diag(X_z) a  ->  rows (2 per keypoint) of the linear system in a
    A = (s * R[:2])[None, :, :] * shape[ok][:, None, :]  # (K, 2, 3)
    A = A.reshape(-1, 3) / settings.noise_px
    b = (kp[ok] - t).reshape(-1) / settings.noise_px
    lam = 1.0 / settings.aspect_sd ** 2
    a = np.linalg.solve(A.T @ A + lam * np.eye(3), A.T @ b + lam * np.ones(3))
    return np.clip(a, 0.5, 2.0)


def lift_points(obj: NetworkObject, shape3: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(K, 3) object-frame points seen at ``points`` (K, 2, resized frame) of ``obj``.

    Parameters
    ----------
    obj : the network object (keypoints and camera).
    shape3 : (Z, 3) the object's own keypoint shape ``diag(a) X`` (NaN rows where unknown).
    points : (K, 2) image points.

    The depth is the thin-plate spline of the visible keypoints' depths over the image plane,
    clamped to the depth range of the whole shape (see the module docstring).
    """
    R, s, t = resized_camera(obj)
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    known = np.isfinite(shape3).all(1)
    if not known.any():
        raise VvnError(f"object {obj.object_id}: no 3D keypoint is known (no keypoint seen by two views)")
    depth_all = shape3[known] @ R[2]  # (Zk,) object units, larger is farther
    kp = np.asarray(obj.keypoints, np.float64)
    vis = np.isfinite(kp).all(1) & known
    zc = float(np.mean(shape3[known], axis=0) @ R[2])
    if vis.sum() >= 3:
        src, z = kp[vis], shape3[vis] @ R[2]
        mean = src.mean(0)
        scale = float(np.sqrt(((src - mean) ** 2).sum(1).mean())) or 1.0
        try:
            depth = RBFInterpolator((src - mean) / scale, z, kernel="thin_plate_spline", smoothing=0.0)((pts - mean) / scale)
        except np.linalg.LinAlgError:  # collinear visible keypoints: their depths' least-squares line/mean
            depth = np.full(len(pts), float(z.mean()))
    elif vis.any():
        depth = np.full(len(pts), float((shape3[vis] @ R[2]).mean()))
    else:
        depth = np.full(len(pts), zc)
    depth = np.clip(depth, depth_all.min(), depth_all.max())
    cam = np.concatenate([(pts - t) / s, depth[:, None]], axis=1)  # camera frame, object units
    return cam @ R  # R^T applied to each row


@dataclass(frozen=True, eq=False)
class DepthPrior:
    """The keypoint-depth warp prior of one set of network objects.

    Attributes
    ----------
    objects : the N network objects.
    shape : (Z, 3) mean keypoint shape; aspects : (N, 3) axis scales of each object.
    lifted : per object, (M_j, 3) its grid points lifted to its object frame.
    settings : the settings it was made with.
    """

    objects: tuple[NetworkObject, ...]
    shape: np.ndarray
    aspects: np.ndarray
    lifted: tuple[np.ndarray, ...]
    settings: DepthPriorSettings
    duplicate_tol: float = DUPLICATE_TOL
    collinear_tol: float = COLLINEAR_TOL

    def _transfer(self, i: int, j: int, P: np.ndarray) -> np.ndarray:
        R, s, t = resized_camera(self.objects[j])
        Q = P * (self.aspects[j] / self.aspects[i])
        return s * Q @ R[:2].T + t

    def predict(self, i: int, j: int, points: np.ndarray | None = None) -> tuple[np.ndarray, str]:
        """``(g_ij(x) (K, 2), kind)`` for i's grid points (``points`` None) or given points of i.

        ``kind`` is ``"depth_tps"`` when the keypoint correction was fitted, ``"depth"`` otherwise.
        """
        oi, oj = self.objects[i], self.objects[j]
        own = self.shape * self.aspects[i]
        P = self.lifted[i] if points is None else lift_points(oi, own, points)
        g = self._transfer(i, j, P)
        if not self.settings.correct:
            return g, "depth"
        kpi = np.asarray(oi.keypoints, np.float64)
        kpj = np.asarray(oj.keypoints, np.float64)
        both = np.isfinite(kpi).all(1) & np.isfinite(kpj).all(1)
        if both.sum() < 3:
            return g, "depth"
        gk = np.full_like(kpi, np.nan)
        gk[both] = self._transfer(i, j, lift_points(oi, own, kpi[both]))
        idx = usable_control_points(gk, kpj, duplicate_tol=self.duplicate_tol, collinear_tol=self.collinear_tol)
        if idx is None:
            return g, "depth"
        return ThinPlateSplineWarp(gk[idx], kpj[idx])(g), "depth_tps"


def build_depth_prior(
    objects: Sequence[NetworkObject],
    settings: DepthPriorSettings = DepthPriorSettings(),
    *,
    duplicate_tol: float = DUPLICATE_TOL,
    collinear_tol: float = COLLINEAR_TOL,
) -> DepthPrior:
    """The keypoint-depth prior of the network objects (steps 1-3 of the module docstring)."""
    objects = tuple(objects)
    if len(objects) < 2:
        raise VvnError(f"the depth prior needs at least 2 network objects, got {len(objects)}")
    shape = triangulate_keypoint_shape(objects)
    if np.isfinite(shape).all(1).sum() < 3:
        raise VvnError("the depth prior needs at least 3 keypoints seen from two different views; "
                       "use the paper's prior (--prior tps)")
    aspects = np.stack([fit_aspect(o, shape, settings) for o in objects])
    lifted = tuple(lift_points(o, shape * a, np.asarray(o.positions, np.float64)) for o, a in zip(objects, aspects))
    return DepthPrior(objects, shape, aspects, lifted, settings, duplicate_tol, collinear_tol)
