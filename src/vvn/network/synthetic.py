"""Synthetic VVN-shaped networks without images, for benchmarks and tests.

:func:`synthetic_network` makes a network of the paper's shape (objects linked to their ``k``
nearest objects in pose, every point with one out-edge to its cheapest point of each linked object);
:func:`synthetic_docking` docks a synthetic test object to it (10 nearest objects in pose,
optionally only the cheapest incoming edge per docking point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse

from ..errors import VvnError
from ..geometry.rotations import pairwise_pose_distance, random_rotations
from .edges import DEFAULT_K
from .graph import DockingEdges, PointGraph

__all__ = [
    "SyntheticNetwork",
    "synthetic_network",
    "synthetic_docking",
]


@dataclass(frozen=True)
class SyntheticNetwork:
    """A VVN-shaped network without images (for benchmarks and tests).

    Attributes
    ----------
    graph : PointGraph
        N objects of M points each, ``V = N * M`` nodes.
    rotations : ndarray, shape (N, 3, 3)
        Object poses (uniformly random rotations).
    positions : ndarray, shape (V, 2), float64
        2D location (x, y) of every point in its 150-px-tall image frame.
    descriptors : ndarray, shape (V, D), float32
        Synthetic appearance descriptors.
    neighbours : ndarray, shape (N, k), int64
        The k objects each object is linked to (nearest in pose, nearest first).
    seed, alpha, quantum : int, float, float
        Generation settings (``quantum`` > 0 rounds costs up to multiples of it; 0 = continuous).
    """

    graph: PointGraph
    rotations: np.ndarray
    positions: np.ndarray
    descriptors: np.ndarray
    neighbours: np.ndarray
    seed: int
    alpha: float
    quantum: float


def _object_points(rng: np.random.Generator, rotation: np.ndarray, m: int, freqs: np.ndarray, phases: np.ndarray):
    """Latent surface points of one object, their 2D positions (m, 2) and descriptors (m, D)."""
    c = rng.normal(size=(m, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    c *= np.array([1.0, 0.6, 0.4])  # an ellipsoid "class shape"
    cam = c @ rotation.T
    xy = cam[:, :2] * 60.0 + 75.0
    desc = np.cos(c @ freqs + phases) + 0.15 * rng.normal(size=(m, freqs.shape[1]))
    return xy, desc.astype(np.float32)


@numba.njit(cache=True, nogil=True)
def _argmin_costs(desc_a, xy_a, desc_b, xy_b, alpha, quantum):  # pragma: no cover - numba
    """For every row u of a: (argmin over v of b, cost) with cost = |d_u - d_v| + alpha |x_u - x_v|."""
    na, nb, dd = desc_a.shape[0], desc_b.shape[0], desc_a.shape[1]
    best = np.empty(na, dtype=np.int64)
    cost = np.empty(na, dtype=np.float64)
    for u in range(na):
        bc = np.inf
        bv = -1
        for v in range(nb):
            s = 0.0
            for k in range(dd):
                t = np.float64(desc_a[u, k]) - np.float64(desc_b[v, k])
                s += t * t
            dx = xy_a[u, 0] - xy_b[v, 0]
            dy = xy_a[u, 1] - xy_b[v, 1]
            c = np.sqrt(s) + alpha * np.sqrt(dx * dx + dy * dy) + 1e-3
            if quantum > 0:
                c = np.ceil(c / quantum) * quantum
            if c < bc:
                bc = c
                bv = v
        best[u] = bv
        cost[u] = bc
    return best, cost


@numba.njit(cache=True, parallel=True)
def _link_all(desc, xy, offsets, neighbours, alpha, quantum):  # pragma: no cover - numba
    n, k = neighbours.shape
    m_total = offsets[-1]
    tgt = np.empty((m_total, k), dtype=np.int64)
    cst = np.empty((m_total, k), dtype=np.float64)
    for i in numba.prange(n):
        a0, a1 = offsets[i], offsets[i + 1]
        for q in range(k):
            j = neighbours[i, q]
            b0, b1 = offsets[j], offsets[j + 1]
            best, cost = _argmin_costs(desc[a0:a1], xy[a0:a1], desc[b0:b1], xy[b0:b1], alpha, quantum)
            for r in range(a1 - a0):
                tgt[a0 + r, q] = b0 + best[r]
                cst[a0 + r, q] = cost[r]
    return tgt, cst


def _class_field(seed: int, dim: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng([seed, 7])
    return rng.normal(scale=2.0, size=(3, dim)), rng.uniform(0, 2 * np.pi, size=dim)


def synthetic_network(
    objects: int,
    points: int,
    k: int = DEFAULT_K,
    *,
    seed: int = 0,
    descriptor_dim: int = 8,
    alpha: float = 0.01,
    quantum: float = 0.0,
) -> SyntheticNetwork:
    """A network shaped like the paper's, with synthetic appearance.

    Every object gets a uniformly random pose; its ``points`` latent surface points (on a common
    ellipsoid) project to 2D positions, and descriptors are a smooth random function of the latent
    point plus noise. Each object is linked to its ``k`` nearest objects in pose
    (``||log(R_i R_j^T)||_F``, ties by index), and every point ``u`` of object ``i`` gets one directed
    edge to its cheapest point ``v`` of each linked object ``j`` (first minimum on ties) with cost
    ``||d_u - d_v|| + alpha * ||x_u - x_v|| + 1e-3`` (> 0). With ``quantum > 0`` each cost is rounded up
    to a multiple of ``quantum``: choose a power of two to make path sums exact in float64 and
    exact ties frequent (used to test the tie rule).

    Parameters
    ----------
    objects, points : int
        N objects of M points each (``V = N * M``).
    k : int
        Pose neighbours per object (clipped to ``objects - 1``).
    seed : int
        Everything is deterministic given the seed.

    Returns
    -------
    SyntheticNetwork
    """
    if objects < 1 or points < 1:
        raise VvnError(f"synthetic network needs objects >= 1 and points >= 1, got {objects} x {points}")
    if k < 0:
        raise VvnError(f"k must be >= 0, got {k}")
    k = min(k, objects - 1)
    rng = np.random.default_rng(seed)
    rotations = random_rotations(objects, seed)
    freqs, phases = _class_field(seed, descriptor_dim)
    xy = np.empty((objects * points, 2))
    desc = np.empty((objects * points, descriptor_dim), dtype=np.float32)
    for i in range(objects):
        xy[i * points : (i + 1) * points], desc[i * points : (i + 1) * points] = _object_points(
            rng, rotations[i], points, freqs, phases
        )
    offsets = np.arange(objects + 1, dtype=np.int64) * points
    dist = pairwise_pose_distance(rotations)
    np.fill_diagonal(dist, np.inf)
    neighbours = np.argsort(dist, axis=1, kind="stable")[:, :k].astype(np.int64)
    if k > 0:
        tgt, cst = _link_all(desc, xy, offsets, neighbours, float(alpha), float(quantum))
        src = np.repeat(np.arange(objects * points, dtype=np.int64), k)
        graph = PointGraph.from_edges(offsets, src, tgt.ravel(), cst.ravel())
    else:
        V = objects * points
        graph = PointGraph(offsets, scipy.sparse.csr_matrix((V, V)))
    return SyntheticNetwork(graph, rotations, xy, desc, neighbours, int(seed), float(alpha), float(quantum))


def synthetic_docking(
    net: SyntheticNetwork,
    seed: int,
    *,
    points: int | None = None,
    docking: int = 10,
    cheapest_incoming: bool = True,
    rotation: np.ndarray | None = None,
) -> tuple[DockingEdges, np.ndarray]:
    """Dock a new synthetic test object to ``net`` (paper section 3.2, synthetic costs).

    The test object (pose ``rotation``, random by ``seed`` if None) is matched to its ``docking``
    nearest objects in pose: every test point gets an edge to its cheapest point of each docking
    object, with the network's cost model. With ``cheapest_incoming`` (the paper's rule) each docking
    point keeps only its cheapest incoming edge (ties: lowest test point), which can leave a test
    point with no edge at all.

    Returns
    -------
    edges : DockingEdges
        T = ``points`` (default: the network's M) test points.
    docking_objects : ndarray, shape (docking,), int64
        The docking objects, nearest first.
    """
    graph = net.graph
    m = int(points if points is not None else graph.sizes.max())
    rng = np.random.default_rng([seed, 1234567])
    if rotation is None:
        rotation = random_rotations(1, int(rng.integers(2**31)))[0]
    freqs, phases = _class_field(net.seed, net.descriptors.shape[1])
    xy_t, desc_t = _object_points(rng, rotation, m, freqs, phases)
    dist = pairwise_pose_distance(rotation[None], net.rotations)[0]
    dock = np.argsort(dist, kind="stable")[: min(docking, graph.n_objects)].astype(np.int64)
    src, tgt, cst = [], [], []
    for j in dock:
        b0, b1 = graph.offsets[j], graph.offsets[j + 1]
        if b1 == b0:
            continue
        best, cost = _argmin_costs(desc_t, xy_t, net.descriptors[b0:b1], net.positions[b0:b1], net.alpha, net.quantum)
        src.append(np.arange(m, dtype=np.int64))
        tgt.append(b0 + best)
        cst.append(cost)
    src = np.concatenate(src) if src else np.zeros(0, np.int64)
    tgt = np.concatenate(tgt) if tgt else np.zeros(0, np.int64)
    cst = np.concatenate(cst) if cst else np.zeros(0)
    if cheapest_incoming and src.size:
        order = np.lexsort((src, cst, tgt))  # by target, cheapest first, then lowest test point
        keep = np.ones(order.size, dtype=bool)
        keep[1:] = tgt[order][1:] != tgt[order][:-1]
        sel = order[keep]
        src, tgt, cst = src[sel], tgt[sel], cst[sel]
    return DockingEdges.from_arrays(src, tgt, cst, m), dock
