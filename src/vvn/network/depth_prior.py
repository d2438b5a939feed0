"""Warp priors that carry depth: grid points lifted to 3D through the class's keypoint shape and vote hull.

Beyond the paper. The paper's matching cost (eq. 1) pulls a match towards ``g_ij(x_u)``, a thin-plate
spline on the keypoints the two images share, and docking pulls a test point towards the affine map
between the two bounding boxes. A 2D warp has no depth: between views far apart in viewpoint it
predicts where a point would be if the object were flat, and the network's edges follow that
prediction wherever the descriptors cannot beat it by a wide margin (docs/fidelity.md). This module
gives the edges (:func:`vvn.network.edges.build_edges`) and docking (:func:`vvn.network.dock.dock`)
a prior that knows the class's 3D shape and the estimated cameras:

1. **Keypoint shape.** The class's mean 3D keypoint shape ``X`` (Z, 3) is triangulated by linear
   least squares from every network object's annotated keypoints and its *estimated* camera
   (``vvn cameras``, scaled orthographic, object frame = class frame): keypoint z minimises
   ``sum_j ||s_j R_j[:2] X_z + t_j - x_jz||^2`` over the objects that see it. Mirrored objects are
   views of the same (symmetric) shape with their names swapped, so they take part as they are.
2. **Object proportions.** Each object's shape is ``diag(a_j) X`` with axis scales ``a_j`` (3,)
   fitted to its own keypoints by ridge least squares (noise ``noise_px``, prior standard deviation
   ``aspect_sd`` on ``a - 1``), as ``vvn cameras`` models proportions: the axis along the line of
   sight is not seen and stays at the mean.
3. **Vote hull** (``surface="hull"``; the default ``"auto"`` chooses it when it fits, below). The class's visual hull by votes: a cube of
   ``hull_size``^3 voxels around the keypoint shape; a voxel X votes in object j when
   ``diag(a_j) X`` projects into j's mask; it is inside when at least ``hull_vote`` of (up to
   ``hull_views``) objects agree (:func:`carve_hull`). Stored with the network (``NET/hull.npz``).
   The idea is that of the "imprinted" class hulls of Vicente et al. (CVPR 2014): silhouettes and
   keypoint cameras of many instances of a class. **Whether it fits** (``surface="auto"``, the
   default since session 14): a hull carved from instances too different from one another (eight CAD
   chairs: office, folding, arm and plain chairs) keeps only what they all share, the seat, and
   most network objects' own lines of sight then miss it. :func:`hull_hit_share` measures that on
   the network's own grid points; below :data:`HULL_MIN_HIT` the prior lifts through the keypoints
   instead (``"keypoints"``), and the network records which (``prior_surface``, ``hull_hit``).
4. **Lifting** (:func:`lift_points`). A grid point ``u`` of object i is lifted to the hull's first
   inside point on its line of sight (a line that misses takes the depth of the nearest point whose
   line hits). Without a hull (``surface="keypoints"``), and where nothing hits, the depth is the
   thin-plate spline of the depths of i's *visible* keypoints over the image plane, clamped to the
   depth range of the whole keypoint shape. Back through camera i this gives ``P_u`` (3,) in i's
   object frame.
5. **Transfer** (:meth:`DepthPrior.predict`). ``g_ij(u)`` projects ``diag(a_j / a_i) P_u`` with
   camera j. With ``correct=True`` the prior is also made exact at the keypoints both images see, as
   the paper's warp is: a thin-plate spline maps ``g_ij(L_i)`` onto ``L_j`` on those keypoints and is
   composed after it.
6. **Docking** (:func:`lift_test_view`). A test image has a rotation but no keypoints. It takes the
   class's mean proportions; its scale and translation put the hull's silhouette, seen with the
   test rotation, onto the test mask's bounding box; its grid is then lifted as in 4 and projected
   into every docking object.

Everything it uses is what the paper's priors use: the collection's annotation (keypoints, masks)
and the cameras estimated from the keypoints; no truth. At test time it uses the test image's mask
and rotation only, as the box prior does. Frames: points are in each object's resized feature frame
(``resized = (original - offset) * scale``); a camera ``x = s R[:2] X + t`` in original pixels is
``s * scale`` and ``(t - offset) * scale`` there.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from ..collection import RENDERED_SOURCES, is_rendered
from ..errors import VvnError
from ..geometry.warps import COLLINEAR_TOL, DUPLICATE_TOL, ThinPlateSplineWarp, usable_control_points
from .model import NetworkObject

__all__ = [
    "DepthPriorSettings",
    "DepthPrior",
    "Views",
    "PRIORS",
    "network_prior_auto",
    "RENDERED_SOURCES",
    "RENDER_HULL_VOTE",
    "PHOTO_HULL_VOTE",
    "collection_hull_vote",
    "resized_camera",
    "resized_mask",
    "VoteHull",
    "carve_hull",
    "hull_hit_share",
    "HULL_MIN_HIT",
    "HULL_FILE",
    "triangulate_keypoint_shape",
    "fit_aspect",
    "lift_points",
    "build_depth_prior",
    "network_depth_prior",
    "network_prior_kind",
    "network_prior_summary",
    "network_surface",
    "docking_camera",
    "lift_test_view",
]

#: The warp priors of the network build: the paper's 2D keypoint TPS, or this module's.
#: ``BuildSettings.prior`` choices: "auto" (session 16: the paper's TPS where the reconstruction's
#: automatic learned depth serves the collection; session 17: else the one a held-out check on the
#: collection's training models prefers, :mod:`vvn.network.prior_choice`; else "depth"), "depth" or "tps"
PRIORS = ("auto", "tps", "depth")
#: The vote hull's threshold for renders (chosen on the render tuning collections, docs/fidelity.md 2d)
#: and for photographs (chosen on a tuning split of the car photos' training images, docs/real-photos.md).
RENDER_HULL_VOTE = 0.85
PHOTO_HULL_VOTE = 0.5
#: Where lifted points get their depth (:class:`DepthPriorSettings` ``surface``; ``"auto"`` resolves
#: to ``"hull"`` or ``"keypoints"`` by :func:`hull_hit_share`).
SURFACES = ("auto", "hull", "keypoints", "hull_keypoints")
#: ``surface="auto"`` keeps the vote hull when at least this share of the network objects' own grid
#: points see it on their line of sight. Chosen on the tuning collections (docs/fidelity.md section
#: 2n), midway between the CAD tuning chair's 0.48 (where the keypoint surface is better: keypoint
#: transfer 7-24% lower in every bin, Chamfer 5% lower over four splits) and the CAD aeroplane's 0.58 (where the hull
#: gives the better shape: Chamfer 0.0351 against 0.0413, though the keypoints transfer better);
#: the procedural chair 0.74, the CAD tuning car and sofa 0.91 and 0.94, the procedural cars 0.96
#: keep the hull as before.
HULL_MIN_HIT = 0.53
#: Network objects (evenly spaced) :func:`hull_hit_share` looks at.
HULL_HIT_VIEWS = 80
#: The vote hull of a network built with the hull depth prior.
HULL_FILE = "hull.npz"


@dataclass(frozen=True)
class DepthPriorSettings:
    """Settings of the depth priors (see the module docstring).

    Attributes
    ----------
    noise_px : keypoint noise (resized px) of the proportion fit.
    aspect_sd : prior standard deviation of each axis scale around 1 (0: the mean shape as it is).
    correct : make the prior exact at the shared keypoints (step 5); False (default).
    surface : where lifted points get their depth: ``"hull"`` (the vote hull; the keypoints'
        depth where a line of sight misses it and no neighbour hits), ``"keypoints"`` (the keypoints'
        depth alone, no hull), ``"hull_keypoints"`` (the keypoints' depth, moved back to the
        hull's first inside point where it lies in front of it) or ``"auto"`` (default: ``"hull"``
        when the carved hull fits the network's objects, :func:`hull_hit_share` >= :data:`HULL_MIN_HIT`,
        else ``"keypoints"``; resolved by :func:`build_depth_prior`).
    hull_size : voxels along each side of the vote hull's cube.
    hull_vote : the share of the carving views a voxel needs to be inside; None (default): by the
        collection's kind (:func:`collection_hull_vote`, resolved by
        :func:`vvn.network.build.build_network`; :data:`RENDER_HULL_VOTE` where no collection is
        known). ``vote`` is the value used.
    hull_views : at most this many network objects carve (evenly spaced in network order).

    ``hull_size`` 96 and the renders' vote 0.85 were chosen by how much depth the lifted grids of the
    tuning collections' training objects carry (docs/fidelity.md section 2d); the photographs' 0.5
    by keypoint transfer on a tuning split of training photos (docs/real-photos.md).
    """

    noise_px: float = 3.0
    aspect_sd: float = 0.15
    correct: bool = False
    surface: str = "auto"
    hull_size: int = 96
    hull_vote: float | None = None
    hull_views: int = 400

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise_px) and self.noise_px > 0):
            raise VvnError(f"noise_px must be > 0, got {self.noise_px!r}")
        if not (np.isfinite(self.aspect_sd) and self.aspect_sd >= 0):
            raise VvnError(f"aspect_sd must be >= 0, got {self.aspect_sd!r}")
        if self.surface not in SURFACES:
            raise VvnError(f"depth prior surface must be one of {', '.join(SURFACES)}, got {self.surface!r}")
        if int(self.hull_size) != self.hull_size or not 8 <= self.hull_size <= 256:
            raise VvnError(f"hull_size must be an integer in [8, 256], got {self.hull_size!r}")
        if self.hull_vote is not None and not (0 < self.hull_vote <= 1):
            raise VvnError(f"hull_vote must be in (0, 1], got {self.hull_vote!r}")
        if int(self.hull_views) != self.hull_views or self.hull_views < 2:
            raise VvnError(f"hull_views must be an integer >= 2, got {self.hull_views!r}")

    def to_json(self) -> dict:
        d = {"noise_px": float(self.noise_px), "aspect_sd": float(self.aspect_sd), "correct": bool(self.correct),
             "surface": self.surface}
        if self.surface != "keypoints":
            d.update(hull_size=int(self.hull_size), hull_vote=float(self.vote), hull_views=int(self.hull_views))
        return d

    @property
    def vote(self) -> float:
        """The vote threshold used: ``hull_vote``, or :data:`RENDER_HULL_VOTE` when it is None."""
        return RENDER_HULL_VOTE if self.hull_vote is None else float(self.hull_vote)

    def for_collection(self, meta: dict | None) -> "DepthPriorSettings":
        """These settings with ``hull_vote`` None resolved for a collection (:func:`collection_hull_vote`)."""
        if self.hull_vote is not None:
            return self
        return replace(self, hull_vote=collection_hull_vote(meta))


def collection_hull_vote(meta: dict | None) -> float:
    """The vote threshold for a collection (its manifest's ``meta``): :data:`RENDER_HULL_VOTE` for
    renders (``meta["source"]`` in :data:`RENDERED_SOURCES`), :data:`PHOTO_HULL_VOTE` for anything
    else (photographs, collections of unknown origin).

    Why two: keypoint cameras and GrabCut-filled masks of photographs are noisier than those of
    renders, and 85% agreement carves a photo hull's ends away. On a tuning split of the car photos'
    training images (no test photo) keypoint transfer with the depth priors was, as a mean over the
    six viewpoint bins, 52.5 px at 85%, 36.5 at 70%, 32.2 at 60%, **28.0 at 50%**, 32.1 at 40% and
    40.2 at 30%, against 38.8 px for the paper's TPS (docs/real-photos.md).
    """
    return RENDER_HULL_VOTE if is_rendered(meta) else PHOTO_HULL_VOTE


def resized_camera(obj: NetworkObject) -> tuple[np.ndarray, float, np.ndarray]:
    """``(R (3, 3), s, t (2,))`` of the object's camera in its resized frame."""
    fs = float(obj.feature_scale)
    t = (np.asarray(obj.camera_t, np.float64).reshape(2) - np.asarray(obj.feature_offset, np.float64).reshape(2)) * fs
    return np.asarray(obj.rotation, np.float64), float(obj.camera_scale) * fs, t


def resized_mask(mask: np.ndarray, scale: float, offset: np.ndarray, size) -> np.ndarray:
    """(H', W') bool: an original-frame mask sampled (nearest pixel) on the resized frame's pixels."""
    m = np.asarray(mask, bool)
    H, W = int(size[0]), int(size[1])
    xs = np.clip(np.rint(np.arange(W) / scale + offset[0]).astype(np.int64), 0, m.shape[1] - 1)
    ys = np.clip(np.rint(np.arange(H) / scale + offset[1]).astype(np.int64), 0, m.shape[0] - 1)
    return m[np.ix_(ys, xs)]


@dataclass(frozen=True, eq=False)
class VoteHull:
    """The class's visual hull by votes, in the mean keypoint shape's frame.

    Attributes
    ----------
    votes : (G, G, G) float32, the share of the carving views whose silhouette holds each voxel's
        projection (index order x, y, z of the class frame); a voxel stops being counted once it can
        no longer reach the threshold, so below it the share is a lower bound.
    origin : (3,) centre of voxel (0, 0, 0); step : voxel edge (object units).
    threshold : a voxel is inside when its vote is at least this.
    """

    votes: np.ndarray
    origin: np.ndarray
    step: float
    threshold: float
    _corners: np.ndarray | None = field(default=None, repr=False, compare=False)

    def inside(self, P: np.ndarray) -> np.ndarray:
        """(...,) bool for points P (..., 3) of the mean shape's frame (outside the grid: False)."""
        idx = np.rint((np.asarray(P, np.float64) - self.origin) / self.step).astype(np.int64)
        G = self.votes.shape[0]
        ok = ((idx >= 0) & (idx < G)).all(-1)
        out = np.zeros(idx.shape[:-1], bool)
        i = idx[ok]
        out[ok] = self.votes[i[:, 0], i[:, 1], i[:, 2]] >= self.threshold
        return out

    def first_hit(self, R: np.ndarray, s: float, t: np.ndarray, points: np.ndarray, aspect: np.ndarray) -> np.ndarray:
        """(K, 3) the nearest inside point along each pixel's line of sight, in the view's shape frame
        (``diag(aspect)`` of the mean shape's), NaN where the line misses the hull.

        Parameters
        ----------
        R, s, t : the view's camera (resized frame); points : (K, 2) pixels; aspect : (3,) its axis scales.
        """
        pts = np.asarray(points, np.float64).reshape(-1, 2)
        G = self.votes.shape[0]
        centre = self.origin + self.step * (G - 1) / 2.0
        half = self.step * G * np.sqrt(3.0) / 2.0 * float(np.max(aspect))
        zc = float((centre * aspect) @ R[2])
        zs = zc + np.arange(-half, half + 1e-12, self.step * 0.5 * float(np.min(aspect)))  # (S,) nearest first
        xy = (pts - t) / s  # (K, 2) camera frame, object units
        cam = np.concatenate([np.repeat(xy[:, None, :], len(zs), 1),
                              np.broadcast_to(zs[None, :, None], (len(pts), len(zs), 1))], axis=2)
        P = cam @ R  # (K, S, 3) view shape frame
        hit = self.inside(P / aspect)
        first = hit.argmax(1)
        out = P[np.arange(len(pts)), first]
        out[~hit.any(1)] = np.nan
        return out

    def silhouette_box(self, R: np.ndarray, aspect: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(lo (2,), hi (2,))``: the bounding box of the inside voxels (in proportions ``aspect``,
        default the mean's) seen with rotation R at unit scale (voxel centres widened by half a voxel)."""
        if self._corners is None:
            object.__setattr__(self, "_corners", self.origin + self.step * np.argwhere(self.votes >= self.threshold))
        if len(self._corners) == 0:
            raise VvnError("the vote hull is empty (no voxel has enough votes)")
        P = self._corners if aspect is None else self._corners * np.asarray(aspect, np.float64)
        q = P @ np.asarray(R, np.float64)[:2].T
        return q.min(0) - 0.5 * self.step, q.max(0) + 0.5 * self.step

    def save(self, path) -> None:
        from .. import io as vio

        vio.write_npz(path, compressed=True, votes=self.votes, origin=self.origin, step=np.float64(self.step),
                      threshold=np.float64(self.threshold))

    @classmethod
    def load(cls, path) -> "VoteHull":
        from .. import io as vio

        return vio.read_npz(path, "vote hull", lambda z: cls(z["votes"].astype(np.float32), z["origin"].astype(np.float64),
                                                          float(z["step"]), float(z["threshold"])),
                            missing="the network was built with the hull depth prior; rebuild it")


def carve_hull(objects: Sequence[NetworkObject], shape: np.ndarray, aspects: np.ndarray,
               settings: DepthPriorSettings = DepthPriorSettings()) -> VoteHull:
    """The vote hull of the class (:class:`VoteHull`) from the objects' masks and estimated cameras.

    The grid is a cube of ``hull_size`` voxels a side centred on the keypoint shape, 1.6 times its
    largest extent; at most ``hull_views`` objects (evenly spaced in the given order) vote, each
    with its own proportions (a voxel X of the mean shape is ``diag(a_j) X`` in object j).
    """
    known = np.isfinite(shape).all(1)
    lo, hi = shape[known].min(0), shape[known].max(0)
    G = int(settings.hull_size)
    size = 1.6 * float((hi - lo).max())
    step = size / G
    centre = 0.5 * (lo + hi)
    origin = centre - step * (G - 1) / 2.0
    ax = origin[None, :] + step * np.arange(G)[:, None]  # (G, 3)
    X = np.stack(np.meshgrid(ax[:, 0], ax[:, 1], ax[:, 2], indexing="ij"), -1).reshape(-1, 3)
    pick = np.unique(np.linspace(0, len(objects) - 1, min(len(objects), int(settings.hull_views))).round().astype(int))
    n = len(pick)
    allowed = int(np.floor((1.0 - settings.vote) * n + 1e-9))  # misses a voxel may have and stay inside
    hits = np.zeros(len(X), np.int32)
    misses = np.zeros(len(X), np.int32)
    alive = np.arange(len(X))
    for j in pick:
        o = objects[j]
        if o.mask is None:
            raise VvnError(f"object {o.object_id}: no mask for the vote hull")
        R, s, t = resized_camera(o)
        x = s * (X[alive] * aspects[j]) @ R[:2].T + t
        ix, iy = np.rint(x[:, 0]).astype(np.int64), np.rint(x[:, 1]).astype(np.int64)
        H, W = o.mask.shape
        ok = (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H)
        inside = np.zeros(len(alive), bool)
        inside[ok] = o.mask[iy[ok], ix[ok]]
        hits[alive] += inside
        misses[alive] += ~inside
        alive = alive[misses[alive] <= allowed]  # the others can no longer reach the threshold
    return VoteHull((hits / n).astype(np.float32).reshape(G, G, G), origin, step, settings.vote)


@dataclass(frozen=True, eq=False)
class Views:
    """The cameras and keypoints of N views, in their resized frames (arrays of the network's layout).

    Attributes
    ----------
    R : (N, 3, 3) rotations; s : (N,) scales; t : (N, 2) translations (resized px).
    keypoints : (N, Z, 2) annotated keypoints, NaN where missing.
    positions : per view, (M_j, 2) grid points.
    boxes : (N, 4) mask bounding boxes ``(x0, y0, x1, y1)`` (resized frame).
    """

    R: np.ndarray
    s: np.ndarray
    t: np.ndarray
    keypoints: np.ndarray
    positions: tuple
    boxes: np.ndarray

    @classmethod
    def of_objects(cls, objects: Sequence[NetworkObject]) -> "Views":
        cams = [resized_camera(o) for o in objects]
        return cls(np.stack([c[0] for c in cams]), np.array([c[1] for c in cams]), np.stack([c[2] for c in cams]),
                   np.stack([np.asarray(o.keypoints, np.float64) for o in objects]),
                   tuple(np.asarray(o.positions, np.float64) for o in objects),
                   np.stack([np.asarray(o.box, np.float64).reshape(4) for o in objects]))

    @classmethod
    def of_network(cls, net) -> "Views":
        """The views of a :class:`vvn.network.model.Network` (each view's positions a slice of the nodes')."""
        fs = np.asarray(net.feature_scales, np.float64)
        t = (np.asarray(net.camera_t, np.float64) - np.asarray(net.feature_offsets, np.float64)) * fs[:, None]
        pos = np.asarray(net.positions, np.float64)
        off = np.asarray(net.offsets, np.int64)
        return cls(np.asarray(net.rotations, np.float64), np.asarray(net.camera_scales, np.float64) * fs, t,
                   np.asarray(net.keypoints, np.float64), tuple(pos[off[j]:off[j + 1]] for j in range(len(fs))),
                   np.asarray(net.boxes, np.float64))


def triangulate_keypoint_shape(views: Views) -> np.ndarray:
    """(Z, 3) mean keypoint shape by linear least squares over the views that see each keypoint.

    NaN rows for keypoints seen by no view, or only from views too close to fix their depth (the
    3x3 normal matrix is ill-conditioned).
    """
    A = views.s[:, None, None] * views.R[:, :2]  # (N, 2, 3)
    vis = np.isfinite(views.keypoints).all(2)  # (N, Z)
    AtA = np.einsum("nki,nkj->nij", A, A)  # (N, 3, 3)
    H = np.einsum("nz,nij->zij", vis.astype(np.float64), AtA)
    r = np.where(vis[..., None], views.keypoints - views.t[:, None, :], 0.0)  # (N, Z, 2)
    g = np.einsum("nzk,nki->zi", r, A)
    Z = views.keypoints.shape[1]
    X = np.full((Z, 3), np.nan)
    for z in range(Z):
        ev = np.linalg.eigvalsh(H[z])
        if ev[-1] > 0 and ev[0] > 1e-6 * ev[-1]:
            X[z] = np.linalg.solve(H[z], g[z])
    return X


def fit_aspect(R: np.ndarray, s: float, t: np.ndarray, keypoints: np.ndarray, shape: np.ndarray,
               settings: DepthPriorSettings = DepthPriorSettings()) -> np.ndarray:
    """(3,) axis scales ``a`` of one view's shape ``diag(a) X``: ridge least squares on its keypoints."""
    kp = np.asarray(keypoints, np.float64)
    ok = np.isfinite(kp).all(1) & np.isfinite(shape).all(1)
    if settings.aspect_sd == 0 or not ok.any():
        return np.ones(3)
    # x_z - t = s R[:2] diag(X_z) a  ->  rows (2 per keypoint) of the linear system in a
    A = (s * R[:2])[None, :, :] * shape[ok][:, None, :]  # (K, 2, 3)
    A = A.reshape(-1, 3) / settings.noise_px
    b = (kp[ok] - t).reshape(-1) / settings.noise_px
    lam = 1.0 / settings.aspect_sd ** 2
    a = np.linalg.solve(A.T @ A + lam * np.eye(3), A.T @ b + lam * np.ones(3))
    return np.clip(a, 0.5, 2.0)


def lift_points(R: np.ndarray, s: float, t: np.ndarray, keypoints: np.ndarray, shape3: np.ndarray,
                points: np.ndarray, *, where: str = "view", hull: VoteHull | None = None,
                aspect: np.ndarray | None = None, behind: bool = False) -> np.ndarray:
    """(K, 3) object-frame points seen at ``points`` (K, 2) of one view.

    Parameters
    ----------
    R, s, t : the view's camera in its resized frame.
    keypoints : (Z, 2) the view's keypoints (NaN where not visible): their depths shape the surface.
    shape3 : (Z, 3) the view's own keypoint shape ``diag(a) X`` (NaN rows where unknown).
    points : (K, 2) image points, resized frame.
    where : names the view in errors.
    hull, aspect : with a vote hull, a point's depth is that of the hull's nearest inside point on
        its line of sight (the view's shape is ``diag(aspect)`` of the mean); a line that misses the
        hull takes the depth of the nearest given point whose line hits it; without a hull, or when
        no line hits, the keypoints' depth.
    behind : with a hull, the keypoints' depth instead, moved back to the hull's first inside point
        where it lies in front of it (surface ``"hull_keypoints"``).

    The keypoints' depth is the thin-plate spline of the visible keypoints' depths over the image
    plane, clamped to the depth range of the whole shape (see the module docstring).
    """
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    known = np.isfinite(shape3).all(1)
    if not known.any():
        raise VvnError(f"{where}: no 3D keypoint is known (no keypoint seen by two views)")
    depth_all = shape3[known] @ R[2]  # (Zk,) object units, larger is farther
    kp = np.asarray(keypoints, np.float64)
    vis = np.isfinite(kp).all(1) & known
    if vis.sum() >= 3:
        src, z = kp[vis], shape3[vis] @ R[2]
        mean = src.mean(0)
        scale = float(np.sqrt(((src - mean) ** 2).sum(1).mean())) or 1.0
        try:
            depth = RBFInterpolator((src - mean) / scale, z, kernel="thin_plate_spline", smoothing=0.0)((pts - mean) / scale)
        except np.linalg.LinAlgError:  # collinear visible keypoints: their mean depth
            depth = np.full(len(pts), float(z.mean()))
    elif vis.any():
        depth = np.full(len(pts), float((shape3[vis] @ R[2]).mean()))
    else:
        depth = np.full(len(pts), float(np.mean(shape3[known], axis=0) @ R[2]))
    depth = np.clip(depth, depth_all.min(), depth_all.max())
    cam = np.concatenate([(pts - t) / s, depth[:, None]], axis=1)  # camera frame, object units
    P = cam @ R  # R^T applied to each row
    if hull is not None:
        H = hull.first_hit(R, s, t, pts, np.ones(3) if aspect is None else aspect)
        hit = np.isfinite(H).all(1)
        if behind:  # the keypoints' depth, but never in front of the hull's first inside point
            hit &= (H @ R[2]) > depth
        elif hit.any() and not hit.all():  # a line that misses takes the depth of the nearest line that hits
            near = cKDTree(pts[hit]).query(pts[~hit])[1]
            zh = (H[hit] @ R[2])[near]
            miss = np.concatenate([(pts[~hit] - t) / s, zh[:, None]], axis=1) @ R
            P[~hit] = miss
        P[hit] = H[hit]
    return P


@dataclass(eq=False)
class DepthPrior:
    """The depth warp prior of a set of views (the network's objects).

    Attributes
    ----------
    views : their cameras, keypoints and grid points.
    shape : (Z, 3) mean keypoint shape; aspects : (N, 3) axis scales of each view's shape.
    settings : the settings it was made with (``surface`` resolved: never ``"auto"``).
    hull : the class's vote hull (``settings.surface`` other than ``"keypoints"``), or None.
    hull_hit : the carved hull's :func:`hull_hit_share` when ``surface="auto"`` chose, else None.

    ``lifted(j)`` (M_j, 3) are view j's grid points lifted to its object frame (computed once).
    """

    views: Views
    shape: np.ndarray
    aspects: np.ndarray
    settings: DepthPriorSettings = DepthPriorSettings()
    duplicate_tol: float = DUPLICATE_TOL
    collinear_tol: float = COLLINEAR_TOL
    hull: VoteHull | None = None
    hull_hit: float | None = None

    def __post_init__(self) -> None:
        self._lifted: dict[int, np.ndarray] = {}

    def lift(self, j: int, points: np.ndarray) -> np.ndarray:
        """(K, 3) points (K, 2) of view j lifted to its object frame."""
        v = self.views
        return lift_points(v.R[j], float(v.s[j]), v.t[j], v.keypoints[j], self.shape * self.aspects[j], points,
                           where=f"network object {j}", hull=self.hull, aspect=self.aspects[j],
                           behind=self.settings.surface == "hull_keypoints")

    def lifted(self, j: int) -> np.ndarray:
        if j not in self._lifted:
            self._lifted[j] = self.lift(j, self.views.positions[j])
        return self._lifted[j]

    def project(self, j: int, P: np.ndarray, aspect: np.ndarray | None = None) -> np.ndarray:
        """(K, 2) view j's image of points P (K, 3) of a shape with axis scales ``aspect`` (default 1)."""
        a = np.ones(3) if aspect is None else np.asarray(aspect, np.float64)
        v = self.views
        return v.s[j] * (P * (self.aspects[j] / a)) @ v.R[j][:2].T + v.t[j]

    def predict(self, i: int, j: int, points: np.ndarray | None = None) -> tuple[np.ndarray, str]:
        """``(g_ij(x) (K, 2), kind)`` for i's grid points (``points`` None) or given points of i.

        ``kind`` is ``"depth_tps"`` when the keypoint correction was fitted, ``"depth"`` otherwise.
        """
        P = self.lifted(i) if points is None else self.lift(i, points)
        g = self.project(j, P, self.aspects[i])
        if not self.settings.correct:
            return g, "depth"
        kpi, kpj = self.views.keypoints[i], self.views.keypoints[j]
        both = np.isfinite(kpi).all(1) & np.isfinite(kpj).all(1)
        if both.sum() < 3:
            return g, "depth"
        gk = np.full_like(kpi, np.nan)
        gk[both] = self.project(j, self.lift(i, kpi[both]), self.aspects[i])
        idx = usable_control_points(gk, kpj, duplicate_tol=self.duplicate_tol, collinear_tol=self.collinear_tol)
        if idx is None:
            return g, "depth"
        return ThinPlateSplineWarp(gk[idx], kpj[idx])(g), "depth_tps"


def build_depth_prior(
    objects: Sequence[NetworkObject] | Views,
    settings: DepthPriorSettings = DepthPriorSettings(),
    *,
    duplicate_tol: float = DUPLICATE_TOL,
    collinear_tol: float = COLLINEAR_TOL,
    hull: VoteHull | None = None,
) -> DepthPrior:
    """The keypoint-depth prior of the network objects, or of a network's :class:`Views` (steps 1-2
    of the module docstring; the lifting of step 3 is done per object when first asked).

    With ``settings.surface == "hull"`` the vote hull is carved from the objects' masks
    (:func:`carve_hull`), or given as ``hull`` (a stored network's: :class:`Views` have no masks).
    ``"auto"`` carves it (or takes ``hull``) and keeps it when :func:`hull_hit_share` reaches
    :data:`HULL_MIN_HIT`, else lifts through the keypoints; the prior's settings say which.
    """
    views = objects if isinstance(objects, Views) else Views.of_objects(objects)
    if settings.surface == "auto" and isinstance(objects, Views) and hull is None:
        raise VvnError("the automatic depth prior surface of a stored network needs its vote hull "
                       "(or the surface it resolved to)")
    lift_now = not isinstance(objects, Views)
    if len(views.s) < 2:
        raise VvnError(f"the depth prior needs at least 2 network objects, got {len(views.s)}")
    shape = triangulate_keypoint_shape(views)
    if np.isfinite(shape).all(1).sum() < 3:
        raise VvnError("the depth prior needs at least 3 keypoints seen from two different views; "
                       "use the paper's prior (--prior tps)")
    aspects = np.stack([fit_aspect(views.R[j], float(views.s[j]), views.t[j], views.keypoints[j], shape, settings)
                        for j in range(len(views.s))])
    if settings.surface != "keypoints" and hull is None:
        if isinstance(objects, Views):
            raise VvnError("the hull depth prior of a stored network needs its vote hull")
        hull = carve_hull(objects, shape, aspects, settings)
    elif settings.surface == "keypoints":
        hull = None
    hit = None
    if settings.surface == "auto":
        hit = hull_hit_share(hull, views, aspects)
        settings = replace(settings, surface="hull" if hit >= HULL_MIN_HIT else "keypoints")
        if settings.surface == "keypoints":
            hull = None
    prior = DepthPrior(views, shape, aspects, settings, duplicate_tol, collinear_tol, hull, hit)
    if lift_now:  # lift every object's grid now (the edges read them from threads)
        for j in range(len(views.s)):
            prior.lifted(j)
    return prior


def hull_hit_share(hull: VoteHull, views: Views, aspects: np.ndarray, max_views: int = HULL_HIT_VIEWS) -> float:
    """The share of the views' own grid points whose line of sight meets the vote hull (mean over up
    to ``max_views`` views, evenly spaced; each seen with its camera and proportions ``aspects``
    (N, 3)). A hull that keeps what the views' masks show is met by nearly all of them (the car,
    sofa and car-photo networks: 0.91-0.97); one carved from instances with little in common, much
    less (the CAD chairs: 0.44-0.48)."""
    n = len(views.s)
    pick = np.unique(np.linspace(0, n - 1, min(n, int(max_views))).round().astype(int))
    shares = []
    for j in pick:
        pts = views.positions[j]
        if len(pts) == 0:
            continue
        P = hull.first_hit(views.R[j], float(views.s[j]), views.t[j], pts, aspects[j])
        shares.append(float(np.isfinite(P).all(1).mean()))
    if not shares:
        raise VvnError("the depth prior's views have no grid points")
    return float(np.mean(shares))


def network_prior_kind(net_settings: dict) -> str:
    """The warp prior a network's edges were built with, from its ``settings.json``: ``"depth"``, or
    ``"tps"`` (the paper's; such networks, and those built before the depth prior, have no record)."""
    return (net_settings.get("prior") or {}).get("kind", "tps")


def network_prior_auto(net_settings: dict) -> bool:
    """Whether ``BuildSettings.prior = "auto"`` chose the network's TPS edges (for a collection the
    automatic learned depth serves): such a network docks with the depth (keypoint) lift."""
    return bool((net_settings.get("prior") or {}).get("auto"))


def network_surface(net_settings: dict) -> str | None:
    """Where a network's depth prior lifted points, from its ``settings.json``: what ``"auto"``
    resolved to at the build (``prior_surface``), else the recorded surface (networks built before
    ``"auto"``); None for the paper's TPS."""
    if network_prior_kind(net_settings) != "depth":
        return None
    return net_settings.get("prior_surface") or (net_settings.get("prior") or {}).get("surface", "hull")


def network_prior_summary(net_settings: dict) -> dict:
    """What the evaluations report of a network's warp prior: ``prior`` (:func:`network_prior_kind`),
    ``prior_surface`` (:func:`network_surface`) and ``hull_hit`` (the vote hull's
    :func:`hull_hit_share` where ``"auto"`` measured it, else None)."""
    return {"prior": network_prior_kind(net_settings), "prior_surface": network_surface(net_settings),
            "hull_hit": net_settings.get("hull_hit"), "prior_auto": net_settings.get("prior_choice")}


def network_depth_prior(net) -> DepthPrior:
    """The depth prior of a stored network: its own (settings and vote hull) when it was built with
    the depth prior, else the keypoint-surface prior with default settings."""
    rec = {**(net.settings.get("prior") or {}), "surface": network_surface(net.settings) or "keypoints"}
    keys = ("noise_px", "aspect_sd", "correct", "surface", "hull_size", "hull_vote", "hull_views")
    st = DepthPriorSettings(**{k: rec[k] for k in keys if k in rec})
    hull = None
    if st.surface != "keypoints":
        if net.path is None:
            raise VvnError("the hull depth prior needs a network stored on disk (its vote hull)")
        hull = VoteHull.load(net.path / HULL_FILE)
    return build_depth_prior(Views.of_network(net), st, duplicate_tol=float(net.settings.get("duplicate_tol", DUPLICATE_TOL)),
                             collinear_tol=float(net.settings.get("collinear_tol", COLLINEAR_TOL)), hull=hull)


def docking_camera(prior: DepthPrior, rotation: np.ndarray, nearest: int, box: np.ndarray,
                   aspect: np.ndarray | None = None, hull: VoteHull | None = None,
                   calibrate: bool = True) -> tuple[float, np.ndarray]:
    """``(s, t (2,))``: a test view's camera scale and translation (resized frame) that put the vote
    hull's silhouette, seen with ``rotation`` in proportions ``aspect`` (default the mean's), onto the
    test mask's bounding box ``box`` (4,); one scale, the geometric mean of the width and height ratios.

    With ``calibrate`` the silhouette box is first widened by the margins by which the ``nearest``
    docking object's own mask box exceeds the hull's silhouette in its own (known) camera: the thin
    parts the votes carved away (chair legs). ``hull`` replaces the prior's (default).
    """
    h = prior.hull if hull is None else hull
    R = np.asarray(rotation, np.float64)
    lo, hi = h.silhouette_box(R, aspect)
    if calibrate:
        v = prior.views
        lo0, hi0 = h.silhouette_box(v.R[nearest], prior.aspects[nearest])
        b0 = (v.boxes[nearest].reshape(2, 2) - v.t[nearest]) / v.s[nearest]
        lo, hi = lo + (b0[0] - lo0), hi + (b0[1] - hi0)
    b = np.asarray(box, np.float64).reshape(4)
    s = float(np.sqrt(np.prod(np.maximum(b[2:] - b[:2], 1e-9) / np.maximum(hi - lo, 1e-9))))
    return s, 0.5 * (b[:2] + b[2:]) - s * 0.5 * (lo + hi)


def lift_test_view(prior: DepthPrior, rotation: np.ndarray, positions: np.ndarray, nearest: int,
                   box: np.ndarray | None = None) -> np.ndarray:
    """(T, 3) a test object's grid points lifted with no keypoints (docking), in the mean shape's
    proportions (project them with :meth:`DepthPrior.project` and no aspect).

    A test image has a rotation but no keypoints, and its proportions are unknown: it is taken to
    have the class's mean proportions. Its scale and translation put the vote hull's silhouette
    seen with ``rotation`` onto the mask's bounding box ``box`` (one scale: the geometric mean of
    the width and height ratios); without a hull or a box, they put the ``nearest`` docking
    object's lifted grid, brought to the mean proportions, onto the test grid's bounding box. Its
    visible keypoints are those the nearest docking object sees, placed by projecting the mean
    keypoint shape. Then :func:`lift_points` as for a network object.

    Parameters
    ----------
    prior : the network's depth prior.
    rotation : (3, 3) the test rotation (object -> camera).
    positions : (T, 2) the test grid points, resized frame.
    nearest : index of the docking object nearest in pose.
    box : (4,) the test mask's bounding box in the resized frame.
    """
    R = np.asarray(rotation, np.float64)
    x = np.asarray(positions, np.float64)
    if prior.hull is not None and box is not None:
        s, t = docking_camera(prior, R, nearest, box)
    else:  # the nearest docking object's lifted grid onto the test grid's box
        proxy = prior.lifted(nearest) / prior.aspects[nearest]  # (M, 3) in the mean shape's proportions
        q = proxy @ R[:2].T
        qs = np.maximum(q.max(0) - q.min(0), 1e-9)
        xs = np.maximum(x.max(0) - x.min(0), 1e-9)
        s = float(np.sqrt(np.prod(xs / qs)))
        t = 0.5 * (x.max(0) + x.min(0)) - s * 0.5 * (q.max(0) + q.min(0))
    kp = s * prior.shape @ R[:2].T + t
    kp[~np.isfinite(prior.views.keypoints[nearest]).all(1)] = np.nan
    return lift_points(R, s, t, kp, prior.shape, x, where="test object", hull=prior.hull,
                       behind=prior.settings.surface == "hull_keypoints")
