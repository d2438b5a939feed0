"""Dense grid features (paper sec. 4.1): SIFT or ImageNet MobileNetV2 descriptors on a stride grid
inside each object's mask, after the paper's preprocessing (150 px tall, grey, [30, 255], background 0).

Modules: :mod:`.grid` (preprocessing, grid, :class:`GridFeatures`), :mod:`.sift`, :mod:`.mobilenet`,
:mod:`.extract` (:func:`extract_features`), :mod:`.cache` (per-collection features on disk),
:mod:`.learned` (a projection learned from truth correspondences of training renders; beyond the paper).
"""

from __future__ import annotations

from .cache import (
    FeatureUpdate,
    cached_config,
    compute_collection_features,
    default_stride,
    features_dir,
    object_points,
    load_collection_features,
    load_features,
    update_collection_features,
)
from .extract import (BACKENDS, DEFAULT_BACKEND, DEFAULT_STRIDE, RENDER_STRIDE, THIN_POINTS, THIN_STRIDE, FeatureConfig,
                      collection_stride, extract_features, make_config)
from .grid import GridFeatures, Preprocessed, grid_points, grid_size, preprocess
from .learned import LEARNED_FILE, LearnedProjection, LearnedSettings, learn_projection, load_projection
from .mobilenet import WEIGHTS_ENV, MobileNetSettings
from .sift import SiftSettings

__all__ = [
    "BACKENDS",
    "DEFAULT_BACKEND",
    "DEFAULT_STRIDE",
    "RENDER_STRIDE",
    "THIN_POINTS",
    "THIN_STRIDE",
    "FeatureConfig",
    "FeatureUpdate",
    "GridFeatures",
    "LEARNED_FILE",
    "LearnedProjection",
    "LearnedSettings",
    "MobileNetSettings",
    "Preprocessed",
    "SiftSettings",
    "WEIGHTS_ENV",
    "cached_config",
    "collection_stride",
    "default_stride",
    "compute_collection_features",
    "extract_features",
    "features_dir",
    "grid_points",
    "grid_size",
    "learn_projection",
    "load_projection",
    "load_collection_features",
    "load_features",
    "make_config",
    "object_points",
    "preprocess",
    "update_collection_features",
]
