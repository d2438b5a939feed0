"""The offline run report: self-contained HTML, rendered by headless Chromium with a 3D viewer that
draws points.

The browser test is skipped only when Chromium is absent outside CI; in CI (``CI=true``) a missing
Chromium is a failure (``.ci/run`` installs the Debian package ``chromium``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from vvn.viz.matches import match_colour_key, position_colors
from vvn.viz.report import REPORT_NAME, Report, demo_report

#: The viewer's points are pure red, a colour nothing else on the page uses.
RED = (255, 0, 0)
SHOT_SIZE = (1200, 900)


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _screenshot(page, png, tmp_path):
    """Headless Chromium screenshot of ``page`` (fresh profile, no network services, software GL)."""
    exe = _chromium()
    if exe is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("chromium is not installed (CI must install the Debian package `chromium`, see .ci/run)")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    profile = tmp_path / "chromium-profile"
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--enable-unsafe-swiftshader", f"--user-data-dir={profile}", "--hide-scrollbars",
           f"--window-size={SHOT_SIZE[0]},{SHOT_SIZE[1]}", "--virtual-time-budget=20000",
           f"--screenshot={png}", page.resolve().as_uri()]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert png.exists(), f"no screenshot ({r.returncode}): {r.stderr[-2000:]}"
    return np.asarray(Image.open(png).convert("RGB"))


def _cloud(n=1500, seed=0):
    """A camera-frame cloud: an ellipsoid shell 120 x 80 x 60 px."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * [60.0, 40.0, 30.0] + [100.0, 80.0, 500.0]


def _fake_demo(out):
    """A demo output folder with every file the report reads (pictures are synthetic)."""
    rng = np.random.default_rng(1)
    out.mkdir()
    Image.fromarray(rng.integers(0, 255, (120, 400, 3), dtype=np.uint8)).save(out / "collection.png")
    Image.fromarray(np.full((90, 300, 3), 230, np.uint8)).save(out / "alignment_t0.png")
    (out / "recon_t0").mkdir()
    Image.fromarray(np.full((80, 200, 3), 240, np.uint8)).save(out / "recon_t0" / "reconstruction.png")
    summary = {
        "class": "car", "instances": 30, "seed": 0, "seconds": 12.5,
        "split": {"train_instances": 24, "test_models": ["car003"]},
        "cameras": {"instances": 30, "median_rotation_error_deg": 4.2, "p90_rotation_error_deg": 11.0},
        "network": {"objects": 48, "nodes": 9000, "edges": 100000, "k": 30, "alpha": 0.01},
        "reconstructions": [{"instance": "t0", "points": 1500, "full": {"chamfer": 0.031, "depth_error": 0.04},
                             "flat": {"chamfer": 0.05, "depth_error": 0.07}}],
    }
    pts = _cloud()
    mirror = np.arange(len(pts)) >= 1000
    clouds = {"t0": (pts, np.tile(np.array([RED], np.uint8), (len(pts), 1)), mirror)}
    cam = {"azimuth_deg": rng.uniform(0, 360, 30), "error_deg": rng.gamma(2.0, 3.0, 30)}
    align = {"t0": {"viewpoint_deg": rng.uniform(0, 180, 24), "error_px": rng.uniform(5, 40, 24)}}
    return demo_report(out, summary, camera_errors=cam, alignment_errors=align, clouds=clouds)


def test_report_is_self_contained_and_deterministic(tmp_path):
    page = _fake_demo(tmp_path / "demo")
    assert page == tmp_path / "demo" / REPORT_NAME
    text = page.read_text()
    for section in ("Collection", "Cameras", "Network", "Alignment", "Reconstructions"):
        assert f">{section}</h2>" in text
    assert text.count("data:image/png;base64,") >= 6  # sheet, cameras plot, legend, alignment, plot, render
    assert "Match colours" in text and "vvn-viewer-1" in text
    # nothing is fetched: no external script, stylesheet, image or frame
    assert not re.search(r'<(script|link|img|iframe)[^>]+(src|href)="(https?:)?//', text)
    assert "<script src" not in text and text.count("<script") >= 2  # plotly.js inline, then the viewer
    assert "missing picture" in text  # recon_t0/reconstruction_views.png was not made: said, not an error
    again = _fake_demo(tmp_path / "demo2")
    assert again.read_bytes() == page.read_bytes()


def test_match_colour_key_is_the_position_colours():
    key = match_colour_key(40, 20)
    assert key.shape == (20, 40, 3)
    np.testing.assert_array_equal(key[0, 0], position_colors(np.array([[0.0, 0.0]]), (0, 0, 39, 19))[0])
    assert tuple(key[0, 0]) == (255, 0, 0) and key[19].mean() < key[0].mean()


def test_report_renders_in_chromium_with_points_in_the_viewer(tmp_path):
    rep = Report("viewer check")
    rep.viewer(_cloud(), np.tile(np.array([RED], np.uint8), (1500, 1)), title="cloud", height=700)
    page = rep.write(tmp_path / "viewer.html")
    shot = _screenshot(page, tmp_path / "viewer.png", tmp_path)
    assert shot.shape[:2] == (SHOT_SIZE[1], SHOT_SIZE[0])
    assert shot.std() > 5, "blank page"
    # the viewer sits under the title: its region holds many pure-red marker pixels, spread out
    region = shot[120:800].astype(int)
    red = (region[..., 0] > 200) & (region[..., 1] < 60) & (region[..., 2] < 60)
    assert red.sum() > 2000, f"the 3D viewer drew {red.sum()} red pixels"
    ys, xs = np.nonzero(red)
    assert np.ptp(xs) > 150 and np.ptp(ys) > 100
    assert region.std() > 20
    # the axes are drawn too (their tick labels and grid: dark grey pixels outside the cloud)
    dark = (region.max(axis=2) < 120)
    assert dark.sum() > 500


def test_full_report_renders_in_chromium(tmp_path):
    page = _fake_demo(tmp_path / "demo")
    shot = _screenshot(page, tmp_path / "report.png", tmp_path)
    assert shot.std() > 5
    top = shot[:120]
    assert (top.max(axis=2) < 100).sum() > 200, "the title is not drawn"
