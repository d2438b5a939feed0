"""``--dock-weight``: the docking prior's weight from the command line (vvn eval recon / dense / align,
vvn align, vvn reconstruct), recorded as resolved against the network."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from vvn.cli import main
from vvn.collection import save_collection
from vvn.network.dock import DEPTH_DOCK_ALPHA_SCALE
from vvn.sources.procedural import make_procedural_collection


@pytest.fixture(scope="module")
def cars(tmp_path_factory):
    return save_collection(make_procedural_collection("car", 12, seed=4, progress=False),
                           tmp_path_factory.mktemp("dock") / "C")


def _recon(c, out, *extra):
    r = CliRunner().invoke(main, ["eval", "recon", str(c), "--out", str(out), "--k", "4", "--methods", "full",
                                  "--max-instances", "1", "--workers", "1", "-q", "--json", *extra])
    assert r.exit_code == 0, r.output
    return json.loads((out / "report.json").read_text())


def test_dock_weight_reaches_the_docking_and_the_reports(cars, tmp_path):
    out = tmp_path / "E"
    default = _recon(cars, out)
    # a car network of renders docks through the keypoint-depth lift with the depth prior's weight
    assert default["dock_prior"] == "depth" and default["dock_weight"] == DEPTH_DOCK_ALPHA_SCALE
    lower = _recon(cars, out, "--dock-weight", "0.25", "--overwrite")  # the same network, docked otherwise
    assert lower["dock_weight"] == 0.25
    assert lower["methods"]["full"]["chamfer"] != default["methods"]["full"]["chamfer"]
    box = _recon(cars, out, "--dock-prior", "box", "--overwrite")
    assert (box["dock_prior"], box["dock_weight"]) == ("box", 1.0)  # the paper's

    r = CliRunner().invoke(main, ["eval", "dense", str(cars), "--out", str(out), "--k", "4", "--max-instances", "1",
                                  "--workers", "1", "-q", "--dock-weight", "2"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "dense.json").read_text())["dock_weight"] == 2.0

    r = CliRunner().invoke(main, ["eval", "align", str(cars), "--out", str(out), "--k", "4", "--methods", "vvn",
                                  "--workers", "1", "-q", "--json", "--dock-weight", "0.25", "--overwrite"])
    assert r.exit_code == 0, r.output
    net = json.loads(r.output.strip().splitlines()[-1])["network"]
    assert (net["dock_prior"], net["dock_weight"]) == ("depth", 0.25)

    r = CliRunner().invoke(main, ["network", "info", str(out / "net"), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["docking"] == {"prior": "depth", "weight": DEPTH_DOCK_ALPHA_SCALE, "objects": 5}

    inst = next(iter(lower["per_instance"]))
    base = ["align", str(out / "net"), "--collection", str(cars), "--instance", inst, "--json"]
    r = CliRunner().invoke(main, base + ["--out", str(tmp_path / "a.npz")])
    assert r.exit_code == 0, r.output
    r2 = CliRunner().invoke(main, base + ["--out", str(tmp_path / "b.npz"), "--dock-weight", "0.125"])
    assert r2.exit_code == 0, r2.output
    a, b = (json.loads(x.output.strip().splitlines()[-1]) for x in (r, r2))
    assert (a["dock_prior"], a["dock_weight"], b["dock_weight"]) == ("depth", DEPTH_DOCK_ALPHA_SCALE, 0.125)
    assert a["median_cost"] != b["median_cost"]

    from vvn.collection import load_collection

    t = load_collection(cars)[inst].truth
    r = CliRunner().invoke(main, ["reconstruct", str(out / "net"), "--image", str(cars / "images" / f"{inst}.png"),
                                  "--mask", str(cars / "masks" / f"{inst}.png"), "--viewpoint",
                                  f"{t.azimuth},{t.elevation},{t.theta}", "--out", str(tmp_path / "R"),
                                  "--dock-weight", "0.25", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output.strip().splitlines()[-1])["docking"] == {"prior": "depth", "weight": 0.25}


def test_a_negative_dock_weight_is_a_usage_error(cars, tmp_path):
    for cmd in (["eval", "recon", str(cars), "--out", str(tmp_path / "E")],
                ["align", str(tmp_path / "net"), "--collection", str(cars), "--instance", "x", "--out", str(tmp_path / "a.npz")],
                ["reconstruct", str(tmp_path / "net"), "--image", "x.png", "--out", str(tmp_path / "R")]):
        r = CliRunner().invoke(main, cmd + ["--dock-weight", "-1"])
        assert r.exit_code == 2 and "--dock-weight" in r.output, (cmd, r.output)
        assert not (tmp_path / "E").exists() and not (tmp_path / "a.npz").exists() and not (tmp_path / "R").exists()
