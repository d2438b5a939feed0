"""Geometry: rotations and viewpoints (:mod:`.rotations`), warps between objects (:mod:`.warps`: TPS,
affine), scaled-orthographic factorization with missing data (:mod:`.factorization`)."""

from __future__ import annotations

from .factorization import Factorization, factorize
from .rotations import (
    MIRROR,
    check_rotation,
    mirror_rotation,
    pairwise_pose_distance,
    parse_viewpoint,
    pose_distance,
    rotation_angle_deg,
    rotation_to_viewpoint,
    viewpoint_to_rotation,
)
from .warps import AffineWarp, ThinPlateSplineWarp, Warp, fit_keypoint_warp, mask_box

__all__ = [
    "MIRROR",
    "AffineWarp",
    "Factorization",
    "ThinPlateSplineWarp",
    "Warp",
    "check_rotation",
    "factorize",
    "fit_keypoint_warp",
    "mask_box",
    "mirror_rotation",
    "pairwise_pose_distance",
    "parse_viewpoint",
    "pose_distance",
    "rotation_angle_deg",
    "rotation_to_viewpoint",
    "viewpoint_to_rotation",
]
