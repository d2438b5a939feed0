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
    # the packaged class prior of the learned depth serves the demo's network (no model of the demo's)
    assert s["learned_depth"]["weight"] == 1.0 and s["learned_depth"]["procedural_seed"] == 1011
    assert (out / "network" / "depth_net.npz").exists()
    assert all(rec["settings"]["learned_depth"] == 1.0
               for rec in (json.loads(Path(r["files"]["json"]).read_text()) for r in s["reconstructions"]))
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
    from vvn.demo import DemoSettings, _install_depth_prior

    summary, logs = {}, []
    rs = _install_depth_prior(tmp_path, DemoSettings(class_name="chair"), summary, logs.append)
    assert rs.learned_depth == 0.0 and "'chair'" in summary["learned_depth"]["why_off"]
    assert any("learned depth off" in m for m in logs) and not (tmp_path / "depth_net.npz").exists()
