"""The test camera refitted with the learned depth at its keypoints (vvn.reconstruct.target_camera)."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from vvn.collection import Camera
from vvn.errors import VvnError
from vvn.geometry.rotations import rotation_angle_deg, rotation_z, viewpoint_to_rotation
from vvn.reconstruct import ReconstructionSettings
from vvn.reconstruct.target_camera import (DEPTH_CAMERA, MIN_KEYPOINTS, CameraRefit, keypoint_depths, refit_camera,
                                           refine_target_camera)

# a car-like mean keypoint shape (x across, y along, z up): wheels, roof corners, lights
SHAPE = np.array([[sx * 0.8, sy * 2.0, 0.3] for sx in (-1, 1) for sy in (-1, 1)]
                 + [[sx * 0.7, sy * 1.0, 1.2] for sx in (-1, 1) for sy in (-1, 1)]
                 + [[sx * 0.9, sy * 2.2, 0.8] for sx in (-1, 1) for sy in (-1, 1)], float)


def _view(az: float, a_true=(1.0, 1.25, 0.95), noise: float = 0.3, seed: int = 0):
    """Keypoints and depths of the six nearest keypoints of a car 25% longer than the mean, seen at
    azimuth ``az`` (the near side only: the keypoint camera's length / azimuth trade)."""
    rng = np.random.default_rng(seed)
    R = viewpoint_to_rotation(az, 10.0, 0.0)
    s, t = 40.0, np.array([200.0, 150.0])
    Y = (SHAPE * np.asarray(a_true)) @ R.T
    kp = s * Y[:, :2] + t + rng.normal(0, noise, (len(SHAPE), 2))
    d = s * Y[:, 2] + 17.0 + rng.normal(0, noise, len(SHAPE))  # the learned depth has any origin
    vis = np.argsort(Y[:, 2])[:6]
    return R, s, t, SHAPE[vis], kp[vis], d[vis]


def _keypoint_camera(R, s, t, X, kp, d):
    """What a keypoint-only fit makes of it: the 2D fit (weight 0) from a start 12 degrees off."""
    cam = Camera(R=R @ rotation_z(np.deg2rad(12.0)), s=s, t=t)
    for _ in range(2):
        cam = refit_camera(cam, X, kp, d, 1.0, weight=0.0, diagonal=300.0)
    return cam


def _yaw(R_from: np.ndarray, R_to: np.ndarray) -> float:
    """Degrees about the object's up axis from ``R_from`` to ``R_to``."""
    D = R_from.T @ R_to
    return float(np.rad2deg(np.arctan2(D[1, 0], D[0, 0])))


def test_the_depths_at_the_keypoints_break_the_length_azimuth_trade():
    """From the keypoint-only fit of a car longer than the mean (its near side seen), which errs in
    azimuth, the depths at the keypoints recover the azimuth (within half a degree on every view)
    and halve the whole rotation error on average."""
    before, after = [], []
    for k, az in enumerate((50.0, 105.0, 120.0, 250.0, 290.0)):
        R, s, t, X, kp, d = _view(az, seed=k)
        cam0 = _keypoint_camera(R, s, t, X, kp, d)
        cam = refit_camera(cam0, X, kp, d, 1.0, diagonal=300.0)
        np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-9)
        before.append((float(rotation_angle_deg(cam0.R.T @ R)), _yaw(cam0.R, R)))
        after.append((float(rotation_angle_deg(cam.R.T @ R)), _yaw(cam.R, R)))
    B, A = np.abs(before), np.abs(after)
    assert (B[:, 1] > 1.5).all(), before  # the keypoint camera is off in azimuth: the case the refit is for
    assert (A[:, 1] < 0.5).all(), after
    assert A[:, 0].mean() < 0.6 * B[:, 0].mean(), (before, after)
    # the refit converges: started from its own result it stays there
    R, s, t, X, kp, d = _view(105.0, seed=1)
    cam = refit_camera(_keypoint_camera(R, s, t, X, kp, d), X, kp, d, 1.0, diagonal=300.0)
    assert rotation_angle_deg(refit_camera(cam, X, kp, d, 1.0, diagonal=300.0).R.T @ cam.R) < 0.1


def test_refit_checks_its_input():
    R, s, t, X, kp, d = _view(60.0)
    cam = Camera(R=R, s=s, t=t)
    with pytest.raises(VvnError, match="at least"):
        refit_camera(cam, X[:2], kp[:2], d[:2], 1.0)
    with pytest.raises(VvnError, match="finite"):
        refit_camera(cam, X, kp, np.where(np.arange(len(d)) == 0, np.nan, d), 1.0)
    with pytest.raises(VvnError, match="sigma_d"):
        refit_camera(cam, X, kp, d, 0.0)


def test_keypoint_depths_take_the_median_of_the_mask_pixels_nearby():
    mask = np.zeros((100, 100), bool)
    mask[20:80, 10:90] = True
    ramp = lambda p: p[:, 0] * 2.0  # noqa: E731  depth 2x along x
    z = keypoint_depths(ramp, mask, np.array([[50.0, 50.0], [5.0, 50.0], [95.0, 10.0]]))
    assert z[0] == pytest.approx(100.0, abs=1.0)  # the median of a ramp about the keypoint
    assert z[1] > 2.0 * 10 - 1e-9  # outside the mask: the mask pixels nearest to it
    assert z[2] == pytest.approx(2.0 * 89, abs=1e-9)  # none within the radius: the nearest mask pixel
    with pytest.raises(VvnError, match="empty"):
        keypoint_depths(ramp, np.zeros((5, 5), bool), np.zeros((1, 2)))


def test_refine_steps_aside_and_says_why():
    cam = Camera(R=np.eye(3), s=1.0, t=np.zeros(2))
    img, mask = np.zeros((10, 10, 3), np.uint8), np.ones((10, 10), bool)
    kp = np.zeros((4, 2))
    assert DEPTH_CAMERA == ("auto", "plane", "off") and ReconstructionSettings().depth_camera == "auto"
    assert refine_target_camera(None, img, mask, kp, cam, mode="off") == CameraRefit(cam, why_off="off")
    assert refine_target_camera(None, img, mask, None, cam).why_off == "no keypoints"
    assert refine_target_camera(None, img, None, kp, cam).why_off == "no mask"
    off = refine_target_camera(NS(path=None, settings={}), img, mask, kp, cam)
    assert off.camera is cam and off.turned_deg == 0 and off.why_off == "no learned depth: not a stored network"
    other = Camera(R=rotation_z(0.3), s=1.0, t=np.zeros(2))
    assert not off.docks and np.array_equal(off.docking_rotation(other), other.R)
    assert np.array_equal(CameraRefit(cam, 17.0, 5, docks=True).docking_rotation(other), cam.R)
    assert CameraRefit(cam, 17.0, 5, docks=True).to_json() == {"turned_deg": 17.0, "keypoints": 5, "why_off": "",
                                                                 "docks": True}
    with pytest.raises(VvnError, match="depth_camera"):
        refine_target_camera(None, img, mask, kp, cam, mode="sometimes")
    with pytest.raises(VvnError, match="depth_camera"):
        ReconstructionSettings(depth_camera="on")
    assert MIN_KEYPOINTS == 3
