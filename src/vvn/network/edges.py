"""The edges of the virtual view network (paper sec. 3.1): pose links, alpha and matching costs.

Links
-----
Each object is linked to its ``k`` nearest objects in pose, ``||log(R_i R_j^T)||_F`` on the
*estimated* cameras (mirrors get the mirrored camera). The link set is made symmetric (``{i, j}`` is
linked when j is among i's k nearest *or* i among j's), so every object has at least k neighbours and
edges run both ways; each unordered pair is matched once.

Edges
-----
For a linked pair (i, j) and points u of i, v of j, the matching cost (paper eq. 1) is

    E(u, v) = ||d_u - d_v|| + alpha * (||x_v - g_ij(x_u)|| + ||x_u - g_ji(x_v)||)

with ``g_ij`` the thin-plate spline mapping i's keypoints onto j's (fit on the keypoints visible in
both; the affine map between the two bounding boxes when fewer than three distinct non-collinear
keypoints are shared, see :mod:`vvn.geometry.warps`) in the paper; by default (``BuildSettings.prior =
"depth"``, beyond the paper) ``g_ij`` is the keypoint-depth prior of :mod:`vvn.network.depth_prior`,
which lifts i's grid points to 3D and projects them into j. E is the same matrix seen from either side, so
one (M_i, M_j) matrix gives both edge sets: a directed edge from every u of i to ``argmin_v E(u, v)``
and from every v of j to ``argmin_u E(u, v)`` (ties go to the lowest index). The argmins are taken
in float32 by one fused numba pass over the descriptor Gram matrix (E is never stored; BLAS runs one
thread per worker thread, which is far faster than BLAS's own threading on these small products);
the stored cost of each chosen edge is recomputed in float64. Costs are floored at ``MIN_COST`` so
every edge is strictly positive. The pairs are independent and run on ``threads`` worker threads;
the result does not depend on their number.

alpha
-----
The warp term is in pixels of the resized frame and the descriptor term in descriptor units, so the
default is ``alpha = alpha_scale * median_descriptor_distance / height``: a warp misfit of one
object height (both directions together) weighs ``alpha_scale`` typical descriptor distances.
``median_descriptor_distance`` is the median of ``||d_u - d_v||`` over ``median_samples`` random node
pairs from different objects (seeded); ``height`` is the median resized-frame height (150).
The paper gives no value. ``alpha_scale = 4`` (:data:`DEFAULT_ALPHA_SCALE`) was chosen on a
*validation* split of training models only (car CAD renders, 24 views each: a network of car01,
car03, car06, aligned to car08's views; the test model car04 was never used): keypoint-transfer
error (paper eq. 5) and dense 3D correspondence error both fall as alpha_scale grows from 0.5 to 4
(mean keypoint error 67 -> 55 -> 45 -> 41 px for 0.5, 1, 2, 4; dense 0.26 -> 0.21 object units)
and flatten beyond (8: 39 px / 0.208, 16: 38.5 px / 0.204), so 4 is the smallest value that takes
most of the gain while the descriptors still decide between nearby points (10 px of misfit weighs
about a quarter of a typical descriptor distance). Passing ``alpha`` overrides it.

"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import numba
import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import VvnError
from ..geometry.rotations import pairwise_pose_distance
from ..geometry.warps import COLLINEAR_TOL, DUPLICATE_TOL, fit_keypoint_warp
from ..progress import bar as progress_bar
from .model import NetworkObject

__all__ = [
    "pose_neighbours",
    "median_descriptor_distance",
    "default_alpha",
    "pair_costs",
    "build_edges",
    "DEFAULT_K",
    "MIN_COST",
    "DEFAULT_ALPHA_SCALE",
]

#: Pose neighbours per network object (the paper's k = 30).
DEFAULT_K = 30
#: Floor on edge costs: shortest-path code needs strictly positive weights.
MIN_COST = 1e-9
#: The constant c of the default ``alpha = c * median descriptor distance / height`` (see above).
DEFAULT_ALPHA_SCALE = 4.0


def pose_neighbours(rotations: np.ndarray, k: int) -> np.ndarray:
    """Symmetric k-nearest-neighbour links in pose.

    Parameters
    ----------
    rotations : (N, 3, 3) rotations.
    k : neighbours per object (clipped to N - 1).

    Returns
    -------
    (P, 2) int64 unordered pairs ``i < j``, sorted, such that j is among i's k nearest objects in
    ``||log(R_i R_j^T)||_F`` or i among j's (ties broken by the lower index).
    """
    R = np.asarray(rotations, dtype=np.float64)
    N = len(R)
    if N < 2:
        return np.zeros((0, 2), dtype=np.int64)
    k = min(int(k), N - 1)
    D = pairwise_pose_distance(R)
    np.fill_diagonal(D, np.inf)
    nn = np.argsort(D, axis=1, kind="stable")[:, :k]
    i = np.repeat(np.arange(N), k)
    j = nn.reshape(-1)
    a, b = np.minimum(i, j), np.maximum(i, j)
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    return pairs.astype(np.int64)


def median_descriptor_distance(
    descriptors: np.ndarray, offsets: np.ndarray, samples: int = 20000, seed: int = 0
) -> float:
    """Median ``||d_u - d_v||`` over ``samples`` random node pairs from different objects.

    Parameters
    ----------
    descriptors : (V, D) node descriptors; offsets : (N+1,) object node offsets.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    V = int(offsets[-1])
    if len(offsets) < 3 or V < 2:
        raise VvnError("need at least two network objects to scale alpha")
    obj = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    rng = np.random.default_rng(seed)
    u = rng.integers(0, V, size=samples)
    v = rng.integers(0, V, size=samples)
    keep = obj[u] != obj[v]
    u, v = u[keep], v[keep]
    if len(u) == 0:
        raise VvnError("could not sample descriptor pairs from different objects")
    d = np.linalg.norm(np.asarray(descriptors[u], np.float64) - np.asarray(descriptors[v], np.float64), axis=1)
    return float(np.median(d))


