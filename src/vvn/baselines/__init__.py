"""Baseline matchers the network is compared with (paper sec. 5.1).

Modules: :mod:`.nn` (euclidean nearest neighbour in descriptor space), :mod:`.siftflow` (SIFT flow,
Liu et al., on dense SIFT or on grid descriptors).
"""

from __future__ import annotations

from .nn import nearest_neighbor_indices, nn_match
from .siftflow import SiftFlowResult, SiftFlowSettings, dense_sift, sift_flow, siftflow_match, siftflow_match_grid

__all__ = [
    "SiftFlowResult",
    "SiftFlowSettings",
    "dense_sift",
    "nearest_neighbor_indices",
    "nn_match",
    "sift_flow",
    "siftflow_match",
    "siftflow_match_grid",
]
