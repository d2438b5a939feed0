from __future__ import annotations

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.geometry.rotations import rotation_angle_deg, viewpoint_to_rotation
from vvn.pose import N_BINS, PoseClassifier, azimuth_bin, pose_descriptor, topk_accuracy


def test_azimuth_bins():
    assert azimuth_bin(viewpoint_to_rotation(0, 10, 0)) == 0
    assert azimuth_bin(viewpoint_to_rotation(7.4, 10, 0)) == 0
    assert azimuth_bin(viewpoint_to_rotation(7.6, 10, 0)) == 1
    assert azimuth_bin(viewpoint_to_rotation(355, 10, 0)) == 0
    assert azimuth_bin(viewpoint_to_rotation(180, 0, 0)) == 12
    assert N_BINS == 24


def test_pose_descriptor_shape_and_cells():
    pos = np.array([[0.0, 0.0], [30.0, 0.0], [0.0, 20.0], [30.0, 20.0]])
    desc = np.eye(4, dtype=np.float32)
    d = pose_descriptor(pos, desc, (150, 200))
    assert d.shape == (3 * 4 * 5 + 1,)
    assert np.isclose(d[-1], np.log(30 / 20))
    with pytest.raises(VvnError):
        pose_descriptor(np.zeros((0, 2)), np.zeros((0, 4)), (150, 200))


def test_classifier_learns_a_separable_pose_signal():
    rng = np.random.default_rng(0)
    az = rng.uniform(0, 360, 400)
    R = np.stack([viewpoint_to_rotation(a, rng.uniform(-5, 30), 0) for a in az])
    X = np.c_[np.cos(np.deg2rad(az)), np.sin(np.deg2rad(az))] * 10 + rng.normal(0, 0.3, (400, 2))
    X = np.c_[X, rng.normal(size=(400, 3))]
    clf = PoseClassifier.fit(X[:300], R[:300])
    top, rots = clf.predict_topk(X[300:], k=4)
    acc = topk_accuracy(top, np.array([azimuth_bin(r) for r in R[300:]]))
    assert acc["top1"] > 0.6 and acc["top4"] > 0.95 and acc["top1"] <= acc["top2"] <= acc["top4"]
    # representative rotations are close to the true ones for correct top-1 predictions
    err = rotation_angle_deg(np.einsum("nij,nkj->nik", rots[:, 0], R[300:]))
    assert np.median(err) < 20
    assert np.allclose(clf.predict_proba(X[:5]).sum(1), 1)


def test_classifier_needs_two_bins():
    R = np.stack([viewpoint_to_rotation(0, 0, 0)] * 5)
    with pytest.raises(VvnError, match="one bin"):
        PoseClassifier.fit(np.random.default_rng(0).normal(size=(5, 3)), R)


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    az = rng.uniform(0, 360, 60)
    R = np.stack([viewpoint_to_rotation(a, 10, 0) for a in az])
    X = np.c_[np.cos(np.deg2rad(az)), np.sin(np.deg2rad(az))] + 0.05 * rng.normal(size=(60, 2))
    clf = PoseClassifier.fit(X, R, Cs=(10.0,))
    clf.save(tmp_path / "pose.npz")
    back = PoseClassifier.load(tmp_path / "pose.npz")
    Xt = rng.normal(size=(5, 2))
    assert np.allclose(back.predict_proba(Xt), clf.predict_proba(Xt), atol=1e-9)
    assert np.array_equal(back.predict_topk(Xt, 4)[0], clf.predict_topk(Xt, 4)[0])
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(VvnError, match="bad.npz: unreadable pose classifier"):
        PoseClassifier.load(tmp_path / "bad.npz")
    with pytest.raises(VvnError, match="missing"):
        PoseClassifier.load(tmp_path / "none.npz")
