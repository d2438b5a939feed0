from __future__ import annotations

import cv2
import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.segment import GrabCutSettings, check_box, grabcut_from_seeds, grabcut_in_box, grabcut_whole_image


def _photo(seed=0):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 70, (160, 200, 3), dtype=np.uint8)
    truth = np.zeros((160, 200), np.uint8)
    cv2.rectangle(truth, (50, 60), (150, 120), 1, -1)
    cv2.ellipse(truth, (100, 60), (30, 20), 0, 180, 360, 1, -1)  # a "roof" above the body
    img[truth.astype(bool)] = (40, 90, 230)
    img[truth.astype(bool)] += rng.integers(0, 20, (int(truth.sum()), 3), dtype=np.uint8)
    return img, truth.astype(bool)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_from_seeds_fills_the_unannotated_parts():
    img, truth = _photo()
    seeds = np.zeros_like(truth)
    seeds[90:120, 50:150] = True  # the lower body and a "window" are annotated; the rest is not
    seeds[46:62, 85:115] = True
    out = grabcut_from_seeds(img, seeds)
    assert out[seeds].all()
    assert _iou(out, truth) > 0.9 and _iou(seeds, truth) < 0.5
    with pytest.raises(VvnError, match="no seed"):
        grabcut_from_seeds(img, np.zeros_like(truth))


def test_in_box_and_whole_image():
    img, truth = _photo(1)
    assert _iou(grabcut_in_box(img, (40, 30, 120, 100)), truth) > 0.9
    assert _iou(grabcut_whole_image(img), truth) > 0.9


def test_deterministic_with_a_seed():
    img, _ = _photo(2)
    a = grabcut_in_box(img, (40, 30, 120, 100), GrabCutSettings(seed=3))
    b = grabcut_in_box(img, (40, 30, 120, 100), GrabCutSettings(seed=3))
    assert np.array_equal(a, b)


def test_bad_input():
    img, _ = _photo()
    with pytest.raises(VvnError, match="outside the 200x160 image"):
        grabcut_in_box(img, (500, 10, 50, 50))
    with pytest.raises(VvnError, match="must be > 0"):
        check_box((10, 10, 0, 5), (160, 200))
    with pytest.raises(VvnError, match="one flat colour"):
        grabcut_whole_image(np.full((100, 100, 3), 128, np.uint8))
    assert check_box((-5, -5, 50, 30), (160, 200)) == (0, 0, 45, 25)


def test_empty_result_is_an_error():
    img, _ = _photo()
    with pytest.raises(VvnError, match="GrabCut found no object"):
        grabcut_in_box(img, (40, 30, 120, 100), GrabCutSettings(min_area=1.0))
