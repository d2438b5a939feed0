"""Correspondence figures: colours follow image A's positions and are the same on both sides."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vvn.viz.matches import draw_correspondences, feature_match_figure, position_colors


def test_position_colors():
    pts = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 50.0], [np.nan, 1.0]])
    c = position_colors(pts)
    assert c.shape == (4, 3) and c.dtype == np.uint8
    assert tuple(c[0]) == (255, 0, 0)  # top-left: bright red
    assert c[1, 2] > 200 and c[1, 0] > 100 and c[1, 1] == 0  # right: violet
    assert c[2].max() < c[0].max()  # bottom: darker
    assert tuple(c[3]) == (128, 128, 128)


def test_draw_correspondences_same_colour_both_sides(tmp_path):
    a = np.zeros((40, 60), np.uint8)
    b = np.full((50, 30, 3), 200, np.uint8)
    pa = np.array([[10.0, 10.0], [50.0, 30.0], [np.nan, np.nan]])
    pb = np.array([[5.0, 40.0], [20.0, 8.0], [3.0, 3.0]])
    out = tmp_path / "m.png"
    fig = draw_correspondences(a, pa, b, pb, out, zoom=2, gap=10, radius=3)
    assert fig.shape == (100, 120 + 10 + 60, 3)
    cols = position_colors(pa)
    for (xa, ya), (xb, yb), c in zip(pa[:2], pb[:2], cols[:2]):
        ia = fig[int(round(2 * ya + 0.5)), int(round(2 * xa + 0.5))]
        ib = fig[int(round(2 * yb + 0.5)), 130 + int(round(2 * xb + 0.5))]
        np.testing.assert_array_equal(ia, c)
        np.testing.assert_array_equal(ib, c)
    assert np.array_equal(fig[int(2 * 3 + 0.5), 130 + int(2 * 3 + 0.5)], [200, 200, 200])  # NaN pair skipped
    np.testing.assert_array_equal(np.asarray(Image.open(out)), fig)
    with pytest.raises(ValueError):
        draw_correspondences(a, pa, b, pb[:2])


def test_feature_figure():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (80, 100, 3), dtype=np.uint8)
    mask = np.zeros((80, 100), bool)
    mask[10:70, 15:90] = True
    fig = feature_match_figure(img, mask, img, mask, titles=("a", "b"))
    assert fig.ndim == 3 and fig.shape[0] == 18 + 300
