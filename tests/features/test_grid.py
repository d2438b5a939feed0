"""Preprocessing (paper sec. 4.1 footnote), the grid, GridFeatures' coordinate maps, and settings checks."""

from __future__ import annotations

import doctest

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import vvn
from vvn.errors import VvnError
from vvn.features import GridFeatures, extract_features, grid_points, grid_size, make_config, preprocess
from vvn.features import extract as extract_mod
from vvn.features import grid as grid_mod


def test_doctests():
    for mod in (grid_mod, extract_mod):
        res = doctest.testmod(mod)
        assert res.attempted > 0 and res.failed == 0, mod.__name__


def test_preprocess_ranges_and_size():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (230, 410, 3), dtype=np.uint8)
    img[60:70, 100:110] = 0  # pure black and pure white inside the object
    img[80:90, 100:110] = 255
    mask = np.zeros((230, 410), bool)
    mask[40:200, 50:370] = True
    mask[100:120, 150:200] = False  # a hole
    pre = preprocess(img, mask)
    assert pre.image.dtype == np.uint8 and pre.image.shape == pre.mask.shape
    assert pre.size == (150, round(320 * 150 / 160))
    fg, bg = pre.image[pre.mask], pre.image[~pre.mask]
    assert fg.min() == 30 and fg.max() == 255  # compressed to [30, 255], both ends reached
    assert bg.size > 0 and np.all(bg == 0)  # the hole is background
    assert pre.scale == pytest.approx(150 / 160)


def test_preprocess_is_grey_compression_of_luma():
    img = np.zeros((100, 100, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 200, 100, 50
    mask = np.zeros((100, 100), bool)
    mask[:, :] = True
    pre = preprocess(img, mask, height=150)
    luma = 0.299 * 200 + 0.587 * 100 + 0.114 * 50
    assert np.all(np.abs(pre.image.astype(float) - (30 + luma * 225 / 255)) <= 1.0)
    dark = preprocess(np.zeros((50, 50, 3), np.uint8), np.ones((50, 50), bool))
    assert np.all(dark.image == 30)  # a black object stays visible against the 0 background


@pytest.mark.parametrize("factor", [0.37, 1.0, 2.6])
def test_resize_map_is_exact(factor):
    """A small bright blob at a sub-pixel spot lands where resized = (original - offset) * scale says."""
    H, W = int(160 * factor), int(240 * factor)
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    cx, cy = 0.61 * W + 0.3, 0.43 * H - 0.2
    sig = 6.0 * factor
    blob = 255 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sig**2))
    img = np.repeat(np.rint(blob).astype(np.uint8)[..., None], 3, axis=2)
    mask = np.zeros((H, W), bool)
    mask[int(0.1 * H): int(0.9 * H), int(0.05 * W): int(0.95 * W)] = True
    pre = preprocess(img, mask)
    f = GridFeatures(np.zeros((0, 2)), np.zeros((0, 1)), pre.scale, pre.offset, pre.size, "sift", 8)
    v = pre.image.astype(np.float64) - 30.0
    v[~pre.mask] = 0
    v[v < 20] = 0
    Y, X = np.mgrid[: v.shape[0], : v.shape[1]]
    centroid = np.array([(X * v).sum(), (Y * v).sum()]) / v.sum()
    np.testing.assert_allclose(centroid, f.to_resized(np.array([[cx, cy]]))[0], atol=0.15)
    # the mask's box edges map to the frame's edges
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    corners = np.array([[cols[0] - 0.5, rows[0] - 0.5], [cols[-1] + 0.5, rows[-1] + 0.5]])
    np.testing.assert_allclose(f.to_resized(corners)[0], [-0.5, -0.5], atol=1e-9)
    np.testing.assert_allclose(f.to_resized(corners)[1, 1], 149.5, atol=1e-9)
    assert abs(f.to_resized(corners)[1, 0] - (pre.size[1] - 0.5)) <= 0.5 + 1e-9  # W' = round(box_w * scale)