def default_alpha(median_distance: float, height: float, alpha_scale: float = DEFAULT_ALPHA_SCALE) -> float:
    """``alpha_scale * median_distance / height`` (see the module docstring)."""
    return float(alpha_scale * median_distance / height)


def _sqdist32(a: np.ndarray, b: np.ndarray, a2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    d = a @ b.T
    d *= -2.0
    d += a2[:, None]
    d += b2[None, :]
    np.maximum(d, 0.0, out=d)
    return d


def _pointdist32(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    dx = p[:, None, 0] - q[None, :, 0]
    dy = p[:, None, 1] - q[None, :, 1]
    return np.sqrt(dx * dx + dy * dy)


def pair_costs(
    a: NetworkObject,
    b: NetworkObject,
    alpha: float,
    *,
    duplicate_tol: float = DUPLICATE_TOL,
    collinear_tol: float = COLLINEAR_TOL,
    exact: bool = True,
    prior=None,
    ij: tuple[int, int] | None = None,
) -> np.ndarray:
    """The full matching-cost matrix E (M_a, M_b) of paper eq. 1 between two objects.

    ``exact=True`` computes it in float64 (reference for tests); the build uses the float32 path.
    ``prior`` (a :class:`vvn.network.depth_prior.DepthPrior`) with ``ij`` (the two objects' indices
    in it) replaces the keypoint TPS by the keypoint-depth prior.
    """
    xa = np.asarray(a.positions, np.float64)
    xb = np.asarray(b.positions, np.float64)
    if prior is None:
        gab = fit_keypoint_warp(a.keypoints, b.keypoints, a.box, b.box, duplicate_tol=duplicate_tol, collinear_tol=collinear_tol)
        gba = fit_keypoint_warp(b.keypoints, a.keypoints, b.box, a.box, duplicate_tol=duplicate_tol, collinear_tol=collinear_tol)
        ga, gb = gab(xa), gba(xb)
    else:
        if ij is None:
            raise VvnError("pair_costs with a prior needs the objects' indices ij")
        ga, gb = prior.predict(ij[0], ij[1])[0], prior.predict(ij[1], ij[0])[0]
    dt = np.float64 if exact else np.float32
    da = np.asarray(a.descriptors, dt)
    db = np.asarray(b.descriptors, dt)
    if exact:
        desc = np.sqrt(((da[:, None, :] - db[None, :, :]) ** 2).sum(-1))
        w1 = np.linalg.norm(xb[None, :, :] - ga[:, None, :], axis=-1)
        w2 = np.linalg.norm(xa[:, None, :] - gb[None, :, :], axis=-1)
        return desc + alpha * (w1 + w2)
    desc = np.sqrt(_sqdist32(da, db, (da * da).sum(1), (db * db).sum(1)))
    w = _pointdist32(ga.astype(np.float32), xb.astype(np.float32))
    w += _pointdist32(xa.astype(np.float32), gb.astype(np.float32))
    w *= np.float32(alpha)
    w += desc
    return w


@numba.njit(cache=True, nogil=True)
def _pair_argmins(G, a2, b2, ga, xb, xa, gb, alpha):  # pragma: no cover - numba
    """Row and column argmins of E = sqrt(max(a2 + b2 - 2G, 0)) + alpha (|ga_u - xb_v| + |xa_u - gb_v|).

    G (Mi, Mj) float32 = d_i @ d_j.T; a2 (Mi,), b2 (Mj,) squared norms; ga, xa (Mi, 2), xb, gb
    (Mj, 2) float32. One fused pass, E is never stored; ties go to the lowest index (as np.argmin).
    """
    Mi, Mj = G.shape
    vstar = np.zeros(Mi, np.int64)
    ustar = np.zeros(Mj, np.int64)
    colbest = np.full(Mj, np.inf, np.float32)
    for u in range(Mi):
        rb = np.float32(np.inf)
        rv = 0
        gx, gy = ga[u, 0], ga[u, 1]
        px, py = xa[u, 0], xa[u, 1]
        au = a2[u]
        for v in range(Mj):
            sq = au + b2[v] - np.float32(2.0) * G[u, v]
            if sq < 0:
                sq = np.float32(0.0)
            dx1 = gx - xb[v, 0]
            dy1 = gy - xb[v, 1]
            dx2 = px - gb[v, 0]
            dy2 = py - gb[v, 1]
            e = np.sqrt(sq) + alpha * (np.sqrt(dx1 * dx1 + dy1 * dy1) + np.sqrt(dx2 * dx2 + dy2 * dy2))
            if e < rb:
                rb = e
                rv = v
            if e < colbest[v]:
                colbest[v] = e
                ustar[v] = u
        vstar[u] = rv
    return vstar, ustar


def _exact_costs(du, dv, xv, gu, xu, gv, alpha) -> np.ndarray:
    desc = np.linalg.norm(np.asarray(du, np.float64) - np.asarray(dv, np.float64), axis=1)
    w = np.linalg.norm(xv - gu, axis=1) + np.linalg.norm(xu - gv, axis=1)
    return np.maximum(desc + alpha * w, MIN_COST)


def build_edges(
    objects: Sequence[NetworkObject],
    pairs: np.ndarray,
    alpha: float,
    *,
    duplicate_tol: float = DUPLICATE_TOL,
    collinear_tol: float = COLLINEAR_TOL,
    threads: int = 2,
    progress: bool = True,
    prior=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    """Directed argmin edges for every linked pair.

    Parameters
    ----------
    objects : the N network objects.
    pairs : (P, 2) linked pairs ``i < j``.
    alpha : warp weight.
    prior : None for the paper's keypoint TPS ``g_ij``; a :class:`vvn.network.depth_prior.DepthPrior`
        of these objects for the keypoint-depth prior (beyond the paper).
    threads : worker threads over the pairs (the GEMM and the fused argmin kernel release the GIL;
        BLAS is held to one thread per worker, which is much faster than BLAS's own threading on
        these small products). The result does not depend on it.

    Returns
    -------
    src, dst : (E,) int64 node indices; cost : (E,) float64 > 0; stats : counts of warps by kind
        (``tps``/``box_affine``, or ``depth``/``depth_tps`` with the depth prior).
    Edges are grouped by pair, in pair order: first i -> j (by u), then j -> i (by v).
    """
    sizes = np.array([len(o.positions) for o in objects], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    per_pair = sizes[pairs[:, 0]] + sizes[pairs[:, 1]]
    starts = np.concatenate([[0], np.cumsum(per_pair)])
    E = int(starts[-1])
    src = np.empty(E, dtype=np.int64)
    dst = np.empty(E, dtype=np.int64)
    cost = np.empty(E, dtype=np.float64)
    kinds = np.zeros((len(pairs), 2), dtype=np.int8)  # 1 = tps, 0 = box affine
    d32 = [np.ascontiguousarray(o.descriptors, dtype=np.float32) for o in objects]
    n32 = [(d * d).sum(1) for d in d32]
    x64 = [np.asarray(o.positions, dtype=np.float64) for o in objects]
    x32 = [x.astype(np.float32) for x in x64]
    alpha32 = np.float32(alpha)

    def one(p: int) -> None:
        i, j = int(pairs[p, 0]), int(pairs[p, 1])
        a, b = objects[i], objects[j]
        if prior is None:
            gab = fit_keypoint_warp(a.keypoints, b.keypoints, a.box, b.box, duplicate_tol=duplicate_tol, collinear_tol=collinear_tol)
            gba = fit_keypoint_warp(b.keypoints, a.keypoints, b.box, a.box, duplicate_tol=duplicate_tol, collinear_tol=collinear_tol)
            kinds[p] = (gab.kind == "tps", gba.kind == "tps")
            ga = gab(x64[i])  # (Mi, 2) g_ij(x_u)
            gb = gba(x64[j])  # (Mj, 2) g_ji(x_v)
        else:
            ga, ka = prior.predict(i, j)
            gb, kb = prior.predict(j, i)
            kinds[p] = (ka == "depth_tps", kb == "depth_tps")
        G = d32[i] @ d32[j].T
        vstar, ustar = _pair_argmins(G, n32[i], n32[j], ga.astype(np.float32), x32[j], x32[i],
                                     gb.astype(np.float32), alpha32)
        Mi, Mj = len(vstar), len(ustar)
        pos = int(starts[p])
        src[pos : pos + Mi] = offsets[i] + np.arange(Mi)
        dst[pos : pos + Mi] = offsets[j] + vstar
        cost[pos : pos + Mi] = _exact_costs(d32[i], d32[j][vstar], x64[j][vstar], ga, x64[i], gb[vstar], alpha)
        pos += Mi
        src[pos : pos + Mj] = offsets[j] + np.arange(Mj)
        dst[pos : pos + Mj] = offsets[i] + ustar
        cost[pos : pos + Mj] = _exact_costs(d32[i][ustar], d32[j], x64[j], ga[ustar], x64[i][ustar], gb, alpha)

    threads = max(1, int(threads))
    with threadpool_limits(limits=1, user_api="blas"), \
            progress_bar(total=len(pairs), desc="network edges", unit="pair", progress=progress) as bar:
        if threads == 1:
            for p in range(len(pairs)):
                one(p)
                bar.update(1)
        else:
            with ThreadPoolExecutor(threads) as ex:
                for _ in ex.map(one, range(len(pairs))):
                    bar.update(1)
    tps = int(kinds.sum())
    if prior is not None:
        return src, dst, cost, {"depth_tps": tps, "depth": int(2 * len(pairs) - tps)}
    return src, dst, cost, {"tps": tps, "box_affine": int(2 * len(pairs) - tps)}

