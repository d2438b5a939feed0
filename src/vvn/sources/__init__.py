"""Where collections come from: procedural shapes (:mod:`.procedural`, with truth), CAD models
rendered with truth (:mod:`.cad`, :mod:`.render`), real PASCAL VOC photographs with keypoints
(:mod:`.pascal`, no truth) and real photos with COCO keypoints or named part outlines
(:mod:`.coco`, no truth)."""

from __future__ import annotations

from .cad import load_models, make_cad_collection
from .coco import CAR_PART_RULE, CocoSettings, PartRule, make_coco_collection
from .pascal import make_pascal_collection
from .procedural import KEYPOINT_NAMES, PROCEDURAL_CLASSES, make_model, make_procedural_collection
from .render import Model3D, Renderer, RenderSettings

__all__ = [
    "CAR_PART_RULE",
    "CocoSettings",
    "KEYPOINT_NAMES",
    "PartRule",
    "PROCEDURAL_CLASSES",
    "Model3D",
    "RenderSettings",
    "Renderer",
    "load_models",
    "make_cad_collection",
    "make_coco_collection",
    "make_model",
    "make_pascal_collection",
    "make_procedural_collection",
]