def test_grid_inside_mask_and_regular():
    mask = np.zeros((150, 200), bool)
    cv2.circle(mask.view(np.uint8), (90, 70), 60, 1, -1)
    for stride in (2, 8):
        pts = grid_points(mask, stride)
        assert pts.dtype == np.float64 and pts.shape[1] == 2 and len(pts) > 0
        xi, yi = pts[:, 0].astype(int), pts[:, 1].astype(int)
        assert np.all(mask[yi, xi])
        assert np.all((pts - stride // 2) % stride == 0)
        assert np.all(np.diff(yi * 10_000 + xi) > 0)  # row-major
        # every lattice point inside the mask is kept
        lattice = mask[stride // 2:: stride, stride // 2:: stride]
        assert len(pts) == lattice.sum()


@settings(max_examples=25, deadline=None)
@given(
    h=st.integers(20, 300), w=st.integers(20, 300), seed=st.integers(0, 10_000), stride=st.sampled_from([2, 4, 8, 16])
)
def test_grid_inside_resized_mask_random_shapes(h, w, seed, stride):
    rng = np.random.default_rng(seed)
    mask = np.zeros((h, w), np.uint8)
    for _ in range(3):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(3, max(4, w // 2))), int(rng.integers(3, max(4, h // 2))))
        cv2.ellipse(mask, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    mask = mask.astype(bool)
    img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    try:
        pre = preprocess(img, mask)
    except VvnError:  # a sliver too thin to resize: a user error, fine
        return
    pos = grid_points(pre.mask, stride)
    assert grid_size(mask, stride) == len(pos)  # the same count from the mask alone
    assert pre.size[0] == 150
    xi, yi = pos[:, 0].astype(int), pos[:, 1].astype(int)
    assert np.all(pre.mask[yi, xi])
    assert np.all(pre.image[yi, xi] >= 30)
    if seed % 5 == 0:  # the backends keep exactly these points
        f = extract_features(img, mask, "sift", stride=stride)
        np.testing.assert_array_equal(f.positions, pos)


def test_grid_features_maps_and_nan():
    f = GridFeatures(np.zeros((0, 2)), np.zeros((0, 4)), 0.5, np.array([10.0, 20.0]), (150, 90), "sift", 8)
    xy = np.array([[10.0, 20.0], [np.nan, 3.0], [30.0, 60.0]])
    r = f.to_resized(xy)
    np.testing.assert_allclose(r[[0, 2]], [[0, 0], [10, 20]])
    assert np.isnan(r[1]).all()
    np.testing.assert_allclose(f.to_original(r[[0, 2]]), xy[[0, 2]])
    with pytest.raises(ValueError):
        GridFeatures(np.zeros((3, 2)), np.zeros((2, 4)), 1.0, np.zeros(2), (150, 90), "sift", 8)


def test_bad_inputs_raise_vvn_error():
    img = np.zeros((40, 40, 3), np.uint8)
    mask = np.zeros((40, 40), bool)
    mask[5:30, 5:30] = True
    with pytest.raises(VvnError, match="empty"):
        preprocess(img, np.zeros((40, 40), bool))
    with pytest.raises(VvnError, match="non-empty"):
        grid_size(np.zeros((40, 40), bool), 6)
    with pytest.raises(VvnError, match="mask shape"):
        preprocess(img, mask[:30])
    with pytest.raises(VvnError, match="uint8"):
        preprocess(img.astype(np.float32), mask)
    with pytest.raises(VvnError, match="image must be"):
        preprocess(np.zeros((40, 40, 5), np.uint8), mask)
    with pytest.raises(VvnError, match="stride"):
        extract_features(img, mask, "sift", stride=0)
    with pytest.raises(VvnError, match="unknown feature backend 'surf'"):
        extract_features(img, mask, "surf")
    with pytest.raises(VvnError, match="unknown sift setting"):
        extract_features(img, mask, "sift", sampling="offsets")
    with pytest.raises(VvnError, match="sift norm"):
        make_config("sift", 8, norm="l1")
    with pytest.raises(VvnError, match="height"):
        make_config("sift", 8, height=4)


def test_grey_input_and_top_level_export():
    rng = np.random.default_rng(3)
    grey = rng.integers(0, 256, (80, 120), dtype=np.uint8)
    mask = np.zeros((80, 120), bool)
    mask[10:70, 20:100] = True
    a = vvn.extract_features(grey, mask)
    b = extract_features(np.repeat(grey[..., None], 3, axis=2), mask)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_allclose(a.descriptors, b.descriptors, atol=1e-6)
    assert a.backend == "sift" and a.stride == 8 and a.descriptors.dtype == np.float32
