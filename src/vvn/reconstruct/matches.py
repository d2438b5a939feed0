"""Test-time treatment of a target view's matches before they enter the observation matrix (issue 13).

Beyond the paper, each off by default (:class:`vvn.reconstruct.ReconstructionSettings`; off = the
paper's matches, bit for bit). Both act on one target view's alignment to the network,
``location`` (N, T, 2): the match in network image n of the view's grid point t (resized frame of
image n, NaN = none), with ``index`` (N, T) the matched grid point of image n (-1 = none).

Cycle consistency over the network (:func:`cycle_consistency`)
---------------------------------------------------------------
The network stores, for every node a of image j and every image k linked to j, the edge a -> b to
its best match b in k (paper eq. 1, both directions of every linked pair). For a target point t
matched to a in j and to c in k, the stored edge (or edges, both directions) between a and image k
should land near c: ``||x_b - x_c|| <= tol`` (pixels of k's 150-px frame). A match's *consistency*
is the share of its checkable edges (to images where t also has a match) that agree; matches with a
share below ``min_share`` are dropped (NaN), those with fewer than ``min_checks`` checkable edges
are kept. This removes matches that disagree with the network's own edges (random gross errors); it
cannot remove a pull that every edge shares.

Warp de-biasing (:func:`warp_debias`)
-------------------------------------
``vvn eval dense`` shows the matches' errors follow the 2D warp (the matching cost's TPS prior):
``m - g ~ c (w - g) + noise`` with g the truth match, w the warp's prediction, c the *warp
coefficient* (0.4-0.55 at 0-30 degrees falling to ~0.1 at 150-180 on cars). Such a pull compresses
depth in the factorization however many views are averaged, since every view shares it. Solving
for g gives the de-biased match ``m' = m + beta (m - w)``, ``beta = c / (1 - c)`` (unbiased, with
the noise grown by ``1 / (1 - c)``). The target has no keypoints, so w is taken through the target's
nearest docking object d (nearest in pose, already matched: ``m_d``): ``w_n = g_dn(m_d)``, the
network's keypoint warp from d to n (:func:`vvn.geometry.warps.fit_keypoint_warp`). The coefficient
falls with the viewpoint difference theta between d and n: ``c(theta) = c0 (1 - theta / 180)``,
one constant c0 (chosen on a tuning collection, docs/fidelity.md). Nothing here uses truth.
"""

from __future__ import annotations

import numba
import numpy as np

from ..errors import VvnError
from ..geometry.rotations import rotation_angle_deg
from ..geometry.warps import fit_keypoint_warp

__all__ = ["edge_csr", "cycle_consistency", "cycle_filter", "warp_debias"]


