"""The virtual view network's data model and its storage on disk.

A :class:`Network` holds the nodes (grid points of every network object: each collection instance
followed by its mirror ``"<id>~m"``), their descriptors, the objects' estimated cameras and the
directed edges; :class:`NetworkObject` is one object as the build sees it. The nodes of object ``j``
are ``offsets[j]:offsets[j+1]``; node positions are in the features' *resized* frame
(``resized = (original - offset) * scale``). :mod:`vvn.network.build` makes them.

On disk (``NET/``)
------------------
::

    settings.json     format, version, k, alpha (and how it was set), backend, stride, collection
    nodes.npz         object ids, instance ids, mirrored flags, offsets (N+1,), positions (V, 2),
                      rotations (N, 3, 3), camera scales/translations, viewpoints (N, 3) degrees,
                      boxes (N, 4), keypoints (N, Z, 2), feature-frame scale/offset/size per object
    descriptors.npy   (V, D) float32, memory-mapped at test time (docking reads 10 objects' rows)
    edges.npz         pairs (P, 2) int64, src/dst (E,) int32, cost (E,) float64
    table/            the point-to-point geodesic table (vvn.network.precompute / table)

The graph files are written into a temporary sibling directory renamed to ``NET`` when complete
(:func:`save_network`); the table is then computed chunk by chunk.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import scipy.sparse as sp

from .. import io as vio
from ..errors import VvnError
from .graph import PointGraph

__all__ = [
    "NetworkObject",
    "Network",
    "save_network",
    "load_network",
    "read_network_settings",
    "TABLE_DIR",
    "NETWORK_FORMAT",
    "NETWORK_VERSION",
]

NETWORK_FORMAT = "vvn-network"
NETWORK_VERSION = 1
#: Subdirectory of NET holding the geodesic table.
TABLE_DIR = "table"


@dataclass(frozen=True)
class NetworkObject:
    """One network object (an instance or a mirrored copy) as the build sees it.

    Attributes
    ----------
    object_id : the object's name (``"<instance id>"`` or ``"<instance id>~m"``).
    instance_id : the collection instance it comes from.
    mirrored : True for the mirrored copy.
    positions : (M, 2) float64 grid points, resized frame.
    descriptors : (M, D) float32.
    keypoints : (Z, 2) float64 keypoints in the resized frame, NaN where missing.
    box : (4,) float64 ``(x0, y0, x1, y1)`` bounding box of the mask in the resized frame.
    rotation : (3, 3) float64 estimated camera rotation (object -> camera).
    camera_scale : float, estimated camera scale (original pixels per object unit).
    camera_t : (2,) float64 estimated camera translation (original pixels).
    feature_scale : float, ``resized = (original - feature_offset) * feature_scale``.
    feature_offset : (2,) float64.
    size : (2,) int64 ``(H', W')`` of the resized frame.
    mask : optional (H', W') bool object mask in the resized frame (the depth prior's visual hull
        carves with it; not stored with the network).
    """

    object_id: str
    instance_id: str
    mirrored: bool
    positions: np.ndarray
    descriptors: np.ndarray
    keypoints: np.ndarray
    box: np.ndarray
    rotation: np.ndarray
    camera_scale: float = 1.0
    camera_t: np.ndarray = field(default_factory=lambda: np.zeros(2))
    feature_scale: float = 1.0
    feature_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))
    size: np.ndarray = field(default_factory=lambda: np.array([150, 150]))
    mask: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Network:
    """A virtual view network (in memory, or loaded from disk with memory-mapped descriptors).

    Attributes
    ----------
    settings : the settings.json dictionary (k, alpha, backend, stride, collection, ...).
    object_ids : (N,) object names, instances each followed by its mirror.
    instance_ids : (N,) the collection instance of each object.
    mirrored : (N,) bool.
    offsets : (N+1,) int64, nodes of object j are ``offsets[j]:offsets[j+1]``.
    positions : (V, 2) float64 node positions in their object's resized frame.
    descriptors : (V, D) float32 node descriptors.
    rotations : (N, 3, 3) float64 estimated rotations (object -> camera).
    camera_scales : (N,) float64; camera_t : (N, 2) float64 (original pixels).
    viewpoints : (N, 3) float64 (azimuth, elevation, theta) degrees of ``rotations``.
    boxes : (N, 4) float64 mask bounding boxes in the resized frame.
    keypoints : (N, Z, 2) float64 keypoints in the resized frame, NaN where missing.
    feature_scales : (N,) float64; feature_offsets : (N, 2) float64; sizes : (N, 2) int64 (H', W').
    pairs : (P, 2) int64 linked object pairs (i < j).
    edge_src, edge_dst : (E,) int64 node indices of directed edges; edge_cost : (E,) float64 > 0.
    path : the NET directory, or None in memory.
    """

    settings: dict[str, Any]
    object_ids: tuple[str, ...]
    instance_ids: tuple[str, ...]
    mirrored: np.ndarray
    offsets: np.ndarray
    positions: np.ndarray
    descriptors: np.ndarray
    rotations: np.ndarray
    camera_scales: np.ndarray
    camera_t: np.ndarray
    viewpoints: np.ndarray
    boxes: np.ndarray
    keypoints: np.ndarray
    feature_scales: np.ndarray
    feature_offsets: np.ndarray
    sizes: np.ndarray
    pairs: np.ndarray
    edge_src: np.ndarray
    edge_dst: np.ndarray
    edge_cost: np.ndarray
    path: Path | None = None

    @property
    def num_objects(self) -> int:
        return len(self.object_ids)

    @property
    def num_nodes(self) -> int:
        return int(self.offsets[-1])

    @property
    def alpha(self) -> float:
        return float(self.settings["alpha"])

    def object_index(self, object_id: str) -> int:
        """Index of an object by name (raises VvnError when absent)."""
        try:
            return self.object_ids.index(object_id)
        except ValueError:
            raise VvnError(f"network has no object {object_id!r}") from None

    def node_object(self) -> np.ndarray:
        """(V,) int64 object index of every node."""
        return np.repeat(np.arange(self.num_objects, dtype=np.int64), np.diff(self.offsets))

    def adjacency(self) -> sp.csr_matrix:
        """(V, V) float64 CSR adjacency, entry (u, v) = cost of the edge u -> v."""
        V = self.num_nodes
        A = sp.csr_matrix((self.edge_cost, (self.edge_src, self.edge_dst)), shape=(V, V), dtype=np.float64)
        A.sort_indices()
        return A

    def graph(self):
        """The :class:`vvn.network.graph.PointGraph` of this network."""
        return PointGraph(offsets=np.asarray(self.offsets, dtype=np.int64), adjacency=self.adjacency())




_NODE_ARRAYS = (
    "mirrored",
    "offsets",
    "positions",
    "rotations",
    "camera_scales",
    "camera_t",
    "viewpoints",
    "boxes",
    "keypoints",
    "feature_scales",
    "feature_offsets",
    "sizes",
)


#: The graph files of ``NET`` and what each holds (their SHA-256 is recorded in settings.json).
GRAPH_FILES = {"nodes.npz": "network node table", "descriptors.npy": "network descriptors", "edges.npz": "network edge list"}


def _write_graph_files(net: Network, d: Path) -> None:
    if net.num_nodes >= 2**31:
        raise VvnError("network too large for int32 node indices")
    vio.write_npz(
        d / "nodes.npz",
        object_ids=np.array(net.object_ids, dtype=str),
        instance_ids=np.array(net.instance_ids, dtype=str),
        **{k: np.asarray(getattr(net, k)) for k in _NODE_ARRAYS},
    )
    with vio.atomic_write(d / "descriptors.npy") as f:
        np.save(f, np.ascontiguousarray(net.descriptors, dtype=np.float32))
    vio.write_npz(d / "edges.npz", pairs=net.pairs, src=net.edge_src.astype(np.int32), dst=net.edge_dst.astype(np.int32),
                  cost=net.edge_cost)
    st = dict(net.settings)
    st["sha256"] = {name: vio.sha256_file(d / name) for name in GRAPH_FILES}
    st["graph_sha256"] = net.graph().fingerprint()
    st["graph_complete"] = True
    vio.write_json(d / "settings.json", st)


def save_network(net: Network, out: str | os.PathLike, overwrite: bool = False,
                 extra: Callable[[Path], None] | None = None) -> Path:
    """Write the graph of a network to directory ``out`` atomically (built beside it, then swapped in).

    An existing ``out`` is refused unless ``overwrite`` (it is then replaced whole, table included).
    settings.json records the SHA-256 of every graph file and the graph's fingerprint
    (:meth:`PointGraph.fingerprint`), checked when the network and its table are read. ``extra``,
    when given, writes further files (the learned descriptor, the vote hull) into the directory
    being built, so they appear together with the graph or not at all.
    """
    out = Path(out)
    with vio.build_dir(out, overwrite=overwrite) as tmp:
        _write_graph_files(net, tmp)
        if extra is not None:
            extra(Path(tmp))
    return out


def read_network_settings(path: str | os.PathLike) -> dict[str, Any]:
    """The settings.json of a network directory (VvnError naming the file on any problem)."""
    p = Path(path) / "settings.json"
    st = vio.read_versioned_json(p, NETWORK_FORMAT, NETWORK_VERSION, what="network settings",
                                 missing="not a vvn network; run `vvn network build` first")
    if not st.get("graph_complete"):
        raise VvnError(f"{p}: incomplete network (rebuild it)")
    return st


def load_network(path: str | os.PathLike, *, mmap: bool = True, edges: bool = True) -> Network:
    """Read a network directory written by :func:`save_network`.

    Parameters
    ----------
    mmap : memory-map the descriptors (test time reads only the docking objects' rows).
    edges : load the edge list (not needed for fast test-time alignment; empty arrays otherwise).
    """
    root = Path(path)
    st = read_network_settings(root)
    digests = st.get("sha256") or {}
    for name, what in GRAPH_FILES.items():
        if edges or name != "edges.npz":
            vio.verify_sha256(root / name, digests.get(name), what)
    try:
        with np.load(root / "nodes.npz") as z:
            arrays = {k: z[k] for k in _NODE_ARRAYS}
            oids = tuple(str(s) for s in z["object_ids"])
            iids = tuple(str(s) for s in z["instance_ids"])
        desc = np.load(root / "descriptors.npy", mmap_mode="r" if mmap else None)
        if edges:
            with np.load(root / "edges.npz") as z:
                pairs = z["pairs"]
                src, dst, cost = z["src"].astype(np.int64), z["dst"].astype(np.int64), z["cost"]
        else:
            pairs = np.zeros((0, 2), np.int64)
            src = dst = np.zeros(0, np.int64)
            cost = np.zeros(0)
    except FileNotFoundError as exc:
        raise VvnError(f"{root}: network file missing ({exc.filename})") from None
    except (KeyError, ValueError, OSError) as exc:
        raise VvnError(f"{root}: corrupt network files ({exc})") from None
    if len(desc) != int(arrays["offsets"][-1]):
        raise VvnError(f"{root / 'descriptors.npy'}: {len(desc)} rows, expected {int(arrays['offsets'][-1])}")
    return Network(settings=st, object_ids=oids, instance_ids=iids, descriptors=desc, pairs=pairs, edge_src=src,
                   edge_dst=dst, edge_cost=cost, path=root, **arrays)
