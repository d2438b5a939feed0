"""Tests of vvn.network.dock: docking objects, box-affine and depth matching costs, docking rules, mirroring."""

from __future__ import annotations

import numpy as np
import pytest

from vvn.collection import Camera, Instance, mirror_instance
from vvn.errors import VvnError
from vvn.geometry.rotations import mirror_rotation, pairwise_pose_distance, random_rotations, viewpoint_to_rotation
from vvn.geometry.warps import box_affine
from vvn.network.build import BuildSettings, build_graph
from vvn.network.dock import DockSettings, cheapest_incoming, dock, docking_objects
from vvn.network.edges import MIN_COST
from vvn.network.model import NetworkObject


def _network(n=14, m=30, dim=8, seed=0):
    rng = np.random.default_rng(seed)
    R = random_rotations(n, seed)
    objs = []
    for i in range(n):
        pos = rng.uniform(0, 100, size=(m, 2)).round()
        box = np.array([0.0, 0.0, 60.0 + i, 100.0])
        kp = rng.uniform(0, 100, size=(5, 2))
        objs.append(NetworkObject(f"o{i}", f"o{i}", False, pos, rng.normal(size=(m, dim)).astype(np.float32), kp,
                                  box, R[i], size=np.array([100, 100])))
    return build_graph(objs, BuildSettings(k=3, alpha=0.02, prior="tps"), progress=False)


def _test_object(T=25, dim=8, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 80, size=(T, 2)), rng.normal(size=(T, dim)), np.array([0.0, 0.0, 80.0, 90.0])


def _reference_costs(net, x, d, box, j):
    a, b = net.offsets[j], net.offsets[j + 1]
    hx = box_affine(box, net.boxes[j])(x)
    desc = np.linalg.norm(d[:, None] - np.asarray(net.descriptors[a:b], np.float64)[None], axis=-1)
    warp = np.linalg.norm(hx[:, None] - net.positions[a:b][None], axis=-1)
    return desc + net.alpha * warp


def test_docking_objects_are_nearest_in_pose():
    net = _network()
    R = random_rotations(1, 99)[0]
    objs = docking_objects(net, R, 5)
    d = pairwise_pose_distance(R[None], net.rotations)[0]
    assert np.array_equal(objs, np.argsort(d, kind="stable")[:5])
    assert len(docking_objects(net, R, 100)) == net.num_objects


def test_rule_all_gives_argmin_edges_into_every_docking_object():
    net = _network()
    x, d, box = _test_object()
    R = random_rotations(1, 5)[0]
    dk = dock(net, x, d, box, R, DockSettings(objects=4, rule="all", prior="box"))
    assert dk.rule == "all" and len(dk.objects) == 4
    assert len(dk.src) == 4 * len(x)
    assert not dk.unmatched().any()
    obj_of = net.node_object()
    for j in dk.objects:
        E = _reference_costs(net, x, d, box, j)
        sel = obj_of[dk.dst] == j
        assert np.array_equal(dk.src[sel], np.arange(len(x)))
        np.testing.assert_array_equal(dk.dst[sel] - net.offsets[j], np.argmin(E, axis=1))
        np.testing.assert_allclose(dk.cost[sel], E.min(axis=1), rtol=1e-12)
    assert np.all(dk.cost >= MIN_COST)


def test_cheapest_incoming_keeps_one_edge_per_docking_node():
    net = _network()
    x, d, box = _test_object(T=60)
    R = random_rotations(1, 6)[0]
    every = dock(net, x, d, box, R, DockSettings(objects=3, rule="all", prior="box"))
    kept = dock(net, x, d, box, R, DockSettings(objects=3, prior="box"))
    assert kept.rule == "cheapest_incoming"
    assert len(np.unique(kept.dst)) == len(kept.dst)  # at most one incoming edge per docking node
    assert set(kept.dst.tolist()) == set(every.dst.tolist())
    for v, t, c in zip(kept.dst, kept.src, kept.cost):
        cand = every.dst == v
        assert c == every.cost[cand].min()
        assert t == every.src[cand][every.cost[cand] == c].min()
    # 60 test points into 3 x 30 docking nodes: some test points must lose every edge
    assert kept.unmatched().any()
    assert not every.unmatched().any()