def edge_csr(num_nodes: int, src: np.ndarray, dst: np.ndarray, *, symmetric: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """CSR ``(indptr (V+1,), indices (E',))`` of the network's edges, both directions when ``symmetric``."""
    s = np.asarray(src, np.int64)
    d = np.asarray(dst, np.int64)
    if symmetric:
        s, d = np.concatenate([s, d]), np.concatenate([d, s])
    order = np.lexsort((d, s))
    s, d = s[order], d[order]
    indptr = np.zeros(int(num_nodes) + 1, np.int64)
    np.add.at(indptr, s + 1, 1)
    return np.cumsum(indptr), np.ascontiguousarray(d)


@numba.njit(cache=True, nogil=True)
def _cycle_kernel(indptr, indices, node_obj, offsets, positions, index, tol2):  # pragma: no cover - numba
    N, T = index.shape
    agree = np.zeros((N, T), np.int64)
    checks = np.zeros((N, T), np.int64)
    for t in range(T):
        for j in range(N):
            if index[j, t] < 0:
                continue
            a = offsets[j] + index[j, t]
            for e in range(indptr[a], indptr[a + 1]):
                b = indices[e]
                k = node_obj[b]
                if k == j or index[k, t] < 0:
                    continue
                c = offsets[k] + index[k, t]
                dx = positions[b, 0] - positions[c, 0]
                dy = positions[b, 1] - positions[c, 1]
                checks[j, t] += 1
                if dx * dx + dy * dy <= tol2:
                    agree[j, t] += 1
    return agree, checks


def cycle_consistency(
    index: np.ndarray,
    offsets: np.ndarray,
    positions: np.ndarray,
    csr: tuple[np.ndarray, np.ndarray],
    tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Agreeing and checkable network edges of every match (module docstring).

    Parameters
    ----------
    index : (N, T) int matched grid point of each target point in each network image, -1 = none.
    offsets : (N+1,) node offsets of the network images; positions : (V, 2) node positions.
    csr : :func:`edge_csr` of the network's edges.
    tol : distance (pixels of the image's resized frame) under which an edge agrees.

    Returns
    -------
    agree, checks : (N, T) int64 counts.
    """
    idx = np.ascontiguousarray(np.asarray(index, np.int64))
    off = np.ascontiguousarray(np.asarray(offsets, np.int64))
    node_obj = np.repeat(np.arange(len(off) - 1, dtype=np.int64), np.diff(off))
    pos = np.ascontiguousarray(np.asarray(positions, np.float64))
    if idx.ndim != 2 or idx.shape[0] != len(off) - 1:
        raise VvnError(f"match index must have shape ({len(off) - 1}, T), got {idx.shape}")
    return _cycle_kernel(np.asarray(csr[0], np.int64), np.asarray(csr[1], np.int64), node_obj, off, pos, idx,
                         float(tol) ** 2)


def cycle_filter(
    location: np.ndarray,
    index: np.ndarray,
    offsets: np.ndarray,
    positions: np.ndarray,
    csr: tuple[np.ndarray, np.ndarray],
    tol: float,
    min_share: float = 0.5,
    min_checks: int = 3,
) -> np.ndarray:
    """(N, T, 2) ``location`` with the cycle-inconsistent matches set to NaN (module docstring)."""
    agree, checks = cycle_consistency(index, offsets, positions, csr, tol)
    bad = (checks >= int(min_checks)) & (agree < float(min_share) * checks)
    out = np.array(location, dtype=np.float64, copy=True)
    out[bad] = np.nan
    return out


def warp_debias(
    location: np.ndarray,
    docking_object: int,
    keypoints: np.ndarray,
    boxes: np.ndarray,
    rotations: np.ndarray,
    c0: float,
) -> np.ndarray:
    """(N, T, 2) de-biased matches ``m + beta (m - g_dn(m_d))`` (module docstring).

    Parameters
    ----------
    location : (N, T, 2) matches of the target view (resized frames), NaN = none.
    docking_object : d, the target view's nearest docking object (its matches ``location[d]``).
    keypoints : (N, Z, 2) network keypoints (resized frames); boxes : (N, 4); rotations : (N, 3, 3).
    c0 : the warp coefficient at theta = 0, in [0, 1).

    Image d itself, and matches whose ``m_d`` is missing, are unchanged.
    """
    if not (0.0 <= c0 < 1.0):
        raise VvnError(f"warp_debias setting must be in [0, 1), got {c0!r}")
    loc = np.asarray(location, np.float64)
    out = loc.copy()
    if c0 == 0.0:
        return out
    d = int(docking_object)
    R = np.asarray(rotations, np.float64)
    theta = rotation_angle_deg(R @ R[d].T)
    md = loc[d]
    for n in range(loc.shape[0]):
        c = c0 * max(0.0, 1.0 - float(theta[n]) / 180.0)
        if n == d or c == 0.0:
            continue
        ok = np.isfinite(md).all(1) & np.isfinite(loc[n]).all(1)
        if not ok.any():
            continue
        g = fit_keypoint_warp(keypoints[d], keypoints[n], boxes[d], boxes[n])
        w = g(md[ok])
        beta = c / (1.0 - c)
        out[n, ok] = loc[n, ok] + beta * (loc[n, ok] - w)
    return out
