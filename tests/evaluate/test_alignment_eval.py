from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from vvn.cli import main
from vvn.collection import save_collection
from vvn.errors import VvnError
from vvn.evaluate.alignment import AlignEvalSettings
from vvn.sources.procedural import make_procedural_collection


@pytest.fixture(scope="module")
def car_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval") / "C"
    save_collection(make_procedural_collection("car", 24, seed=5, progress=False), d)
    return d


def test_eval_align_end_to_end(car_dir, tmp_path):
    out = tmp_path / "R"
    r = CliRunner().invoke(main, ["eval", "align", str(car_dir), "--out", str(out), "--k", "8", "--siftflow-pairs", "1",
                                  "--workers", "1", "--json", "-q"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    rep = json.loads(r.output[r.output.index("{"):])
    assert rep["bins_deg"] == [[0, 30], [30, 60], [60, 90], [90, 120], [120, 150], [150, 180]]
    assert set(rep["methods"]) == {"nn", "siftflow", "vvn", "vvn_pred_pose", "vvn_pred_pose_top2", "vvn_pred_pose_top4"}
    assert all(len(v) == 6 for v in rep["methods"].values())
    n_test, n_train = rep["split"]["test_instances"], rep["split"]["train_instances"]
    assert rep["pairs"] == n_test * n_train and sum(rep["pairs_per_bin"]) == rep["pairs"]
    assert set(rep["split"]["train_models"]).isdisjoint(rep["split"]["test_models"])
    acc = rep["pose_accuracy"]
    assert 0 <= acc["top1"] <= acc["top2"] <= acc["top4"] <= 1
    # the oracle over more pose hypotheses can only help, pair set being the same
    errs = np.load(out / "pair_errors.npz")
    for a, b in (("vvn_pred_pose", "vvn_pred_pose_top2"), ("vvn_pred_pose_top2", "vvn_pred_pose_top4")):
        assert np.nanmean(errs[b]) <= np.nanmean(errs[a]) + 1e-9
    # the network beats nearest neighbour overall on this collection
    assert np.nanmean(errs["vvn"]) < np.nanmean(errs["nn"])
    assert (out / "alignment_error.png").stat().st_size > 10_000
    assert list(out.glob("alignment_*_v*.png"))
    assert json.loads((out / "report.json").read_text())["pairs"] == rep["pairs"]
    page = (out / "report.html").read_text()
    assert "Match colours" in page and page.count("data:image/png;base64,") >= 4 and "missing picture" not in page


def test_eval_align_rejects_bad_method(car_dir, tmp_path):
    with pytest.raises(VvnError, match="unknown method"):
        AlignEvalSettings(methods=("nn", "magic"))
    r = CliRunner().invoke(main, ["eval", "align", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "vvn: error:" in r.output
