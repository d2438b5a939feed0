"""vvn.io: atomic files and folders, one temporary-name style, stale leftovers, headers, OS errors."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from vvn import io as vio
from vvn.errors import VvnError


def _no_temps(folder) -> None:
    left = [p.name for p in folder.iterdir() if vio.is_temp_name(p.name)]
    assert left == []


def test_write_helpers_round_trip(tmp_path):
    vio.write_bytes(tmp_path / "b.bin", b"\x00\x01")
    vio.write_text(tmp_path / "t.txt", "héllo")
    vio.write_json(tmp_path / "j.json", {"a": [1, 2.5]})
    img = np.arange(12 * 10 * 3, dtype=np.uint8).reshape(12, 10, 3)
    vio.write_png(tmp_path / "i.png", img)
    vio.write_png(tmp_path / "m.png", np.eye(4, dtype=bool))
    vio.write_npz(tmp_path / "a.npz", x=np.arange(3), y=np.ones((2, 2)))
    vio.write_npz(tmp_path / "c.npz", compressed=True, x=np.arange(3))
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "t.txt").read_text("utf-8") == "héllo"
    assert json.loads((tmp_path / "j.json").read_text()) == {"a": [1, 2.5]}
    assert np.array_equal(np.asarray(Image.open(tmp_path / "i.png")), img)
    assert np.array_equal(np.asarray(Image.open(tmp_path / "m.png")), np.eye(4, dtype=np.uint8) * 255)
    with np.load(tmp_path / "a.npz") as z:
        assert np.array_equal(z["x"], np.arange(3)) and z["y"].shape == (2, 2)
    _no_temps(tmp_path)


def test_same_content_same_bytes(tmp_path):
    for name in ("a", "b"):
        vio.write_npz(tmp_path / f"{name}.npz", compressed=True, x=np.arange(100))
        vio.write_png(tmp_path / f"{name}.png", np.zeros((5, 5), np.uint8))
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()


def test_failed_write_keeps_previous_file_and_leaves_no_temp(tmp_path):
    p = tmp_path / "x.json"
    vio.write_json(p, {"v": 1})
    with pytest.raises(RuntimeError):
        with vio.atomic_write(p, "w") as f:
            f.write('{"v": 2')
            raise RuntimeError("killed")
    assert json.loads(p.read_text()) == {"v": 1}
    _no_temps(tmp_path)


def test_nan_json_is_a_user_error_naming_the_file(tmp_path):
    p = tmp_path / "manifest.json"
    with pytest.raises(VvnError, match=r"manifest\.json: cannot write as JSON"):
        vio.write_json(p, {"k": float("nan")})
    assert list(tmp_path.iterdir()) == []


def test_temp_name_style():
    t = vio.temp_sibling("/a/b/out.npz")
    assert t.parent.as_posix() == "/a/b" and t.name.startswith(".out.npz.") and t.name.endswith(".partial")
    assert vio.is_temp_name(t.name)
    assert vio.is_temp_name(".C.partial-abc_1234")  # legacy tempfile.mkdtemp style
    assert not vio.is_temp_name("out.npz") and not vio.is_temp_name(".hidden")


@pytest.mark.parametrize(
    "err, phrase",
    [
        (errno.ENOSPC, "no space left on device"),
        (errno.EROFS, "read-only file system"),
        (errno.EACCES, "permission denied"),
        (errno.ENOTDIR, "not a directory"),
        (errno.EEXIST, "already exists"),
    ],
)
def test_disk_errors_become_one_line_naming_the_path(tmp_path, monkeypatch, err, phrase):
    p = tmp_path / "out.bin"
    vio.write_bytes(p, b"old")

    def fail(*a, **k):
        raise OSError(err, os.strerror(err))

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(VvnError) as ei:
        vio.write_bytes(p, b"new")
    assert str(ei.value) == f"{p}: {phrase}" or str(ei.value).startswith(f"{p}: {phrase}")
    assert "\n" not in str(ei.value)
    assert p.read_bytes() == b"old"
    _no_temps(tmp_path)


def test_os_errors_names_the_os_filename_first(tmp_path):
    with pytest.raises(VvnError, match=r"/nope/x: no such file or directory"):
        with vio.os_errors(tmp_path):
            open("/nope/x")
    with pytest.raises(VvnError, match=rf"{tmp_path}: no space left on device"):
        with vio.os_errors(tmp_path):
            raise OSError(errno.ENOSPC, "No space left on device")

    @vio.os_errors("somefile")
    def f():
        raise PermissionError(errno.EACCES, "Permission denied")

    with pytest.raises(VvnError, match="somefile: permission denied"):
        f()


def test_write_into_a_file_in_the_way(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(VvnError, match="not a directory"):
        vio.write_bytes(tmp_path / "f" / "y.bin", b"")


def test_build_dir_creates_refuses_and_replaces(tmp_path):
    out = tmp_path / "C"
    with vio.build_dir(out) as d:
        (d / "a.txt").write_text("1")
    assert (out / "a.txt").read_text() == "1"
    with pytest.raises(VvnError, match=r"C: already exists \(use --overwrite to replace it\)"):
        with vio.build_dir(out):
            pass
    with vio.build_dir(out, overwrite=True) as d:
        (d / "b.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == ["b.txt"]
    _no_temps(tmp_path)
    (tmp_path / "E").mkdir()  # an empty folder counts as absent
    with vio.build_dir(tmp_path / "E") as d:
        (d / "x").write_text("")
    assert (tmp_path / "E" / "x").exists()


def test_build_dir_failure_leaves_previous_folder_and_no_partial(tmp_path):
    out = tmp_path / "C"
    with vio.build_dir(out) as d:
        (d / "a.txt").write_text("1")
    with pytest.raises(VvnError, match="no space left"):
        with vio.build_dir(out, overwrite=True) as d:
            (d / "half.txt").write_text("h")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]
    _no_temps(tmp_path)


def test_stale_partials_of_a_killed_run_are_removed_by_the_next(tmp_path):
    out = tmp_path / "C"
    # a writer that dies (SIGKILL-like: os._exit) inside build_dir
    code = (
        "import os, sys; from vvn import io as vio\n"
        f"with vio.build_dir({str(out)!r}) as d:\n"
        "    (d / 'half').write_text('x'); os._exit(9)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], env={**os.environ})
    assert r.returncode == 9
    legacy = tmp_path / ".C.partial-abcd1234"
    legacy.mkdir()
    other = tmp_path / ".D.99999999-0000abcd.partial"  # another output's leftover: not ours to touch
    other.mkdir()
    live = vio.temp_sibling(out)  # our own (running) process: kept
    live.mkdir()
    stale = [p.name for p in tmp_path.iterdir() if p.name.startswith(".C.")]
    assert len(stale) == 3
    with vio.build_dir(out) as d:
        (d / "ok").write_text("")
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted(["C", other.name, live.name])


def test_a_json_record_rewritten_by_the_next_run_removes_a_killed_writers_leftover(tmp_path):
    """A killed write of a manifest leaves ``.manifest.json.PID-TOKEN.partial``; the next write of the
    same record removes it (the resumed pipeline rewrites its manifest every run)."""
    out = tmp_path / "manifest.json"
    code = (
        "import os; from vvn import io as vio\n"
        f"with vio.atomic_write({str(out)!r}, 'w') as f:\n"
        "    f.write('{'); f.flush(); os._exit(9)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], env={**os.environ})
    assert r.returncode == 9 and [p for p in tmp_path.iterdir() if vio.is_temp_name(p.name)]
    other = tmp_path / ".other.json.99999999-0000abcd.partial"
    other.write_text("")
    vio.write_json(out, {"a": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["manifest.json", other.name])


def test_remove_stale_temps_walks_a_tree(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / ".0.0.99999999-00000000.partial").write_bytes(b"")
    (tmp_path / "a" / "keep.npy").write_bytes(b"")
    (tmp_path / "a" / vio.temp_sibling("x").name).write_bytes(b"")  # live: ours
    assert vio.remove_stale_temps(tmp_path) == 1
    assert (tmp_path / "a" / "keep.npy").exists()


def test_versioned_headers(tmp_path):
    rec = vio.versioned("vvn-thing", 2, {"x": 1, "format": "ignored"})
    assert list(rec)[:2] == ["format", "version"] and rec["format"] == "vvn-thing" and rec["x"] == 1
    p = tmp_path / "t.json"
    vio.write_json(p, rec)
    assert vio.read_versioned_json(p, "vvn-thing", 2)["x"] == 1
    assert vio.read_versioned_json(p, "vvn-thing", (1, 2))["x"] == 1
    with pytest.raises(VvnError, match=r"t\.json: unsupported thing version 2"):
        vio.read_versioned_json(p, "vvn-thing", 3, what="thing")
    with pytest.raises(VvnError, match=r"t\.json: not a vvn-other file"):
        vio.read_versioned_json(p, "vvn-other", 2)
    with pytest.raises(VvnError, match=r"nope\.json: missing \(run X\)"):
        vio.read_json(tmp_path / "nope.json", missing="run X")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(VvnError, match=r"bad\.json: corrupt"):
        vio.read_json(tmp_path / "bad.json")
    with pytest.raises(VvnError, match="is a directory"):
        vio.read_json(tmp_path)


def test_build_dir_names_the_final_path_of_a_failed_file(tmp_path):
    out = tmp_path / "R"
    with pytest.raises(VvnError) as ei:
        with vio.build_dir(out) as d:
            raise OSError(errno.EROFS, "Read-only file system", str(d / "cloud.ply"))
    assert str(ei.value) == f"{out / 'cloud.ply'}: read-only file system"
    assert list(tmp_path.iterdir()) == []


def test_reports_may_write_nonfinite_as_null(tmp_path):
    vio.write_json(tmp_path / "r.json", {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64(2.0)},
                   default=float, nonfinite_as_null=True)
    assert json.loads((tmp_path / "r.json").read_text()) == {"a": None, "b": [1.0, None], "c": 2.0}
