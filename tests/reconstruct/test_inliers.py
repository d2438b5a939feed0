"""Synthetic inlier extrapolation: points on the keypoint segments, consistent columns."""

from __future__ import annotations

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.geometry.rotations import random_rotations
from vvn.reconstruct.inliers import inlier_layout, synthetic_inliers


def test_layout_counts_and_fractions():
    lay = inlier_layout(5, per_pair=10)
    assert len(lay) == 5 + 10 * 10  # the keypoints once, then 10 NEW points per pair (paper)
    own = lay.a == lay.b
    assert own.sum() == 5 and np.all(lay.alpha[own] == 1.0)
    # every pair (a < b) has the 10 interior fractions k / 11
    for i in range(5):
        for j in range(i + 1, 5):
            sel = (lay.a == i) & (lay.b == j)
            assert sel.sum() == 10
            assert np.allclose(np.sort(lay.alpha[sel]), np.arange(1, 11) / 11)
            assert ((lay.alpha[sel] > 0) & (lay.alpha[sel] < 1)).all()


def test_inliers_lie_equally_spaced_on_segments():
    rng = np.random.default_rng(0)
    kp = rng.uniform(0, 150, size=(3, 6, 2))
    lay = inlier_layout(6, 10)
    pts = synthetic_inliers(kp, layout=lay)
    assert pts.shape == (3, len(lay), 2)
    for f in range(3):
        for i in range(6):
            for j in range(i + 1, 6):
                sel = np.flatnonzero((lay.a == i) & (lay.b == j))
                seg = np.concatenate([[kp[f, j]], pts[f, sel[np.argsort(lay.alpha[sel])]], [kp[f, i]]])
                steps = np.diff(seg, axis=0)
                # 10 new points between the two keypoints: 11 equal steps along the same direction
                assert np.allclose(steps, steps[0], atol=1e-9)
                assert np.allclose(steps.sum(0), kp[f, i] - kp[f, j])
        # a keypoint's own column is the keypoint itself
        assert np.allclose(pts[f, :6], kp[f])


def test_missing_keypoint_makes_its_columns_missing():
    kp = np.random.default_rng(1).uniform(0, 100, size=(2, 4, 2))
    kp[0, 2] = np.nan
    lay = inlier_layout(4, 10)
    pts = synthetic_inliers(kp, layout=lay)
    touches = (lay.a == 2) | (lay.b == 2)
    assert np.isnan(pts[0, touches]).all()
    assert np.isfinite(pts[0, ~touches]).all()
    assert np.isfinite(pts[1]).all()


def test_same_column_is_the_same_3d_point_in_every_image():
    """Under scaled orthography a column's positions are the projections of one 3D point."""
    rng = np.random.default_rng(2)
    K = rng.normal(size=(7, 3))
    R = random_rotations(5, seed=3)
    s = rng.uniform(50, 90, size=5)
    t = rng.uniform(0, 100, size=(5, 2))
    kp = np.stack([s[f] * K @ R[f, :2].T + t[f] for f in range(5)])
    lay = inlier_layout(7, 10)
    pts = synthetic_inliers(kp, layout=lay)
    X = lay.alpha[:, None] * K[lay.a] + (1 - lay.alpha[:, None]) * K[lay.b]
    for f in range(5):
        assert np.allclose(pts[f], s[f] * X @ R[f, :2].T + t[f], atol=1e-9)


def test_bad_input():
    with pytest.raises(VvnError, match="per pair"):
        inlier_layout(4, per_pair=0)
    with pytest.raises(VvnError, match="shape"):
        synthetic_inliers(np.zeros((4, 2)))
