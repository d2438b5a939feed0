"""Evaluation against ground truth with the paper's protocols (sec. 5).

Modules: :mod:`.protocol` (split by source model, keypoint-transfer error, viewpoint bins),
:mod:`.setup` (cameras, split and training network shared by the experiments), :mod:`.alignment`
(``vvn eval align``), :mod:`.reconstruction` (shape scores, ``vvn eval recon``).
"""

from __future__ import annotations

from .alignment import METHODS, AlignEvalSettings, evaluate_alignment, plot_alignment_curves
from .protocol import BINS_DEG, Split, bin_index, bin_means, split_by_source, transfer_error
from .reconstruction import (
    METRICS,
    ShapeScore,
    evaluate_reconstruction,
    run_reconstruction_experiment,
    score_reconstruction,
)
from .setup import Prepared, prepare_network, require_truth

__all__ = [
    "BINS_DEG",
    "METHODS",
    "METRICS",
    "AlignEvalSettings",
    "Prepared",
    "ShapeScore",
    "Split",
    "bin_index",
    "bin_means",
    "evaluate_alignment",
    "evaluate_reconstruction",
    "plot_alignment_curves",
    "prepare_network",
    "require_truth",
    "run_reconstruction_experiment",
    "score_reconstruction",
    "split_by_source",
    "transfer_error",
]
