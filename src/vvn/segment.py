"""Foreground segmentation of real photos by GrabCut (Rother, Kolmogorov, Blake, SIGGRAPH 2004).

Two uses:

* **Filling a silhouette from seeds** (:func:`grabcut_from_seeds`): a COCO part-outline annotation
  covers only some of an object (the car photos leave roof, pillars and rear quarter panels
  unannotated). The annotated parts are *certain foreground*; the convex hull of the parts is
  *probable foreground*; the rest of the object box (the parts' box enlarged by ``margin`` on every
  side and ``top_margin`` above, where roofs are) is *probable background*; everything outside the
  box is *certain background*. GrabCut (``cv2.grabCut`` initialised with that mask) decides the
  probable pixels. The result is the largest connected component that holds seed pixels, united
  with the seeds themselves, with holes filled.
* **A test photo without a mask** (:func:`grabcut_in_box`, :func:`grabcut_whole_image`): inside a
  user box (outside certain background, inside probable foreground: GrabCut's rectangle
  initialisation), or, without a box,
  the whole image with a *border prior*: a frame of ``border`` (share of the image side) around the
  image is certain background and the rest probable foreground.

Determinism: GrabCut's Gaussian mixtures are initialised by k-means on OpenCV's global random
generator; it is seeded with ``seed`` (``cv2.setRNGSeed``) before every call, so the same input and
seed give the same mask. Large images are segmented at a working size of at most ``max_side``
pixels (area resampling) and the mask is resized back (nearest), with the certain seeds re-imposed
at full resolution.

Every function returns a (H, W) bool mask and raises :class:`vvn.errors.VvnError` when the result
is empty or the box is outside the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import VvnError

__all__ = ["GrabCutSettings", "grabcut_from_seeds", "grabcut_in_box", "grabcut_whole_image", "check_box"]


@dataclass(frozen=True)
class GrabCutSettings:
    """Settings of the GrabCut segmentations.

    Attributes
    ----------
    iterations : GrabCut iterations (>= 1).
    max_side : longest side of the working image in pixels (larger images are downscaled).
    margin : enlargement of the seeds' box on each side (share of its width / height).
    top_margin : enlargement of the seeds' box above it (share of its height; roofs are unannotated).
    border : border prior width, share of each image side, for :func:`grabcut_whole_image`.
    min_area : results covering less than this share of the box (or image) count as empty.
    max_area : a whole-image result covering more than this share of the image inside the border
        prior shows no distinct object.
    seed : seed of OpenCV's random generator (GrabCut's k-means initialisation).
    """

    iterations: int = 5
    max_side: int = 224
    margin: float = 0.04
    top_margin: float = 0.12
    border: float = 0.04
    min_area: float = 0.02
    max_area: float = 0.95
    seed: int = 0

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.max_side < 32:
            raise VvnError("grabcut: iterations must be >= 1 and max_side >= 32")
        if not (0 <= self.margin < 1 and 0 <= self.top_margin < 1 and 0 < self.border < 0.5):
            raise VvnError("grabcut: margin and top_margin must be in [0, 1), border in (0, 0.5)")


def check_box(box, shape: tuple[int, int], what: str = "box") -> tuple[int, int, int, int]:
    """Integer box (x0, y0, x1, y1) (exclusive ends) of ``box`` = (x, y, w, h) clipped to an image of
    ``shape`` (H, W); VvnError when it is degenerate or lies outside the image."""
    H, W = shape
    try:
        x, y, w, h = (float(v) for v in box)
    except (TypeError, ValueError):
        raise VvnError(f"{what}: expected X,Y,W,H numbers, got {box!r}") from None
    if not (w > 0 and h > 0) or not all(np.isfinite([x, y, w, h])):
        raise VvnError(f"{what} {x:g},{y:g},{w:g},{h:g}: width and height must be > 0")
    x0, y0 = max(0, int(np.floor(x))), max(0, int(np.floor(y)))
    x1, y1 = min(W, int(np.ceil(x + w))), min(H, int(np.ceil(y + h)))
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise VvnError(f"{what} {x:g},{y:g},{w:g},{h:g} lies outside the {W}x{H} image")
    return x0, y0, x1, y1


def _run(image: np.ndarray, init: np.ndarray, st: GrabCutSettings) -> np.ndarray:
    """GrabCut from an init label mask (H, W) of cv2.GC_* values; returns the (H, W) bool result."""
    H, W = init.shape
    img = np.ascontiguousarray(image[..., :3], dtype=np.uint8)
    if img.shape[:2] != (H, W):
        raise VvnError(f"grabcut: image {img.shape[:2]} and seed mask {(H, W)} differ in size")
    f = min(1.0, st.max_side / max(H, W))
    if f < 1.0:
        size = (max(1, int(round(W * f))), max(1, int(round(H * f))))
        small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        lab = cv2.resize(init, size, interpolation=cv2.INTER_NEAREST)
    else:
        small, lab = img, init.copy()
    lab = lab.astype(np.uint8)
    fg_any = np.isin(lab, (cv2.GC_FGD, cv2.GC_PR_FGD)).any()
    bg_any = np.isin(lab, (cv2.GC_BGD, cv2.GC_PR_BGD)).any()
    if not (fg_any and bg_any):
        raise VvnError("grabcut: the seeds leave no foreground or no background to model")
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(int(st.seed))
    try:
        cv2.grabCut(small, lab, None, bgd, fgd, st.iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error as exc:  # e.g. a class without samples
        raise VvnError(f"grabcut failed ({str(exc).strip().splitlines()[-1]})") from None
    out = np.isin(lab, (cv2.GC_FGD, cv2.GC_PR_FGD)).astype(np.uint8)
    if f < 1.0:
        out = cv2.resize(out, (W, H), interpolation=cv2.INTER_NEAREST)
    out = out.astype(bool)
    out[init == cv2.GC_FGD] = True
    out[init == cv2.GC_BGD] = False
    return out


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    m = mask.astype(np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(m)
    cv2.drawContours(filled, contours, -1, 1, thickness=-1)
    return filled.astype(bool)


def _component_with(mask: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
    """The connected components of ``mask`` touching ``keep`` (or, without it, the largest one)."""
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(mask, bool)
    if keep is not None and keep.any():
        ids = np.unique(lab[keep & mask])
        ids = ids[ids > 0]
        if ids.size:
            return np.isin(lab, ids)
    sizes = np.bincount(lab.ravel())[1:]
    return lab == (1 + int(np.argmax(sizes)))


def grabcut_from_seeds(image: np.ndarray, seeds: np.ndarray, settings: GrabCutSettings = GrabCutSettings(),
                       *, what: str = "object") -> np.ndarray:
    """Silhouette (H, W) bool of an object whose parts ``seeds`` (H, W) bool are known foreground.

    The initial labels are described in the module docstring (parts certain, their convex hull
    probable foreground, the enlarged box probable background, outside certain background).
    VvnError naming ``what`` when the seeds are empty.
    """
    seeds = np.asarray(seeds, bool)
    H, W = seeds.shape
    if not seeds.any():
        raise VvnError(f"{what}: no seed pixels for GrabCut")
    st = settings
    ys, xs = np.nonzero(seeds)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    bw, bh = x1 - x0, y1 - y0
    bx0 = max(0, int(np.floor(x0 - st.margin * bw)))
    bx1 = min(W, int(np.ceil(x1 + st.margin * bw)))
    by0 = max(0, int(np.floor(y0 - (st.margin + st.top_margin) * bh)))
    by1 = min(H, int(np.ceil(y1 + st.margin * bh)))
    init = np.full((H, W), cv2.GC_BGD, np.uint8)
    init[by0:by1, bx0:bx1] = cv2.GC_PR_BGD
    contours, _ = cv2.findContours(seeds.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(np.concatenate(contours).reshape(-1, 2))
    hm = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(hm, hull, 1)
    init[hm.astype(bool)] = cv2.GC_PR_FGD
    init[seeds] = cv2.GC_FGD
    if not (init == cv2.GC_PR_BGD).any() and not (init == cv2.GC_BGD).any():
        # the seeds fill the whole image: nothing to decide
        return _fill_holes(seeds)
    if not np.isin(init, (cv2.GC_BGD, cv2.GC_PR_BGD)).any():
        return _fill_holes(seeds | hm.astype(bool))
    out = _run(image, init, st)
    out = _fill_holes(_component_with(out, seeds) | seeds)
    return out


def grabcut_in_box(image: np.ndarray, box, settings: GrabCutSettings = GrabCutSettings(), *,
                   what: str = "box") -> np.ndarray:
    """Foreground (H, W) bool inside ``box`` = (x, y, w, h) pixels: outside the box certain
    background, inside probable foreground (GrabCut's rectangle initialisation). The largest
    connected component is kept, holes filled. VvnError when the box lies outside the image or
    the result covers less than ``min_area`` of the box."""
    H, W = image.shape[:2]
    x0, y0, x1, y1 = check_box(box, (H, W), what)
    init = np.full((H, W), cv2.GC_BGD, np.uint8)
    init[y0:y1, x0:x1] = cv2.GC_PR_FGD
    if (x0, y0, x1, y1) == (0, 0, W, H):
        return grabcut_whole_image(image, settings)
    out = _fill_holes(_component_with(_run(image, init, settings), None))
    if out.sum() < settings.min_area * (x1 - x0) * (y1 - y0):
        raise VvnError(f"{what} {x0},{y0},{x1 - x0},{y1 - y0}: GrabCut found no object in it (empty result)")
    return out


def grabcut_whole_image(image: np.ndarray, settings: GrabCutSettings = GrabCutSettings(), *,
                        what: str = "image") -> np.ndarray:
    """Foreground (H, W) bool of a photo with no box: a border frame of ``border`` of each side is
    certain background, the rest probable foreground. VvnError when the result is empty (less than
    ``min_area`` of the image), nearly everything (more than ``max_area`` inside the border: no
    distinct object) or when it is an image of one flat colour (no object)."""
    H, W = image.shape[:2]
    if H < 8 or W < 8:
        raise VvnError(f"{what}: {W}x{H} is too small to segment")
    img = np.asarray(image)
    if float(img.reshape(-1, img.shape[-1] if img.ndim == 3 else 1).std(0).max()) < 1.0:
        raise VvnError(f"{what}: the image is one flat colour (no object to segment)")
    bx, by = max(1, int(round(settings.border * W))), max(1, int(round(settings.border * H)))
    init = np.full((H, W), cv2.GC_BGD, np.uint8)
    init[by:H - by, bx:W - bx] = cv2.GC_PR_FGD
    out = _fill_holes(_component_with(_run(image, init, settings), None))
    if out.sum() < settings.min_area * H * W:
        raise VvnError(f"{what}: GrabCut found no object (empty result)")
    interior = (H - 2 * by) * (W - 2 * bx)
    if out.sum() > settings.max_area * interior:
        raise VvnError(f"{what}: GrabCut found no distinct object (it kept {100 * out.sum() / interior:.0f}% of the "
                       "image inside the border; give --box or --mask)")
    return out
