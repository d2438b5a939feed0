from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from PIL import Image
from pycocotools import mask as mask_utils

from vvn.errors import VvnError
from vvn.sources.coco import (
    CAR_PART_RULE,
    CocoSettings,
    _seg_mask,
    assign_wheels,
    make_coco_collection,
    part_keypoints,
)

CARS = "data/car_parts_photos"


# ---------------------------------------------------------------- standard COCO keypoints


def _scene(h=120, w=160, seed=0):
    """A textured background with a bright ellipse (the object) and its polygon."""
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 60, (h, w, 3), dtype=np.uint8)
    cv2.ellipse(img, (80, 60), (40, 25), 0, 0, 360, (230, 200, 40), -1)
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    poly = np.c_[80 + 40 * np.cos(t), 60 + 25 * np.sin(t)]
    return img, poly


@pytest.fixture
def coco_kp(tmp_path):
    imgs = tmp_path / "images"
    imgs.mkdir()
    img, poly = _scene()
    Image.fromarray(img).save(imgs / "a.png")
    Image.fromarray(img).save(imgs / "b.png")
    rle = mask_utils.encode(np.asfortranarray(cv2.fillPoly(np.zeros((120, 160), np.uint8), [poly.astype(np.int32)], 1)))
    rle["counts"] = rle["counts"].decode()
    kps = [50, 60, 2, 110, 60, 2, 80, 40, 1, 0, 0, 0]  # left_x, right_x, top (occluded), bottom (missing)
    d = {
        "images": [{"id": 1, "file_name": "a.png", "width": 160, "height": 120},
                   {"id": 2, "file_name": "sub/b.png", "width": 160, "height": 120}],
        "categories": [{"id": 3, "name": "blob", "keypoints": ["left_x", "right_x", "top", "bottom"], "skeleton": []}],
        "annotations": [
            {"id": 10, "image_id": 1, "category_id": 3, "segmentation": [poly.ravel().tolist()], "bbox": [40, 35, 80, 50],
             "keypoints": kps, "num_keypoints": 3, "iscrowd": 0},
            {"id": 11, "image_id": 2, "category_id": 3, "segmentation": rle, "bbox": [40, 35, 80, 50],
             "keypoints": kps, "num_keypoints": 3, "iscrowd": 0},
            {"id": 12, "image_id": 2, "category_id": 3, "bbox": [40, 35, 80, 50], "keypoints": kps, "iscrowd": 0},
            {"id": 13, "image_id": 2, "category_id": 3, "bbox": [40, 35, 80, 50], "keypoints": kps, "iscrowd": 1},
        ],
    }
    p = tmp_path / "ann.json"
    p.write_text(json.dumps(d))
    return p, imgs


def test_standard_keypoints_polygon_rle_and_bbox(coco_kp):
    ann, imgs = coco_kp
    col = make_coco_collection(ann, imgs, "blob", CocoSettings(min_keypoints=2))
    assert [i.id for i in col.instances] == ["a_10", "b_11", "b_12"]  # the crowd annotation is skipped
    assert col.keypoint_names == ["left_x", "right_x", "top", "bottom"]
    assert col.mirror_pairs == [("left_x", "right_x")]
    poly_mask, rle_mask, gc_mask = (i.mask for i in col.instances)
    # two rasterisations of one outline (pycocotools' polygon, cv2's for the RLE)
    assert abs(int(poly_mask.sum()) - int(rle_mask.sum())) < 0.08 * poly_mask.sum()
    assert np.abs(np.subtract(poly_mask.shape, rle_mask.shape)).max() <= 4
    # GrabCut in the box finds the bright ellipse: about its area (an ellipse of 40 x 25 px radii)
    assert abs(gc_mask.sum() - np.pi * 40 * 25) < 0.1 * np.pi * 40 * 25
    for inst in col.instances:
        # v == 2 kept (cropped coordinates), v == 1 (occluded) and v == 0 missing
        assert np.isnan(inst.keypoints[2:]).all()
        x0 = 40 - int(np.floor(0.05 * 81)) - 1
        assert abs(inst.keypoints[0, 0] - (50 - x0)) <= 1.0
        assert inst.truth is None and inst.source_id == inst.id


