"""Bad input and failures (issue 12): every case ends with one line ``vvn: error: ...`` naming the
culprit, exit code 2, no traceback, and nothing partial left behind."""

from __future__ import annotations

import json
import struct
import time
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from faults import disk_full, read_only, tree
from PIL import Image

from vvn.cameras import run_cameras
from vvn.cli import main
from vvn.collection import read_image, save_collection
from vvn.io import is_temp_name
from vvn.network.build import BuildSettings, build_network
from vvn.sources.procedural import make_procedural_collection


def run(*args, **kw):
    return CliRunner().invoke(main, [str(a) for a in args], **kw)


def one_error_line(r, *words, code: int = 2) -> str:
    """The result is exit ``code`` with exactly one line ``vvn: error: ...`` holding every word."""
    assert r.exit_code == code, (r.exit_code, r.output)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("vvn: error: "), r.output
    assert "Traceback" not in r.output
    for w in words:
        assert str(w) in lines[0], (w, lines[0])
    return lines[0]


def no_temps(root: Path) -> None:
    assert [p for p in Path(root).rglob("*") if is_temp_name(p.name)] == []


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 12-image procedural car collection with cameras, its network (k = 3, precomputed), and a test view."""
    root = tmp_path_factory.mktemp("tiny")
    col = make_procedural_collection("car", 12, seed=0, progress=False)
    save_collection(col, root / "C")
    run_cameras(root / "C")
    net = build_network(root / "C", root / "net", BuildSettings(k=3), workers=1, progress=False)
    inst = col.instances[0]
    Image.fromarray(inst.image).save(root / "img.png")
    Image.fromarray(inst.mask.astype(np.uint8) * 255).save(root / "mask.png")
    t = inst.truth
    return {"root": root, "C": root / "C", "net": net, "inst": inst, "img": root / "img.png", "mask": root / "mask.png",
            "vp": f"{t.azimuth:.3f},{t.elevation:.3f},{t.theta:.3f}"}


def _recon_args(tiny, out):
    return ["reconstruct", tiny["net"], "--image", tiny["img"], "--mask", tiny["mask"], "--viewpoint", tiny["vp"],
            "--out", out]


def _align_args(tiny, out, *extra):
    return ["align", tiny["net"], "--collection", tiny["C"], "--instance", tiny["inst"].id, "--out", out, *extra]


# ----------------------------------------------------------------------------- read-only output folder

@pytest.mark.parametrize("command", ["reconstruct", "align", "align --figure", "collection make", "network build",
                                     "collection show", "demo", "eval recon"])
def test_read_only_output_folder(tiny, tmp_path, monkeypatch, command):
    ro = tmp_path / "ro"
    ro.mkdir()
    args = {
        "reconstruct": _recon_args(tiny, ro / "R"),
        "align": _align_args(tiny, ro / "a.npz"),
        "align --figure": _align_args(tiny, tmp_path / "a.npz", "--figure", ro / "a.png"),
        "collection make": ["collection", "make", "procedural", "car", "-n", "3", "--out", ro / "C", "-q"],
        "network build": ["network", "build", tiny["C"], "--out", ro / "N", "--k", "3", "-q"],
        "collection show": ["collection", "show", tiny["C"], "--out", ro / "s.png"],
        "demo": ["demo", "--out", ro / "D", "--instances", "12", "-q"],
        "eval recon": ["eval", "recon", tiny["C"], "--out", ro / "E", "--k", "3", "-q", "--max-instances", "1"],
    }[command]
    read_only(monkeypatch, ro)
    r = run(*args)
    one_error_line(r, "read-only file system", str(ro))
    monkeypatch.undo()
    assert list(ro.iterdir()) == []
    assert not (tmp_path / "a.npz").exists()  # align --figure: the .npz is not written alone


# ----------------------------------------------------------------------------- disk full

@pytest.mark.parametrize("command", ["reconstruct", "collection make", "network build"])
def test_disk_full(tiny, tmp_path, monkeypatch, command):
    full = tmp_path / "full"
    full.mkdir()
    if command == "network build":  # a copy of the collection on the full disk: features are written there
        import shutil

        shutil.copytree(tiny["C"], full / "C", ignore=shutil.ignore_patterns("features"))
    before = tree(full)
    args = {
        "reconstruct": _recon_args(tiny, full / "R"),
        "collection make": ["collection", "make", "procedural", "car", "-n", "3", "--out", full / "C2", "-q"],
        "network build": ["network", "build", full / "C", "--out", full / "N", "--k", "3", "-q"],
    }[command]
    disk_full(monkeypatch, full)
    r = run(*args)
    one_error_line(r, "no space left on device", str(full))
    monkeypatch.undo()
    after = tree(full)
    assert {k: v for k, v in after.items() if not k.startswith("C/features")} == before
    assert not (full / "R").exists() and not (full / "C2").exists() and not (full / "N").exists()
    no_temps(full)


# ----------------------------------------------------------------------------- manifests

def _copy_collection(tiny, dst: Path) -> Path:
    import shutil

    shutil.copytree(tiny["C"], dst, ignore=shutil.ignore_patterns("features"))
    return dst


def _edit_manifest(cdir: Path, fn) -> None:
    p = cdir / "manifest.json"
    m = json.loads(p.read_text())
    fn(m)
    p.write_text(json.dumps(m))  # json.dumps writes NaN as the (non-standard) literal NaN


def test_nan_keypoint_in_manifest(tiny, tmp_path):
    c = _copy_collection(tiny, tmp_path / "C")
    iid = None

    def nan(m):
        nonlocal iid
        e = m["instances"][2]
        iid = e["id"]
        k = next(i for i, v in enumerate(e["keypoints"]) if v is not None)
        e["keypoints"][k] = [float("nan"), 3.0]

    _edit_manifest(c, nan)
    before = tree(c)
    one_error_line(run("cameras", c, "--overwrite"), f"instance {iid}", "not finite")
    assert tree(c) == before
    no_temps(c)


@pytest.mark.parametrize("field", ["keypoints", "id", "mask", "height"])
def test_manifest_instance_missing_a_field_names_it(tiny, tmp_path, field):
    c = _copy_collection(tiny, tmp_path / "C")
    iid = json.loads((c / "manifest.json").read_text())["instances"][1]["id"]
    _edit_manifest(c, lambda m: m["instances"][1].pop(field))
    line = one_error_line(run("collection", "show", c, "--out", tmp_path / "s.png"), repr(field))
    assert (f"instance {iid}" in line) if field != "id" else ("instance #1" in line)
    assert not (tmp_path / "s.png").exists()


def test_keypoint_far_away_and_nan_camera_scale_name_the_instance(tiny, tmp_path):
    c = _copy_collection(tiny, tmp_path / "C")
    m = json.loads((c / "manifest.json").read_text())
    iid = m["instances"][3]["id"]

    def far(m):
        e = m["instances"][3]
        k = next(i for i, v in enumerate(e["keypoints"]) if v is not None)
        e["keypoints"][k] = [1e7, 10.0]

    _edit_manifest(c, far)
    one_error_line(run("collection", "show", c, "--out", tmp_path / "s.png"), f"instance {iid}", "far outside")
    c2 = _copy_collection(tiny, tmp_path / "C2")

    def nan_scale(m):
        m["instances"][3]["camera"]["s"] = float("nan")

    _edit_manifest(c2, nan_scale)
    one_error_line(run("collection", "show", c2, "--out", tmp_path / "s.png"), f"instance {iid}", "scale")


# ----------------------------------------------------------------------------- numeric input

@pytest.mark.parametrize("vp, word", [("400,0,0", "azimuth 400"), ("30,100,0", "elevation 100"),
                                      ("1e9,-500,7777", "azimuth 1e+09")])
def test_viewpoint_out_of_range(tiny, tmp_path, vp, word):
    args = _recon_args(tiny, tmp_path / "R")
    args[args.index("--viewpoint") + 1] = vp
    one_error_line(run(*args), "--viewpoint", word, "outside")
    assert not (tmp_path / "R").exists()
    r = run("align", tiny["net"], "--image", tiny["img"], "--mask", tiny["mask"], "--viewpoint", vp,
            "--out", tmp_path / "a.npz")
    one_error_line(r, word)


def test_viewpoint_is_normalised():
    from vvn.geometry.rotations import check_viewpoint, viewpoint_to_rotation

    assert check_viewpoint(-30, 10, 270) == (330.0, 10.0, -90.0)
    assert np.allclose(viewpoint_to_rotation(*check_viewpoint(-30, 10, 270)), viewpoint_to_rotation(-30, 10, 270))


# ----------------------------------------------------------------------------- existing outputs

@pytest.mark.parametrize("command", ["reconstruct", "align", "collection show"])
def test_existing_output_needs_overwrite(tiny, tmp_path, command):
    out = {"reconstruct": tmp_path / "R", "align": tmp_path / "a.npz", "collection show": tmp_path / "s.png"}[command]
    args = {"reconstruct": _recon_args(tiny, out), "align": _align_args(tiny, out),
            "collection show": ["collection", "show", tiny["C"], "--out", out, "--max", "4"]}[command]
    if command == "reconstruct":
        out.mkdir()
        (out / "mine.txt").write_text("keep")
    else:
        out.write_bytes(b"keep")
    before = tree(tmp_path)
    one_error_line(run(*args), str(out), "already exists", "--overwrite")
    assert tree(tmp_path) == before
    r = run(*args, "--overwrite")
    assert r.exit_code == 0, r.output
    if command == "reconstruct":
        assert sorted(p.name for p in out.iterdir()) == ["mask.png", "pose.json", "reconstruction.html",
                                                         "reconstruction.json", "reconstruction.ply",
                                                         "reconstruction.png", "reconstruction_views.png"]
    else:
        assert out.read_bytes() != b"keep"
    no_temps(tmp_path)


def test_reconstruct_twice_same_bytes(tiny, tmp_path):
    for name in ("a", "b"):
        r = run(*_recon_args(tiny, tmp_path / name))
        assert r.exit_code == 0, r.output
    a, b = tree(tmp_path / "a"), tree(tmp_path / "b")
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a), [k for k in a if a[k] != b[k]]


# ----------------------------------------------------------------------------- eval, scheduler

def test_eval_recon_bad_truth_leaves_no_output(tiny, tmp_path):
    c = _copy_collection(tiny, tmp_path / "C")
    m = json.loads((c / "manifest.json").read_text())
    bad = c / m["instances"][4]["truth"]["arrays"]
    bad.write_bytes(b"not an npz")
    one_error_line(run("eval", "recon", c, "--out", tmp_path / "E", "--k", "3", "-q"), bad.name)
    assert not (tmp_path / "E").exists()


def test_bad_scheduler_is_reported_before_any_work(tiny, tmp_path):
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    c = _copy_collection(tiny, tmp_path / "C")
    t0 = time.perf_counter()
    r = run("network", "build", c, "--out", tmp_path / "N", "--k", "3", "--scheduler", f"tcp://127.0.0.1:{port}", "-q")
    one_error_line(r, "--scheduler", f"127.0.0.1:{port}", "no Dask scheduler")
    assert time.perf_counter() - t0 < 10
    assert not (tmp_path / "N").exists() and not (c / "features").exists()
    one_error_line(run("network", "build", c, "--out", tmp_path / "N", "--scheduler", "tcp://nohost", "-q"), "HOST:PORT")


# ----------------------------------------------------------------------------- images

def _png(path: Path, width: int, height: int, rows: bytes | None = None) -> None:
    """A grey 8-bit PNG written chunk by chunk (a 10000 x 10000 one costs no memory)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    z = zlib.compressobj()
    row = b"\0" * (width + 1)
    idat = b"".join(z.compress(row) for _ in range(height)) + z.flush()
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
                + chunk(b"IDAT", idat) + chunk(b"IEND", b""))


