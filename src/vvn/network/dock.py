"""Dock a test object to the network (paper sec. 3.2).

A test object seen with rotation ``R`` (object -> camera; given, predicted or ground truth) is matched
to the ``n`` network objects nearest to it in pose, ``||log(R R_j^T)||_F`` (paper: n = 10; default
n = 5, see :class:`DockSettings`). Keypoints
are unknown at test time, so the thin-plate splines of the matching cost are replaced by the affine
map ``h`` between the test object's and the docking object's bounding boxes (an anisotropic scaling,
:func:`vvn.geometry.warps.box_affine`). Because the box map is symmetric (``h_ji = h_ij^{-1}`` and
both directions measure the same misfit up to the boxes' scale ratio), a single term is used:

    E(t, v) = ||d_t - d_v|| + alpha * ||x_v - h(x_t)||

with the network's alpha (``settings.json``), ``x_t`` in the test features' resized frame and
``x_v`` in the docking object's resized frame. Every test point t gets one candidate edge per
docking object, to ``argmin_v E(t, v)`` (ties to the lowest index). Then the docking rule:

* ``"cheapest_incoming"`` (the paper's rule, default): each docking node keeps only its cheapest
  incoming candidate (ties to the lowest test point index). A test point whose candidates all lost
  has no edge at all; alignment then reports it as unmatched (index -1, cost inf).
* ``"all"``: every candidate is kept (each test point has one edge into each docking object).

All costs are computed in float64 and floored at :data:`vvn.network.edges.MIN_COST`.

With ``DockSettings.prior = "depth"`` (beyond the paper) ``h(x_t)`` is not the box map but the test
grid lifted to 3D through the class's keypoint shape and vote hull, seen with the test rotation, and
projected into the docking object (:func:`vvn.network.depth_prior.lift_test_view`), with weight
``0.5 alpha`` (:data:`DEPTH_DOCK_ALPHA_SCALE`; ``0.25 alpha``, :data:`THIN_DOCK_ALPHA_SCALE`, on
networks of the thin objects' 3-px grid). ``DockSettings(prior="box")`` is the paper's. The
default ``"auto"`` follows the network: ``"depth"`` on a network built with the depth prior,
``"box"`` on one built with the paper's (:func:`resolve_dock_settings`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numba
import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import VvnError
from ..features.extract import THIN_STRIDE
from ..geometry.rotations import pairwise_pose_distance
from ..geometry.warps import box_affine
from .depth_prior import network_prior_auto, network_prior_kind
from .edges import MIN_COST
from .model import Network

__all__ = ["DOCK_RULES", "DOCK_PRIORS", "DockSettings", "dock_settings", "resolve_dock_settings", "Docking",
           "docking_objects", "dock", "cheapest_incoming"]

DOCK_RULES = ("cheapest_incoming", "all")
DOCK_PRIORS = ("auto", "box", "depth")
#: The depth docking prior's default weight (x the network's alpha), chosen on the tuning collections.
DEPTH_DOCK_ALPHA_SCALE = 0.5
#: Its weight on networks built on the thin objects' grid (stride :data:`vvn.features.THIN_STRIDE`
#: or finer; session 22, docs/fidelity.md section 2w): on all six tuning sets of thin objects the
#: reconstructions' Chamfer was 2-10% lower at 0.25 than at 0.5, and the procedural tuning chairs'
#: keypoint transfer stayed 23-53% below the paper's method in every bin.
THIN_DOCK_ALPHA_SCALE = 0.25


@dataclass(frozen=True)
class DockSettings:
    """Docking settings.

    Attributes
    ----------
    objects : number of docking objects, nearest in pose. Default 5; the paper's 10 is
        ``DockSettings(objects=10)`` (``--docking-objects 10``). Chosen on a tuning collection that
        shares no model with any evaluation set (procedural car, seed 7, 40 objects): 5 objects
        lowered the keypoint-transfer error in every viewpoint bin (by 18-33%) and the dense
        correspondence error in every bin (docs/fidelity.md).
    rule : "cheapest_incoming" (paper) or "all" (see the module docstring).
    alpha_scale : beyond the paper: the docking prior's weight is ``alpha_scale`` times the
        network's alpha (1 = the paper: the network's alpha); lower trusts the descriptors more at
        docking. None (default): 1 with the box prior, :data:`DEPTH_DOCK_ALPHA_SCALE` with the
        depth prior, :data:`THIN_DOCK_ALPHA_SCALE` with the depth prior on a network whose grid is
        the thin objects' (resolved against the network, :func:`resolve_dock_settings`).
    prior : ``"depth"`` (beyond the paper: the test grid lifted through the class's keypoint shape
        and vote hull seen with the test rotation and projected into each docking object,
        :func:`vvn.network.depth_prior.lift_test_view`), ``"box"`` (the paper: the affine map
        between the bounding boxes) or ``"auto"`` (default: ``"depth"`` on a network built with the
        depth prior, ``"box"`` on one built with the paper's TPS; :func:`resolve_dock_settings`).
        The depth prior and its weight were chosen on the tuning collections (procedural car and
        chair seed 7, CAD aeroplane; docs/fidelity.md section 2d). Forced onto a network built with
        the paper's prior, which has no vote hull, it lifts the test grid through the keypoint shape
        alone.
    """

    objects: int = 5
    rule: str = "cheapest_incoming"
    alpha_scale: float | None = None
    prior: str = "auto"

    @property
    def weight(self) -> float:
        """The docking prior's weight relative to the network's alpha (``alpha_scale`` resolved; for
        ``prior="auto"``, resolve the settings against the network first)."""
        if self.alpha_scale is not None:
            return float(self.alpha_scale)
        if self.prior == "auto":
            raise VvnError("the docking prior 'auto' has no weight until resolved against a network "
                           "(vvn.network.dock.resolve_dock_settings)")
        return DEPTH_DOCK_ALPHA_SCALE if self.prior == "depth" else 1.0

    def __post_init__(self) -> None:
        if int(self.objects) != self.objects or self.objects < 1:
            raise VvnError(f"docking objects setting must be a positive integer, got {self.objects!r}")
        if self.alpha_scale is not None and not (np.isfinite(self.alpha_scale) and self.alpha_scale >= 0):
            raise VvnError(f"docking alpha_scale setting must be >= 0, got {self.alpha_scale!r}")
        if self.rule not in DOCK_RULES:
            raise VvnError(f"dock rule setting must be one of {DOCK_RULES}, got {self.rule!r}")
        if self.prior not in DOCK_PRIORS:
            raise VvnError(f"docking prior setting must be one of {DOCK_PRIORS}, got {self.prior!r}")


def resolve_dock_settings(settings: DockSettings, net_settings: dict) -> DockSettings:
    """``settings`` with ``prior="auto"`` replaced by the network's own kind (``net_settings`` is a
    network's ``settings.json``): ``"depth"`` when its edges used the depth prior or when
    ``BuildSettings.prior = "auto"`` chose TPS edges (the keypoint lift then docks: session 16), else
    ``"box"`` (the paper's TPS network); and the depth prior's weight left None set to
    :data:`THIN_DOCK_ALPHA_SCALE` on a network whose grid step is :data:`vvn.features.THIN_STRIDE`
    or finer (the renders of thin objects: their descriptors should have more say at docking;
    session 22), else left to :attr:`DockSettings.weight` (0.5)."""
    if settings.prior == "auto":
        depth = network_prior_kind(net_settings) == "depth" or network_prior_auto(net_settings)
        settings = replace(settings, prior="depth" if depth else "box")
    stride = net_settings.get("stride")
    if settings.alpha_scale is None and settings.prior == "depth" and stride is not None and stride <= THIN_STRIDE:
        settings = replace(settings, alpha_scale=THIN_DOCK_ALPHA_SCALE)
    return settings


def dock_settings(objects: int | None = None, prior: str | None = None, weight: float | None = None) -> DockSettings:
    """:class:`DockSettings` with the given number of objects, prior and prior weight (``alpha_scale``),
    the defaults for None."""
    kw = {k: v for k, v in (("objects", objects), ("prior", prior), ("alpha_scale", weight)) if v is not None}
    return DockSettings(**kw)


@dataclass(frozen=True, eq=False)
class Docking:
    """The docking edges of one test object.

    Attributes
    ----------
    objects : (n,) int64 docking object indices, nearest in pose first.
    src : (E,) int64 test point index of each edge, in [0, num_points).
    dst : (E,) int64 network node index of each edge.
    cost : (E,) float64 > 0 edge costs.
    num_points : T, the number of test points.
    rule : the docking rule that selected the edges.
    """

    objects: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    cost: np.ndarray
    num_points: int
    rule: str

    def unmatched(self) -> np.ndarray:
        """(T,) bool: test points with no docking edge."""
        has = np.zeros(self.num_points, dtype=bool)
        has[self.src] = True
        return ~has


@numba.njit(cache=True, nogil=True)
def _row_argmin(G, a2, b2, hx, xv, alpha):  # pragma: no cover - numba
    """argmin_v of E[t, v] = sqrt(max(a2_t + b2_v - 2 G_tv, 0)) + alpha |hx_t - xv_v| (float64, first on ties)."""
    T, M = G.shape
    out = np.zeros(T, np.int64)
    for t in range(T):
        best = np.inf
        bv = 0
        for v in range(M):
            sq = a2[t] + b2[v] - 2.0 * G[t, v]
            if sq < 0.0:
                sq = 0.0
            dx = hx[t, 0] - xv[v, 0]
            dy = hx[t, 1] - xv[v, 1]
            e = np.sqrt(sq) + alpha * np.sqrt(dx * dx + dy * dy)
            if e < best:
                best = e
                bv = v
        out[t] = bv
    return out


def docking_objects(net: Network, rotation: np.ndarray, n: int = 10) -> np.ndarray:
    """(min(n, N),) int64 indices of the network objects nearest in pose to ``rotation`` (3, 3).

    Sorted by pose distance, ties by index.
    """
    R = np.asarray(rotation, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise VvnError(f"test rotation must be a finite (3, 3) matrix, got shape {R.shape}")
    d = pairwise_pose_distance(R[None], np.asarray(net.rotations))[0]
    return np.argsort(d, kind="stable")[: min(int(n), len(d))].astype(np.int64)


def dock(
    net: Network,
    positions: np.ndarray,
    descriptors: np.ndarray,
    box: np.ndarray,
    rotation: np.ndarray,
    settings: DockSettings = DockSettings(),
    prior=None,
) -> Docking:
    """Docking edges from a test object's grid points into the network.

    Parameters
    ----------
    net : the network (descriptors may be memory-mapped: only the docking objects' rows are read).
    positions : (T, 2) test grid points in the test features' resized frame.
    descriptors : (T, D) test descriptors (same backend and settings as the network's).
    box : (4,) test mask bounding box ``(x0, y0, x1, y1)`` in the resized frame.
    rotation : (3, 3) test rotation (object -> camera).
    settings : docking settings.
    prior : the network's :class:`vvn.network.depth_prior.DepthPrior` (``settings.prior == "depth"``;
        made from the network when None).
    """
    x = np.asarray(positions, dtype=np.float64)
    d = np.asarray(descriptors, dtype=np.float64)
    T = len(x)
    if x.shape != (T, 2) or d.ndim != 2 or len(d) != T:
        raise VvnError(f"test positions {x.shape} and descriptors {d.shape} disagree")
    if T == 0:
        raise VvnError("test object has no grid points")
    if d.shape[1] != net.descriptors.shape[1]:
        raise VvnError(
            f"test descriptors have {d.shape[1]} dimensions, the network's {net.descriptors.shape[1]}"
            f" (backend {net.settings.get('backend')!r})"
        )
    settings = resolve_dock_settings(settings, net.settings)
    alpha = net.alpha * settings.weight
    objs = docking_objects(net, rotation, settings.objects)
    src_l, dst_l, cost_l = [], [], []
    d2 = (d * d).sum(1)
    lifted = None
    if settings.prior == "depth":
        from .depth_prior import lift_test_view, network_depth_prior

        prior = network_depth_prior(net) if prior is None else prior
        lifted = lift_test_view(prior, rotation, x, int(objs[0]), box=box)
    for j in objs:
        a, b = int(net.offsets[j]), int(net.offsets[j + 1])
        xv = np.ascontiguousarray(net.positions[a:b], dtype=np.float64)
        dv = np.asarray(net.descriptors[a:b], dtype=np.float64)
        if lifted is None:
            hx = np.ascontiguousarray(box_affine(box, net.boxes[j])(x))  # (T, 2)
        else:
            hx = np.ascontiguousarray(prior.project(int(j), lifted))
        with threadpool_limits(limits=1, user_api="blas"):  # BLAS threading only slows these small products
            G = d @ dv.T
        vstar = _row_argmin(G, d2, (dv * dv).sum(1), hx, xv, float(alpha))
        # exact cost of the chosen edges
        c = np.linalg.norm(d - dv[vstar], axis=1) + alpha * np.linalg.norm(hx - xv[vstar], axis=1)
        src_l.append(np.arange(T, dtype=np.int64))
        dst_l.append(a + vstar.astype(np.int64))
        cost_l.append(np.maximum(c, MIN_COST))
    src = np.concatenate(src_l)
    dst = np.concatenate(dst_l)
    cost = np.concatenate(cost_l)
    if settings.rule == "cheapest_incoming":
        src, dst, cost = cheapest_incoming(src, dst, cost)
    return Docking(objects=objs, src=src, dst=dst, cost=cost, num_points=T, rule=settings.rule)


def cheapest_incoming(src: np.ndarray, dst: np.ndarray, cost: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's docking rule on candidate edges (E,) ``src -> dst`` with ``cost``: each ``dst`` node
    keeps only its cheapest incoming edge (ties to the lowest ``src``); the kept edges in their
    original order.

    >>> [a.tolist() for a in cheapest_incoming(np.array([0, 1, 2]), np.array([5, 5, 6]), np.array([2.0, 1.0, 3.0]))]
    [[1, 2], [5, 6], [1.0, 3.0]]
    """
    order = np.lexsort((src, cost, dst))  # by (dst, cost, src): the first edge of every dst is kept
    dsts = dst[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = dsts[1:] != dsts[:-1]
    keep = np.sort(order[first])
    return src[keep], dst[keep], cost[keep]
