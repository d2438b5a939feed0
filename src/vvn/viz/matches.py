"""Correspondences between two images, drawn side by side in matching colours (paper fig. 6 style).

:func:`draw_correspondences` is general: any two images and any two equally long point lists (row k
of ``points_a`` corresponds to row k of ``points_b``). Each pair gets a colour from the position of
its point in image A (:func:`position_colors`: hue runs left to right, brightness top to bottom), so a
correct alignment shows the same smooth colour layout on both objects and errors stand out as
misplaced colours. :func:`feature_match_figure` draws the nearest-neighbour matches between the grid
features of two objects on their preprocessed frames.
"""

from __future__ import annotations

import colorsys
import os
from pathlib import Path

import cv2
import numpy as np

from .. import io as vio

from ..baselines.nn import nearest_neighbor_indices
from ..features.extract import FeatureConfig, make_config
from ..features.grid import preprocess

__all__ = ["position_colors", "match_colour_key", "draw_correspondences", "feature_match_figure"]


def position_colors(points: np.ndarray, box: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """Colours (K, 3) uint8 RGB for points (K, 2) by their position.

    Hue goes from red (left) through green to blue/violet (right) over ``box`` = (x0, y0, x1, y1)
    (default: the finite points' bounding box); brightness from 1.0 (top) to 0.55 (bottom).
    Rows with NaN get grey.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(p).all(axis=1)
    out = np.full((len(p), 3), 128, np.uint8)
    if not ok.any():
        return out
    if box is None:
        x0, y0 = p[ok].min(axis=0)
        x1, y1 = p[ok].max(axis=0)
    else:
        x0, y0, x1, y1 = box
    u = np.clip((p[ok, 0] - x0) / max(x1 - x0, 1e-9), 0, 1)
    v = np.clip((p[ok, 1] - y0) / max(y1 - y0, 1e-9), 0, 1)
    rgb = [colorsys.hsv_to_rgb(0.8 * a, 1.0, 1.0 - 0.45 * b) for a, b in zip(u, v)]
    out[ok] = np.rint(np.array(rgb) * 255).astype(np.uint8)
    return out


def match_colour_key(width: int = 160, height: int = 100) -> np.ndarray:
    """(height, width, 3) uint8 key of :func:`position_colors`: the colour of each place of a box."""
    ys, xs = np.mgrid[0:height, 0:width]
    pts = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    return position_colors(pts, (0.0, 0.0, width - 1.0, height - 1.0)).reshape(height, width, 3)


def _as_rgb(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    elif img.dtype != np.uint8:
        f = img.astype(np.float64)
        lo, hi = np.nanmin(f), np.nanmax(f)
        img = np.rint(255 * (f - lo) / max(hi - lo, 1e-12)).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"image must be (H, W), (H, W, 3) or (H, W, 4), got {img.shape}")
    return np.ascontiguousarray(img[:, :, :3])


def draw_correspondences(
    image_a: np.ndarray,
    points_a: np.ndarray,
    image_b: np.ndarray,
    points_b: np.ndarray,
    out_path: str | os.PathLike | None = None,
    *,
    colors: np.ndarray | None = None,
    zoom: float = 2.0,
    radius: float = 2.5,
    gap: int = 12,
    lines: bool = False,
    titles: tuple[str, str] | None = None,
    background: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """Two images side by side with corresponding points in the same colour.

    Parameters
    ----------
    image_a, image_b : (H, W, 3) uint8 RGB or (H, W) grey (any dtype is rescaled to uint8).
    points_a, points_b : (K, 2) float (x, y) pixel coordinates in each image (origin at the top-left
        pixel's centre); row k of A corresponds to row k of B. Rows with NaN in either are skipped.
    out_path : if given, the figure is also written there as PNG (temporary name, then renamed).
    colors : (K, 3) uint8 RGB per pair; default :func:`position_colors` of ``points_a``.
    zoom : magnification of both images (points are placed with sub-pixel precision).
    radius : dot radius in output pixels (dots have a thin dark outline).
    gap : pixels between the two images.
    lines : also draw a thin line between corresponding points.
    titles : optional captions drawn above each image.
    background : RGB of the canvas.

    Returns
    -------
    (H_out, W_out, 3) uint8 RGB figure.
    """
    a, b = _as_rgb(image_a), _as_rgb(image_b)
    pa = np.asarray(points_a, dtype=np.float64).reshape(-1, 2)
    pb = np.asarray(points_b, dtype=np.float64).reshape(-1, 2)
    if pa.shape != pb.shape:
        raise ValueError(f"points_a {pa.shape} and points_b {pb.shape} differ in shape")
    if colors is None:
        colors = position_colors(pa)
    colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    if len(colors) != len(pa):
        raise ValueError(f"{len(colors)} colours for {len(pa)} correspondences")
    size = lambda im: (max(1, int(round(im.shape[1] * zoom))), max(1, int(round(im.shape[0] * zoom))))
    interp = cv2.INTER_NEAREST if zoom >= 1 else cv2.INTER_AREA
    za, zb = cv2.resize(a, size(a), interpolation=interp), cv2.resize(b, size(b), interpolation=interp)
    top = 18 if titles else 0
    H = top + max(za.shape[0], zb.shape[0])
    W = za.shape[1] + gap + zb.shape[1]
    canvas = np.empty((H, W, 3), np.uint8)
    canvas[:] = background
    xb = za.shape[1] + gap
    canvas[top:top + za.shape[0], : za.shape[1]] = za
    canvas[top:top + zb.shape[0], xb: xb + zb.shape[1]] = zb
    if titles:
        for text, x in zip(titles, (0, xb)):
            cv2.putText(canvas, str(text), (x + 2, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    ok = np.isfinite(pa).all(axis=1) & np.isfinite(pb).all(axis=1)
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px
    to_px = lambda p, dx: np.rint(((p + 0.5) * zoom - 0.5 + (dx, top)) * (1 << shift)).astype(np.int64)
    qa, qb = to_px(pa[ok], 0), to_px(pb[ok], xb)
    cols = colors[ok]
    r = int(round(radius * (1 << shift)))
    if lines:
        for (x0, y0), (x1, y1), c in zip(qa, qb, cols):
            cv2.line(canvas, (int(x0), int(y0)), (int(x1), int(y1)), tuple(int(v) for v in c), 1, cv2.LINE_AA, shift)
    for q in (qa, qb):
        for (x, y), c in zip(q, cols):
            cv2.circle(canvas, (int(x), int(y)), r + (1 << shift), (20, 20, 20), -1, cv2.LINE_AA, shift)
            cv2.circle(canvas, (int(x), int(y)), r, tuple(int(v) for v in c), -1, cv2.LINE_AA, shift)
    if out_path is not None:
        out = Path(out_path)
        with vio.os_errors(out):
            out.parent.mkdir(parents=True, exist_ok=True)
        vio.write_png(out, canvas, "RGB")
    return canvas


def feature_match_figure(
    image_a: np.ndarray,
    mask_a: np.ndarray,
    image_b: np.ndarray,
    mask_b: np.ndarray,
    out_path: str | os.PathLike | None = None,
    *,
    config: FeatureConfig | None = None,
    titles: tuple[str, str] | None = None,
) -> np.ndarray:
    """Nearest-neighbour matches of every grid point of A in B, drawn on the preprocessed frames.

    Both objects are preprocessed and described with ``config`` (default: the default features,
    :func:`vvn.features.make_config`); the figure shows the grey frames (150 px tall by default)
    with each grid point of A and its nearest neighbour (Euclidean descriptor distance) in B in the
    same colour. Returns the RGB figure.
    """
    config = make_config() if config is None else config
    fa = config.extract(image_a, mask_a)
    fb = config.extract(image_b, mask_b)
    idx = nearest_neighbor_indices(fa.descriptors, fb.descriptors)
    pre_a, pre_b = preprocess(image_a, mask_a, config.height), preprocess(image_b, mask_b, config.height)
    return draw_correspondences(pre_a.image, fa.positions, pre_b.image, fb.positions[idx], out_path, titles=titles)