def test_huge_image_is_refused_without_reading_it(tiny, tmp_path):
    big = tmp_path / "big.png"
    _png(big, 10000, 10000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PIL's DecompressionBombWarning must not escape
        r = run("reconstruct", tiny["net"], "--image", big, "--mask", big, "--viewpoint", "0,0,0", "--out", tmp_path / "R")
    one_error_line(r, "big.png", "10000x10000", "megapixels", "VVN_MAX_PIXELS")
    assert "DecompressionBomb" not in r.output


def test_images_of_any_bit_depth(tmp_path, monkeypatch):
    from vvn.errors import VvnError

    g16 = (np.arange(32 * 32).reshape(32, 32) * 64).astype(np.uint16)  # 0 .. 65472
    Image.fromarray(g16).save(tmp_path / "g16.png")
    assert Image.open(tmp_path / "g16.png").mode.startswith("I;16")
    rgb = read_image(tmp_path / "g16.png")
    assert rgb.dtype == np.uint8 and rgb.shape == (32, 32, 3)
    want = np.round(g16 / 257.0).astype(np.uint8)
    assert np.abs(rgb[..., 0].astype(int) - want).max() <= 1 and (rgb == 255).mean() < 0.01  # scaled, not clipped
    rgba = np.zeros((8, 8, 4), np.uint8)
    rgba[..., :3] = (10, 20, 30)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "rgba.png")
    assert (read_image(tmp_path / "rgba.png") == (10, 20, 30)).all()
    pal = Image.fromarray(np.arange(64, dtype=np.uint8).reshape(8, 8)).convert("P")
    pal.save(tmp_path / "p.png", transparency=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_image(tmp_path / "p.png").shape == (8, 8, 3)
    Image.fromarray(np.ones((4, 4), np.float32)).save(tmp_path / "f.tif")
    with pytest.raises(VvnError, match=r"f\.tif: floating-point image"):
        read_image(tmp_path / "f.tif")
    monkeypatch.setenv("VVN_MAX_PIXELS", "100")
    with pytest.raises(VvnError, match="32x32 image .* over the limit of 0.0001 megapixels"):
        read_image(tmp_path / "g16.png")


# ----------------------------------------------------------------------------- CLI error style

def test_debug_shows_the_traceback(tmp_path):
    r = run("collection", "info", tmp_path / "nope")
    one_error_line(r, "nope")
    r = run("--debug", "collection", "info", tmp_path / "nope")
    assert r.exit_code != 0 and isinstance(r.exception, Exception) and "nope" in str(r.exception)
    import traceback

    assert "read_manifest" in "".join(traceback.format_exception(r.exception))


@pytest.mark.parametrize("args, words", [
    (["reconstruct", "x"], ["Missing option", "vvn reconstruct --help"]),
    (["bogus"], ["No such command 'bogus'"]),
    (["network", "build", "d", "--out", "n", "--k", "zero"], ["'--k'", "zero"]),
    (["align", "n", "--out", "o", "--pose", "auto"], ["'--pose'", "auto"]),
])
def test_usage_errors_are_one_line(args, words):
    one_error_line(run(*args), *words)


def test_a_reader_that_goes_away_ends_the_command_quietly(tmp_path):
    """`vvn ... | head`: when stdout's reader has closed the pipe, the command stops with the shell's
    broken-pipe status (141) and says nothing: no "vvn: error", no traceback."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "vvn", "collection", "make", "procedural", "car", "--instances", "12",
                          "--out", str(tmp_path / "C"), "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader is gone before the command prints its summary
    err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 141, err
    assert "error" not in err and "Traceback" not in err, err
    assert (tmp_path / "C" / "manifest.json").exists()  # the work itself was done and kept
