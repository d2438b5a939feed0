"""The virtual view network (paper sec. 3): build, store, precompute, dock and align.

Modules: :mod:`.model` (:class:`Network` and its files), :mod:`.edges` (pose links, alpha, matching
costs), :mod:`.depth_prior` (the warp priors that carry depth: keypoint shape, vote hull), :mod:`.build` (from a collection to ``NET/``), :mod:`.graph` (the point graph),
:mod:`.geodesics` (exact fast alignment and its Dijkstra reference), :mod:`.precompute` and
:mod:`.table` (the point-to-point geodesic table on disk), :mod:`.dock` (test-time docking),
:mod:`.align` (:class:`Aligner`), :mod:`.synthetic` and :mod:`.benchmark` (image-free networks for
tests and benchmarks).
"""

from __future__ import annotations

from .align import AlignmentResult, Aligner, ImageAlignment, align_image, align_instance, load_alignment, save_alignment
from .build import BuildSettings, build_graph, build_network, collection_objects, precompute_network
from .depth_prior import DepthPrior, DepthPriorSettings, VoteHull
from .dock import DockSettings, Docking, dock
from .edges import DEFAULT_ALPHA_SCALE, DEFAULT_K, MIN_COST
from .geodesics import Alignment, align, align_dijkstra
from .graph import DockingEdges, PointGraph
from .model import TABLE_DIR, Network, NetworkObject, load_network, read_network_settings, save_network
from .precompute import PrecomputeResult, precompute_table
from .table import GeodesicTable

__all__ = [
    "DEFAULT_ALPHA_SCALE",
    "DEFAULT_K",
    "MIN_COST",
    "TABLE_DIR",
    "Aligner",
    "Alignment",
    "AlignmentResult",
    "BuildSettings",
    "DepthPrior",
    "DepthPriorSettings",
    "DockSettings",
    "Docking",
    "DockingEdges",
    "GeodesicTable",
    "ImageAlignment",
    "Network",
    "NetworkObject",
    "PointGraph",
    "PrecomputeResult",
    "VoteHull",
    "align",
    "align_dijkstra",
    "align_image",
    "align_instance",
    "build_graph",
    "build_network",
    "collection_objects",
    "dock",
    "load_alignment",
    "load_network",
    "precompute_network",
    "precompute_table",
    "read_network_settings",
    "save_alignment",
    "save_network",
]
