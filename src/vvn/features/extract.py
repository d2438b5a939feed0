"""One entry point over the descriptor backends: :func:`extract_features`.

Backends (``backend=``):

* ``"sift"``: dense OpenCV SIFT, settings ``size``, ``norm`` (:class:`vvn.features.sift.SiftSettings`);
* ``"mobilenet"``: ImageNet MobileNetV2 blocks, settings ``layers``, ``sampling``, ``margin``,
  ``context``, ``threads`` (:class:`vvn.features.mobilenet.MobileNetSettings`); needs ``weights``.

Every backend also takes ``height`` (object height after resizing, default 150).

A configuration may carry a learned projection of its backend's descriptor
(:class:`vvn.features.learned.LearnedProjection`, trained on truth of TRAINING renders only and
stored with a network): ``FeatureConfig.learned``; extraction then returns the projected
descriptors. Such a configuration is never cached per collection (the projection lives in the
network); :meth:`FeatureConfig.base` is the configuration without it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import VvnError
from .grid import DEFAULT_HEIGHT, GridFeatures, grid_points, preprocess
from .learned import LearnedProjection
from .mobilenet import MobileNetSettings, get_extractor, resolve_weights, weights_digest
from .sift import SiftSettings, sift_descriptors

__all__ = [
    "BACKENDS",
    "DEFAULT_BACKEND",
    "DEFAULT_STRIDE",
    "RENDER_STRIDE",
    "THIN_STRIDE",
    "THIN_POINTS",
    "collection_stride",
    "FeatureConfig",
    "make_config",
    "extract_features",
    "FORMAT_VERSION",
]

#: Backend names.
BACKENDS = ("sift", "mobilenet")
#: The default descriptor backend (the paper's SIFT).
DEFAULT_BACKEND = "sift"
#: The paper's grid step, pixels of the resized frame: the default for photographs, for collections
#: of unknown origin and for lone images (:func:`collection_stride`).
DEFAULT_STRIDE = 8
#: The grid step for collections of renders (CAD, procedural; session 20, docs/fidelity.md section 2u).
RENDER_STRIDE = 6
#: The grid step for renders of thin objects, whose objects hold fewer than :data:`THIN_POINTS`
#: grid points at :data:`RENDER_STRIDE` (chairs, bicycles; session 21, docs/fidelity.md section 2v).
THIN_STRIDE = 3
#: Grid points per object (the median over the collection, at :data:`RENDER_STRIDE`) below which a
#: collection of renders gets :data:`THIN_STRIDE`.
THIN_POINTS = 300
#: Bumped whenever the descriptors of unchanged settings would change (invalidates caches).
FORMAT_VERSION = 1
_SETTINGS = {"sift": SiftSettings, "mobilenet": MobileNetSettings}


def collection_stride(meta: Any, points: float | None = None) -> int:
    """The default grid step for a collection (its manifest's ``meta``) whose objects hold ``points``
    grid points at :data:`RENDER_STRIDE` (the median over the collection; None: not known).

    - Photographs and collections of unknown origin: :data:`DEFAULT_STRIDE`, the paper's 8.
    - Renders (:func:`vvn.collection.is_rendered`): :data:`RENDER_STRIDE` (6), or
      :data:`THIN_STRIDE` (3) when ``points`` is below :data:`THIN_POINTS`.

    Why (docs/fidelity.md sections 2u and 2v): a finer grid covers more of a rendered object's
    surface, and the reconstructions' Chamfer fell on every CAD tuning split at stride 6 (chairs -3%
    to -12%, sofas and cars 0% to -4%; the training models of the acceptance sets, split again by
    model) and then on every acceptance set; on the tuning split of the car photos' training images
    (no test photo) keypoint transfer was worse in every viewpoint bin at stride 6 (mean 31.7 px
    against 28.0), so photographs keep the paper's 8. The grid of a chair or a bicycle is sparse
    (about 160-180 points per object at stride 6, against 480-840 for cars, sofas, aeroplanes and
    monitors), and on all six tuning sets of thin objects (three CAD chair splits, two procedural
    chair sets, the CAD bicycle) Chamfer fell from stride 6 to 4 (-2% to -12%) and again from 4 to
    3 (-0.4% to -5%). At 3 such an object holds about 680 points, as many as the solid classes at
    6, so the networks stay within the sizes the renders' default already makes (the CAD chair's
    about 310k nodes, against 430k for the CAD car at 60 views). An
    explicit stride (``vvn network build --stride``, :func:`make_config`) always wins.

    >>> collection_stride({"source": "cad"}), collection_stride({"source": "coco"}), collection_stride(None)
    (6, 8, 8)
    >>> collection_stride({"source": "cad"}, 170), collection_stride({"source": "coco"}, 170)
    (3, 8)
    """
    from ..collection import is_rendered

    if not is_rendered(meta):
        return DEFAULT_STRIDE
    return THIN_STRIDE if points is not None and points < THIN_POINTS else RENDER_STRIDE


@dataclass(frozen=True)
class FeatureConfig:
    """Everything that determines the features of an image (validated).

    Attributes
    ----------
    backend : "sift" or "mobilenet".
    stride : grid step in pixels of the resized frame.
    height : object height in the resized frame.
    settings : the backend's settings dataclass.
    weights : resolved weights file (mobilenet) or None.
    learned : a learned projection applied to the backend's descriptors (its ``base`` record must be
        this configuration's without it), or None (the paper's descriptors).
    """

    backend: str
    stride: int
    height: int
    settings: SiftSettings | MobileNetSettings
    weights: str | None = None
    learned: LearnedProjection | None = None

    def __post_init__(self) -> None:
        if self.learned is not None:
            if not isinstance(self.learned, LearnedProjection):
                raise VvnError(f"learned must be a LearnedProjection, got {type(self.learned).__name__}")
            base = json.loads(json.dumps(self.base().record()))
            if json.loads(json.dumps(self.learned.base)) != base:
                raise VvnError(f"the learned descriptor was trained on features {self.learned.base}, "
                               f"not on these ({base})")

    def base(self) -> "FeatureConfig":
        """This configuration without its learned projection."""
        return self if self.learned is None else replace(self, learned=None)

    @property
    def dim(self) -> int | None:
        """Output dimension of a learned projection (None: the backend's own)."""
        return None if self.learned is None else self.learned.dim

    @classmethod
    def from_record(cls, record: dict[str, Any], weights: str | os.PathLike | None = None,
                    learned: LearnedProjection | None = None) -> "FeatureConfig":
        """The configuration a :meth:`record` describes (``weights``: the mobilenet file it names by digest;
        ``learned``: the projection a record with a ``"learned"`` entry names by digest).

        VvnError when the record is malformed, or when ``weights`` or ``learned`` is not the one it
        was made with.

        Examples
        --------
        >>> c = make_config("sift", 4, size=7.0)
        >>> FeatureConfig.from_record(c.record()) == c
        True
        """
        try:
            kw = dict(record["settings"])
            kw["height"] = record["height"]
            backend, stride = record["backend"], record["stride"]
        except (KeyError, TypeError, ValueError) as exc:
            raise VvnError(f"malformed feature settings record {record!r} ({exc!r})") from None
        config = make_config(backend, stride, weights, **kw)
        if "learned" in record:
            if learned is None:
                raise VvnError(f"feature settings {record} name a learned descriptor, and none was given")
            config = replace(config, learned=learned)
        if json.loads(json.dumps(config.record())) != json.loads(json.dumps(record)):
            raise VvnError(f"feature settings {record} cannot be reproduced here (they come out as "
                           f"{config.record()}; other weights or another format version?)")
        return config

    def extract(self, image: np.ndarray, mask: np.ndarray) -> GridFeatures:
        """Dense grid features of one object with this configuration (see :func:`extract_features`)."""
        return _extract(image, mask, self)

    def record(self) -> dict[str, Any]:
        """JSON-able description of the settings that change the result (the cache key)."""
        rec: dict[str, Any] = {
            "format_version": FORMAT_VERSION,
            "backend": self.backend,
            "stride": self.stride,
            "height": self.height,
            "settings": self.settings.to_json(),
        }
        if self.weights is not None:
            rec["weights_sha256"] = weights_digest(Path(self.weights))
        if self.learned is not None:
            rec["learned"] = {"sha256": self.learned.digest, "dim": self.learned.dim}
        return rec


def make_config(
    backend: str = DEFAULT_BACKEND, stride: int = DEFAULT_STRIDE, weights: str | os.PathLike | None = None, **settings: Any
) -> FeatureConfig:
    """Validate backend, stride and settings; raises VvnError naming a bad one."""
    if backend not in BACKENDS:
        raise VvnError(f"unknown feature backend {backend!r} (choose from {', '.join(BACKENDS)})")
    if isinstance(stride, bool) or int(stride) != stride or not 1 <= int(stride) <= 64:
        raise VvnError(f"stride setting must be an integer in [1, 64], got {stride!r}")
    height = settings.pop("height", DEFAULT_HEIGHT)
    if isinstance(height, bool) or int(height) != height or not 16 <= int(height) <= 1024:
        raise VvnError(f"height setting must be an integer in [16, 1024], got {height!r}")
    cls = _SETTINGS[backend]
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(settings) - known)
    if unknown:
        raise VvnError(f"unknown {backend} setting(s) {', '.join(unknown)} (known: {', '.join(sorted(known | {'height'}))})")
    try:
        parsed = cls(**settings)
    except TypeError as exc:
        raise VvnError(f"bad {backend} setting: {exc}") from None
    wpath = str(resolve_weights(weights)) if backend == "mobilenet" else None
    return FeatureConfig(backend, int(stride), int(height), parsed, wpath)


