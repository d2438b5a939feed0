"""Preprocessing and the feature grid shared by every descriptor backend.

Preprocessing follows the paper (sec. 4.1 and its footnote):

1. crop the image to the bounding box of its mask (no margin: the box's outer pixel edges are the
   frame's edges) and resize it so the object is ``height`` (default 150) pixels tall, with the same
   scale in x and y;
2. convert to grey (ITU-R 601 luma, OpenCV ``RGB2GRAY``);
3. compress the intensities linearly from [0, 255] to [30, 255] (``v -> 30 + v * 225 / 255``), so a dark
   object keeps contrast against the black background;
4. zero every pixel outside the (resized) mask.

The backends pad this frame with zeros internally where their filters need context beyond the frame
(SIFT pads by its window radius, MobileNetV2 places the frame on a zero canvas); since the background
is already zero this is the same as cropping with a margin.

Coordinates: pixels, x to the right, y down, origin at the centre of the top-left pixel. A point in the
original image maps to the resized frame by ``resized = (original - offset) * scale``; ``offset`` is
the top-left of the crop, expressed so that this affine map is exactly the one the resampling used
(OpenCV maps the pixel-edge corner of the crop to the frame's corner, so
``offset = box_top_left - 0.5 + 0.5 / scale``).

The grid is regular with step ``stride``, anchored at ``(stride // 2, stride // 2)`` in the resized
frame, and keeps the points where the resized mask is on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import VvnError

__all__ = [
    "GridFeatures",
    "Preprocessed",
    "preprocess",
    "grid_points",
    "grid_size",
    "INTENSITY_RANGE",
    "DEFAULT_HEIGHT",
]

#: Foreground intensities after compression (the paper's footnote).
INTENSITY_RANGE = (30, 255)
#: Object height in pixels after resizing (paper sec. 4.1).
DEFAULT_HEIGHT = 150


@dataclass(frozen=True)
class Preprocessed:
    """An object cropped, resized, grey, compressed and masked (see the module docstring).

    Attributes
    ----------
    image : (H', W') uint8 grey; foreground in [30, 255], background exactly 0.
    mask : (H', W') bool resized foreground mask.
    scale : float, ``resized = (original - offset) * scale``.
    offset : (2,) float64 (x, y) top-left of the crop in the original image.
    """

    image: np.ndarray
    mask: np.ndarray
    scale: float
    offset: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        """(H', W') of the resized frame."""
        return (int(self.image.shape[0]), int(self.image.shape[1]))


@dataclass(frozen=True)
class GridFeatures:
    """Descriptors on a regular grid inside an object's mask.

    Attributes
    ----------
    positions : (M, 2) float64 grid points (x, y) in the RESIZED frame, all inside the resized mask,
        in row-major order (y, then x).
    descriptors : (M, D) float32, one row per position.
    scale : float, ``resized = (original - offset) * scale``.
    offset : (2,) float64 (x, y) top-left of the crop in the original image.
    size : (H', W') of the resized frame (H' = 150 by default).
    backend : name of the descriptor backend ("sift", "mobilenet").
    stride : grid step in pixels of the resized frame.
    settings : the backend settings the descriptors were computed with (JSON-able).
    """

    positions: np.ndarray
    descriptors: np.ndarray
    scale: float
    offset: np.ndarray
    size: tuple[int, int]
    backend: str
    stride: int
    settings: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions, dtype=np.float64).reshape(-1, 2)
        desc = np.asarray(self.descriptors, dtype=np.float32)
        if desc.ndim != 2 or desc.shape[0] != pos.shape[0]:
            raise ValueError(f"descriptors {desc.shape} do not match positions {pos.shape}")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "descriptors", desc)
        object.__setattr__(self, "offset", np.asarray(self.offset, dtype=np.float64).reshape(2))
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))
        object.__setattr__(self, "stride", int(self.stride))

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    @property
    def dim(self) -> int:
        """Descriptor dimension D."""
        return int(self.descriptors.shape[1])

    def to_resized(self, xy_original: np.ndarray) -> np.ndarray:
        """Map points (K, 2) from the original image to the resized frame; rows with a NaN become NaN."""
        return _nan_rows((np.asarray(xy_original, dtype=np.float64) - self.offset) * self.scale)

    def to_original(self, xy_resized: np.ndarray) -> np.ndarray:
        """Map points (K, 2) from the resized frame back to the original image; rows with a NaN become NaN."""
        return _nan_rows(np.asarray(xy_resized, dtype=np.float64) / self.scale + self.offset)


def _nan_rows(xy: np.ndarray) -> np.ndarray:
    bad = np.isnan(xy).any(axis=-1)
    if bad.any():
        xy[bad] = np.nan
    return xy


def _check_inputs(image: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    image = np.asarray(image)
    mask = np.asarray(mask)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise VvnError(f"image must be (H, W, 3) RGB or (H, W) grey, got shape {image.shape}")
    if mask.shape != image.shape[:2]:
        raise VvnError(f"mask shape {mask.shape} differs from image shape {image.shape[:2]}")
    if image.dtype != np.uint8:
        raise VvnError(f"image must be uint8, got {image.dtype}")
    mask = mask.astype(bool)
    if not mask.any():
        raise VvnError("mask is empty: nothing to extract features from")
    return image, mask


def preprocess(image: np.ndarray, mask: np.ndarray, height: int = DEFAULT_HEIGHT) -> Preprocessed:
    """Crop to the mask's box, resize to ``height`` px tall, grey, compress to [30, 255], zero background.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB or (H, W) uint8 grey, any size.
    mask : (H, W) bool foreground (must not be empty).
    height : object height in the resized frame.

    Returns
    -------
    Preprocessed
        ``image`` (height, W') uint8, ``mask`` (height, W') bool with ``W' = round(box_width * scale)``,
        ``scale = height / box_height`` and ``offset`` such that ``resized = (original - offset) * scale``.

    Examples
    --------
    >>> img = np.full((40, 60, 3), 100, np.uint8); m = np.zeros((40, 60), bool); m[10:30, 5:45] = True
    >>> p = preprocess(img, m, height=150)
    >>> p.image.shape, int(p.image[75, 150]), int(p.image[~p.mask].max(initial=0))
    ((150, 300), 118, 0)
    """
    image, mask = _check_inputs(image, mask)
    (y0, y1, x0, x1), scale, width, small_mask = _resize_mask(mask, height)
    height = int(height)
    grey = image[y0:y1, x0:x1]
    if grey.ndim == 3:
        grey = cv2.cvtColor(np.ascontiguousarray(grey), cv2.COLOR_RGB2GRAY)
    small = cv2.resize(np.ascontiguousarray(grey), None, fx=scale, fy=scale, interpolation=_interpolation(scale))
    if small.shape != (height, width):  # float rounding of box * scale; never seen, but be exact
        raise RuntimeError(f"resize produced {small.shape}, expected {(height, width)}")
    lo, hi = INTENSITY_RANGE
    out = np.rint(lo + small.astype(np.float32) * ((hi - lo) / 255.0))
    out = np.clip(out, lo, hi).astype(np.uint8)
    out[~small_mask] = 0
    offset = np.array([x0 - 0.5 + 0.5 / scale, y0 - 0.5 + 0.5 / scale], dtype=np.float64)
    return Preprocessed(image=out, mask=small_mask, scale=float(scale), offset=offset)


def _interpolation(scale: float) -> int:
    return cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR


def _resize_mask(mask: np.ndarray, height: int) -> tuple[tuple[int, int, int, int], float, int, np.ndarray]:
    """The mask's box (y0, y1, x0, x1), the scale, the resized width and the resized (height, W') bool
    mask of :func:`preprocess` (``mask`` a non-empty (H, W) bool)."""
    height = int(height)
    if height < 16:
        raise VvnError(f"height setting must be >= 16 pixels, got {height}")
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    box_h, box_w = y1 - y0, x1 - x0
    scale = height / box_h
    width = int(round(box_w * scale))
    if width < 1:
        raise VvnError(f"mask box {box_h}x{box_w} px is too thin to resize to {height} px tall")
    crop_mask = mask[y0:y1, x0:x1].astype(np.float32)
    # dsize=None with fx = fy = scale: OpenCV then uses exactly this factor in both axes for its
    # coordinate map src = (dst + 0.5) / scale - 0.5 (an explicit dsize would make the x factor
    # width / box_w, slightly anisotropic) and sizes the output round(box * scale).
    small_mask = cv2.resize(crop_mask, None, fx=scale, fy=scale, interpolation=_interpolation(scale)) >= 0.5
    return (y0, y1, x0, x1), float(scale), width, small_mask


def grid_size(mask: np.ndarray, stride: int, height: int = DEFAULT_HEIGHT) -> int:
    """How many grid points of step ``stride`` the object of ``mask`` ((H, W) bool, not empty) has once
    preprocessed to ``height`` px tall: ``len(grid_points(preprocess(image, mask, height).mask, stride))``
    without the image.

    >>> m = np.zeros((40, 60), bool); m[10:30, 5:45] = True
    >>> grid_size(m, 6), grid_size(m, 8)
    (1250, 703)
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2 or not mask.any():
        raise VvnError(f"mask must be a non-empty (H, W) array, got shape {mask.shape}")
    return int(len(grid_points(_resize_mask(mask, height)[3], stride)))


def grid_points(mask: np.ndarray, stride: int) -> np.ndarray:
    """Regular grid points inside a mask.

    Parameters
    ----------
    mask : (H, W) bool, the resized mask.
    stride : grid step in pixels (>= 1).

    Returns
    -------
    (M, 2) float64 integer-valued points (x, y) = (stride // 2 + stride * i, stride // 2 + stride * j)
    with ``mask[y, x]`` true, in row-major order (by y, then x).
    """
    stride = int(stride)
    if stride < 1:
        raise VvnError(f"stride setting must be >= 1, got {stride}")
    o = stride // 2
    sub = np.asarray(mask, dtype=bool)[o::stride, o::stride]
    jj, ii = np.nonzero(sub)
    return np.stack([o + stride * ii, o + stride * jj], axis=1).astype(np.float64)
