"""Real photos with COCO-style annotations: standard COCO keypoints, or named part outlines.

:func:`make_coco_collection` reads one COCO JSON file (via ``pycocotools``) in either of two forms,
chosen by its categories:

* **Standard COCO keypoints**: a category named ``class_name`` with a ``keypoints`` list of names
  (and optionally a ``skeleton``). Every non-crowd annotation of that category is one instance; its
  ``keypoints`` triplets ``x, y, v`` give the named keypoints, kept when ``v == 2`` (labelled and
  visible; ``v == 1``, labelled but occluded, and ``v == 0`` count as missing, as in the rest of
  vvn). The mask is the ``segmentation`` (polygons or RLE, decoded by ``pycocotools.mask``); an
  annotation without one gets a GrabCut mask inside its ``bbox`` (:func:`vvn.segment.grabcut_in_box`).
* **Part outlines** (like ``shared/data/car_parts_photos``, exported by COCO-Annotator): the
  categories are named parts of one object per image (``front_left_light``, ``wheel``, ...), one
  annotation per part, possibly with several polygons. A :class:`PartRule` for the class turns the
  parts into named keypoints (:data:`PART_RULES` holds the car rule, described there), and the
  silhouette is the union of the parts filled by GrabCut seeded with the parts and their box
  (:func:`vvn.segment.grabcut_from_seeds`: the parts do not cover roofs and pillars).

Left/right follow the object's own sides (a car facing the camera shows its right headlight on the
image's left), as in PASCAL3D+; mirror pairs come from the left/right words of the keypoint names
(:func:`vvn.sources.render.mirror_pairs`); the collection's meta says so (``keypoint_sides`` =
``"object"``), which :mod:`vvn.cameras` uses to avoid twisted class shapes.

**Objects cut by the image border.** A keypoint whose part (or, for standard COCO, whose position)
touches the image border (within ``border_px`` pixels) is dropped: the visible centre of a cut part
is not the part's centre. An object is dropped when more than ``max_cut`` of its silhouette's
bounding-box perimeter lies on the image border (heavily cut objects mislead cameras and features),
or when fewer than ``min_keypoints`` keypoints remain. Everything else is kept; the collection's
``meta`` lists the dropped objects with the reason.

Each instance is cropped to its silhouette's box enlarged by ``margin`` (clipped to the image).
Ids are the image file stem (part outlines: one object per image) or ``<stem>_<annotation id>``
(standard COCO); every instance is its own source, so splits by source are splits by object (and,
for the part outlines, by image). Real photos carry no truth.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..collection import Collection, Instance, read_image
from ..errors import VvnError
from ..segment import GrabCutSettings, grabcut_from_seeds, grabcut_in_box
from .render import mirror_pairs

__all__ = [
    "PartRule",
    "CAR_PART_RULE",
    "PART_RULES",
    "CocoSettings",
    "part_keypoints",
    "assign_wheels",
    "make_coco_collection",
    "split_image_ids",
]


@dataclass(frozen=True)
class PartRule:
    """How the named parts of one object become named keypoints.

    Attributes
    ----------
    centres : {keypoint name: part name}: the keypoint is the centroid (area-weighted, over all its
        polygons) of the part.
    wheel_part : the part whose polygons are each one unlabelled wheel (or None).
    wheel_slots : {wheel keypoint name: anchor part names}: each visible wheel is given the name of
        a slot by the assignment of :func:`assign_wheels`, the slot's anchor being the mean centroid
        of its anchor parts that are visible.
    vertical_weight : weight of the vertical offset in the wheel-to-anchor distance (wheels lie
        below their anchors; the horizontal order decides).
    end_pairs : (slot, slot) pairs at the two ends of one side (front and back wheel of the left
        side, ...): when only one of them has a visible anchor, the other gets a *virtual* anchor,
        the reflection of the known one across the centre (x) of the parts' box, provided one of
        the pair's ``side_parts`` is visible (the side is seen from the side).
    side_parts : for each of ``end_pairs``, the parts that show that side is seen (its doors).
    virtual_penalty : extra distance of a virtual anchor, share of the parts' box width.
    """

    centres: dict[str, str]
    wheel_part: str | None = None
    wheel_slots: dict[str, tuple[str, ...]] = field(default_factory=dict)
    vertical_weight: float = 0.35
    end_pairs: tuple[tuple[str, str], ...] = ()
    side_parts: tuple[tuple[str, ...], ...] = ()
    virtual_penalty: float = 0.15

    @property
    def keypoint_names(self) -> list[str]:
        return sorted(set(self.centres) | set(self.wheel_slots))

    @property
    def parts(self) -> set[str]:
        ps = set(self.centres.values()) | {p for a in self.wheel_slots.values() for p in a}
        return ps | ({self.wheel_part} if self.wheel_part else set())


#: The car rule (Car Parts dataset names). Keypoints, named like the PASCAL3D+ car keypoints where
#: they coincide (``left_front_light``, ``right_front_light``, ``*_wheel``):
#:
#: - the centres of the four lights, the two mirrors, the four doors and the front and back glass;
#: - the four wheel centres: each wheel polygon's centroid (polygons whose boxes overlap are one
#:   wheel) gets the slot (front/back x left/right) whose anchor is nearest, with at most one wheel
#:   per slot (Hungarian assignment; distance |dx| + 0.35 |dy| in quadrature). Anchors: front-left =
#:   the mean centre of the visible front-left light, front-left door and left mirror; back-left =
#:   the back-left light and door; and likewise on the right. A wheel is a front one because it lies
#:   nearer the front parts of its side than the back ones, and a left one because it lies nearer
#:   the left parts. When a side's door is visible and one end of that side has no visible anchor
#:   part but the other has (a coupe's single door), the missing end's anchor is the other's reflected across the parts' box centre, 0.15 box widths
#:   farther (real anchors win). Slots of a side without any visible part take no wheel; wheels
#:   left over stay unnamed (missing).
CAR_PART_RULE = PartRule(
    centres={
        "left_front_light": "front_left_light",
        "right_front_light": "front_right_light",
        "left_back_light": "back_left_light",
        "right_back_light": "back_right_light",
        "left_mirror": "left_mirror",
        "right_mirror": "right_mirror",
        "left_front_door": "front_left_door",
        "right_front_door": "front_right_door",
        "left_back_door": "back_left_door",
        "right_back_door": "back_right_door",
        "front_glass": "front_glass",
        "back_glass": "back_glass",
    },
    wheel_part="wheel",
    wheel_slots={
        "left_front_wheel": ("front_left_light", "front_left_door", "left_mirror"),
        "right_front_wheel": ("front_right_light", "front_right_door", "right_mirror"),
        "left_back_wheel": ("back_left_light", "back_left_door"),
        "right_back_wheel": ("back_right_light", "back_right_door"),
    },
    end_pairs=(("left_front_wheel", "left_back_wheel"), ("right_front_wheel", "right_back_wheel")),
    side_parts=(("front_left_door", "back_left_door"), ("front_right_door", "back_right_door")),
)

#: Part rules by class name.
PART_RULES: dict[str, PartRule] = {"car": CAR_PART_RULE}


@dataclass(frozen=True)
class CocoSettings:
    """Settings of :func:`make_coco_collection`.

    Attributes
    ----------
    margin : crop margin, share of the silhouette box on each side.
    border_px : a part or keypoint within this many pixels of the image border is "cut".
    max_cut : objects with more than this share of their box perimeter on the image border are dropped.
    min_keypoints : objects with fewer keypoints are dropped (cameras need 3).
    grabcut : settings of the GrabCut fill (its seed included).
    """

    margin: float = 0.05
    border_px: float = 2.0
    max_cut: float = 0.25
    min_keypoints: int = 3
    grabcut: GrabCutSettings = GrabCutSettings()

    def __post_init__(self) -> None:
        if not (0 <= self.margin < 1) or self.border_px < 0 or not (0 <= self.max_cut <= 1) or self.min_keypoints < 0:
            raise VvnError("coco: margin in [0, 1), border_px >= 0, max_cut in [0, 1], min_keypoints >= 0")


# ----------------------------------------------------------------------------------------------
# parts -> keypoints


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()]) if xs.size else np.full(2, np.nan)


def _touches_border(mask: np.ndarray, border_px: float) -> bool:
    b = int(np.floor(border_px)) + 1
    return bool(mask[:b].any() or mask[-b:].any() or mask[:, :b].any() or mask[:, -b:].any())


def assign_wheels(wheels: np.ndarray, anchors: dict[str, np.ndarray], vertical_weight: float = 0.35,
                  penalty: dict[str, float] | None = None) -> dict[str, int]:
    """Name wheels by slot: the assignment of wheels to slots of least total distance.

    Parameters
    ----------
    wheels : (K, 2) wheel centres (x, y) in pixels.
    anchors : {slot name: (2,) anchor position}, only slots with a visible anchor.
    vertical_weight : weight of |dy| against |dx| in the distance.
    penalty : {slot name: cost added to every wheel's distance to that slot}.

    Returns
    -------
    {slot name: wheel index}; with more wheels than slots the farthest wheels stay unnamed.

    >>> assign_wheels(np.array([[100., 300.], [400., 300.]]),
    ...               {"left_front_wheel": np.array([380., 200.]), "left_back_wheel": np.array([120., 190.])})
    {'left_back_wheel': 0, 'left_front_wheel': 1}
    """
    from scipy.optimize import linear_sum_assignment

    wheels = np.asarray(wheels, float).reshape(-1, 2)
    names = sorted(anchors)
    if not len(wheels) or not names:
        return {}
    A = np.array([anchors[n] for n in names])
    d = wheels[:, None, :] - A[None]
    cost = np.hypot(d[..., 0], vertical_weight * d[..., 1])
    cost = cost + np.array([(penalty or {}).get(n, 0.0) for n in names])[None]
    rows, cols = linear_sum_assignment(cost)
    return dict(sorted((names[c], int(r)) for r, c in zip(rows, cols)))


def _wheel_masks(polys: list[np.ndarray]) -> list[np.ndarray]:
    """Group polygon masks whose boxes overlap (one wheel drawn in pieces) into one mask each."""
    boxes = []
    for m in polys:
        ys, xs = np.nonzero(m)
        boxes.append((xs.min(), ys.min(), xs.max(), ys.max()))
    n = len(polys)
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            a, b = boxes[i], boxes[j]
            if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                parent[find(i)] = find(j)
    groups: dict[int, np.ndarray] = {}
    for i in range(n):
        r = find(i)
        groups[r] = groups[r] | polys[i] if r in groups else polys[i].copy()
    return [groups[r] for r in sorted(groups)]


def part_keypoints(parts: dict[str, list[np.ndarray]], rule: PartRule, border_px: float = 2.0) -> dict[str, np.ndarray]:
    """Named keypoints (x, y) of one object from its part masks.

    Parameters
    ----------
    parts : {part name: list of (H, W) bool masks, one per polygon}.
    rule : the class's :class:`PartRule`.
    border_px : parts touching the image border within this many pixels give no keypoint (their
        visible centre is not their centre); they still anchor the wheels.

    Returns
    -------
    {keypoint name: (2,) float64}, only the keypoints found.
    """
    union = {p: np.logical_or.reduce(ms) for p, ms in parts.items() if ms}
    out: dict[str, np.ndarray] = {}
    for kp, p in rule.centres.items():
        if p in union and not _touches_border(union[p], border_px):
            out[kp] = _centroid(union[p])
    if rule.wheel_part and parts.get(rule.wheel_part):
        wm = _wheel_masks(parts[rule.wheel_part])
        centres = np.array([_centroid(m) for m in wm])
        anchors = {}
        for slot, aparts in rule.wheel_slots.items():
            pts = [_centroid(union[p]) for p in aparts if p in union]
            if pts:
                anchors[slot] = np.mean(pts, axis=0)
        # a side seen with only one end anchored (a coupe's single door, a cut light): the other end's
        # anchor is the reflection of the known one across the parts' box centre (x only), placed
        # farther by a penalty so that real anchors win ties
        allp = np.logical_or.reduce(list(union.values()))
        xs = np.flatnonzero(allp.any(0))
        cx, bw = 0.5 * (xs[0] + xs[-1]), float(xs[-1] - xs[0] + 1)
        virtual = {}
        for (a, b), seen in zip(rule.end_pairs, rule.side_parts):
            if not any(p in union for p in seen):
                continue  # that side is not seen from the side (e.g. a light in a rear view)
            for have, miss in ((a, b), (b, a)):
                if have in anchors and miss not in anchors:
                    virtual[miss] = np.array([2 * cx - anchors[have][0], anchors[have][1]])
        named = assign_wheels(centres, {**anchors, **virtual}, rule.vertical_weight,
                              penalty={n: rule.virtual_penalty * bw for n in virtual})
        for slot, w in named.items():
            if not _touches_border(wm[w], border_px):
                out[slot] = centres[w]
    return out


# ----------------------------------------------------------------------------------------------
# reading


def _load_json(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            d = json.loads(f.read())
    except FileNotFoundError:
        raise VvnError(f"{path}: missing") from None
    except (OSError, ValueError) as exc:
        raise VvnError(f"{path}: not a readable JSON file ({type(exc).__name__}: {exc})") from None
    if not isinstance(d, dict) or not all(isinstance(d.get(k), list) for k in ("images", "categories", "annotations")):
        raise VvnError(f"{path}: not a COCO annotation file (needs lists 'images', 'categories', 'annotations')")
    return d


def _seg_mask(seg: Any, h: int, w: int, where: str) -> list[np.ndarray]:
    """Masks (one per polygon, or one for RLE) of a COCO segmentation."""
    import warnings

    from pycocotools import mask as mask_utils

    with warnings.catch_warnings():  # pycocotools 2.0 on numpy 2 warns about __array__(copy=)
        warnings.simplefilter("ignore", DeprecationWarning)
        return _seg_mask_inner(mask_utils, seg, h, w, where)


def _seg_mask_inner(mask_utils, seg: Any, h: int, w: int, where: str) -> list[np.ndarray]:
    try:
        if isinstance(seg, list):
            polys = [p for p in seg if isinstance(p, list) and len(p) >= 6]
            if not polys:
                return []
            rles = mask_utils.frPyObjects(polys, h, w)
            ms = [mask_utils.decode(r).astype(bool) for r in rles]
            return [m for m in ms if m.any()]
        if isinstance(seg, dict):
            rle = mask_utils.frPyObjects(seg, h, w) if isinstance(seg.get("counts"), list) else seg
            m = mask_utils.decode(rle).astype(bool)
            return [m] if m.any() else []
    except Exception as exc:  # pycocotools raises TypeError/ValueError/... on malformed input
        raise VvnError(f"{where}: malformed segmentation ({type(exc).__name__}: {exc})") from None
    raise VvnError(f"{where}: segmentation must be polygons or RLE, got {type(seg).__name__}")


def _cut_share(mask: np.ndarray, border_px: float) -> float:
    """Share of the mask's bounding-box perimeter lying on the image border."""
    H, W = mask.shape
    ys, xs = np.nonzero(mask)
    x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
    w, h = x1 - x0 + 1, y1 - y0 + 1
    cut = (w if y0 <= border_px else 0) + (w if y1 >= H - 1 - border_px else 0)
    cut += (h if x0 <= border_px else 0) + (h if x1 >= W - 1 - border_px else 0)
    return cut / (2.0 * (w + h))


def _crop(image: np.ndarray, mask: np.ndarray, kps: np.ndarray, margin: float):
    H, W = mask.shape
    ys, xs = np.nonzero(mask)
    w, h = xs.max() - xs.min() + 1, ys.max() - ys.min() + 1
    x0 = int(max(0, np.floor(xs.min() - margin * w)))
    y0 = int(max(0, np.floor(ys.min() - margin * h)))
    x1 = int(min(W, np.ceil(xs.max() + 1 + margin * w)))
    y1 = int(min(H, np.ceil(ys.max() + 1 + margin * h)))
    k = kps.copy()
    k[:, 0] -= x0
    k[:, 1] -= y0
    return np.ascontiguousarray(image[y0:y1, x0:x1]), np.ascontiguousarray(mask[y0:y1, x0:x1]), k


def make_coco_collection(
    annotations: str | os.PathLike,
    images: str | os.PathLike,
    class_name: str,
    settings: CocoSettings = CocoSettings(),
    *,
    rule: PartRule | None = None,
    limit: int | None = None,
    split: str | None = None,
    test_fraction: float = 0.2,
    seed: int = 0,
    progress: bool = False,
) -> Collection:
    """Collection of the objects of ``class_name`` in a COCO JSON file (module docstring).

    Parameters
    ----------
    annotations : the COCO JSON file.
    images : folder of the images (``file_name`` is looked up relative to it, then its base name).
    class_name : e.g. "car": a keypoint category of that name (standard COCO), or the class of a
        part-outline file (its :class:`PartRule` from :data:`PART_RULES` or ``rule``).
    settings : :class:`CocoSettings`.
    rule : part rule overriding :data:`PART_RULES`.
    limit : read only the first ``limit`` images with annotations (by image id; after ``split``).
    split : "train" or "test": only that side of a split by image (:func:`split_image_ids` with
        ``test_fraction`` and ``seed``), for separate training and test collections.

    Raises
    ------
    VvnError naming the file when it is missing or malformed, an image is missing, the class is
    neither a keypoint category nor a class with a part rule, or no object is kept.
    """
    apath = Path(annotations)
    idir = Path(images)
    if not idir.is_dir():
        raise VvnError(f"{idir}: not a folder of images")
    d = _load_json(apath)
    try:
        cats = {int(c["id"]): c for c in d["categories"]}
        imgs = {int(i["id"]): i for i in d["images"]}
    except (KeyError, TypeError, ValueError) as exc:
        raise VvnError(f"{apath}: bad category or image entry ({exc!r})") from None
    kcat = [c for c in cats.values() if c.get("name") == class_name and c.get("keypoints")]
    by_image: dict[int, list[dict]] = {}
    for a in d["annotations"]:
        try:
            by_image.setdefault(int(a["image_id"]), []).append(a)
        except (KeyError, TypeError, ValueError):
            raise VvnError(f"{apath}: annotation without an image_id ({str(a)[:80]})") from None
    ids = sorted(i for i in by_image if i in imgs)
    if split is not None:
        ids = split_image_ids(ids, split, test_fraction, seed)
    if limit is not None:
        ids = ids[:limit]
    if kcat:
        col = _standard(apath, idir, class_name, kcat[0], imgs, by_image, ids, settings, progress)
    else:
        rule = rule or PART_RULES.get(class_name)
        names = {c.get("name") for c in cats.values()}
        if rule is None or not (rule.parts & names):
            raise VvnError(f"{apath}: no keypoint category named {class_name!r} and no part rule for "
                           f"{class_name!r} matching its categories (part rules: {', '.join(sorted(PART_RULES))})")
        col = _parts(apath, idir, class_name, rule, cats, imgs, by_image, ids, settings, progress)
    if not col.instances:
        raise VvnError(f"{apath}: no {class_name} object kept (see the border and keypoint rules)")
    col.meta["limit"] = limit
    if split is not None:
        col.meta["split"] = {"side": split, "test_fraction": test_fraction, "seed": seed, "by": "image"}
    return col


def split_image_ids(ids: Sequence[int], side: str, test_fraction: float = 0.2, seed: int = 0) -> list[int]:
    """One side of a seeded random split of image ids: a permutation of the sorted ids (numpy
    ``default_rng(seed)``); the first ``round(test_fraction * n)`` (at least 1) are the test side.
    Returns that side's ids, sorted."""
    if side not in ("train", "test"):
        raise VvnError(f"split side must be 'train' or 'test', got {side!r}")
    if not 0 < test_fraction < 1:
        raise VvnError(f"test fraction must be in (0, 1), got {test_fraction}")
    ids = sorted(int(i) for i in ids)
    perm = np.random.default_rng(seed).permutation(len(ids))
    n_test = min(max(1, int(round(test_fraction * len(ids)))), max(len(ids) - 1, 1))
    chosen = perm[:n_test] if side == "test" else perm[n_test:]
    return sorted(ids[i] for i in chosen)


def _image_path(idir: Path, entry: dict) -> Path:
    fn = str(entry.get("file_name", ""))
    p = idir / fn
    return p if p.exists() else idir / Path(fn).name


def _read(idir: Path, entry: dict, apath: Path) -> np.ndarray:
    p = _image_path(idir, entry)
    img = read_image(p, "RGB")
    h, w = int(entry.get("height", img.shape[0])), int(entry.get("width", img.shape[1]))
    if img.shape[:2] != (h, w):
        raise VvnError(f"{p}: image is {img.shape[1]}x{img.shape[0]}, {apath} says {w}x{h}")
    return img


def _finish(class_name, names, instances, dropped, apath, idir, settings, fmt) -> Collection:
    return Collection(
        class_name=class_name,
        keypoint_names=list(names),
        mirror_pairs=mirror_pairs(names),
        instances=instances,
        meta={"source": "coco", "format": fmt, "keypoint_sides": "object", "annotations": str(apath), "images": str(idir),
              "margin": settings.margin, "max_cut": settings.max_cut, "min_keypoints": settings.min_keypoints,
              "grabcut_seed": settings.grabcut.seed, "dropped": dropped},
    )


def _keep(iid, mask, kp, settings, dropped) -> bool:
    if not mask.any():
        dropped[iid] = "empty mask"
        return False
    cut = _cut_share(mask, settings.border_px)
    if cut > settings.max_cut:
        dropped[iid] = f"cut by the image border ({cut:.2f} of its box perimeter)"
        return False
    nk = int(np.isfinite(kp).all(1).sum())
    if nk < settings.min_keypoints:
        dropped[iid] = f"{nk} keypoint(s) < {settings.min_keypoints}"
        return False
    return True


def _parts(apath, idir, class_name, rule, cats, imgs, by_image, ids, settings, progress) -> Collection:
    from tqdm import tqdm

    names = rule.keypoint_names
    index = {n: k for k, n in enumerate(names)}
    instances, dropped = [], {}
    for im_id in tqdm(ids, desc=f"coco {class_name}", disable=not progress, leave=False):
        entry = imgs[im_id]
        image = _read(idir, entry, apath)
        H, W = image.shape[:2]
        stem = Path(str(entry.get("file_name", im_id))).stem
        parts: dict[str, list[np.ndarray]] = {}
        for a in by_image[im_id]:
            pname = cats.get(int(a.get("category_id", -1)), {}).get("name")
            if pname not in rule.parts:
                continue
            parts.setdefault(pname, []).extend(_seg_mask(a.get("segmentation"), H, W, f"{apath}: annotation {a.get('id')}"))
        parts = {p: ms for p, ms in parts.items() if ms}
        if not parts:
            dropped[stem] = "no annotated part of the rule"
            continue
        kd = part_keypoints(parts, rule, settings.border_px)
        kp = np.full((len(names), 2), np.nan)
        for n, xy in kd.items():
            kp[index[n]] = xy
        seeds = np.logical_or.reduce([m for ms in parts.values() for m in ms])
        mask = grabcut_from_seeds(image, seeds, settings.grabcut, what=f"{apath}: image {stem}")
        if not _keep(stem, mask, kp, settings, dropped):
            continue
        img_c, mask_c, kp_c = _crop(image, mask, kp, settings.margin)
        instances.append(Instance(id=stem, image=img_c, mask=mask_c, keypoints=kp_c, source_id=stem))
    return _finish(class_name, names, instances, dropped, apath, idir, settings, "parts")


def _standard(apath, idir, class_name, cat, imgs, by_image, ids, settings, progress) -> Collection:
    from tqdm import tqdm

    names = [str(n) for n in cat["keypoints"]]
    if len(set(names)) != len(names):
        raise VvnError(f"{apath}: category {class_name!r} repeats a keypoint name")
    Z = len(names)
    cid = int(cat["id"])
    instances, dropped = [], {}
    for im_id in tqdm(ids, desc=f"coco {class_name}", disable=not progress, leave=False):
        anns = [a for a in by_image[im_id] if int(a.get("category_id", -1)) == cid and not a.get("iscrowd")]
        if not anns:
            continue
        entry = imgs[im_id]
        image = _read(idir, entry, apath)
        H, W = image.shape[:2]
        stem = Path(str(entry.get("file_name", im_id))).stem
        for a in anns:
            iid = f"{stem}_{a.get('id')}"
            where = f"{apath}: annotation {a.get('id')}"
            raw = a.get("keypoints") or []
            if len(raw) != 3 * Z:
                raise VvnError(f"{where}: {len(raw)} keypoint numbers, expected 3 x {Z}")
            trip = np.asarray(raw, float).reshape(Z, 3)
            kp = np.where((trip[:, 2] == 2)[:, None], trip[:, :2], np.nan)
            b = settings.border_px
            cut = (kp[:, 0] <= b) | (kp[:, 1] <= b) | (kp[:, 0] >= W - 1 - b) | (kp[:, 1] >= H - 1 - b)
            kp[cut] = np.nan
            ms = _seg_mask(a.get("segmentation"), H, W, where) if a.get("segmentation") else []
            if ms:
                mask = np.logical_or.reduce(ms)
            elif a.get("bbox"):
                mask = grabcut_in_box(image, a["bbox"], settings.grabcut, what=f"{where}: bbox")
            else:
                raise VvnError(f"{where}: neither segmentation nor bbox")
            if not _keep(iid, mask, kp, settings, dropped):
                continue
            img_c, mask_c, kp_c = _crop(image, mask, kp, settings.margin)
            instances.append(Instance(id=iid, image=img_c, mask=mask_c, keypoints=kp_c, source_id=iid))
    return _finish(class_name, names, instances, dropped, apath, idir, settings, "keypoints")