def _extract(image: np.ndarray, mask: np.ndarray, config: FeatureConfig) -> GridFeatures:
    pre = preprocess(image, mask, config.height)
    pos = grid_points(pre.mask, config.stride)
    if config.backend == "sift":
        desc = sift_descriptors(pre, pos, config.settings)
    else:
        ext = get_extractor(config.weights, config.settings.threads)
        desc = ext(pre, pos, config.settings)
    if config.learned is not None:
        desc = config.learned.apply(desc)
    return GridFeatures(
        positions=pos,
        descriptors=desc,
        scale=pre.scale,
        offset=pre.offset,
        size=pre.size,
        backend=config.backend,
        stride=config.stride,
        settings=config.record(),
    )


def extract_features(
    image: np.ndarray,
    mask: np.ndarray,
    backend: str = DEFAULT_BACKEND,
    stride: int = DEFAULT_STRIDE,
    weights: str | os.PathLike | None = None,
    **settings: Any,
) -> GridFeatures:
    """Dense grid features of one object (``make_config(backend, stride, weights, **settings).extract``).

    Library code that carries a configuration passes a :class:`FeatureConfig` and calls
    :meth:`FeatureConfig.extract`; this is the one-off convenience.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB or (H, W) uint8 grey, any size (resized to ``height`` px tall inside).
    mask : (H, W) bool foreground.
    backend : "sift" or "mobilenet".
    stride : grid step in pixels of the resized frame (the paper: 8 for the network, 2 for SIFT flow).
    weights : mobilenet weights file; default ``$VVN_MOBILENET_WEIGHTS``.
    **settings : ``height`` and the backend's settings (see the module docstring).

    Returns
    -------
    GridFeatures
        ``positions`` (M, 2) in the resized frame, inside the mask; ``descriptors`` (M, D) float32
        (D = 128 for both default backends); ``scale``/``offset`` with
        ``resized = (original - offset) * scale``.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> img = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    >>> m = np.zeros((60, 80), bool); m[10:50, 10:70] = True
    >>> f = extract_features(img, m, "sift", stride=8)
    >>> f.size, f.descriptors.shape[1], bool(np.all(m[tuple(np.rint(f.to_original(f.positions)).astype(int)[:, ::-1].T)]))
    ((150, 225), 128, True)
    """
    return _extract(image, mask, make_config(backend, stride, weights, **settings))
