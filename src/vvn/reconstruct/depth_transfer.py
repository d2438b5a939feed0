"""Depth transfer from the network's training exemplars (beyond the paper; issue 13).

The reconstruction's depth comes from triangulating the network's matches, and on the tuning
collections it is only partly right (docs/fidelity.md section 2f: correlation 0.57-0.87 with the
true depth). A second, independent estimate is the depth of the training objects that look most
like the target, carried over through the same matches ("depth transfer", as in Karsch, Liu and
Kang, ECCV 2012 / TPAMI 2014, with the network's matches in place of SIFT flow):

1. **The bank** (:func:`build_depth_bank`, stored as ``NET/depth_bank.npz`` by
   ``vvn network build`` when every network instance has truth, i.e. rendered collections): for
   every network object (instances and mirrors) the TRUE depth of its visible surface at each of
   its grid points (nodes), ``s (R X)_z`` in its original pixels, minus the object's median node
   depth and divided by the height of its mask's bounding box; and its mask resampled into its
   bounding box on a ``MASK_SIZE`` square (:func:`box_mask`). This is truth of the TRAINING
   (network) objects only, a learned part's data: it never holds a test object.
2. **Exemplars** (:func:`choose_exemplars`): the network objects whose estimated rotation is within
   ``max_pose`` degrees of the target's docking rotation, ranked by the intersection over union of
   their box masks with the target's; the best ``k``.
3. **Transfer** (:func:`transfer_depth`): each target grid point's depth is the median, over the
   exemplars that matched it, of the bank depth at its matched node, times the target mask's box
   height.
4. **Fusion** (:func:`fuse_depth`): every target point moves along the target camera's axis by
   ``weight`` times the difference between the transferred and the reconstructed depth (the
   differences' median removed: depth has no origin); the mirror points follow the target point
   they were mirrored from (its mirror image moves by the mirrored offset). Image positions do not
   change.

``ReconstructionSettings.depth_transfer`` is the weight (0 = off, the default). Chosen on the three
tuning collections (docs/fidelity.md section 2j): 0.5 with k = 5 and 30 degrees lowers Chamfer on
the procedural car (-8%) and the CAD aeroplane (-14%) and raises it on the procedural chair
(+22%), so it is not a default.

Frames: target pixels and depth as in :mod:`vvn.reconstruct.pipeline` (original pixels of the
target image, depth in the same units).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import VvnError

__all__ = ["BANK_FILE", "MASK_SIZE", "DepthBank", "box_grid", "box_mask", "build_depth_bank", "write_depth_bank",
           "load_depth_bank", "choose_exemplars", "transfer_depth", "mirror_sources", "fuse_depth"]

#: the bank's file in a network directory
BANK_FILE = "depth_bank.npz"
#: side of the box-normalised masks the exemplars are ranked by
MASK_SIZE = 48


@dataclass(frozen=True)
class DepthBank:
    """True depth of the network objects' grid points, and their box masks.

    Attributes
    ----------
    depth : (V,) float32 per network node: its true depth minus its object's median node depth,
        over its object's mask box height (original pixels); NaN where the node's pixel shows no
        surface.
    masks : (N, MASK_SIZE, MASK_SIZE) bool each object's mask resampled into its bounding box.
    """

    depth: np.ndarray
    masks: np.ndarray

    def __post_init__(self) -> None:
        d = np.asarray(self.depth, np.float32)
        m = np.asarray(self.masks, bool)
        if d.ndim != 1 or m.ndim != 3 or m.shape[1] != m.shape[2]:
            raise VvnError(f"depth bank: depth must be (V,), masks (N, S, S); got {d.shape}, {m.shape}")
        object.__setattr__(self, "depth", d)
        object.__setattr__(self, "masks", m)

    def save(self, path: str | os.PathLike) -> None:
        from .. import io as vio

        vio.write_npz(Path(path), compressed=True, depth=self.depth, masks=self.masks)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "DepthBank":
        try:
            with np.load(path) as z:
                return cls(z["depth"], z["masks"])
        except FileNotFoundError:
            raise VvnError(f"{path}: missing") from None
        except (KeyError, ValueError, OSError) as exc:
            raise VvnError(f"{path}: unreadable depth bank ({exc})") from None


def box_grid(mask: np.ndarray, size: int = MASK_SIZE) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]]:
    """Rows (size,) and columns (size,) of ``mask`` (H, W) at the centres of a size x size grid over
    its bounding box, and the box ``(x0, y0, x1, y1)`` (x1, y1 one past the last pixel)."""
    m = np.asarray(mask, bool)
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        raise VvnError("depth transfer: empty mask")
    x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
    u = (np.arange(size) + 0.5) / size
    x = np.clip((x0 + u * (x1 - x0)).astype(np.int64), 0, m.shape[1] - 1)
    y = np.clip((y0 + u * (y1 - y0)).astype(np.int64), 0, m.shape[0] - 1)
    return y, x, (x0, y0, x1, y1)


def box_mask(mask: np.ndarray, size: int = MASK_SIZE) -> np.ndarray:
    """(size, size) bool: ``mask`` (H, W) sampled on :func:`box_grid` (so masks of different sizes and
    aspects compare by shape)."""
    y, x, _ = box_grid(mask, size)
    return np.asarray(mask, bool)[np.ix_(y, x)]


def _box_height(mask: np.ndarray) -> float:
    ys = np.flatnonzero(np.asarray(mask, bool).any(1))
    return float(ys[-1] + 1 - ys[0])


def build_depth_bank(net, collection) -> DepthBank:
    """The bank of ``net``'s objects from the truth of ``collection`` (the one it was built from).

    Every network instance must have truth (a rendered collection); mirror objects use the mirrored
    instance's truth (:meth:`vvn.collection.Collection.mirrored`).
    """
    by_id = {i.id: i for i in collection.instances}
    N = net.num_objects
    depth = np.full(int(net.offsets[-1]), np.nan, np.float32)
    masks = np.zeros((N, MASK_SIZE, MASK_SIZE), bool)
    for n in range(N):
        iid = net.instance_ids[n]
        inst = by_id.get(iid)
        if inst is None or inst.truth is None:
            raise VvnError(f"depth bank: network instance {iid!r} has no truth in the collection")
        if bool(net.mirrored[n]):
            inst = collection.mirrored(inst)
        lo, hi = int(net.offsets[n]), int(net.offsets[n + 1])
        pos = np.asarray(net.positions[lo:hi], np.float64) / float(net.feature_scales[n]) + net.feature_offsets[n]
        d = inst.truth.depth.astype(np.float64) * float(inst.truth.camera.s)  # (H, W) original pixels
        x = np.clip(np.rint(pos[:, 0]).astype(np.int64), 0, d.shape[1] - 1)
        y = np.clip(np.rint(pos[:, 1]).astype(np.int64), 0, d.shape[0] - 1)
        z = d[y, x]
        if np.isfinite(z).any():
            depth[lo:hi] = (z - np.nanmedian(z)) / _box_height(inst.mask)
        masks[n] = box_mask(inst.mask)
    return DepthBank(depth, masks)


def write_depth_bank(net_dir: str | os.PathLike, collection_dir: str | os.PathLike) -> bool:
    """Write ``NET/depth_bank.npz`` when every instance of the collection has truth; returns whether
    it was written (a collection of photographs has none: nothing is written)."""
    from ..collection import load_collection, read_manifest
    from ..network.model import load_network

    entries = read_manifest(collection_dir)["instances"]
    if not entries or not all(isinstance(e, dict) and e.get("truth") for e in entries):
        return False
    net = load_network(net_dir, mmap=True, edges=False)
    col = load_collection(collection_dir, with_truth=True)
    build_depth_bank(net, col).save(Path(net_dir) / BANK_FILE)
    return True


_BANKS: dict[str, DepthBank] = {}  # read once per file version


def load_depth_bank(net) -> DepthBank:
    """The depth bank of a stored network (``NET/depth_bank.npz``), read once per directory."""
    path = getattr(net, "path", None)
    if path is None:
        raise VvnError("depth transfer needs a stored network (its NET/depth_bank.npz)")
    f = Path(path) / BANK_FILE
    if not f.is_file():
        raise VvnError(f"{path}: no depth bank ({BANK_FILE}); depth transfer needs a network built from a "
                       "collection with truth (rendered), with this version of vvn network build")
    key = f"{f.resolve()}:{f.stat().st_mtime_ns}"  # a rebuilt network's bank is read again
    if key not in _BANKS:
        bank = DepthBank.load(f)
        if len(bank.depth) != int(net.offsets[-1]) or len(bank.masks) != net.num_objects:
            raise VvnError(f"{f}: depth bank of another network ({len(bank.masks)} objects, this one {net.num_objects})")
        _BANKS[key] = bank
    return _BANKS[key]


def choose_exemplars(bank: DepthBank, rotations: np.ndarray, rotation: np.ndarray, mask: np.ndarray,
                     k: int = 5, max_pose: float = 30.0) -> np.ndarray:
    """(<= k,) indices of the exemplar objects: within ``max_pose`` degrees of ``rotation`` (all
    objects' ``rotations`` (N, 3, 3) estimated; the k nearest in pose when fewer are), best box-mask
    IoU with ``mask`` first."""
    from ..geometry.rotations import rotation_angle_deg

    ang = rotation_angle_deg(np.asarray(rotations, np.float64) @ np.asarray(rotation, np.float64).T)
    cand = np.flatnonzero(ang < max_pose)
    if len(cand) < k:
        cand = np.argsort(ang, kind="stable")[:k]
    c = box_mask(mask, bank.masks.shape[1])
    m = bank.masks[cand]
    inter = (m & c).sum((1, 2))
    union = np.maximum((m | c).sum((1, 2)), 1)
    order = np.argsort(-(inter / union), kind="stable")
    return cand[order[:k]]


def transfer_depth(bank: DepthBank, net, alignment, mask: np.ndarray, k: int = 5, max_pose: float = 30.0) -> np.ndarray:
    """(T,) transferred depth of the target grid points (original target pixels, no origin), NaN
    where no exemplar matched the point.

    Parameters
    ----------
    bank : the network's :class:`DepthBank`; net : the network.
    alignment : the target view's :class:`vvn.network.align.ImageAlignment` (``index[n, t]``: the
        node of object n matched to test point t, -1 for none; ``rotation``: the docking rotation).
    mask : (H, W) bool the target's mask (original pixels).
    """
    ex = choose_exemplars(bank, net.rotations, alignment.rotation, mask, k=k, max_pose=max_pose)
    idx = np.asarray(alignment.index)
    T = idx.shape[1]
    Z = np.full((len(ex), T), np.nan)
    for r, n in enumerate(ex):
        j = idx[n]
        ok = j >= 0
        Z[r, ok] = bank.depth[int(net.offsets[n]) + j[ok]]
    seen = np.isfinite(Z).any(0)
    out = np.full(T, np.nan)
    if seen.any():
        out[seen] = np.nanmedian(Z[:, seen], axis=0)
    return out * _box_height(mask)


def fuse_depth(points: np.ndarray, object_points: np.ndarray, camera, target: np.ndarray, index: np.ndarray,
               transferred: np.ndarray, weight: float, pixels: np.ndarray, mirror: np.ndarray | None = None,
               follow: float = 0.75):
    """The reconstruction's target points moved ``weight`` of the way to the transferred depth.

    Parameters
    ----------
    points : (P, 3) target camera frame (original pixels, depth); object_points : (P, 3) the same in
        the object frame; camera : the target camera (:class:`vvn.collection.Camera`, object frame ->
        original pixels).
    target : (P,) bool the target view's own points; index : (P,) each point's grid index in its view.
    transferred : (T,) :func:`transfer_depth` of the target view's grid points.
    weight : share of the way, in [0, 1].
    pixels : (P, 2) original target pixels of each point's grid point; for the mirror points, the
        target pixel they were mirrored from (``x -> W - 1 - x``).
    mirror : (P,) bool the target's mirror points, or None. Each follows the target point nearest
        its source pixel when that is within ``follow`` grid steps (the median spacing of the
        target's grid points); the others stay.

    Returns
    -------
    (points, object_points, moved (P,) bool)
    """
    from ..geometry.rotations import MIRROR

    if not (0.0 <= weight <= 1.0):
        raise VvnError(f"depth transfer weight must be in [0, 1], got {weight!r}")
    P = np.array(points, np.float64, copy=True)
    X = np.array(object_points, np.float64, copy=True)
    t = np.flatnonzero(np.asarray(target, bool))
    moved = np.zeros(len(P), bool)
    if weight == 0 or len(t) < 3:
        return P, X, moved
    z = np.asarray(transferred, np.float64)[np.asarray(index)[t]]
    ok = np.isfinite(z) & np.isfinite(P[t, 2])
    if ok.sum() < 3:
        return P, X, moved
    dz = np.zeros(len(t))
    dz[ok] = z[ok] - P[t[ok], 2]
    dz[ok] -= np.median(dz[ok])
    dz *= weight
    R, s = camera.R, float(camera.s)
    X[t] += (dz / s)[:, None] * R[2][None]
    moved[t[ok]] = True
    if mirror is not None:
        m, near = mirror_sources(pixels, target, mirror, follow)
        f = ok[near]
        X[m[f]] += (dz[near[f]] / s)[:, None] * (MIRROR @ R[2])[None]
        moved[m[f]] = True
    return camera.to_camera_frame(X), X, moved


def mirror_sources(pixels: np.ndarray, target: np.ndarray, mirror: np.ndarray, follow: float = 0.75):
    """The mirror points whose source has a target point near it: ``(m, near)``, ``m`` (K,) indices
    of those mirror points, ``near`` (K,) of each one's target point among ``flatnonzero(target)``.

    ``pixels`` (P, 2): each point's grid pixel in the target image, a mirror point's the pixel it was
    mirrored from; a source is near within ``follow`` grid steps (the median spacing of the target
    points)."""
    from scipy.spatial import cKDTree

    px = np.asarray(pixels, np.float64)
    t, m = np.flatnonzero(np.asarray(target, bool)), np.flatnonzero(np.asarray(mirror, bool))
    if len(m) == 0 or len(t) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tree = cKDTree(px[t])
    step = float(np.median(tree.query(px[t], k=2)[0][:, 1]))
    dist, near = tree.query(px[m])
    f = dist < follow * step
    return m[f], near[f]
