"""Test-time alignment of a new object to every network object (paper sec. 3.3).

Given a network directory NET (built and precomputed by :func:`vvn.network.build.build_network`), a
test image, its mask and its viewpoint (rotation object -> camera), :class:`Aligner`

1. extracts the test object's grid features with the network's backend and feature settings;
2. docks it (:func:`vvn.network.dock.dock`: the 10 objects nearest in pose, box-affine prior,
   the cheapest-incoming-edge rule by default);
3. runs the exact fast alignment :func:`vvn.network.geodesics.align` on the docking edges and the
   docking objects' rows of the precomputed table (the table is never loaded whole);

and does the same for the mirrored test image docked with the mirrored viewpoint
(:func:`vvn.geometry.rotations.mirror_rotation`). :meth:`Aligner.reference` recomputes an alignment by
Dijkstra on the network augmented with the test nodes (:func:`vvn.network.geodesics.align_dijkstra`),
the reference the fast path is tested against.

Results are :class:`ImageAlignment` values (one test image) grouped in an :class:`AlignmentResult`
(the image and its mirror). Arrays are indexed ``[object, test point]`` like
:class:`vvn.network.geodesics.Alignment`: ``index[j, t]`` is the point index within network object j
(``net.offsets[j] + index`` is the node) matched to test point t, ``location[j, t]`` its (x, y) in
object j's resized frame, ``cost[j, t]`` the geodesic cost; ``-1`` / NaN / ``inf`` for a test point
without docking edge (possible under the cheapest-incoming rule) or without a path to j.

Coordinates: test positions are in the test features' resized frame (``resized = (original -
feature_offset) * feature_scale``); for the mirror, in the mirrored image's resized frame. Network
locations are in each object's resized frame (``Network.feature_scales`` / ``feature_offsets`` map
them back, :meth:`ImageAlignment.original_locations`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import io as vio
from ..collection import Collection, load_collection, mirror_id
from ..errors import VvnError
from ..features.extract import FeatureConfig
from ..geometry.rotations import check_rotation, check_viewpoint, mirror_rotation, viewpoint_to_rotation
from ..geometry.warps import mask_box
from .dock import Docking, DockSettings, dock, resolve_dock_settings
from .geodesics import align, align_dijkstra
from .graph import DockingEdges
from .model import TABLE_DIR, Network, load_network
from .table import GeodesicTable

__all__ = [
    "POSES",
    "ImageAlignment",
    "AlignmentResult",
    "Aligner",
    "align_image",
    "align_instance",
    "instance_rotation",
    "feature_box",
    "save_alignment",
    "load_alignment",
    "ALIGNMENT_FORMAT",
]

#: Which camera of a collection instance docks it: its keypoint-estimated camera, or (only when asked) the true one.
POSES = ("estimated", "truth")

ALIGNMENT_FORMAT = "vvn-alignment"


@dataclass(frozen=True, eq=False)
class ImageAlignment:
    """Dense matches of one test image (the original or its mirror) to all N network objects.

    Attributes
    ----------
    test_id : name of the test object (``"<id>~m"`` for the mirror).
    mirrored : True for the mirrored test image.
    rotation : (3, 3) float64 test rotation used for docking (object -> camera).
    positions : (T, 2) float64 test grid points, test resized frame.
    feature_scale : float; feature_offset : (2,) float64; size : (2,) int64 ``(H', W')`` of the test
        resized frame (``resized = (original - feature_offset) * feature_scale``).
    object_ids : (N,) network object names.
    index : (N, T) int32 matched point index within each object, -1 where none.
    location : (N, T, 2) float64 matched point (x, y) in the object's resized frame, NaN where none.
    cost : (N, T) float64 geodesic cost, inf where none.
    docking : the docking edges (:class:`vvn.network.dock.Docking`).
    """

    test_id: str
    mirrored: bool
    rotation: np.ndarray
    positions: np.ndarray
    feature_scale: float
    feature_offset: np.ndarray
    size: np.ndarray
    object_ids: tuple[str, ...]
    index: np.ndarray
    location: np.ndarray
    cost: np.ndarray
    docking: Docking

    @property
    def num_points(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_objects(self) -> int:
        return len(self.object_ids)

    def unmatched(self) -> np.ndarray:
        """(T,) bool: test points without any docking edge (matched to nothing)."""
        return self.docking.unmatched()

    def for_object(self, j: int | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(index (T,), location (T, 2), cost (T,))`` for object j (index or name)."""
        if isinstance(j, str):
            try:
                j = self.object_ids.index(j)
            except ValueError:
                raise VvnError(f"alignment has no object {j!r}") from None
        return self.index[j], self.location[j], self.cost[j]

    def test_original(self) -> np.ndarray:
        """(T, 2) test grid points in the test image's original pixel frame."""
        return self.positions / self.feature_scale + self.feature_offset

    def original_locations(self, net: Network) -> np.ndarray:
        """(N, T, 2) matched locations mapped to each object's original image frame (NaN kept)."""
        s = np.asarray(net.feature_scales, np.float64)[:, None, None]
        o = np.asarray(net.feature_offsets, np.float64)[:, None, :]
        return self.location / s + o


