"""Single-image reconstruction by network-centered factorization (paper section 4).

Modules: :mod:`.observation` (the observation matrix of the paper's figure 3), :mod:`.inliers`
(synthetic inlier extrapolation), :mod:`.recon` (resampling weights, factorization, read-back,
xy-snapping, on plain arrays), :mod:`.pipeline` (:func:`reconstruct` from a network directory and an
image, returning a :class:`Reconstruction`), :mod:`.depth_transfer` (beyond the paper, opt-in: the
training objects' true depth carried to the target through its matches) and :mod:`.learned_depth`
(beyond the paper, opt-in: a U-Net trained on renders of the network's training models predicts
the target's depth from its image and mask).
"""

from __future__ import annotations

from .inliers import InlierLayout, inlier_layout, synthetic_inliers
from .observation import ObservationMatrix, TargetView, observation_matrix
from .pipeline import (Reconstruction, flat_reconstruction, hold_in_silhouette, reconstruct, reconstruct_from_alignment,
                       symmetric_hidden_side)
from .recon import (
    METHODS,
    NO_SNAPPING_CLASSES,
    SOLVERS,
    ReconstructionSettings,
    Resampling,
    ViewReconstruction,
    anchored_factorization,
    appearance_descriptor,
    method_settings,
    resampling_weights,
    snapping_default,
    solve_views,
    xy_snap,
)

__all__ = [
    "InlierLayout",
    "METHODS",
    "NO_SNAPPING_CLASSES",
    "ObservationMatrix",
    "Reconstruction",
    "ReconstructionSettings",
    "Resampling",
    "SOLVERS",
    "TargetView",
    "ViewReconstruction",
    "anchored_factorization",
    "appearance_descriptor",
    "flat_reconstruction",
    "symmetric_hidden_side",
    "hold_in_silhouette",
    "inlier_layout",
    "method_settings",
    "observation_matrix",
    "reconstruct",
    "reconstruct_from_alignment",
    "resampling_weights",
    "snapping_default",
    "solve_views",
    "synthetic_inliers",
    "xy_snap",
]
