"""The test camera refitted with the learned depth at its keypoints (beyond the paper; issue 13, session 16).

A scaled-orthographic camera fitted to 2D keypoints (:mod:`vvn.cameras`) trades the object's
proportions against its rotation: near a side view a longer car seen more obliquely explains the
keypoints as well, so the keypoint camera errs mostly in azimuth (docs/fidelity.md sections 2i, 2o:
the demo's car001 9.4 degrees). The depth differences between keypoints break the trade: two
keypoints ``L`` apart along the object, seen at azimuth ``az``, are ``s L cos(az)`` apart in the image
and ``s L sin(az)`` apart in depth. The learned depth (:mod:`vvn.reconstruct.learned_depth`) gives
those depths from the image and mask alone.

:func:`refit_camera` refits the camera ``x = s R[:2] diag(a) X + t`` of the network's mean keypoint
shape ``X`` (Z, 3) (:attr:`vvn.network.depth_prior.DepthPrior.shape`, the class frame of the
network's cameras) to the target's visible keypoints ``x_k`` AND their learned depths ``d_k``, by
least squares from the keypoint camera::

    sum_k ||s R[:2] diag(a) X_k + t - x_k||^2 / sigma^2
      + w sum_k (s (R diag(a) X_k)_z + c - d_k)^2 / sigma_d^2 + ||log a||^2 / aspect_sd^2

over the rotation, scale, translation, the axis scales ``a`` (the cameras' proportion prior,
``aspect_sd`` 0.3) and a depth offset ``c`` (the learned depth has no origin). ``sigma`` is the
keypoint camera's own RMS residual (at least 0.5% of the mask box's diagonal), ``sigma_d`` the net's
RMS error on the network's own images (:func:`vvn.reconstruct.learned_depth.network_depth_error`,
training models' truth), ``d_k`` the median of the learned depth over the mask pixels near the
keypoint, and ``w`` = :data:`DEPTH_CAMERA_WEIGHT`.

:func:`refine_target_camera` applies it where the reconstruction's automatic learned depth is on
(``ReconstructionSettings.learned_depth = "auto"`` and its gate: the net correlates at least 0.9
with the truth of the network's images) and the target has at least :data:`MIN_KEYPOINTS` visible
keypoints with a known 3D position; elsewhere (CAD networks, photographs, no keypoints) there is no
refit. The target is then docked with the refitted camera and the reconstruction reflects the
visible side about its symmetry plane to make the hidden side
(``ReconstructionSettings.depth_camera = "auto"``, ``learned_depth_mirror = "auto"``); with
``depth_camera = "plane"`` it is docked with its keypoint camera and only the reflection uses the
refit. Chosen on the two procedural tuning cars (docs/fidelity.md section 2p): the yaw error of the
test cameras falls from 3.9 to 0.9 and from 4.4 to 1.7 degrees (mean absolute), within 0.3 degrees
for any weight from 0.03 to 0.5, and Chamfer by 10% and 3.5%. Truth enters only through the net's
error on the network's (training) images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..cameras import CameraSettings
from ..collection import Camera
from ..errors import VvnError
from ..geometry.rotations import rotation_angle_deg

__all__ = ["DEPTH_CAMERA_WEIGHT", "MIN_KEYPOINTS", "DEPTH_CAMERA", "CameraRefit", "check_depth_camera",
           "keypoint_depths", "refit_camera", "refine_target_camera"]

#: ``w``, the depth term's weight against the keypoints' (chosen on the procedural tuning cars)
DEPTH_CAMERA_WEIGHT = 0.25
#: visible keypoints (with a known 3D position) a refit needs
MIN_KEYPOINTS = 3
#: ``ReconstructionSettings.depth_camera`` choices: "auto" (refit where the automatic learned depth
#: is on and keypoints are given, and dock with the refit), "plane" (the same refit, but docked with
#: the keypoint camera: the refit places the hidden side's symmetry plane only) or "off" (no refit:
#: the default before session 16)
DEPTH_CAMERA = ("auto", "plane", "off")
#: the keypoint cameras' proportion prior (:attr:`vvn.cameras.CameraSettings.aspect_sd`, 0.3)
ASPECT_SD = CameraSettings.aspect_sd
#: radius, in mask-box heights, of the mask pixels whose learned depth a keypoint takes (median)
KEYPOINT_RADIUS = 0.03


def check_depth_camera(mode: str) -> None:
    """VvnError unless ``mode`` is one of :data:`DEPTH_CAMERA` (the settings that take it call this)."""
    if mode not in DEPTH_CAMERA:
        raise VvnError(f"depth_camera setting must be one of {', '.join(DEPTH_CAMERA)}, got {mode!r}")


@dataclass(frozen=True)
class CameraRefit:
    """What :func:`refine_target_camera` did.

    Attributes
    ----------
    camera : the refitted camera (the given one when not refitted).
    turned_deg : the rotation angle between the given camera and ``camera`` (0 when not refitted).
    keypoints : visible keypoints used.
    why_off : why it was not refitted ("" when it was).
    docks : whether the target is docked with ``camera`` (``depth_camera="auto"`` and refitted), or with
        the given camera (then ``camera`` places only the hidden side's symmetry plane).
    """

    camera: Camera
    turned_deg: float = 0.0
    keypoints: int = 0
    why_off: str = ""
    docks: bool = False

    def docking_rotation(self, given: Camera) -> np.ndarray:
        """(3, 3) the rotation to dock the target with: ``camera``'s when it docks, else ``given``'s."""
        return np.asarray((self.camera if self.docks else given).R, np.float64)

    def to_json(self) -> dict:
        return {"turned_deg": float(self.turned_deg), "keypoints": int(self.keypoints), "why_off": self.why_off,
                "docks": bool(self.docks)}


def keypoint_depths(depth_map_at, mask: np.ndarray, keypoints: np.ndarray, radius: float = KEYPOINT_RADIUS) -> np.ndarray:
    """(K,) the learned depth at each keypoint (K, 2) (original pixels): the median over the mask
    pixels within ``radius`` mask-box heights of it (the nearest mask pixel when none is);
    ``depth_map_at`` maps (N, 2) pixels to (N,) depths."""
    m = np.asarray(mask, bool)
    ys, xs = np.nonzero(m)
    if not len(xs):
        raise VvnError("the target's mask is empty")
    r = max(radius * float(ys.max() - ys.min() + 1), 1.0)
    pix = np.stack([xs, ys], 1).astype(np.float64)
    kp = np.asarray(keypoints, np.float64).reshape(-1, 2)
    groups, flat = [], []
    for p in kp:
        d2 = ((pix - p) ** 2).sum(1)
        near = np.nonzero(d2 <= r * r)[0]
        if not len(near):
            near = np.array([int(np.argmin(d2))])
        near = near[:: max(1, len(near) // 64)]  # every k-th: 64 to 127 samples each when there are more
        groups.append(len(near))
        flat.append(pix[near])
    z = np.asarray(depth_map_at(np.concatenate(flat)), np.float64)
    out, k = np.empty(len(kp)), 0
    for i, n in enumerate(groups):
        out[i] = float(np.median(z[k:k + n]))
        k += n
    return out


def refit_camera(camera: Camera, shape: np.ndarray, keypoints: np.ndarray, depths: np.ndarray, sigma_d: float,
                 *, weight: float = DEPTH_CAMERA_WEIGHT, aspect_sd: float = ASPECT_SD,
                 diagonal: float | None = None) -> Camera:
    """The camera refitted to keypoints and their depths (the module docstring's least squares).

    Parameters
    ----------
    camera : the keypoint camera (original pixels), the start.
    shape : (K, 3) the visible keypoints' mean-shape points (class frame).
    keypoints : (K, 2) their pixels; depths : (K,) their learned depths (pixels, any origin).
    sigma_d : the depths' noise (pixels, > 0).
    weight : ``w``; aspect_sd : the proportion prior (> 0).
    diagonal : the mask box's diagonal (pixels): the keypoint noise is at least 0.5% of it.
    """
    X = np.asarray(shape, np.float64).reshape(-1, 3)
    kp = np.asarray(keypoints, np.float64).reshape(-1, 2)
    d = np.asarray(depths, np.float64).reshape(-1)
    if not (len(X) == len(kp) == len(d)) or len(X) < MIN_KEYPOINTS:
        raise VvnError(f"a camera refit needs at least {MIN_KEYPOINTS} keypoints with shape points and depths, "
                       f"got {len(X)}, {len(kp)}, {len(d)}")
    if not (np.isfinite(X).all() and np.isfinite(kp).all() and np.isfinite(d).all()):
        raise VvnError("a camera refit needs finite keypoints, shape points and depths")
    if not (sigma_d > 0 and aspect_sd > 0 and weight >= 0):
        raise VvnError(f"a camera refit needs sigma_d > 0, aspect_sd > 0 and weight >= 0, got {sigma_d}, "
                       f"{aspect_sd}, {weight}")
    R0, s0, t0 = np.asarray(camera.R, np.float64), float(camera.s), np.asarray(camera.t, np.float64)
    r0 = s0 * (X @ R0[:2].T) + t0 - kp
    sigma = float(np.sqrt((r0 ** 2).sum(1).mean()))
    if diagonal is not None:
        sigma = max(sigma, 0.005 * float(diagonal))
    sigma = max(sigma, 1e-6 * s0)
    sw = float(np.sqrt(weight))

    def unpack(p):
        return Rotation.from_rotvec(p[:3]).as_matrix() @ R0, s0 * np.exp(p[3]), t0 + p[4:6], np.exp(p[6:9]), p[9]

    def residuals(p):
        R, s, t, a, c = unpack(p)
        Y = (X * a) @ R.T
        return np.concatenate([((s * Y[:, :2] + t - kp) / sigma).ravel(), sw * (s * Y[:, 2] + c - d) / sigma_d,
                               p[6:9] / aspect_sd])

    p0 = np.zeros(10)
    p0[9] = float(np.median(d - s0 * (X @ R0[2])))
    sol = least_squares(residuals, p0, method="trf", x_scale="jac")
    R, s, t, _, _ = unpack(sol.x)
    return Camera(R=R, s=float(s), t=np.asarray(t, np.float64))


def refine_target_camera(net, image: np.ndarray, mask: np.ndarray | None, keypoints: np.ndarray | None,
                         camera: Camera, *, mode: str = "auto", class_name: str | None = None,
                         depth_prior=None) -> CameraRefit:
    """The target camera refitted with the learned depth at its keypoints (``mode`` "auto" or "plane"),
    or kept ("off").

    Parameters
    ----------
    net : the stored network (its automatic learned depth, :func:`vvn.reconstruct.learned_depth.auto_depth_net`,
        and its depth prior's mean keypoint shape).
    image, mask : the target image (H, W, 3) and mask (H, W).
    keypoints : (Z, 2) the target's keypoints in the network's class order (NaN where not visible),
        original pixels; None: kept.
    camera : the keypoint camera.
    mode : :data:`DEPTH_CAMERA` ("auto" and "plane" refit alike; they differ in what docks the target:
        :attr:`CameraRefit.docks`).
    depth_prior : the network's :class:`vvn.network.depth_prior.DepthPrior`, or a function returning it
        (called only when the camera is refitted); made from ``net`` when None.
    """
    check_depth_camera(mode)
    if mode == "off":
        return CameraRefit(camera, why_off="off")
    if keypoints is None or mask is None:
        return CameraRefit(camera, why_off="no keypoints" if keypoints is None else "no mask")
    from .learned_depth import auto_depth_net, predict_depth

    auto = auto_depth_net(net, class_name)
    if auto.net is None:
        return CameraRefit(camera, why_off=f"no learned depth: {auto.why_off}")
    if depth_prior is None:
        from ..network.depth_prior import network_depth_prior

        depth_prior = network_depth_prior(net)
    elif callable(depth_prior):
        depth_prior = depth_prior()
    shape = np.asarray(depth_prior.shape, np.float64)
    kp = np.asarray(keypoints, np.float64)
    if kp.shape != shape.shape[:1] + (2,):
        raise VvnError(f"the target's keypoints {kp.shape} do not match the network's {len(shape)} keypoints")
    vis = np.isfinite(kp).all(1) & np.isfinite(shape).all(1)
    if vis.sum() < MIN_KEYPOINTS:
        return CameraRefit(camera, keypoints=int(vis.sum()), why_off=f"fewer than {MIN_KEYPOINTS} visible keypoints")
    m = np.asarray(mask, bool)
    d = keypoint_depths(lambda p: predict_depth(auto.net, image, m, p), m, kp[vis])
    ys, xs = np.nonzero(m)
    height = float(ys.max() - ys.min() + 1)
    diagonal = float(np.hypot(xs.max() - xs.min() + 1, height))
    cam = refit_camera(camera, shape[vis], kp[vis], d, float(np.sqrt(auto.mse)) * height, diagonal=diagonal)
    turned = float(rotation_angle_deg(np.asarray(camera.R).T @ cam.R))
    return CameraRefit(cam, turned, int(vis.sum()), docks=mode == "auto")