@dataclass(frozen=True, eq=False)
class AlignmentResult:
    """The alignment of a test image and (optionally) of its mirrored copy.

    Attributes
    ----------
    original : the test image's alignment.
    mirror : the mirrored image's alignment (docked with the mirrored viewpoint), or None.
    network : the NET directory.
    """

    original: ImageAlignment
    mirror: ImageAlignment | None
    network: str


def feature_box(feats, mask: np.ndarray) -> np.ndarray:
    """(4,) bounding box ``(x0, y0, x1, y1)`` of ``mask`` (H, W) in the resized frame of ``feats``.

    The box docking maps from (:func:`vvn.geometry.warps.mask_box` of the original mask, mapped by
    ``GridFeatures.to_resized``); the network stores its objects' boxes the same way.
    """
    return feats.to_resized(mask_box(mask).reshape(2, 2)).reshape(4)




class Aligner:
    """Aligns test objects to a stored, precomputed network.

    Opening one reads the node table (memory-mapped descriptors) and opens the geodesic table;
    each alignment then reads only the docking objects' descriptor rows and table row blocks.

    Parameters
    ----------
    net_dir : the NET directory.
    dock_settings : docking settings (number of docking objects, rule, prior; ``prior="auto"`` is
        resolved against the network here, :func:`vvn.network.dock.resolve_dock_settings`).
    """

    def __init__(self, net_dir: str | os.PathLike, dock_settings: DockSettings = DockSettings()):
        self.path = Path(net_dir)
        self.network = load_network(self.path, mmap=True, edges=False)
        self.dock_settings = resolve_dock_settings(dock_settings, self.network.settings)
        tpath = self.path / TABLE_DIR
        if not tpath.exists():
            raise VvnError(f"{self.path}: no geodesic table (run `vvn network build` again to precompute it)")
        self.table = GeodesicTable.open(tpath)
        if self.table.n_nodes != self.network.num_nodes or not np.array_equal(self.table.offsets, self.network.offsets):
            raise VvnError(f"{tpath}: table does not belong to the network in {self.path}")
        want = self.network.settings.get("graph_sha256")
        if want is not None and self.table.graph_sha256 != want:
            raise VvnError(f"{tpath}: table was computed for another graph (graph_sha256 differs from "
                           f"{self.path / 'settings.json'}); rebuild the network with --overwrite")
        self._graph = None
        self._features: FeatureConfig | None = None
        self._depth_prior = None

    @property
    def depth_prior(self):
        """The network's keypoint-depth prior (:mod:`vvn.network.depth_prior`), made once when first used."""
        if self._depth_prior is None:
            from .depth_prior import network_depth_prior

            self._depth_prior = network_depth_prior(self.network)
        return self._depth_prior

    # ------------------------------------------------------------------ features
    @property
    def feature_config(self) -> FeatureConfig:
        """The network's feature configuration (from its stored record)."""
        if self._features is None:
            st = self.network.settings
            try:
                learned = None
                if "learned" in st["features"]:  # the projection stored with the network
                    from ..features.learned import load_projection

                    learned = load_projection(self.path)
                self._features = FeatureConfig.from_record(st["features"], st.get("weights"), learned)
            except KeyError:
                raise VvnError(f"{self.path}: network settings hold no feature record (rebuild it)") from None
            except VvnError as exc:
                raise VvnError(f"{self.path}: {exc} (rebuild the network with `vvn network build --overwrite`)") \
                    from None
        return self._features

    def features(self, image: np.ndarray, mask: np.ndarray):
        """Grid features of a test image with the network's feature configuration."""
        return self.feature_config.extract(image, mask)

    # ------------------------------------------------------------------ alignment
    def align_features(
        self,
        positions: np.ndarray,
        descriptors: np.ndarray,
        box: np.ndarray,
        rotation: np.ndarray,
        *,
        test_id: str = "test",
        mirrored: bool = False,
        feature_scale: float = 1.0,
        feature_offset: np.ndarray | None = None,
        size: tuple[int, int] | np.ndarray = (0, 0),
    ) -> ImageAlignment:
        """Dock and align a test object given by its grid features.

        Parameters
        ----------
        positions : (T, 2) test grid points (resized frame); descriptors : (T, D).
        box : (4,) test mask bounding box in the resized frame.
        rotation : (3, 3) test rotation (object -> camera).
        """
        net = self.network
        prior = self.depth_prior if self.dock_settings.prior == "depth" else None
        d = dock(net, positions, descriptors, box, rotation, self.dock_settings, prior=prior)
        edges = DockingEdges.from_arrays(d.src, d.dst, d.cost, d.num_points)
        res = align(self.table, edges, positions=net.positions)
        return ImageAlignment(
            test_id=test_id,
            mirrored=bool(mirrored),
            rotation=np.asarray(rotation, np.float64),
            positions=np.asarray(positions, np.float64),
            feature_scale=float(feature_scale),
            feature_offset=np.zeros(2) if feature_offset is None else np.asarray(feature_offset, np.float64),
            size=np.asarray(size, np.int64),
            object_ids=net.object_ids,
            index=res.index,
            location=res.location,
            cost=res.cost,
            docking=d,
        )

    def _align_one(self, image: np.ndarray, mask: np.ndarray, rotation: np.ndarray, test_id: str,
                   mirrored: bool) -> tuple[ImageAlignment, np.ndarray]:
        mask = np.asarray(mask, dtype=bool)
        f = self.features(image, mask)
        a = self.align_features(
            f.positions, f.descriptors, feature_box(f, mask), rotation, test_id=test_id, mirrored=mirrored,
            feature_scale=f.scale, feature_offset=f.offset, size=f.size,
        )
        return a, f.descriptors

    def align_one(self, image: np.ndarray, mask: np.ndarray, rotation: np.ndarray, *, test_id: str = "test",
                  mirrored: bool = False) -> ImageAlignment:
        """Extract features of one image and align it (no mirror)."""
        return self._align_one(image, mask, rotation, test_id, mirrored)[0]

    def align_views(self, image: np.ndarray, mask: np.ndarray, rotation: np.ndarray, *, test_id: str = "test",
                    mirror: bool = True) -> tuple[AlignmentResult, list[np.ndarray]]:
        """:meth:`align_image` plus the views' grid descriptors ``[(T, D) image, (T', D) mirror]``.

        The descriptors pick the reconstruction's resampling neighbours by appearance.
        """
        R = check_rotation(rotation)
        orig, d0 = self._align_one(image, mask, R, test_id, False)
        mir, descs = None, [d0]
        if mirror:
            mir, d1 = self._align_one(np.ascontiguousarray(np.asarray(image)[:, ::-1]),
                                      np.ascontiguousarray(np.asarray(mask, bool)[:, ::-1]),
                                      mirror_rotation(R), mirror_id(test_id), True)
            descs.append(d1)
        return AlignmentResult(orig, mir, str(self.path)), descs

    def align_image(self, image: np.ndarray, mask: np.ndarray, rotation: np.ndarray, *, test_id: str = "test",
                    mirror: bool = True) -> AlignmentResult:
        """Align a test image and, with ``mirror``, its mirrored copy (docked with the mirrored viewpoint).

        Parameters
        ----------
        image : (H, W, 3) uint8 RGB; mask : (H, W) bool; rotation : (3, 3) object -> camera.
        """
        return self.align_views(image, mask, rotation, test_id=test_id, mirror=mirror)[0]

    # ------------------------------------------------------------------ reference
    def graph(self):
        """The network's PointGraph (loads the edge list on first use)."""
        if self._graph is None:
            self._graph = load_network(self.path, mmap=True, edges=True).graph()
        return self._graph

    def reference(self, alignment: ImageAlignment, points: np.ndarray | None = None):
        """Dijkstra reference (:func:`vvn.network.geodesics.align_dijkstra`) for the same docking edges.

        Returns a :class:`vvn.network.geodesics.Alignment` over ``points`` (default: all test points).
        """
        d = alignment.docking
        edges = DockingEdges.from_arrays(d.src, d.dst, d.cost, d.num_points)
        return align_dijkstra(self.graph(), edges, positions=self.network.positions, points=points)


