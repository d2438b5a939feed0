"""The point graph of a virtual view network.

A network has ``N`` objects; object ``j`` owns the ``M_j`` consecutive nodes
``offsets[j]:offsets[j + 1]`` (its grid points), ``V = offsets[-1]`` nodes in all. Edges are
directed, ``u -> v`` with a finite cost ``> 0`` (a matching cost, paper eq. 1). Node ids are global
(``0 .. V-1``); the *point index* of node ``v`` within its object ``j`` is ``v - offsets[j]``.

Synthetic VVN-shaped networks for benchmarks and tests are :mod:`vvn.network.synthetic`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from ..errors import VvnError

__all__ = [
    "PointGraph",
    "DockingEdges",
]


@dataclass(frozen=True)
class PointGraph:
    """Directed, positively weighted graph over the grid points of ``N`` objects.

    Attributes
    ----------
    offsets : ndarray, shape (N + 1,), int64
        Nodes of object ``j`` are ``offsets[j]:offsets[j + 1]``; ``offsets[0] == 0``, non-decreasing,
        ``offsets[-1] == V``. An object may have no points.
    adjacency : scipy.sparse.csr_matrix, shape (V, V), float64
        ``adjacency[u, v]`` is the cost of the directed edge ``u -> v`` (finite, ``> 0``). Absent
        entries are non-edges (explicit zeros are rejected). Stored canonically: sorted indices, no
        duplicates (a duplicated ``(u, v)`` keeps its cheapest cost, never the sum).

    Use :meth:`from_edges` to build one from edge lists (duplicate edges keep the cheapest cost).
    """

    offsets: np.ndarray
    adjacency: scipy.sparse.csr_matrix

    def __post_init__(self) -> None:
        offsets = np.asarray(self.offsets)
        if offsets.ndim != 1 or offsets.size < 1 or not np.issubdtype(offsets.dtype, np.integer):
            raise VvnError(f"PointGraph.offsets must be a 1-D integer array (N + 1,), got {offsets.dtype} {offsets.shape}")
        offsets = offsets.astype(np.int64)
        if offsets[0] != 0 or np.any(np.diff(offsets) < 0):
            raise VvnError("PointGraph.offsets must start at 0 and be non-decreasing")
        adj = self.adjacency
        if not scipy.sparse.issparse(adj):
            raise VvnError("PointGraph.adjacency must be a scipy.sparse matrix")
        V = int(offsets[-1])
        if adj.shape != (V, V):
            raise VvnError(f"PointGraph.adjacency has shape {adj.shape}, expected ({V}, {V}) from offsets")
        adj = scipy.sparse.csr_matrix(adj, dtype=np.float64, copy=True)
        if not adj.has_canonical_format:  # duplicate (u, v) entries: keep the cheapest, never the sum
            coo = adj.tocoo()
            u, v, c = coo.row.astype(np.int64), coo.col.astype(np.int64), coo.data
            order = np.lexsort((c, v, u))
            u, v, c = u[order], v[order], c[order]
            first = np.ones(u.size, dtype=bool)
            first[1:] = (u[1:] != u[:-1]) | (v[1:] != v[:-1])
            adj = scipy.sparse.csr_matrix((c[first], (u[first], v[first])), shape=(V, V))
        adj.sort_indices()
        if adj.nnz and (not np.all(np.isfinite(adj.data)) or np.any(adj.data <= 0)):
            bad = int(np.flatnonzero(~(np.isfinite(adj.data) & (adj.data > 0)))[0])
            u = int(np.searchsorted(adj.indptr, bad, side="right") - 1)
            raise VvnError(
                f"PointGraph edge {u} -> {int(adj.indices[bad])} has cost {adj.data[bad]!r}; costs must be finite and > 0"
            )
        adj.indptr = adj.indptr.astype(np.int64)
        adj.indices = adj.indices.astype(np.int32 if V < 2**31 else np.int64)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "adjacency", adj)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_edges(
        cls, offsets: np.ndarray, sources: np.ndarray, targets: np.ndarray, costs: np.ndarray
    ) -> "PointGraph":
        """Graph from edge lists ``sources[e] -> targets[e]`` with ``costs[e]`` (all shape (E,)).

        Duplicate ``(u, v)`` pairs keep the cheapest cost (the shortest-path meaning of a multigraph).
        """
        offsets = np.asarray(offsets, dtype=np.int64)
        V = int(offsets[-1]) if offsets.size else 0
        u = np.asarray(sources, dtype=np.int64).ravel()
        v = np.asarray(targets, dtype=np.int64).ravel()
        c = np.asarray(costs, dtype=np.float64).ravel()
        if not (u.size == v.size == c.size):
            raise VvnError(f"edge lists differ in length: {u.size} sources, {v.size} targets, {c.size} costs")
        if u.size and (u.min() < 0 or v.min() < 0 or u.max() >= V or v.max() >= V):
            raise VvnError(f"edge endpoint out of range [0, {V})")
        if u.size:
            order = np.lexsort((c, v, u))  # by (u, v), cheapest first
            u, v, c = u[order], v[order], c[order]
            first = np.ones(u.size, dtype=bool)
            first[1:] = (u[1:] != u[:-1]) | (v[1:] != v[:-1])
            u, v, c = u[first], v[first], c[first]
        adj = scipy.sparse.csr_matrix((c, (u, v)), shape=(V, V))
        return cls(offsets, adj)

    # ------------------------------------------------------------------ properties
    @property
    def n_objects(self) -> int:
        """N, the number of objects."""
        return int(self.offsets.size - 1)

    @property
    def n_nodes(self) -> int:
        """V, the number of nodes (points of all objects)."""
        return int(self.offsets[-1])

    @property
    def n_edges(self) -> int:
        """Number of directed edges."""
        return int(self.adjacency.nnz)

    @property
    def sizes(self) -> np.ndarray:
        """(N,) int64, points per object ``M_j``."""
        return np.diff(self.offsets)

    def object_of(self, nodes: np.ndarray) -> np.ndarray:
        """Object index of each global node id: (K,) -> (K,) int64."""
        nodes = np.asarray(nodes, dtype=np.int64)
        return np.searchsorted(self.offsets, nodes, side="right") - 1

    def reversed_csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSR arrays ``(indptr (V+1,) int64, indices (E,) int32, data (E,) float64)`` of the transpose.

        Row ``v`` of the transpose lists the edges *into* ``v``; its column indices are sorted.
        """
        rev = self.adjacency.T.tocsr()
        rev.sort_indices()
        return rev.indptr.astype(np.int64), rev.indices.astype(np.int32), rev.data.astype(np.float64)

    def fingerprint(self) -> str:
        """SHA-256 hex digest of the offsets and the canonical CSR arrays (identifies the graph)."""
        h = hashlib.sha256()
        adj = self.adjacency
        for a in (self.offsets, adj.indptr.astype(np.int64), adj.indices.astype(np.int64), adj.data):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()


