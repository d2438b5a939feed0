"""Contact sheets of a collection: images with their mask outline and keypoints.

Each keypoint name has a fixed colour (:func:`keypoint_colors`), listed in a legend under the grid, so
that the same semantic point has the same colour in every tile.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from .. import io as vio
from ..collection import Collection, Instance

__all__ = ["keypoint_colors", "draw_instance", "contact_sheet", "save_png"]


def keypoint_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct RGB colours, the same for the same index everywhere."""
    import matplotlib

    cmap = matplotlib.colormaps["tab20"] if n <= 20 else matplotlib.colormaps["hsv"]
    vals = [cmap(k / max(n, 1)) if n > 20 else cmap(k % 20) for k in range(n)]
    return (np.array(vals)[:, :3] * 255).round().astype(np.uint8)


def draw_instance(inst: Instance, colors: np.ndarray, tile_height: int = 150) -> np.ndarray:
    """The instance's image (H', W', 3) uint8 scaled to ``tile_height`` with outline and keypoints."""
    scale = tile_height / inst.height
    W = max(1, int(round(inst.width * scale)))
    img = cv2.resize(inst.image, (W, tile_height), interpolation=cv2.INTER_AREA)
    mask = cv2.resize(inst.mask.astype(np.uint8), (W, tile_height), interpolation=cv2.INTER_NEAREST)
    img = np.ascontiguousarray(img)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, (255, 255, 255), 1, lineType=cv2.LINE_AA)
    for k, (x, y) in enumerate(inst.keypoints):
        if np.isnan(x):
            continue
        c = tuple(int(v) for v in colors[k])
        p = (int(round((x + 0.5) * scale - 0.5)), int(round((y + 0.5) * scale - 0.5)))
        cv2.circle(img, p, 4, (0, 0, 0), -1, lineType=cv2.LINE_AA)
        cv2.circle(img, p, 3, c, -1, lineType=cv2.LINE_AA)
    return img


def contact_sheet(
    col: Collection,
    instances: Sequence[Instance] | None = None,
    columns: int = 8,
    tile_height: int = 150,
    max_instances: int = 64,
    labels: Sequence[str] | None = None,
) -> np.ndarray:
    """A grid (H, W, 3) uint8 of instances with mask outlines and keypoints, and a colour legend.

    ``labels`` (one per instance) replace the instance ids under the tiles.
    """
    insts = list(instances if instances is not None else col.instances)[:max_instances]
    labels = list(labels) if labels is not None else [i.id for i in insts]
    colors = keypoint_colors(len(col.keypoint_names))
    tiles = [draw_instance(i, colors, tile_height) for i in insts]
    tile_w = max(t.shape[1] for t in tiles) if tiles else tile_height
    cols = max(1, min(columns, len(tiles)))
    rows = (len(tiles) + cols - 1) // cols
    pad, label_h = 4, 14
    cell_w, cell_h = tile_w + pad, tile_height + label_h + pad
    font = ImageFont.load_default()
    legend_cols = max(1, (cols * cell_w) // 170)
    legend_rows = (len(col.keypoint_names) + legend_cols - 1) // legend_cols
    H = rows * cell_h + 22 + legend_rows * 14 + pad
    sheet = Image.new("RGB", (max(cols * cell_w + pad, 340), H), (32, 32, 32))
    draw = ImageDraw.Draw(sheet)
    for n, (inst, tile) in enumerate(zip(insts, tiles)):
        r, c = divmod(n, cols)
        x0 = pad + c * cell_w + (tile_w - tile.shape[1]) // 2
        y0 = pad + r * cell_h
        sheet.paste(Image.fromarray(tile), (x0, y0))
        draw.text((pad + c * cell_w, y0 + tile_height + 1), labels[n][:28], fill=(220, 220, 220), font=font)
    y = rows * cell_h + 4
    draw.text((pad, y), f"{col.class_name}: {len(col)} instances, {len(col.source_ids)} models "
              f"(showing {len(insts)})", fill=(255, 255, 255), font=font)
    y += 18
    for k, name in enumerate(col.keypoint_names):
        r, c = divmod(k, legend_cols)
        x = pad + c * 170
        yy = y + r * 14
        draw.ellipse([x, yy + 2, x + 8, yy + 10], fill=tuple(int(v) for v in colors[k]))
        draw.text((x + 12, yy), name[:26], fill=(230, 230, 230), font=font)
    return np.asarray(sheet)


def save_png(image: np.ndarray, out: str | os.PathLike) -> Path:
    """Write an (H, W, 3) uint8 image as PNG atomically (temp name, then rename)."""
    out = Path(out)
    with vio.os_errors(out):
        out.parent.mkdir(parents=True, exist_ok=True)
    return vio.write_png(out, np.ascontiguousarray(image))