def test_standard_too_few_keypoints_dropped(coco_kp):
    ann, imgs = coco_kp
    with pytest.raises(VvnError, match="no blob object kept"):
        make_coco_collection(ann, imgs, "blob", CocoSettings(min_keypoints=3))


def test_errors_name_the_file(tmp_path, coco_kp):
    ann, imgs = coco_kp
    with pytest.raises(VvnError, match="no keypoint category named 'dog'"):
        make_coco_collection(ann, imgs, "dog")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(VvnError, match="bad.json"):
        make_coco_collection(bad, imgs, "blob")
    with pytest.raises(VvnError, match="missing"):
        make_coco_collection(tmp_path / "nope.json", imgs, "blob")
    (imgs / "a.png").unlink()
    with pytest.raises(VvnError, match="a.png"):
        make_coco_collection(ann, imgs, "blob", CocoSettings(min_keypoints=2))


def test_malformed_segmentation():
    with pytest.raises(VvnError, match="segmentation"):
        _seg_mask("polygon", 10, 10, "ann 1")
    assert _seg_mask([[1, 2, 3]], 10, 10, "ann 1") == []  # too short to be a polygon


# ---------------------------------------------------------------- the part rule


def test_assign_wheels_one_per_slot():
    wheels = np.array([[100.0, 300.0], [400.0, 300.0], [250.0, 320.0]])
    anchors = {"left_front_wheel": np.array([380.0, 200.0]), "left_back_wheel": np.array([120.0, 190.0])}
    got = assign_wheels(wheels, anchors)
    assert got == {"left_back_wheel": 0, "left_front_wheel": 1}  # the middle wheel stays unnamed
    assert assign_wheels(np.zeros((0, 2)), anchors) == {}


def _boxes(h, w, **parts):
    out = {}
    for name, rects in parts.items():
        ms = []
        for x0, y0, x1, y1 in rects:
            m = np.zeros((h, w), bool)
            m[y0:y1, x0:x1] = True
            ms.append(m)
        out[name] = ms
    return out


def test_part_keypoints_centres_border_and_virtual_anchor():
    # a coupe seen from its left, facing left: one door, the front light, two wheels
    parts = _boxes(200, 300, front_left_light=[(20, 80, 40, 100)], front_left_door=[(90, 50, 170, 130)],
                   wheel=[(50, 130, 90, 170), (200, 130, 240, 170)], back_left_light=[(285, 70, 300, 90)])
    kp = part_keypoints(parts, CAR_PART_RULE)
    assert np.allclose(kp["left_front_light"], [29.5, 89.5])
    assert "left_back_light" not in kp  # cut by the image border
    assert np.allclose(kp["left_front_wheel"], [69.5, 149.5]) and np.allclose(kp["left_back_wheel"], [219.5, 149.5])
    # a rear view: lights of both sides, three wheel outlines (the middle one a spare): no door, so
    # no virtual anchors: the middle wheel is not named
    parts = _boxes(200, 300, back_left_light=[(40, 60, 70, 80)], back_right_light=[(230, 60, 260, 80)],
                   wheel=[(40, 150, 70, 190), (140, 170, 160, 190), (230, 150, 260, 190)])
    kp = part_keypoints(parts, CAR_PART_RULE)
    assert np.allclose(kp["left_back_wheel"], [54.5, 169.5]) and np.allclose(kp["right_back_wheel"], [244.5, 169.5])
    assert not {"left_front_wheel", "right_front_wheel"} & set(kp)
    # overlapping wheel pieces are one wheel
    parts = _boxes(200, 300, front_left_light=[(20, 80, 40, 100)], wheel=[(50, 130, 70, 170), (65, 130, 90, 170)])
    assert np.allclose(part_keypoints(parts, CAR_PART_RULE)["left_front_wheel"], [69.5, 149.5])


