"""Dense SIFT at fixed grid points with OpenCV.

``cv2.SIFT_create().compute`` is given one upright keypoint (angle 0: objects are upright, and the
network wants descriptors that change with viewpoint, not rotation-invariant ones) per grid point, all
of the same ``size``. OpenCV's descriptor window has 4 x 4 spatial bins of ``1.5 * size`` pixels each.
The default ``size`` = 12 gives 18-px bins, a 72-px window: half the height of the 150-px object, a
part with its surroundings. Larger windows match better across instances and smaller ones localise
better on the same instance; nearest-neighbour keypoint transfer (paper eq. 5, pairs of different
models less than 30 degrees apart, 150-px frames; mean error in px) on renders of the shared PASCAL3D+
CAD models and on procedural objects::

    size (bin px)   CAD car  CAD chair  CAD aeroplane  proc. car  proc. chair
    16/3 (8)          71.6     41.2        87.6          63.9       34.7
    8 (12)            63.2      -           -            50.9       31.7
    11 (16.5)         55.6     34.4        64.7           -          -
    12 (18)            -        -           -            42.7       26.9
    14 (21)           47.8     30.3        57.3           -          -
    18 (27)           40.1     25.0         -            32.2       19.9

while on the same textured object rotated by 10 degrees and scaled by 1.1 the share of grid points
matched within 8 px stays above 0.8 up to size 14 and drops to 0.68 at 18. Beyond that the window
covers most of the object and describes the silhouette more than the part.

Scale space: as SIFT itself does for a keypoint of that size, the descriptor is computed on the
Gaussian pyramid octave ``floor(log2(size / 3.2))`` (setting ``octave``; 3.2 = 2 x SIFT's base
sigma 1.6 is the size of a keypoint at layer 0 of octave 0), i.e. on the frame halved once for the
default size 12, pre-blurred accordingly. Same window in frame pixels, a quarter of the work; the
descriptors agree closely with those computed at full resolution (median cosine 0.96) and the
transfer errors in the table (measured at full resolution, ``octave=0``) rise by 1-7 % (procedural
car, size 12: 43.6 instead of 42.7 px). The image is
the preprocessed frame (:mod:`vvn.features.grid`) padded with zeros so that the object's boundary
(where the intensity drops to 0) contributes gradients even where the object touches the frame.

OpenCV keeps the order of the given keypoints and computes one row per keypoint; this module checks
that (count and positions) and raises if a future OpenCV ever drops or moves one.

Normalisation (setting ``norm``): OpenCV's rows are SIFT's clipped-and-renormalised histograms
quantised to integers in [0, 255]; ``"l2"`` (default) rescales each row to unit L2 norm (so descriptor
distances are on the same scale as the mobilenet backend's), ``"root"`` is RootSIFT (L1-normalise,
square root: unit L2 norm, Hellinger distance; about 2-5 % lower transfer error than ``"l2"`` in the
measurement above), ``"none"`` keeps OpenCV's values. An all-zero
histogram (a perfectly flat patch) stays all zero.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from ..errors import VvnError
from .grid import Preprocessed

__all__ = ["SiftSettings", "sift_descriptors", "SIFT_DIM"]

SIFT_DIM = 128
#: Descriptor normalisations (``norm`` setting).
NORMS = ("l2", "root", "none")
_NORMS = NORMS


@dataclass(frozen=True)
class SiftSettings:
    """Settings of the ``sift`` backend.

    Attributes
    ----------
    size : OpenCV keypoint size (descriptor scale); a spatial bin is ``1.5 * size`` px of the resized
        frame, the whole window ``6 * size`` px.
    norm : "l2" (unit rows), "root" (RootSIFT) or "none" (OpenCV's integer-valued rows).
    octave : pyramid octave the descriptors are computed on (0 = full resolution); None (default)
        picks SIFT's own octave for the size, ``floor(log2(size / 3.2))`` (>= 0).
    """

    size: float = 12.0
    norm: str = "l2"
    octave: int | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.size) and self.size > 0):
            raise VvnError(f"sift size setting must be > 0, got {self.size}")
        if self.octave is None:
            object.__setattr__(self, "octave", max(0, int(np.floor(np.log2(self.size / 3.2)))))
        elif isinstance(self.octave, bool) or int(self.octave) != self.octave or not 0 <= self.octave <= 4:
            raise VvnError(f"sift octave setting must be an integer in [0, 4], got {self.octave!r}")
        object.__setattr__(self, "octave", int(self.octave))
        if self.norm not in _NORMS:
            raise VvnError(f"sift norm setting must be one of {_NORMS}, got {self.norm!r}")
        object.__setattr__(self, "size", float(self.size))

    def to_json(self) -> dict:
        return asdict(self)


_SIFT = None


def _sift():
    global _SIFT
    if _SIFT is None:
        _SIFT = cv2.SIFT_create()
    return _SIFT


def sift_descriptors(pre: Preprocessed, positions: np.ndarray, settings: SiftSettings = SiftSettings()) -> np.ndarray:
    """SIFT descriptors at given points of a preprocessed frame.

    Parameters
    ----------
    pre : the preprocessed object (grey frame, background 0).
    positions : (M, 2) float64 points (x, y) in the resized frame.
    settings : descriptor scale and normalisation.

    Returns
    -------
    (M, 128) float32 descriptors, row k at ``positions[k]``.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    M = positions.shape[0]
    if M == 0:
        return np.zeros((0, SIFT_DIM), np.float32)
    # Pad by the window's radius (sqrt(2) * 2.5 bins) so boundary gradients are seen everywhere.
    pad = int(np.ceil(1.5 * settings.size * 2.5 * np.sqrt(2))) + 2
    img = cv2.copyMakeBorder(pre.image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    pts = positions + pad
    kps = [cv2.KeyPoint(float(x), float(y), settings.size, 0.0, 0.0, settings.octave) for x, y in pts]
    out_kps, desc = _sift().compute(img, kps)
    if desc is None or len(out_kps) != M or desc.shape != (M, SIFT_DIM):
        raise RuntimeError(f"OpenCV SIFT returned {0 if desc is None else len(desc)} descriptors for {M} keypoints")
    got = np.array([k.pt for k in out_kps], dtype=np.float64)
    if np.abs(got - pts).max() > 1e-3:
        raise RuntimeError("OpenCV SIFT reordered or moved the given keypoints")
    desc = desc.astype(np.float32)
    if settings.norm == "l2":
        n = np.linalg.norm(desc, axis=1, keepdims=True)
        desc = desc / np.maximum(n, 1e-12)
    elif settings.norm == "root":
        n = desc.sum(axis=1, keepdims=True)
        desc = np.sqrt(desc / np.maximum(n, 1e-12))
    return desc.astype(np.float32, copy=False)