def align_image(
    net_dir: str | os.PathLike,
    image: np.ndarray,
    mask: np.ndarray,
    *,
    rotation: np.ndarray | None = None,
    viewpoint: tuple[float, float, float] | None = None,
    test_id: str = "test",
    mirror: bool = True,
    dock_settings: DockSettings = DockSettings(),
) -> AlignmentResult:
    """Align a test image to the network in ``net_dir``; give ``rotation`` or ``viewpoint`` (az, el, theta deg)."""
    if (rotation is None) == (viewpoint is None):
        raise VvnError("give exactly one of rotation and viewpoint for the test object")
    R = viewpoint_to_rotation(*check_viewpoint(*viewpoint)) if viewpoint is not None else rotation
    return Aligner(net_dir, dock_settings).align_image(image, mask, R, test_id=test_id, mirror=mirror)


def instance_rotation(inst, pose: str = "estimated") -> np.ndarray:
    """Rotation of a collection instance: ``pose`` = "estimated" (its keypoint-estimated camera, the
    default: what a user has at test time) or "truth" (its true camera, only when asked)."""
    if pose not in POSES:
        raise VvnError(f"pose setting must be estimated or truth, got {pose!r}")
    cam = inst.truth.camera if (pose == "truth" and inst.truth is not None) else (
        inst.camera if pose == "estimated" else None)
    if cam is None:
        hint = "run vvn cameras on its collection, or dock with the true camera (pose truth)" if pose == "estimated" \
            else "the collection has no ground truth"
        raise VvnError(f"instance {inst.id}: no {pose} camera to dock it with ({hint})")
    return cam.R