@dataclass(frozen=True)
class DockingEdges:
    """Edges from the ``T`` points of one test object into the network (paper section 3.2).

    Attributes
    ----------
    indptr : ndarray, shape (T + 1,), int64
        Edges of test point ``t`` are ``indptr[t]:indptr[t + 1]``. A test point may have none.
    nodes : ndarray, shape (E,), int64
        Global node id (PointGraph numbering) each edge points to.
    costs : ndarray, shape (E,), float64
        Edge cost, finite and ``> 0``.
    """

    indptr: np.ndarray
    nodes: np.ndarray
    costs: np.ndarray

    def __post_init__(self) -> None:
        indptr = np.asarray(self.indptr, dtype=np.int64)
        nodes = np.asarray(self.nodes, dtype=np.int64)
        costs = np.asarray(self.costs, dtype=np.float64)
        if indptr.ndim != 1 or indptr.size < 1 or indptr[0] != 0 or np.any(np.diff(indptr) < 0):
            raise VvnError("DockingEdges.indptr must be (T + 1,) non-decreasing and start at 0")
        if nodes.shape != (indptr[-1],) or costs.shape != (indptr[-1],):
            raise VvnError(
                f"DockingEdges: indptr ends at {indptr[-1]} but there are {nodes.size} nodes and {costs.size} costs"
            )
        if costs.size and (not np.all(np.isfinite(costs)) or np.any(costs <= 0)):
            raise VvnError("DockingEdges costs must be finite and > 0")
        if nodes.size and nodes.min() < 0:
            raise VvnError("DockingEdges nodes must be non-negative global node ids")
        object.__setattr__(self, "indptr", indptr)
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "costs", costs)

    @classmethod
    def from_lists(cls, edges) -> "DockingEdges":
        """From ``edges[t] = [(v, w), ...]``: the docking nodes ``v`` and costs ``w`` of test point ``t``."""
        counts = [len(e) for e in edges]
        indptr = np.zeros(len(counts) + 1, dtype=np.int64)
        indptr[1:] = np.cumsum(counts)
        flat = [p for e in edges for p in e]
        nodes = np.array([int(v) for v, _ in flat], dtype=np.int64)
        costs = np.array([float(w) for _, w in flat], dtype=np.float64)
        return cls(indptr, nodes, costs)

    @classmethod
    def from_arrays(cls, points: np.ndarray, nodes: np.ndarray, costs: np.ndarray, n_points: int) -> "DockingEdges":
        """From flat edge arrays: test point ``points[e]`` -> node ``nodes[e]`` with ``costs[e]`` (E,)."""
        points = np.asarray(points, dtype=np.int64)
        if points.size and (points.min() < 0 or points.max() >= n_points):
            raise VvnError(f"DockingEdges test point index out of range [0, {n_points})")
        order = np.argsort(points, kind="stable")
        indptr = np.zeros(n_points + 1, dtype=np.int64)
        indptr[1:] = np.cumsum(np.bincount(points, minlength=n_points))
        return cls(indptr, np.asarray(nodes, dtype=np.int64)[order], np.asarray(costs, dtype=np.float64)[order])

    @property
    def n_points(self) -> int:
        """T, the number of test points."""
        return int(self.indptr.size - 1)

    @property
    def n_edges(self) -> int:
        """E, the number of docking edges."""
        return int(self.nodes.size)

    def points(self) -> np.ndarray:
        """(E,) int64 test point of every edge."""
        return np.repeat(np.arange(self.n_points, dtype=np.int64), np.diff(self.indptr))
