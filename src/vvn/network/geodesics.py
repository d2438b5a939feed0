"""Exact network geodesics: the per-object nearest-point passes, fast test-time alignment, and the
Dijkstra reference (paper section 3.3, ../shared/GUIDE.md section 4).

Definitions
-----------
For a :class:`~vvn.network.graph.PointGraph` with shortest-path distance ``d(u, w)`` (sum of edge
costs along directed paths), node ``v`` and object ``j`` with points ``W_j``:

* ``D[v, j] = min_{w in W_j} d(v, w)``  (``inf`` when no point of ``j`` is reachable from ``v``);
* ``P[v, j]`` = the point index (``w - offsets[j]``) of the minimiser (``-1`` when unreachable).

**Tie rule.** Among points of ``j`` at exactly the same distance, ``P`` is the *smallest point
index*. One pass per object ``j`` computes the column ``D[:, j], P[:, j]`` exactly: a multi-source
Dijkstra on the reversed graph seeded with every point of ``j`` (distance 0, label = its point
index), ordering labels lexicographically by ``(distance, point index)``. Because extending a path
adds a positive cost to the distance and keeps the label, the lexicographic order is preserved by
extension and label-setting Dijkstra stays exact: every node ends with the lexicographically
smallest ``(distance, index)`` over all paths, i.e. the minimum distance and, among the points that
reach it, the smallest index. (Distances are bit-identical to
``scipy.sparse.csgraph.dijkstra(G.T, indices=W_j, min_only=True)``; scipy leaves ties unspecified.)

**Test time.** For test point ``t`` with docking edges ``(t -> v_e, c_e)``, every path from ``t``
starts with one of them, so ``d(t, j) = min_e [c_e + D[v_e, j]]`` and its match is ``P[v_e*, j]``;
ties between edges go to the smallest matched point index, the same rule. This is exact for any
number of docking edges per test point and per docking node (the paper's "cheapest incoming edge
per docking point" rule is a docking setting, not a requirement here). Test nodes have only
out-edges, so paths never pass through another test point. A test point without docking edges gets
cost ``inf`` and index ``-1`` for every object.

**Floating point.** The fast path sums a path's costs from its far end (``c_e + D``), Dijkstra from
the test point forwards; with continuous costs the two agree to rounding (relative ~1e-15) and
matches agree unless two candidates are within rounding of each other. With costs that are
multiples of a power of two, sums are exact and both agree bit for bit, ties included.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import dijkstra

from ..errors import VvnError
from .graph import DockingEdges, PointGraph

if TYPE_CHECKING:  # pragma: no cover
    from .table import GeodesicTable

__all__ = [
    "DockingEdges",
    "Alignment",
    "nearest_sources",
    "object_pass",
    "dense_table",
    "align",
    "align_dijkstra",
    "augmented_graph",
    "compare_alignments",
]


# ====================================================================== the pass kernel


@numba.njit(cache=True, nogil=True)
def _nearest_sources_kernel(indptr, indices, data, sources):  # pragma: no cover - numba
    """Multi-source Dijkstra over CSR (indptr, indices, data) with lexicographic (dist, label) keys.

    Source ``sources[r]`` starts at distance 0 with label ``r``. Returns dist (V,) float64 and
    label (V,) int32 (-1 unreachable). Indexed binary heap with decrease-key; ``pos`` is -1 for
    unseen nodes, -2 for settled ones.
    """
    V = indptr.size - 1
    dist = np.full(V, np.inf)
    label = np.full(V, -1, np.int32)
    heap = np.empty(V, np.int64)
    pos = np.full(V, -1, np.int64)
    size = 0
    for r in range(sources.size):
        s = sources[r]
        if label[s] != -1:  # duplicate source: the first (smallest label) wins
            continue
        dist[s] = 0.0
        label[s] = r
        i = size
        size += 1
        while i > 0:  # sift up; all keys have distance 0, order by label
            p = (i - 1) >> 1
            hp = heap[p]
            if dist[hp] > 0.0 or label[hp] > r:
                heap[i] = hp
                pos[hp] = i
                i = p
            else:
                break
        heap[i] = s
        pos[s] = i
    while size > 0:
        u = heap[0]
        size -= 1
        pos[u] = -2
        if size > 0:
            last = heap[size]
            dl = dist[last]
            ll = label[last]
            i = 0
            while True:  # sift down
                c = 2 * i + 1
                if c >= size:
                    break
                hc = heap[c]
                if c + 1 < size:
                    h2 = heap[c + 1]
                    if dist[h2] < dist[hc] or (dist[h2] == dist[hc] and label[h2] < label[hc]):
                        c += 1
                        hc = h2
                if dist[hc] < dl or (dist[hc] == dl and label[hc] < ll):
                    heap[i] = hc
                    pos[hc] = i
                    i = c
                else:
                    break
            heap[i] = last
            pos[last] = i
        du = dist[u]
        lu = label[u]
        for e in range(indptr[u], indptr[u + 1]):
            x = indices[e]
            px = pos[x]
            if px == -2:
                continue
            cand = du + data[e]
            if cand < dist[x] or (cand == dist[x] and lu < label[x]):
                dist[x] = cand
                label[x] = lu
                if px == -1:
                    i = size
                    size += 1
                else:
                    i = px
                while i > 0:  # sift up (decrease key)
                    p = (i - 1) >> 1
                    hp = heap[p]
                    if dist[hp] > cand or (dist[hp] == cand and label[hp] > lu):
                        heap[i] = hp
                        pos[hp] = i
                        i = p
                    else:
                        break
                heap[i] = x
                pos[x] = i
    return dist, label


def _csr_arrays(graph_or_csr) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(graph_or_csr, PointGraph):
        a = graph_or_csr.adjacency
        return a.indptr, a.indices, a.data
    if scipy.sparse.issparse(graph_or_csr):
        a = scipy.sparse.csr_matrix(graph_or_csr)
        return a.indptr.astype(np.int64), a.indices.astype(np.int32), a.data.astype(np.float64)
    indptr, indices, data = graph_or_csr
    return np.asarray(indptr), np.asarray(indices), np.asarray(data, dtype=np.float64)


def nearest_sources(graph_or_csr, sources: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from the nearest of ``sources`` to every node, and which source (tie: smallest label).

    Parameters
    ----------
    graph_or_csr : PointGraph, scipy sparse matrix (V, V), or tuple (indptr, indices, data)
        Edges ``u -> v`` are followed forwards. Pass the *reversed* graph to get distances *to*
        the sources.
    sources : ndarray, shape (S,), int
        Source node ids; source ``sources[r]`` has label ``r``.

    Returns
    -------
    dist : ndarray, shape (V,), float64
        ``min_r d(sources[r], v)``; ``inf`` when unreachable.
    label : ndarray, shape (V,), int32
        The smallest ``r`` attaining it; ``-1`` when unreachable.
    """
    indptr, indices, data = _csr_arrays(graph_or_csr)
    sources = np.ascontiguousarray(sources, dtype=np.int64)
    V = indptr.size - 1
    if sources.size and (sources.min() < 0 or sources.max() >= V):
        raise VvnError(f"source node out of range [0, {V})")
    return _nearest_sources_kernel(
        np.ascontiguousarray(indptr, dtype=np.int64),
        np.ascontiguousarray(indices),
        np.ascontiguousarray(data, dtype=np.float64),
        sources,
    )


