from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner
from PIL import Image

from vvn.cli import main
from vvn.collection import save_collection

from toydata import make_toy_collection


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_info_json(tmp_path):
    out = save_collection(make_toy_collection(4), tmp_path / "C")
    r = _run("collection", "info", out, "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)
    assert s["class"] == "toy" and s["instances"] == 4 and s["models"] == 2
    assert s["keypoint_names"][0] == "left_a" and s["has_truth"] is True and s["has_cameras"] is False
    assert s["grid"] == {"stride": 8, "kind": "photographs or unknown origin", "points_per_object": None}


def test_info_names_the_default_grid(tmp_path):
    # renders: the median grid points per object at stride 6 choose 6 or, for thin objects, 3
    from vvn.sources.procedural import make_procedural_collection

    for cls, stride in (("car", 6), ("chair", 3)):
        out = save_collection(make_procedural_collection(cls, 3, seed=1, progress=False), tmp_path / cls)
        g = json.loads(_run("collection", "info", out, "--json").output)["grid"]
        assert g["stride"] == stride and g["kind"] == "renders" and (g["points_per_object"] < 300) == (cls == "chair")
        r = _run("collection", "info", out)
        assert f"grid: every {stride} px by default (renders; {g['points_per_object']:.0f} grid points per object" in r.output


def test_show_writes_a_contact_sheet(tmp_path):
    out = save_collection(make_toy_collection(4), tmp_path / "C")
    png = tmp_path / "sheet.png"
    r = _run("collection", "show", out, "--out", png, "--mirrored")
    assert r.exit_code == 0, r.output
    im = np.asarray(Image.open(png))
    assert im.ndim == 3 and im.shape[0] > 150 and im.shape[1] > 150
    # keypoint colours are drawn (tab20's first colour, left_a)
    assert (np.abs(im.astype(int) - [31, 119, 180]).sum(-1) < 30).any()


def test_user_errors_are_one_line_exit_2(tmp_path):
    r = CliRunner().invoke(main, ["collection", "info", str(tmp_path / "nope")])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vvn: error:") and "nope" in lines[0]
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{")
    r = CliRunner().invoke(main, ["collection", "show", str(bad), "--out", str(tmp_path / "x.png")])
    assert r.exit_code == 2 and "manifest.json" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "x.png").exists()