def align_instance(
    net_dir: str | os.PathLike | Aligner,
    collection,
    instance_id: str,
    *,
    pose: str = "estimated",
    rotation: np.ndarray | None = None,
    mirror: bool = True,
    dock_settings: DockSettings = DockSettings(),
) -> AlignmentResult:
    """Align an instance of a (test) collection to the network.

    Parameters
    ----------
    net_dir : NET directory, or an open :class:`Aligner` (reuse it for many instances).
    collection : a :class:`vvn.collection.Collection` or its directory.
    pose : which camera docks it: "estimated" (default, its keypoint-estimated camera) or "truth"
        (its true camera, only when asked); ``rotation`` overrides it (e.g. a predicted pose).
    """
    col = collection if isinstance(collection, Collection) else load_collection(collection)
    inst = col[instance_id]
    R = instance_rotation(inst, pose) if rotation is None else rotation
    aligner = net_dir if isinstance(net_dir, Aligner) else Aligner(net_dir, dock_settings)
    return aligner.align_image(inst.image, inst.mask, R, test_id=inst.id, mirror=mirror)


# ----------------------------------------------------------------------------------------------
# files

_IMG_FIELDS = ("rotation", "positions", "feature_scale", "feature_offset", "size", "index", "location", "cost")


def _image_arrays(a: ImageAlignment, prefix: str) -> dict[str, np.ndarray]:
    out = {prefix + k: np.asarray(getattr(a, k)) for k in _IMG_FIELDS}
    out[prefix + "test_id"] = np.array(a.test_id)
    out[prefix + "mirrored"] = np.array(a.mirrored)
    d = a.docking
    out[prefix + "docking_objects"] = d.objects
    out[prefix + "dock_src"] = d.src
    out[prefix + "dock_dst"] = d.dst
    out[prefix + "dock_cost"] = d.cost
    out[prefix + "dock_rule"] = np.array(d.rule)
    return out


