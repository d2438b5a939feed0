"""Exactness of the per-object passes and of fast test-time alignment against brute-force references."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
from scipy.sparse.csgraph import dijkstra, floyd_warshall

from vvn.errors import VvnError
from vvn.network.geodesics import (
    Alignment,
    align,
    align_dijkstra,
    augmented_graph,
    compare_alignments,
    dense_table,
    nearest_sources,
    object_pass,
)
from vvn.network.graph import DockingEdges, PointGraph
from vvn.network.synthetic import synthetic_docking, synthetic_network
from vvn.network.precompute import precompute_table


def random_graph(seed: int, sizes, edges_per_node: float = 3.0, quantum: float = 0.0) -> PointGraph:
    """Random directed graph; costs uniform in [0.1, 2) or small multiples of ``quantum`` (exact sums, many ties)."""
    rng = np.random.default_rng(seed)
    offsets = np.r_[0, np.cumsum(sizes)].astype(np.int64)
    V = int(offsets[-1])
    E = int(edges_per_node * V)
    u, v = rng.integers(0, V, E), rng.integers(0, V, E)
    c = rng.integers(1, 4, E) * quantum if quantum else rng.uniform(0.1, 2.0, E)
    return PointGraph.from_edges(offsets, u, v, c)


def brute_table(graph: PointGraph) -> tuple[np.ndarray, np.ndarray]:
    """D, P from all-pairs shortest paths (Floyd-Warshall): per object min and first argmin."""
    A = floyd_warshall(graph.adjacency, directed=True)
    V, N = graph.n_nodes, graph.n_objects
    D = np.full((V, N), np.inf)
    P = np.full((V, N), -1, dtype=np.int64)
    for j in range(N):
        a, b = graph.offsets[j], graph.offsets[j + 1]
        if b > a:
            blk = A[:, a:b]
            D[:, j] = blk.min(axis=1)
            P[:, j] = np.where(np.isfinite(D[:, j]), blk.argmin(axis=1), -1)
    return D, P


def random_docking(seed: int, graph: PointGraph, T: int, quantum: float = 0.0) -> DockingEdges:
    """Random docking edges, some test points with none, some nodes hit by several test points."""
    rng = np.random.default_rng(seed)
    lists = []
    for t in range(T):
        n = 0 if t % 5 == 2 else int(rng.integers(1, 5))
        nodes = rng.integers(0, graph.n_nodes, n)
        costs = rng.integers(1, 4, n) * quantum if quantum else rng.uniform(0.1, 2.0, n)
        lists.append(list(zip(nodes, costs)))
    return DockingEdges.from_lists(lists)


# ---------------------------------------------------------------------------- passes and table


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nearest_sources_matches_scipy_dijkstra_bitwise(seed):
    g = random_graph(seed, [30] * 8, edges_per_node=4)
    rev = g.reversed_csr()
    src = np.arange(g.offsets[3], g.offsets[4])
    dist, label = nearest_sources(rev, src)
    ref, _, origin = dijkstra(g.adjacency.T, directed=True, indices=src, min_only=True, return_predecessors=True)
    assert np.array_equal(dist, ref)  # same float operations -> same bits
    reach = np.isfinite(ref)
    assert np.array_equal(label[reach], origin[reach] - g.offsets[3])  # continuous costs: no ties
    assert np.all(label[~reach] == -1)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_dense_table_equals_all_pairs_continuous(seed):
    g = random_graph(seed, [7, 0, 12, 5, 9, 1], edges_per_node=2.0)  # an empty object, sparse: unreachable pairs
    D, P = dense_table(g)
    Db, Pb = brute_table(g)
    assert np.isinf(Db).any() and np.isfinite(Db).any()
    np.testing.assert_allclose(D, Db, rtol=1e-12)
    assert np.array_equal(np.isinf(D), np.isinf(Db))
    assert np.array_equal(P, Pb)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dense_table_equals_all_pairs_exact_ties(seed):
    g = random_graph(seed, [6, 8, 5, 7, 4], edges_per_node=3.0, quantum=0.25)
    D, P = dense_table(g)
    Db, Pb = brute_table(g)
    assert np.array_equal(D, Db)  # dyadic costs: every path sum is exact
    assert np.array_equal(P, Pb)  # the tie rule: smallest point index among the minima
    # ties do occur, so the rule is exercised
    A = floyd_warshall(g.adjacency)
    n_ties = sum(
        int(np.count_nonzero((A[:, g.offsets[j] : g.offsets[j + 1]] == D[:, [j]]).sum(1) > 1))
        for j in range(g.n_objects)
        if np.isfinite(D[:, j]).any()
    )
    assert n_ties > 10


def test_tie_rule_by_hand():
    # object 0 = {0}, object 1 = {1, 2, 3}; 0 -> 3 and 0 -> 2 both cost 1, 0 -> 1 costs 2
    g = PointGraph.from_edges([0, 1, 4], [0, 0, 0, 0], [3, 2, 1, 2], [1.0, 1.0, 2.0, 5.0])
    assert g.adjacency[0, 2] == 1.0  # duplicate edge keeps the cheapest
    D, P = dense_table(g)
    assert D[0, 1] == 1.0 and P[0, 1] == 1  # points 2 (index 1) and 3 (index 2) tie: smallest index
    assert D[2, 1] == 0.0 and P[2, 1] == 1  # a point is its own object's nearest point
    assert np.isinf(D[1, 0]) and P[1, 0] == -1
    # test point 0 reaches node 2 at 1 + 0 and node 3 at 1 + 0: tie -> index 1; test point 1 has no edge
    edges = DockingEdges.from_lists([[(3, 1.0), (2, 1.0)], []])
    ref = align_dijkstra(g, edges)
    assert ref.index[1, 0] == 1 and ref.cost[1, 0] == 1.0
    assert ref.index[0, 1] == -1 and np.isinf(ref.cost[0, 1])


def test_duplicate_csr_entries_keep_the_cheapest():
    # a CSR with (0, 1) twice: scipy would sum them (3.0); shortest paths need the minimum
    adj = scipy.sparse.csr_matrix((np.array([2.0, 1.0, 4.0]), np.array([1, 1, 0]), np.array([0, 2, 3])), shape=(2, 2))
    g = PointGraph(np.array([0, 1, 2]), adj)
    assert g.n_edges == 2 and g.adjacency[0, 1] == 1.0 and g.adjacency[1, 0] == 4.0


def test_object_pass_is_a_table_column():
    g = random_graph(5, [10, 10, 10])
    D, P = dense_table(g)
    d, p = object_pass(g.reversed_csr(), g.offsets, 2)
    assert np.array_equal(d, D[:, 2]) and np.array_equal(p, P[:, 2])


# ---------------------------------------------------------------------------- fast alignment


@pytest.mark.parametrize("quantum", [0.0, 0.5])
@pytest.mark.parametrize("seed", [0, 1])
def test_fast_alignment_equals_dijkstra_on_random_graphs(tmp_path, seed, quantum):
    g = random_graph(seed, [9, 14, 0, 11, 6, 13, 8], edges_per_node=2.5, quantum=quantum)
    pos = np.random.default_rng(seed).uniform(0, 100, (g.n_nodes, 2))
    table = precompute_table(g, tmp_path / "t", positions=pos, progress=False).table
    edges = random_docking(seed + 10, g, T=25, quantum=quantum)
    fast = align(table, edges)
    ref = align_dijkstra(g, edges, positions=pos, batch=4)
    assert np.array_equal(fast.index, ref.index)
    assert np.array_equal(np.isinf(fast.cost), np.isinf(ref.cost))
    if quantum:
        assert np.array_equal(fast.cost, ref.cost)  # exact sums: bit-identical, ties included
    else:
        np.testing.assert_allclose(fast.cost, ref.cost, rtol=1e-12)
    assert compare_alignments(fast, ref)["identical"]
    np.testing.assert_array_equal(fast.location, ref.location)
    # test points without docking edges: cost inf, index -1, location NaN, for every object
    empty = np.flatnonzero(np.diff(edges.indptr) == 0)
    assert empty.size and np.all(fast.index[:, empty] == -1) and np.all(np.isinf(fast.cost[:, empty]))
    assert np.all(np.isnan(fast.location[:, empty]))
    # locations are the matched points' positions
    j, t = np.argwhere(fast.index >= 0)[0]
    assert np.array_equal(fast.location[j, t], pos[g.offsets[j] + fast.index[j, t]])


def test_fast_alignment_equals_dijkstra_on_vvn_shaped_network(tmp_path):
    net = synthetic_network(40, 25, k=6, seed=4)
    table = precompute_table(net.graph, tmp_path / "t", positions=net.positions, progress=False).table
    for s, cheapest in [(1, True), (2, False)]:
        edges, dock = synthetic_docking(net, s, docking=5, cheapest_incoming=cheapest)
        assert dock.size == 5
        docked = np.unique(net.graph.object_of(edges.nodes))
        assert set(docked) <= set(dock)
        if cheapest:  # at most one incoming edge per docking point
            assert np.unique(edges.nodes).size == edges.n_edges
        else:
            assert np.all(np.diff(edges.indptr) == 5)
        fast = align(table, edges)
        ref = align_dijkstra(net.graph, edges, positions=net.positions)
        cmp = compare_alignments(fast, ref)
        assert cmp["identical"], cmp
        np.testing.assert_array_equal(fast.location, ref.location)


def test_alignment_helpers():
    g = random_graph(3, [4, 5])
    edges = DockingEdges.from_lists([[(0, 1.0)], [(5, 0.5), (1, 0.25)], []])
    a = align_dijkstra(g, edges, positions=np.zeros((9, 2)), points=np.array([2, 0]))
    assert a.index.shape == (2, 2) and np.array_equal(a.points, [2, 0])
    idx, loc, cost = a.for_object(1)
    assert idx.shape == (2,) and loc.shape == (2, 2) and cost.shape == (2,)
    nodes = a.nodes(g.offsets)
    assert np.all((nodes == -1) == (a.index == -1))
    full = align_dijkstra(g, edges)
    assert full.location is None
    sub = full.select(np.array([2, 0]))
    assert compare_alignments(sub, Alignment(a.index, a.cost, None, a.points))["identical"]
    aug = augmented_graph(g, edges)
    assert aug.shape == (12, 12) and aug[9 + 1, 5] == 0.5


# ---------------------------------------------------------------------------- bad input


def test_point_graph_rejects_bad_input():
    with pytest.raises(VvnError, match="cost"):
        PointGraph.from_edges([0, 2], [0], [1], [0.0])
    with pytest.raises(VvnError, match="cost"):
        PointGraph.from_edges([0, 2], [0], [1], [np.inf])
    with pytest.raises(VvnError, match="out of range"):
        PointGraph.from_edges([0, 2], [0], [2], [1.0])
    with pytest.raises(VvnError, match="offsets"):
        PointGraph(np.array([1, 2]), scipy.sparse.csr_matrix((1, 1)))
    with pytest.raises(VvnError, match="shape"):
        PointGraph(np.array([0, 3]), scipy.sparse.csr_matrix((2, 2)))


def test_docking_edges_reject_bad_input():
    with pytest.raises(VvnError):
        DockingEdges(np.array([0, 2]), np.array([1]), np.array([1.0]))
    with pytest.raises(VvnError, match="> 0"):
        DockingEdges.from_lists([[(0, -1.0)]])
    e = DockingEdges.from_arrays(np.array([2, 0, 2]), np.array([5, 6, 7]), np.array([1.0, 2.0, 3.0]), n_points=4)
    assert np.array_equal(e.indptr, [0, 1, 1, 3, 3]) and np.array_equal(e.nodes, [6, 5, 7])
    assert np.array_equal(e.points(), [0, 2, 2])


def test_align_rejects_foreign_nodes(tmp_path):
    g = random_graph(0, [3, 3])
    table = precompute_table(g, tmp_path / "t", progress=False).table
    with pytest.raises(VvnError, match="node"):
        align(table, DockingEdges.from_lists([[(6, 1.0)]]))
    with pytest.raises(VvnError, match="node"):
        align_dijkstra(g, DockingEdges.from_lists([[(6, 1.0)]]))
    with pytest.raises(VvnError, match="positions"):
        align(table, DockingEdges.from_lists([[(1, 1.0)]]), positions=np.zeros((3, 2)))