def test_cheapest_incoming_rule_on_plain_edges():
    # node 7: costs 2, 1, 1 from test points 3, 4, 2 -> the tie goes to the lowest test point (2);
    # node 5: one edge; the kept edges stay in their original order
    src = np.array([3, 0, 4, 2])
    dst = np.array([7, 5, 7, 7])
    cost = np.array([2.0, 0.5, 1.0, 1.0])
    s, d, c = cheapest_incoming(src, dst, cost)
    assert s.tolist() == [0, 2] and d.tolist() == [5, 7] and c.tolist() == [0.5, 1.0]
    empty = cheapest_incoming(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    assert all(len(a) == 0 for a in empty)


def test_single_docking_node_leaves_points_unmatched():
    # every test point prefers the same docking point: only the cheapest survives
    rot = np.eye(3)
    d0 = np.zeros((1, 4), np.float32)
    objs = [NetworkObject(f"o{i}", f"o{i}", False, np.array([[5.0, 5.0]]), d0, np.zeros((3, 2)),
                          np.array([0, 0, 10.0, 10.0]), rot) for i in range(2)]
    net = build_graph(objs, BuildSettings(k=1, alpha=1.0, prior="tps"), progress=False)
    x = np.array([[5.0, 5.0], [6.0, 5.0], [9.0, 9.0]])
    dk = dock(net, x, np.zeros((3, 4)), np.array([0, 0, 10.0, 10.0]), rot, DockSettings(objects=1, prior="box"))
    assert dk.src.tolist() == [0] and dk.unmatched().tolist() == [False, True, True]


def test_mirror_rotation_matches_collection_mirroring():
    R = viewpoint_to_rotation(40.0, 12.0, 5.0)
    inst = Instance("a", np.zeros((10, 20, 3), np.uint8), np.ones((10, 20), bool), np.zeros((0, 2)), "s",
                    Camera(R, 2.0, np.array([3.0, 4.0])))
    m = mirror_instance(inst, np.arange(0))
    np.testing.assert_allclose(mirror_rotation(R), m.camera.R, atol=1e-12)
    np.testing.assert_allclose(mirror_rotation(R), viewpoint_to_rotation(-40.0, 12.0, -5.0), atol=1e-12)
    np.testing.assert_allclose(mirror_rotation(mirror_rotation(R)), R, atol=1e-12)


def test_dock_errors():
    net = _network()
    x, d, box = _test_object()
    with pytest.raises(VvnError, match="dimensions"):
        dock(net, x, d[:, :3], box, np.eye(3))
    with pytest.raises(VvnError, match="rotation"):
        dock(net, x, d, box, np.eye(2))
    with pytest.raises(VvnError, match="rule"):
        DockSettings(rule="best")
    with pytest.raises(VvnError, match="docking objects"):
        DockSettings(objects=0, prior="box")


def test_alpha_scale_reweights_the_box_prior():
    net = _network()
    x, d, box = _test_object()
    R = random_rotations(1, 5)[0]
    base = dock(net, x, d, box, R, DockSettings(objects=3, rule="all", prior="box"))
    same = dock(net, x, d, box, R, DockSettings(objects=3, rule="all", alpha_scale=1.0, prior="box"))
    assert np.array_equal(base.dst, same.dst) and np.array_equal(base.cost, same.cost)
    for scale in (0.0, 3.0):
        dk = dock(net, x, d, box, R, DockSettings(objects=3, rule="all", alpha_scale=scale, prior="box"))
        for k, j in enumerate(dk.objects):
            a, b = net.offsets[j], net.offsets[j + 1]
            hx = box_affine(box, net.boxes[j])(x)
            desc = np.linalg.norm(d[:, None] - np.asarray(net.descriptors[a:b], np.float64)[None], axis=-1)
            warp = np.linalg.norm(hx[:, None] - net.positions[a:b][None], axis=-1)
            want = np.argmin(desc + scale * net.alpha * warp, axis=1)
            assert np.array_equal(dk.dst[k * len(x):(k + 1) * len(x)] - a, want)
    with pytest.raises(VvnError, match="alpha_scale"):
        DockSettings(alpha_scale=-1.0)


def test_depth_prior_docking_is_the_argmin_of_its_cost():
    from net_objects import synthetic_objects

    from vvn.network.depth_prior import build_depth_prior, lift_test_view

    objs = synthetic_objects(10, seed=3, missing=0.0)
    net = build_graph(objs, BuildSettings(k=3), progress=False)
    prior = build_depth_prior(objs)
    x, d, box = _test_object(dim=16)
    R = random_rotations(1, 8)[0]
    dk = dock(net, x, d, box, R, DockSettings(objects=3, rule="all"), prior=prior)
    assert DockSettings().prior == "auto" and DockSettings(prior="depth").weight == 0.5
    P = lift_test_view(prior, R, x, int(dk.objects[0]), box=box)
    for k, j in enumerate(dk.objects):
        a, b = net.offsets[j], net.offsets[j + 1]
        hx = prior.project(int(j), P)
        desc = np.linalg.norm(d[:, None] - np.asarray(net.descriptors[a:b], np.float64)[None], axis=-1)
        warp = np.linalg.norm(hx[:, None] - net.positions[a:b][None], axis=-1)
        E = desc + 0.5 * net.alpha * warp
        np.testing.assert_array_equal(dk.dst[k * len(x):(k + 1) * len(x)] - a, np.argmin(E, axis=1))
        np.testing.assert_allclose(dk.cost[k * len(x):(k + 1) * len(x)], E.min(axis=1), rtol=1e-12)
    # the depth prior differs from the box map
    box_dk = dock(net, x, d, box, R, DockSettings(objects=3, rule="all", prior="box"))
    assert not np.array_equal(box_dk.dst, dk.dst)
    with pytest.raises(VvnError, match="docking prior"):
        DockSettings(prior="tps")
    # "auto" follows the network: this one was built with the depth prior
    auto = dock(net, x, d, box, R, DockSettings(objects=3, rule="all"), prior=prior)
    np.testing.assert_array_equal(auto.dst, dk.dst)


def test_auto_docking_prior_follows_the_network():
    from vvn.network.dock import resolve_dock_settings

    depth_net = {"prior": {"kind": "depth", "surface": "hull"}}
    assert resolve_dock_settings(DockSettings(), depth_net).prior == "depth"
    assert resolve_dock_settings(DockSettings(), {"prior": None}).prior == "box"  # the paper's TPS network
    assert resolve_dock_settings(DockSettings(), {}).prior == "box"  # built before the depth prior
    assert resolve_dock_settings(DockSettings(prior="box"), depth_net).prior == "box"  # asked for: kept
    assert resolve_dock_settings(DockSettings(objects=7), depth_net).objects == 7
    with pytest.raises(VvnError, match="resolved"):
        DockSettings().weight  # noqa: B018 - unresolved "auto" has no weight
    assert DockSettings(alpha_scale=2.0).weight == 2.0
    objs = _objs_for_auto()
    net = build_graph(objs, BuildSettings(k=3, prior="tps"), progress=False)
    x, d, box = _test_object(dim=16)
    R = random_rotations(1, 8)[0]
    np.testing.assert_array_equal(dock(net, x, d, box, R, DockSettings(objects=3, rule="all")).dst,
                                  dock(net, x, d, box, R, DockSettings(objects=3, rule="all", prior="box")).dst)


def test_networks_on_the_thin_objects_grid_dock_with_the_lower_weight():
    # session 22: the depth prior docks with 0.25 alpha on networks of stride 3 or finer (renders of
    # thin objects), 0.5 elsewhere; the box prior keeps the paper's 1; a given weight always wins
    from vvn.features import THIN_STRIDE
    from vvn.network.depth_prior import DepthPriorSettings
    from vvn.network.dock import DEPTH_DOCK_ALPHA_SCALE, THIN_DOCK_ALPHA_SCALE, resolve_dock_settings

    assert (THIN_DOCK_ALPHA_SCALE, DEPTH_DOCK_ALPHA_SCALE, THIN_STRIDE) == (0.25, 0.5, 3)
    thin = {"prior": {"kind": "depth", "surface": "keypoints"}, "stride": 3}
    solid = dict(thin, stride=6)
    tps_auto = {"prior": {"kind": "tps", "auto": True}, "stride": 3}  # TPS edges chosen by the check
    assert resolve_dock_settings(DockSettings(), thin).weight == 0.25
    assert resolve_dock_settings(DockSettings(), dict(thin, stride=2)).weight == 0.25
    assert resolve_dock_settings(DockSettings(), tps_auto).weight == 0.25  # docks with the keypoint lift
    assert resolve_dock_settings(DockSettings(), solid).weight == 0.5
    assert resolve_dock_settings(DockSettings(), {"prior": {"kind": "depth"}}).weight == 0.5  # no stride recorded
    assert resolve_dock_settings(DockSettings(prior="depth"), thin).weight == 0.25
    assert resolve_dock_settings(DockSettings(prior="box"), thin).weight == 1.0
    assert resolve_dock_settings(DockSettings(alpha_scale=0.5), thin).weight == 0.5
    # and dock() uses it: the thin network's docking costs are those of an explicit 0.25
    objs = _objs_for_auto()
    net = build_graph(objs, BuildSettings(k=3, prior="depth", depth_prior=DepthPriorSettings(surface="keypoints")),
                      progress=False)
    x, d, box = _test_object(dim=16)
    R = random_rotations(1, 8)[0]
    net.settings["stride"] = 3
    a = dock(net, x, d, box, R, DockSettings(objects=3, rule="all"))
    b = dock(net, x, d, box, R, DockSettings(objects=3, rule="all", alpha_scale=0.25))
    np.testing.assert_array_equal(a.cost, b.cost)
    net.settings["stride"] = 6
    c = dock(net, x, d, box, R, DockSettings(objects=3, rule="all"))
    assert not np.array_equal(a.cost, c.cost)


def _objs_for_auto():
    from net_objects import synthetic_objects

    return synthetic_objects(10, seed=3, missing=0.0)