def save_alignment(path: str | os.PathLike, result: AlignmentResult) -> Path:
    """Write an :class:`AlignmentResult` to ``path`` (.npz), atomically (temp file then rename).

    Keys: ``format``, ``network``, ``object_ids`` (N,), ``has_mirror``, and for the original
    (no prefix) and the mirror (prefix ``mirror_``): ``test_id``, ``mirrored``, ``rotation`` (3, 3),
    ``positions`` (T, 2), ``feature_scale``, ``feature_offset`` (2,), ``size`` (2,), ``index`` (N, T),
    ``location`` (N, T, 2), ``cost`` (N, T), ``docking_objects``, ``dock_src``/``dock_dst``/``dock_cost``
    (E,), ``dock_rule``.
    """
    path = Path(path)
    with vio.os_errors(path):
        path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "format": np.array(ALIGNMENT_FORMAT),
        "network": np.array(result.network),
        "object_ids": np.array(result.original.object_ids, dtype=str),
        "has_mirror": np.array(result.mirror is not None),
    }
    arrays.update(_image_arrays(result.original, ""))
    if result.mirror is not None:
        arrays.update(_image_arrays(result.mirror, "mirror_"))
    return vio.write_npz(path, compressed=True, **arrays)


def _read_image(z, prefix: str, object_ids: tuple[str, ...]) -> ImageAlignment:
    T = int(z[prefix + "positions"].shape[0])
    d = Docking(z[prefix + "docking_objects"], z[prefix + "dock_src"], z[prefix + "dock_dst"],
                z[prefix + "dock_cost"], T, str(z[prefix + "dock_rule"]))
    return ImageAlignment(
        test_id=str(z[prefix + "test_id"]),
        mirrored=bool(z[prefix + "mirrored"]),
        rotation=z[prefix + "rotation"],
        positions=z[prefix + "positions"],
        feature_scale=float(z[prefix + "feature_scale"]),
        feature_offset=z[prefix + "feature_offset"],
        size=z[prefix + "size"],
        object_ids=object_ids,
        index=z[prefix + "index"],
        location=z[prefix + "location"],
        cost=z[prefix + "cost"],
        docking=d,
    )


def load_alignment(path: str | os.PathLike) -> AlignmentResult:
    """Read a file written by :func:`save_alignment` (VvnError naming the file on any problem)."""
    path = Path(path)

    def parse(z) -> AlignmentResult:
        if str(z["format"]) != ALIGNMENT_FORMAT:
            raise VvnError(f"{path}: not a {ALIGNMENT_FORMAT} file")
        oids = tuple(str(s) for s in z["object_ids"])
        orig = _read_image(z, "", oids)
        mir = _read_image(z, "mirror_", oids) if bool(z["has_mirror"]) else None
        return AlignmentResult(orig, mir, str(z["network"]))

    return vio.read_npz(path, "alignment file", parse)