# Wheels labelled by hand from looking at the photos: the names of the annotated wheels sorted by
# their centre's image x (None: a wheel outline that is not a wheel of the car, the spare of train106).
HAND = {
    "train1": ["left_front_wheel", "left_back_wheel"],  # coupe from the left, facing left
    "train10": ["left_front_wheel", "left_back_wheel"],  # pickup from the left
    "train106": ["left_back_wheel", None, "right_back_wheel"],  # rear view
    "train108": ["right_front_wheel", "left_front_wheel"],  # front view
    "train154": ["right_back_wheel", "right_front_wheel"],  # front-right three-quarter
    "train170": ["left_front_wheel", "left_back_wheel"],  # front-left three-quarter
    "train194": ["right_back_wheel", "right_front_wheel"],  # rear-right three-quarter
    # rear-right three-quarter; the far front-left wheel, seen under the body, has no left anchor but
    # the back light (no left door): the rule leaves it unnamed, a miss rather than a wrong name
    "train204": ["left_back_wheel", "right_back_wheel", None, "right_front_wheel"],
    "train256": ["left_front_wheel", "left_back_wheel"],  # rear-left three-quarter
    "train332": ["left_front_wheel", "left_back_wheel"],  # rear-left three-quarter
}


@pytest.fixture(scope="module")
def car_parts(shared):
    d = json.loads((shared / CARS / "annotations.json").read_text())
    cats = {c["id"]: c["name"] for c in d["categories"]}
    ids = {i["file_name"][:-4]: i["id"] for i in d["images"]}
    out = {}
    for stem in HAND:
        parts: dict = {}
        for a in d["annotations"]:
            if a["image_id"] == ids[stem]:
                parts.setdefault(cats[a["category_id"]], []).extend(_seg_mask(a["segmentation"], 512, 512, stem))
        out[stem] = parts
    return out


@pytest.mark.parametrize("stem", sorted(HAND))
def test_wheel_rule_on_hand_labelled_photos(car_parts, stem):
    parts = car_parts[stem]
    kp = part_keypoints(parts, CAR_PART_RULE)
    from vvn.sources.coco import _centroid, _wheel_masks

    centres = sorted(_centroid(m)[0] for m in _wheel_masks(parts["wheel"]))
    got = []
    for x in centres:
        names = [n for n, v in kp.items() if n.endswith("wheel") and abs(v[0] - x) < 1e-6]
        got.append(names[0] if names else None)
    assert got == HAND[stem]


def test_lights_left_right_on_a_front_view(car_parts):
    kp = part_keypoints(car_parts["train108"], CAR_PART_RULE)
    # a car facing the camera shows its right headlight on the image's left
    assert kp["right_front_light"][0] < kp["left_front_light"][0]


def test_real_car_photos_make_a_collection(shared):
    col = make_coco_collection(shared / CARS / "annotations.json", shared / CARS / "JPEGImages", "car", limit=4)
    assert col.class_name == "car" and len(col) + len(col.meta["dropped"]) == 4
    assert ("left_front_wheel", "right_front_wheel") in col.mirror_pairs
    assert ("left_mirror", "right_mirror") in col.mirror_pairs
    for inst in col.instances:
        assert inst.mask.any() and inst.visible().sum() >= 3
        # the silhouette covers the annotated wheels and lights (keypoints inside the mask)
        kp = inst.keypoints[inst.visible()].round().astype(int)
        assert inst.mask[kp[:, 1], kp[:, 0]].mean() >= 0.8
        # and is more than the parts: GrabCut adds the unannotated roof and pillars, but not the scene
        assert 0.15 < inst.mask.mean() < 0.95
    again = make_coco_collection(shared / CARS / "annotations.json", shared / CARS / "JPEGImages", "car", limit=4)
    assert all(np.array_equal(a.mask, b.mask) for a, b in zip(col.instances, again.instances))  # seeded
