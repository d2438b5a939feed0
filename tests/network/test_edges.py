"""Tests of vvn.network.edges: pose links, matching costs, argmin edges."""

from __future__ import annotations

import numpy as np
import pytest
from net_objects import synthetic_objects

from vvn.geometry.rotations import pairwise_pose_distance, random_rotations
from vvn.network.edges import MIN_COST, build_edges, pair_costs, pose_neighbours
from vvn.network.model import NetworkObject


def test_pose_neighbours_brute_force():
    R = random_rotations(25, 3)
    k = 4
    pairs = pose_neighbours(R, k)
    D = pairwise_pose_distance(R)
    np.fill_diagonal(D, np.inf)
    expect = set()
    for i in range(len(R)):
        for j in np.argsort(D[i], kind="stable")[:k]:
            expect.add((min(i, j), max(i, j)))
    assert set(map(tuple, pairs.tolist())) == expect
    assert np.all(pairs[:, 0] < pairs[:, 1])
    # k larger than N - 1 links everything
    assert len(pose_neighbours(R[:5], 30)) == 10


def test_edges_are_argmins_of_the_exact_cost():
    objs = synthetic_objects(6, seed=1)
    pairs = np.array([[0, 1], [2, 5], [3, 4]])
    alpha = 0.05
    src, dst, cost, stats = build_edges(objs, pairs, alpha, progress=False)
    sizes = np.array([len(o.positions) for o in objs])
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    assert len(src) == sum(sizes[i] + sizes[j] for i, j in pairs)
    assert sum(stats.values()) == 2 * len(pairs)
    edges = {(int(u), int(v)): c for u, v, c in zip(src, dst, cost)}
    for i, j in pairs:
        E = pair_costs(objs[i], objs[j], alpha, exact=True)
        for u in range(sizes[i]):
            v = int(np.argmin(E[u]))
            assert (offsets[i] + u, offsets[j] + v) in edges
            assert edges[(offsets[i] + u, offsets[j] + v)] == pytest.approx(E[u, v], rel=1e-9)
        for v in range(sizes[j]):
            u = int(np.argmin(E[:, v]))
            assert edges[(offsets[j] + v, offsets[i] + u)] == pytest.approx(E[u, v], rel=1e-9)
    assert np.all(cost >= MIN_COST)


def test_float32_cost_matrix_matches_float64():
    objs = synthetic_objects(2, seed=2)
    a = pair_costs(objs[0], objs[1], 0.1, exact=True)
    b = pair_costs(objs[0], objs[1], 0.1, exact=False)
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-4)


def test_warp_term_pulls_matches_towards_the_keypoint_warp():
    # Identical random descriptors everywhere: only the warp decides. Object b is object a shifted
    # by (10, 5) with keypoints shifted alike, so every u must match its shifted copy.
    rng = np.random.default_rng(4)
    pos = rng.uniform(0, 100, size=(30, 2)).round()
    d = np.ones((30, 8), np.float32)
    kp = rng.uniform(0, 100, size=(6, 2))
    R = np.eye(3)
    a = NetworkObject("a", "a", False, pos, d, kp, np.array([0, 0, 100.0, 100.0]), R)
    b = NetworkObject("b", "b", False, pos + [10, 5], d, kp + [10, 5], np.array([10, 5, 110.0, 105.0]), R)
    src, dst, cost, stats = build_edges([a, b], np.array([[0, 1]]), 1.0, progress=False)
    assert stats == {"tps": 2, "box_affine": 0}
    assert np.array_equal(dst[:30], 30 + np.arange(30))
    assert np.array_equal(dst[30:], np.arange(30))
    np.testing.assert_allclose(cost, MIN_COST, atol=1e-6)

