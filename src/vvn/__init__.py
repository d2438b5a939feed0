"""vvn: Virtual View Networks for single-image object reconstruction (Carreira et al., CVPR 2015).

The stages, in pipeline order, are reachable from here (loaded on first use, so ``import vvn`` stays
light)::

    col = vvn.make_procedural_collection("car", 120, seed=0)      # or make_cad_collection, ...
    vvn.save_collection(col, "C")
    vvn.run_cameras("C")                                          # cameras from keypoints
    vvn.build_network("C", "NET", vvn.BuildSettings(k=30))        # network + geodesic table
    result = vvn.Aligner("NET").align_image(image, mask, R)       # dense matches to every object
    rec = vvn.reconstruct_image("NET", image, mask, rotation=R)   # single-image reconstruction
    vvn.evaluate_alignment("C", "EVAL")                           # the paper's protocols

Subpackages: :mod:`vvn.features`, :mod:`vvn.network`, :mod:`vvn.reconstruct`, :mod:`vvn.evaluate`,
:mod:`vvn.baselines`, :mod:`vvn.geometry`, :mod:`vvn.sources`, :mod:`vvn.viz`.
"""

from __future__ import annotations

import importlib

from .collection import Camera, Collection, Instance, Truth, load_collection, save_collection
from .errors import VvnError

__version__ = "0.1.0"

#: Lazily exposed stage entry points: name -> module that defines it (or (module, name there) where
#: the name differs: ``reconstruct`` is the subpackage, its entry point is ``reconstruct_image``).
_LAZY = {
    # collections
    "make_procedural_collection": "vvn.sources.procedural",
    "make_cad_collection": "vvn.sources.cad",
    "make_pascal_collection": "vvn.sources.pascal",
    "make_coco_collection": "vvn.sources.coco",
    # cameras
    "CameraSettings": "vvn.cameras",
    "estimate_cameras": "vvn.cameras",
    "run_cameras": "vvn.cameras",
    # features
    "FeatureConfig": "vvn.features.extract",
    "make_config": "vvn.features.extract",
    "extract_features": "vvn.features.extract",
    "update_collection_features": "vvn.features.cache",
    # network
    "BuildSettings": "vvn.network.build",
    "build_network": "vvn.network.build",
    "Network": "vvn.network.model",
    "load_network": "vvn.network.model",
    "Aligner": "vvn.network.align",
    "align_image": "vvn.network.align",
    "align_instance": "vvn.network.align",
    # reconstruction
    "Reconstruction": "vvn.reconstruct.pipeline",
    "ReconstructionSettings": "vvn.reconstruct.recon",
    "reconstruct_image": ("vvn.reconstruct.pipeline", "reconstruct"),
    "reconstruct_from_alignment": "vvn.reconstruct.pipeline",
    # photo-only test time
    "load_photo": "vvn.photo",
    "run_photo": "vvn.photo",
    # evaluation
    "AlignEvalSettings": "vvn.evaluate.alignment",
    "evaluate_alignment": "vvn.evaluate.alignment",
    "evaluate_reconstruction": "vvn.evaluate.reconstruction",
    "run_reconstruction_experiment": "vvn.evaluate.reconstruction",
    "score_reconstruction": "vvn.evaluate.reconstruction",
    # the whole pipeline
    "DemoSettings": "vvn.demo",
    "run_demo": "vvn.demo",
}

#: Subpackages, imported on first attribute access (``vvn.viz.save_reconstruction``).
_SUBPACKAGES = ("baselines", "evaluate", "features", "geometry", "network", "reconstruct", "sources", "viz")

__all__ = [
    "Camera",
    "Collection",
    "Instance",
    "Truth",
    "VvnError",
    "load_collection",
    "save_collection",
    *_LAZY,
    "__version__",
]


def __getattr__(name: str):
    if name in _SUBPACKAGES:
        return importlib.import_module(f"vvn.{name}")
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'vvn' has no attribute {name!r}")
    module, attr = module if isinstance(module, tuple) else (module, name)
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBPACKAGES))
