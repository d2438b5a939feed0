"""PLY files, renders and the offline viewer of reconstructions."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from vvn.collection import Camera
from vvn.errors import VvnError
from vvn.reconstruct import Reconstruction
from vvn.viz.pointcloud import read_ply, render_views, save_reconstruction, view_rotation, write_html, write_ply


def _cloud(n=300, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3)) * np.array([40.0, 20.0, 10.0]) + np.array([100.0, 80.0, 5.0])
    c = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    return p, c


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, binary):
    p, c = _cloud()
    path = write_ply(tmp_path / "a.ply", p, c, binary=binary, comments=["hello"])
    head = path.read_bytes()[:200].decode("ascii", "replace")
    assert head.startswith("ply\nformat " + ("binary_little_endian" if binary else "ascii") + " 1.0\ncomment hello\n")
    assert "element vertex 300" in head and "property uchar red" in head
    q, d = read_ply(path)
    assert np.allclose(q, p.astype(np.float32)) and np.array_equal(d, c)
    assert not list(tmp_path.glob(".*tmp"))  # the temp file was renamed


def test_ply_errors(tmp_path):
    with pytest.raises(VvnError, match="shape"):
        write_ply(tmp_path / "b.ply", np.zeros((3, 2)))
    with pytest.raises(VvnError, match="non-finite"):
        write_ply(tmp_path / "b.ply", np.full((3, 3), np.nan))
    (tmp_path / "c.ply").write_bytes(b"not a ply")
    with pytest.raises(VvnError, match="not a PLY"):
        read_ply(tmp_path / "c.ply")


def test_view_rotation_conventions():
    # azimuth 90: the object's right (+x) comes nearest, its back (+z) shows on the right
    R = view_rotation(90, 0)
    assert np.allclose(R @ [1, 0, 0], [0, 0, -1]) and np.allclose(R @ [0, 0, 1], [1, 0, 0])
    # elevation 90: the top (-y) comes nearest, the side that faced the camera (-z) is at the bottom (+y)
    R = view_rotation(0, 90)
    assert np.allclose(R @ [0, -1, 0], [0, 0, -1]) and np.allclose(R @ [0, 0, -1], [0, 1, 0])
    assert np.allclose(view_rotation(0, 0), np.eye(3))


def test_render_views_draws_every_tile():
    p, c = _cloud()
    img = render_views(p, c, azimuths=(0, 90), elevations=(0, 45, 90), image=np.zeros((20, 30, 3), np.uint8),
                       tile_px=120)
    assert img.dtype == np.uint8 and img.shape[2] == 3
    H, W = img.shape[:2]
    assert W == 4 * 120 and H == 2 * 120
    # every point tile has drawn pixels (not white) in its middle
    for r, ks in ((0, (1, 2)), (1, (1, 2, 3))):
        tile = img[r * 120 + 30:(r + 1) * 120 - 20, ks[0] * 120 + 20:(ks[0] + 1) * 120 - 20]
        assert (tile.astype(int).sum(2) < 700).mean() > 0.01
    with pytest.raises(VvnError, match="empty"):
        render_views(np.zeros((0, 3)))


def test_html_is_offline(tmp_path):
    p, c = _cloud(50)
    path = write_html(tmp_path / "v.html", p, c, groups=np.arange(50) % 2, group_names=["image", "mirror"])
    html = path.read_text()
    assert "<script src=" not in html and "plotly" in html.lower() and len(html) > 1_000_000
    assert '"name":"image"' in html and '"name":"mirror"' in html


def test_save_reconstruction(tmp_path):
    p, c = _cloud(80)
    m = np.arange(80) >= 50
    rec = Reconstruction(points=p, colours=c, view=m.astype(np.int64), mirror=m, index=np.arange(80),
                         positions=p[:, :2], camera=Camera(np.eye(3), 1.0, np.zeros(2)), object_points=p,
                         class_name="car")
    paths = save_reconstruction(rec, tmp_path / "out", image=np.zeros((10, 10, 3), np.uint8), binary_ply=False)
    assert set(paths) == {"ply", "png", "views_png", "html", "json"}
    assert all(v.exists() for v in paths.values())
    assert read_ply(paths["ply"])[0].shape == (80, 3)
    assert json.loads(paths["json"].read_text())["mirror_points"] == 30
    with Image.open(paths["png"]) as im:
        assert im.size[0] > 1000


def test_save_reconstruction_same_bytes_refuses_and_replaces(tmp_path, monkeypatch):
    """Same input, same bytes (plotly's random div id is fixed); an existing folder needs overwrite;
    a failure while writing leaves the previous folder whole and no partial sibling."""
    from vvn import io as vio
    from vvn.errors import VvnError

    p, c = _cloud(40)
    m = np.arange(40) >= 30
    rec = Reconstruction(points=p, colours=c, view=m.astype(np.int64), mirror=m, index=np.arange(40),
                         positions=p[:, :2], camera=Camera(np.eye(3), 1.0, np.zeros(2)), object_points=p,
                         class_name="car")
    a = save_reconstruction(rec, tmp_path / "a")
    b = save_reconstruction(rec, tmp_path / "b")
    for k in a:
        assert a[k].read_bytes() == b[k].read_bytes(), k
    with pytest.raises(VvnError, match="already exists"):
        save_reconstruction(rec, tmp_path / "a")
    before = {q.name: q.read_bytes() for q in (tmp_path / "a").iterdir()}
    import errno

    import vvn.viz.pointcloud as mod

    def full(*args, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(mod, "write_html", full)
    with pytest.raises(VvnError, match=r"a: no space left on device"):
        save_reconstruction(rec, tmp_path / "a", overwrite=True)
    assert {q.name: q.read_bytes() for q in (tmp_path / "a").iterdir()} == before
    assert not [q for q in tmp_path.iterdir() if vio.is_temp_name(q.name)]


def test_big_input_image_is_shrunk_before_drawing():
    """A big photo is area-averaged to the tile size before matplotlib sees it (bounded memory)."""
    from vvn.viz.pointcloud import _thumbnail

    img = np.zeros((3000, 2000, 3), np.uint8)
    img[:, 1000:] = 200
    t = _thumbnail(img, 440)
    assert t.shape == (440, 293, 3) and t.dtype == np.uint8 and t[0, 0, 0] == 0 and t[0, -1, 0] == 200
    small = np.zeros((100, 50, 3), np.uint8)
    assert _thumbnail(small, 440) is small or np.shares_memory(_thumbnail(small, 440), small)
