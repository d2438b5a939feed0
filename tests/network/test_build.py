"""Tests of vvn.network.build: the in-memory graph (alpha, links, edges), settings, object checks."""

from __future__ import annotations

import numpy as np
import pytest
from net_objects import synthetic_objects

from vvn.errors import VvnError
from vvn.network.build import BuildSettings, build_graph
from vvn.network.edges import default_alpha, median_descriptor_distance
from vvn.network.model import NetworkObject


def test_build_graph_structure_and_alpha():
    objs = synthetic_objects(12, seed=5)
    net = build_graph(objs, BuildSettings(k=3, median_samples=5000), progress=False)
    med = median_descriptor_distance(net.descriptors, net.offsets, 5000, 0)
    assert net.alpha == pytest.approx(default_alpha(med, 100.0, 4.0))
    assert net.alpha == pytest.approx(4.0 * med / 100.0)
    assert net.settings["median_descriptor_distance"] == med
    # out-degree of every node = number of objects its object is linked to
    deg_obj = np.bincount(net.pairs.ravel(), minlength=net.num_objects)
    out_deg = np.bincount(net.edge_src, minlength=net.num_nodes)
    assert np.array_equal(out_deg, np.repeat(deg_obj, np.diff(net.offsets)))
    assert np.all(deg_obj >= 3)
    # every edge goes to a linked object
    obj = net.node_object()
    linked = {tuple(p) for p in net.pairs.tolist()}
    a, b = obj[net.edge_src], obj[net.edge_dst]
    assert all((min(x, y), max(x, y)) in linked for x, y in zip(a.tolist(), b.tolist()))
    g = net.graph()
    assert g.n_nodes == net.num_nodes and g.n_edges == len(net.edge_src)
    # given alpha wins
    assert build_graph(objs, BuildSettings(k=3, alpha=0.25), progress=False).alpha == 0.25


def test_build_is_deterministic_whatever_the_threads():
    objs = synthetic_objects(8, seed=6)
    n1 = build_graph(objs, BuildSettings(k=2), progress=False, threads=1)
    n2 = build_graph(objs, BuildSettings(k=2), progress=False, threads=3)
    for name in ("edge_src", "edge_dst", "edge_cost", "pairs"):
        assert getattr(n1, name).tobytes() == getattr(n2, name).tobytes()
    assert n1.settings == n2.settings



@pytest.mark.parametrize("kw", [{"k": 0}, {"alpha": -1.0}, {"features": "sift"}, {"alpha_scale": float("nan")},
                                {"median_samples": 0}])
def test_bad_settings(kw):
    with pytest.raises(VvnError):
        BuildSettings(**kw)


def test_bad_objects():
    objs = synthetic_objects(3, seed=8)
    with pytest.raises(VvnError, match="at least 2"):
        build_graph(objs[:1], progress=False)
    bad = NetworkObject("o1", "o1", False, objs[1].positions, objs[1].descriptors[:, :3], objs[1].keypoints,
                        objs[1].box, objs[1].rotation)
    with pytest.raises(VvnError, match="descriptor size"):
        build_graph([objs[0], bad], progress=False)
    with pytest.raises(VvnError, match="duplicate"):
        build_graph([objs[0], objs[0]], progress=False)
