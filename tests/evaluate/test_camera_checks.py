from __future__ import annotations

from dataclasses import replace

import numpy as np

from vvn.cameras import fit_class_cameras
from vvn.collection import Camera, Collection, Instance
from vvn.evaluate.camera_checks import azimuth_order, camera_checks
from vvn.geometry.rotations import viewpoint_to_rotation

NAMES = ["left_a", "right_a", "left_b", "right_b", "left_c", "right_c", "nose", "tail"]
PAIRS = [("left_a", "right_a"), ("left_b", "right_b"), ("left_c", "right_c")]
LEFT = np.array([[-0.30, -0.35, -0.10], [-0.25, 0.30, -0.12], [-0.15, 0.0, 0.20]])
SHAPE = np.vstack([np.column_stack([LEFT[k] * s for s in ([1, 1, 1], [-1, 1, 1])]).T for k in range(3)]
                  + [[[0.0, -0.5, 0.0], [0.0, 0.5, 0.25]]])


def _collection(n=40, seed=0) -> Collection:
    rng = np.random.default_rng(seed)
    insts = []
    for i in range(n):
        R = viewpoint_to_rotation(rng.uniform(0, 360), rng.uniform(5, 25), rng.normal(0, 2))
        cam = Camera(R, 100.0, np.array([60.0, 50.0]))
        kp = cam.project(SHAPE) + rng.normal(0, 0.3, (len(NAMES), 2))
        depth = cam.depth(SHAPE)
        kp[np.argsort(-depth)[:2]] = np.nan  # the two farthest keypoints are hidden
        mask = np.zeros((100, 120), bool)
        mask[5:95, 5:115] = True
        insts.append(Instance(f"i{i}", np.zeros((100, 120, 3), np.uint8), mask, kp, f"i{i}"))
    return Collection("thing", NAMES, PAIRS, insts)


def test_checks_pass_on_good_cameras_and_catch_flipped_ones():
    col = _collection()
    fit = fit_class_cameras(col)
    c = camera_checks(col, fit)
    assert c["reprojection"]["median_px150"] < 2.0
    assert c["mirror_pairs"]["flip_rate"] == 0.0 and c["mirror_pairs"]["pairs_checked"] > 40
    assert c["visibility"]["inverted_share"] == 0.0
    assert sum(c["azimuth_sectors"]) == len(col) and min(c["azimuth_sectors"]) >= 1
    # cameras turned to the other side of the object: pairs swap and hidden points come in front
    turn = viewpoint_to_rotation(180.0, 0.0, 0.0) @ viewpoint_to_rotation(0.0, 0.0, 0.0).T
    bad = replace(fit, cameras={k: (Camera(turn @ v.R, v.s, v.t) if v is not None else None)
                                for k, v in fit.cameras.items()})
    cb = camera_checks(col, bad)
    assert cb["mirror_pairs"]["flip_rate"] > 0.9
    assert cb["visibility"]["inverted_share"] > 0.9


def test_azimuth_order_sorted():
    col = _collection(6)
    fit = fit_class_cameras(col)
    col = replace(col, instances=[replace(i, camera=fit.cameras[i.id]) for i in col.instances])
    az = [a for _, a in azimuth_order(col)]
    assert az == sorted(az) and len(az) == 6 and all(0 <= a < 360 for a in az)


def test_untwist_reflects_pairs_on_the_wrong_side():
    from vvn.cameras import CameraSettings, _frames, _untwist

    col = _collection()
    fr = _frames(col, CameraSettings())
    X = SHAPE.copy()
    assert _untwist(X, fr) is None
    X[[2, 3], 0] *= -1  # the b pair twisted: its left member at x > 0
    U = _untwist(X, fr)
    assert np.allclose(U, SHAPE)
