"""Evaluation against ground truth with the paper's protocols (sec. 5).

Modules: :mod:`.protocol` (split by source model, keypoint-transfer error, viewpoint bins),
:mod:`.setup` (cameras, split and training network shared by the experiments), :mod:`.alignment`
(``vvn eval align``), :mod:`.reconstruction` (shape scores, ``vvn eval recon``), :mod:`.crosscams`
(test cameras in a training collection's frame, ``--test``), :mod:`.camera_checks` (checks of
cameras without truth).
"""

from __future__ import annotations

from .alignment import METHODS, AlignEvalSettings, evaluate_alignment, plot_alignment_curves
from .camera_checks import azimuth_order, camera_checks
from .crosscams import cameras_in_frame, remap_keypoints, training_shape
from .protocol import BINS_DEG, Split, bin_index, bin_means, split_by_source, transfer_error
from .reconstruction import (
    METRICS,
    ShapeScore,
    evaluate_reconstruction,
    run_reconstruction_experiment,
    score_reconstruction,
)
from .setup import Prepared, prepare_full_network, prepare_network, require_truth

__all__ = [
    "BINS_DEG",
    "METHODS",
    "METRICS",
    "AlignEvalSettings",
    "Prepared",
    "ShapeScore",
    "Split",
    "azimuth_order",
    "bin_index",
    "bin_means",
    "camera_checks",
    "cameras_in_frame",
    "evaluate_alignment",
    "evaluate_reconstruction",
    "plot_alignment_curves",
    "prepare_full_network",
    "prepare_network",
    "remap_keypoints",
    "require_truth",
    "run_reconstruction_experiment",
    "score_reconstruction",
    "split_by_source",
    "training_shape",
    "transfer_error",
]
