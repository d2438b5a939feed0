from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from vvn.cli import main


def test_demo_runs_the_whole_pipeline(tmp_path):
    out = tmp_path / "demo"
    r = CliRunner().invoke(main, ["demo", "--out", str(out), "--instances", "30", "--workers", "1", "-q", "--json"],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout[r.stdout.index("{"):])
    assert s["network"]["objects"] == 2 * s["split"]["train_instances"] and s["network"]["edges"] > 0
    # a collection of renders: the finer grid of session 20 (the paper's 8 stays a setting)
    assert json.loads((out / "network" / "settings.json").read_text())["stride"] == 6
    assert len(s["reconstructions"]) == 2
    for rec in s["reconstructions"]:
        # the reconstruction beats the flat baseline against the true surface
        assert rec["full"]["chamfer"] < rec["flat"]["chamfer"]
        for f in rec["files"].values():
            assert Path(f).exists()
    for name in ("collection.png", "summary.json", "report.html"):
        assert (out / name).exists()
    page = (out / "report.html").read_text()
    assert page.count("vvn-viewer-") >= 2 and "Match colours" in page and "<script src" not in page
    assert len(list(out.glob("alignment_*.png"))) == 2
    # the library's default: the automatic learned depth with the packaged class prior (no model of
    # the demo's), weighed by its error on the demo's network images; nothing installed in the network
    ld = s["learned_depth"]
    assert ld["weight"] == "auto" and ld["source"] == "prior" and ld["procedural_seed"] == 1011
    assert 0 < ld["network_error_rms"] < 0.2 and ld["network_error_correlation"] > 0.9, ld
    assert not (out / "network" / "depth_net.npz").exists() and (out / "network" / "depth_net_error.json").exists()
    recs = [json.loads(Path(r["files"]["json"]).read_text()) for r in s["reconstructions"]]
    assert all(rec["settings"]["learned_depth"] == "auto" for rec in recs)
    assert all(rec["learned_depth"]["weight"] == r["learned_depth_weight"] and rec["learned_depth"]["source"] == "prior"
               for rec, r in zip(recs, s["reconstructions"]))
    assert any(r["learned_depth_weight"] > 0 for r in s["reconstructions"])
    assert "learned depth share" in page
    # the test cameras were refitted with the learned depth at their keypoints (depth_camera="auto")
    for rec, r in zip(recs, s["reconstructions"]):
        assert r["depth_camera"]["why_off"] == "" and 0 < r["depth_camera"]["turned_deg"] < 45, r["depth_camera"]
        assert r["depth_camera"]["docks"]  # docked with the refitted camera
        assert rec["depth_camera"] == r["depth_camera"] and rec["settings"]["depth_camera"] == "auto"
    # refuses to overwrite without --overwrite, as a one-line user error
    r2 = CliRunner().invoke(main, ["demo", "--out", str(out), "--instances", "30"])
    assert r2.exit_code == 2 and "already exists" in r2.output


def test_demo_refuses_to_delete_a_foreign_folder(tmp_path):
    (tmp_path / "mine.txt").write_text("keep me")
    r = CliRunner().invoke(main, ["demo", "--out", str(tmp_path), "--overwrite"])
    assert r.exit_code == 2 and "not a previous demo output" in r.output
    assert (tmp_path / "mine.txt").read_text() == "keep me"
    f = tmp_path / "file"
    f.write_text("x")
    r = CliRunner().invoke(main, ["demo", "--out", str(f)])
    assert r.exit_code == 2 and ("not a directory" in r.output or "is a file" in r.output)


def test_demo_of_a_class_without_a_packaged_prior_goes_without_the_learned_depth(tmp_path):
    from types import SimpleNamespace as NS

    from vvn.demo import DemoSettings, _auto_depth_summary, _install_depth_prior
    from vvn.reconstruct import ReconstructionSettings

    summary, logs = {}, []  # a fixed share: the prior would be installed; there is none for chairs
    rs = _install_depth_prior(tmp_path, DemoSettings(class_name="chair",
                                                     reconstruction=ReconstructionSettings(learned_depth=1.0)),
                              summary, logs.append)
    assert rs.learned_depth == 0.0 and "'chair'" in summary["learned_depth"]["why_off"]
    assert any("learned depth off" in m for m in logs) and not (tmp_path / "depth_net.npz").exists()
    summary, logs = {}, []  # the default (auto): off, and the summary says why
    _auto_depth_summary(NS(path=tmp_path, settings={"class": "chair"}), summary, logs.append)
    assert summary["learned_depth"]["weight"] == "auto" and "class" in summary["learned_depth"]["why_off"]
    assert any("learned depth off" in m for m in logs)