def object_pass(reversed_csr, offsets: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
    """One column of the table: ``D[:, j]`` (V,) float64 and ``P[:, j]`` (V,) int32.

    ``reversed_csr`` is ``PointGraph.reversed_csr()`` (edges into each node); the pass is seeded
    with all points of object ``j`` labelled by their point index.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    sources = np.arange(offsets[j], offsets[j + 1], dtype=np.int64)
    return nearest_sources(reversed_csr, sources)


def dense_table(graph: PointGraph) -> tuple[np.ndarray, np.ndarray]:
    """The whole table in memory, ``D`` (V, N) float64 and ``P`` (V, N) int32, by N passes.

    For small graphs and tests; large networks use :func:`vvn.network.precompute.precompute_table`.
    """
    rev = graph.reversed_csr()
    V, N = graph.n_nodes, graph.n_objects
    D = np.empty((V, N))
    P = np.empty((V, N), dtype=np.int32)
    for j in range(N):
        D[:, j], P[:, j] = object_pass(rev, graph.offsets, j)
    return D, P


# ====================================================================== alignment result


@dataclass(frozen=True)
class Alignment:
    """Geodesic nearest-point matches of ``T`` test points to every one of ``N`` objects.

    Attributes
    ----------
    index : ndarray, shape (N, T), int32
        Point index within object ``j`` (``0 .. M_j - 1``) matched to test point ``t``; ``-1`` when
        ``t`` has no path to ``j`` (e.g. no docking edge).
    cost : ndarray, shape (N, T), float64
        Geodesic cost of that match; ``inf`` where ``index == -1``.
    location : ndarray, shape (N, T, 2), float64, or None
        (x, y) of the matched point in object ``j``'s frame (``positions[offsets[j] + index]``); NaN
        where ``index == -1``. None when no positions were available.
    points : ndarray, shape (T,), int64
        Which test points these columns are (``arange(T)`` unless a subset was aligned).
    """

    index: np.ndarray
    cost: np.ndarray
    location: np.ndarray | None
    points: np.ndarray

    @property
    def n_objects(self) -> int:
        return int(self.index.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.index.shape[1])

    def for_object(self, j: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """``(index (T,), location (T, 2) or None, cost (T,))`` of object ``j``."""
        loc = None if self.location is None else self.location[j]
        return self.index[j], loc, self.cost[j]

    def nodes(self, offsets: np.ndarray) -> np.ndarray:
        """(N, T) int64 global node ids of the matches (-1 where none)."""
        offsets = np.asarray(offsets, dtype=np.int64)
        return np.where(self.index >= 0, self.index + offsets[:-1, None], -1)

    def select(self, points: np.ndarray) -> "Alignment":
        """The columns of the given test points (indices into ``self.points``' positions)."""
        points = np.asarray(points, dtype=np.int64)
        loc = None if self.location is None else self.location[:, points]
        return Alignment(self.index[:, points], self.cost[:, points], loc, self.points[points])


def _locations(index: np.ndarray, offsets: np.ndarray, positions: np.ndarray | None) -> np.ndarray | None:
    if positions is None:
        return None
    positions = np.asarray(positions, dtype=np.float64)
    if positions.shape != (int(offsets[-1]), 2):
        raise VvnError(f"positions must have shape ({int(offsets[-1])}, 2), got {positions.shape}")
    nodes = np.where(index >= 0, index + offsets[:-1, None], 0)
    loc = positions[nodes]
    loc[index < 0] = np.nan
    return loc


# ====================================================================== fast alignment


@numba.njit(cache=True, nogil=True)
def _align_kernel(indptr, edge_block, edge_row, costs, Dblocks, Pblocks, n_objects):  # pragma: no cover - numba
    """Lexicographic min over the edges e of each test point t of ``(costs[e] + D[v_e], P[v_e])``.

    Row ``v_e`` is row ``edge_row[e]`` of block ``edge_block[e]`` (the docking objects' row blocks,
    read in place from their memory maps). Returns cost (T, N) float64 and index (T, N) int32
    (row-major in t: contiguous writes; transposed by the caller). Unreachable entries have
    ``D = inf`` and ``P = -1``, so they never win and never break a tie.
    """
    T = indptr.size - 1
    N = n_objects
    cost = np.full((T, N), np.inf)
    index = np.full((T, N), -1, np.int32)
    for t in range(T):
        best = cost[t]
        arg = index[t]
        for e in range(indptr[t], indptr[t + 1]):
            Dr = Dblocks[edge_block[e]][edge_row[e]]
            Pr = Pblocks[edge_block[e]][edge_row[e]]
            c = costs[e]
            for j in range(N):
                cand = c + Dr[j]
                if cand < best[j]:
                    best[j] = cand
                    arg[j] = Pr[j]
                elif cand == best[j] and Pr[j] < arg[j]:
                    arg[j] = Pr[j]
    return cost, index


@numba.njit(cache=True, nogil=True)
def _locations_kernel(index, offsets, positions):  # pragma: no cover - numba
    N, T = index.shape
    loc = np.empty((N, T, 2))
    for j in range(N):
        for t in range(T):
            r = index[j, t]
            if r < 0:
                loc[j, t, 0] = np.nan
                loc[j, t, 1] = np.nan
            else:
                loc[j, t, 0] = positions[offsets[j] + r, 0]
                loc[j, t, 1] = positions[offsets[j] + r, 1]
    return loc


def align(table: "GeodesicTable", edges: DockingEdges, positions: np.ndarray | None = None) -> Alignment:
    """Fast exact test-time alignment from the docking edges and the docking objects' table rows.

    Only the row blocks of the objects that own a docking node are opened, and of them only the
    rows of the docking nodes are read (memory-mapped in place, prefetched together); the whole
    table is never loaded. Cost is linear in (edges x N).

    Parameters
    ----------
    table : GeodesicTable
        A finished table (:func:`vvn.network.table.GeodesicTable.open`).
    edges : DockingEdges
        Docking edges of the T test points (global node ids of the table's graph).
    positions : ndarray, shape (V, 2), optional
        Node locations for :attr:`Alignment.location`; defaults to the table's stored positions
        (None when neither exists). An in-memory array is faster than a memory map.

    Returns
    -------
    Alignment
        (N, T) matches; test points without docking edges get index -1 and cost inf.
    """
    N, T = table.n_objects, edges.n_points
    if edges.n_edges and edges.nodes.max() >= table.n_nodes:
        raise VvnError(f"docking edge to node {int(edges.nodes.max())} but the table has {table.n_nodes} nodes")
    if positions is None:
        positions = table.positions
    elif np.shape(positions) != (table.n_nodes, 2):
        raise VvnError(f"positions must have shape ({table.n_nodes}, 2), got {np.shape(positions)}")
    if edges.n_edges == 0:
        index = np.full((N, T), -1, dtype=np.int32)
        cost = np.full((N, T), np.inf)
    else:
        obj = np.searchsorted(table.offsets, edges.nodes, side="right") - 1
        blocks, edge_block = np.unique(obj, return_inverse=True)
        edge_row = edges.nodes - table.offsets[obj]
        table.prefetch(edges.nodes)
        table.verify_rows(edges.nodes)  # checksums of exactly the rows the kernel reads
        Dl, Pl = numba.typed.List(), numba.typed.List()
        for i in blocks:
            D, P = table.rows(int(i))
            Dl.append(np.asarray(D))
            Pl.append(np.asarray(P))
        cost_tn, index_tn = _align_kernel(edges.indptr, edge_block.astype(np.int64).ravel(), edge_row, edges.costs, Dl, Pl, N)
        cost, index = np.ascontiguousarray(cost_tn.T), np.ascontiguousarray(index_tn.T)
    loc = None
    if positions is not None:
        loc = _locations_kernel(index, table.offsets, np.ascontiguousarray(positions, dtype=np.float64))
    return Alignment(index, cost, loc, np.arange(T, dtype=np.int64))


# ====================================================================== Dijkstra reference


@numba.njit(cache=True)
def _segment_argmin(dist, offsets):  # pragma: no cover - numba
    """Per object: (min, first argmin as point index); (inf, -1) when empty or unreachable."""
    N = offsets.size - 1
    best = np.full(N, np.inf)
    arg = np.full(N, -1, np.int32)
    for j in range(N):
        for r in range(offsets[j + 1] - offsets[j]):
            d = dist[offsets[j] + r]
            if d < best[j]:
                best[j] = d
                arg[j] = r
    return best, arg


def augmented_graph(graph: PointGraph, edges: DockingEdges) -> scipy.sparse.csr_matrix:
    """(V + T, V + T) CSR: the network plus test nodes ``V + t`` with their docking out-edges."""
    V, T = graph.n_nodes, edges.n_points
    if edges.n_edges and edges.nodes.max() >= V:
        raise VvnError(f"docking edge to node {int(edges.nodes.max())} but the graph has {V} nodes")
    a = graph.adjacency
    indptr = np.concatenate([a.indptr.astype(np.int64), a.indptr[-1] + edges.indptr[1:]])
    indices = np.concatenate([a.indices.astype(np.int64), edges.nodes])
    data = np.concatenate([a.data, edges.costs])
    return scipy.sparse.csr_matrix((data, indices, indptr), shape=(V + T, V + T))


def align_dijkstra(
    graph: PointGraph,
    edges: DockingEdges,
    positions: np.ndarray | None = None,
    points: np.ndarray | None = None,
    batch: int = 8,
) -> Alignment:
    """Reference alignment: single-source Dijkstra from each test node on the augmented graph.

    ``scipy.sparse.csgraph.dijkstra`` from test node ``V + t`` gives ``d(t, w)`` for every node;
    each object's match is its nearest point (first minimum = smallest point index on exact ties).

    Parameters
    ----------
    points : ndarray, shape (T',), optional
        Align only these test points (the columns of the result, in this order).
    batch : int
        Test points per scipy call (memory ``batch * (V + T)`` float64).
    """
    aug = augmented_graph(graph, edges)
    V = graph.n_nodes
    pts = np.arange(edges.n_points, dtype=np.int64) if points is None else np.asarray(points, dtype=np.int64)
    N = graph.n_objects
    index = np.full((N, pts.size), -1, dtype=np.int32)
    cost = np.full((N, pts.size), np.inf)
    for b0 in range(0, pts.size, max(1, batch)):
        sel = pts[b0 : b0 + batch]
        dist = np.atleast_2d(dijkstra(aug, directed=True, indices=V + sel))
        for q in range(sel.size):
            cost[:, b0 + q], index[:, b0 + q] = _segment_argmin(np.ascontiguousarray(dist[q, :V]), graph.offsets)
    return Alignment(index, cost, _locations(index, graph.offsets, positions), pts)


def compare_alignments(a: Alignment, b: Alignment, rtol: float = 1e-9) -> dict:
    """Whether two alignments of the same test points agree.

    Returns a dict with ``identical`` (same matched indices everywhere and costs equal to ``rtol``,
    inf where the other is inf), ``index_mismatches``, ``max_rel_cost_diff``.
    """
    if a.index.shape != b.index.shape or not np.array_equal(a.points, b.points):
        raise VvnError(f"alignments cover different test points: {a.index.shape} vs {b.index.shape}")
    mism = int(np.count_nonzero(a.index != b.index))
    fa, fb = np.isfinite(a.cost), np.isfinite(b.cost)
    inf_mism = int(np.count_nonzero(fa != fb))
    both = fa & fb
    rel = np.abs(a.cost[both] - b.cost[both]) / np.maximum(np.abs(b.cost[both]), 1e-300)
    max_rel = float(rel.max()) if rel.size else 0.0
    return {
        "identical": bool(mism == 0 and inf_mism == 0 and max_rel <= rtol),
        "index_mismatches": mism,
        "reachability_mismatches": inf_mism,
        "max_rel_cost_diff": max_rel,
    }
