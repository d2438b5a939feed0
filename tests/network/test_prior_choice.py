"""The held-out check of the edges' warp prior (vvn.network.prior_choice) and how the build records
and reuses its choice."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from vvn.cameras import run_cameras
from vvn.collection import load_collection, save_collection
from vvn.network import prior_choice as pc
from vvn.network.build import BuildSettings, build_network
from vvn.network.depth_prior import DepthPriorSettings
from vvn.network.model import read_network_settings
from vvn.sources.cad import make_cad_collection


@pytest.fixture(scope="module")
def cars(tmp_path_factory, shared):
    """All five PASCAL3D+ CAD cars, 3 views each, cameras from keypoints."""
    root = tmp_path_factory.mktemp("prior-check")
    col = make_cad_collection(shared / "data" / "pascal3d_cad", "car", 3, seed=5, progress=False)
    save_collection(col, root / "cars")
    run_cameras(root / "cars")
    return root


def _files(d: Path) -> set:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


@pytest.fixture(scope="module")
def serial(cars):
    """The check on one process, two folds, and the files it left behind."""
    before = _files(cars)
    ch = pc.choose_prior(cars / "cars", BuildSettings(k=5), work_dir=cars, progress=False, folds=2)
    return ch, {f for f in _files(cars) - before if not f.startswith("cars/features")}


def test_the_check_builds_both_priors_on_the_models_it_keeps_and_scores_the_held_out_ones(cars, serial):
    ch, left = serial
    assert ch is not None and ch.chose in pc.CANDIDATES
    col = load_collection(cars / "cars")
    assert sorted(ch.held_out) == col.source_ids  # every model held out once (2 folds of 5 models)
    assert ch.views == len(col.instances)  # 9 and 6 views, under the cap of 12 per fold
    assert set(ch.chamfer) == set(pc.CANDIDATES)
    ok = {k: v for k, v in ch.chamfer.items() if v is not None}
    assert ok and all(0 < v < 0.5 for v in ok.values())
    assert ch.chose == min(ok, key=lambda k: (ok[k], k != "depth"))  # the lower held-out Chamfer
    rec = ch.to_json()
    assert rec["rule"] == pc.RULE and rec["chose"] == ch.chose and "held-out" in rec["why"]
    json.dumps(rec)
    # nothing left behind: the temporary networks are removed; the collection gains only the
    # features cache the build itself writes
    assert left == set()


def test_worker_processes_make_the_same_choice_from_the_same_scores(cars, serial, capsys):
    before = _files(cars)
    ch = pc.choose_prior(cars / "cars", BuildSettings(k=5), work_dir=cars, progress=True, folds=2, workers=2)
    ref = serial[0]
    assert (ch.chose, ch.held_out, ch.views) == (ref.chose, ref.held_out, ref.views)
    for c in pc.CANDIDATES:  # the same networks and reconstructions, in other processes
        assert (ch.chamfer[c] is None) == (ref.chamfer[c] is None)
        if ref.chamfer[c] is not None:
            assert ch.chamfer[c] == pytest.approx(ref.chamfer[c], rel=1e-9)
    err = capsys.readouterr().err
    assert "4 networks on 2 workers" in err and err.count("prior check, fold") == 4
    assert _files(cars) - before == set()


def test_the_check_does_not_run_without_truth_or_with_few_models(cars, tmp_path):
    col = load_collection(cars / "cars")
    save_collection(col.of_sources(col.source_ids[:3]), tmp_path / "three")
    assert pc.choose_prior(tmp_path / "three", BuildSettings(k=5), progress=False) is None
    blind = col.subset([replace(i, truth=None) for i in col.instances])
    save_collection(blind, tmp_path / "blind")
    assert pc.choose_prior(tmp_path / "blind", BuildSettings(k=5), progress=False) is None


@pytest.mark.parametrize("scores,chose", [({"depth": 0.03, "tps": 0.02}, "tps"),
                                          ({"depth": 0.02, "tps": 0.03}, "depth"),
                                          ({"depth": 0.02, "tps": 0.02}, "depth"),
                                          ({"depth": 0.02, "tps": None}, "depth"),
                                          ({"depth": None, "tps": 0.02}, "tps"),
                                          # the vote hull as a third candidate (benchmarks only)
                                          ({"depth": 0.03, "tps": 0.02, "hull": 0.01}, "hull"),
                                          ({"depth": 0.03, "tps": 0.02, "hull": 0.02}, "tps"),
                                          ({"depth": 0.02, "tps": 0.03, "hull": 0.02}, "depth"),
                                          ({"depth": 0.02, "tps": 0.03, "hull": None}, "depth")])
def test_the_lowest_held_out_chamfer_wins_and_a_tie_or_a_failure_keeps_the_earlier_candidate(cars, monkeypatch, scores,
                                                                                              chose):
    from vvn.errors import VvnError
    from vvn.evaluate import reconstruction as er
    from vvn.network import build as nb

    built = []
    cands = tuple(scores)

    def fake_build(collection, out, settings, **kw):
        cand = pc.HULL if settings.depth_prior.surface == "hull" else settings.prior
        assert settings.prior in ("depth", "tps") and settings.depth_prior.surface in ("auto", "hull")
        built.append((Path(collection).parent.name, load_collection(collection).source_ids, cand))
        if scores[cand] is None:
            raise VvnError("boom")
        Path(out).mkdir(parents=True)
        (Path(out) / "prior").write_text(cand)
        return Path(out)

    class FakeAligner:
        def __init__(self, net_dir, dock):
            self.prior = (Path(net_dir) / "prior").read_text()
            assert dock.prior == "depth"  # every candidate docks as the depth prior's networks do

    def fake_eval(col, aligner, split, methods, settings, progress):
        return {"instances": len(split), "per_instance": {i: {"full": {"chamfer": scores[aligner.prior]}} for i in split}}

    monkeypatch.setattr(nb, "build_network", fake_build)
    monkeypatch.setattr(er, "evaluate_reconstruction", fake_eval)
    monkeypatch.setattr(sys.modules["vvn.network.align"], "Aligner", FakeAligner)  # the package re-exports align()
    ch = pc.choose_prior(cars / "cars", BuildSettings(k=5), progress=False,
                         **({} if cands == pc.CANDIDATES else {"candidates": cands}))
    assert ch.chose == chose
    assert set(ch.chamfer) == set(scores)
    everything = load_collection(cars / "cars").source_ids
    groups = pc.model_folds(everything, pc.FOLDS, 0)
    expect = [(f"fold{j}", c) for j in range(len(groups)) for c in cands if j == 0 or scores[c] is not None]
    assert [(fold, p) for fold, _, p in built] == expect  # a candidate that failed is not tried again
    for fold, models, _ in built:  # each fold's networks: the models it does not hold out
        assert set(models) == set(everything) - set(groups[int(fold[4:])])
    assert sorted(ch.held_out) == everything


@pytest.mark.parametrize("cands", [(), ("tps", "depth"), ("depth", "box")])
def test_the_check_refuses_candidates_it_does_not_know_or_without_the_depth_prior_first(cars, cands):
    from vvn.errors import VvnError

    with pytest.raises(VvnError, match="candidates must start with 'depth'"):
        pc.choose_prior(cars / "cars", BuildSettings(k=5), candidates=cands, progress=False)


def test_the_hull_candidate_builds_the_depth_prior_with_the_vote_hull():
    st = BuildSettings(k=30, depth_prior=DepthPriorSettings(surface="auto", aspect_sd=0.2))
    hull = pc.candidate_settings(st, pc.HULL, 10)
    assert (hull.prior, hull.depth_prior.surface, hull.depth_prior.aspect_sd, hull.k) == ("depth", "hull", 0.2, 19)
    assert pc.candidate_settings(st, "tps", 40) == replace(st, prior="tps")


def test_the_build_records_the_choice_and_reuses_it(cars, tmp_path, monkeypatch):
    from vvn.network import build as nb

    real = pc.choose_prior
    monkeypatch.setattr(pc, "choose_prior", lambda *a, **k: real(*a, **dict(k, folds=2)))  # two folds: quicker
    net = build_network(cars / "cars", tmp_path / "net", BuildSettings(k=5), workers=1, progress=False)
    st = read_network_settings(net)
    rec = st["prior_choice"]
    assert rec["rule"] == pc.RULE and rec["chose"] in pc.CANDIDATES
    assert "correlates" in rec["why"]  # the learned depth's gate said no first (CAD cars)
    if rec["chose"] == "tps":
        assert st["prior"] == {"kind": "tps", "auto": True}
    else:
        assert st["prior"]["kind"] == "depth"
    # the same collection state: the recorded choice is taken, no second check
    monkeypatch.setattr(pc, "choose_prior", lambda *a, **k: pytest.fail("checked again"))
    assert build_network(cars / "cars", tmp_path / "net", BuildSettings(k=5), workers=1, progress=False) == net
    # a choice recorded by session 16's rule (no "rule") is made again, and the record updated
    raw = json.loads((net / "settings.json").read_text())
    raw["prior_choice"] = {"chose": rec["chose"], "why": "the car prior correlates 0.69"}
    (net / "settings.json").write_text(json.dumps(raw))
    again = pc.PriorChoice(rec["chose"], {"depth": 0.02, "tps": 0.02}, rec.get("held_out", []), 3, "x")
    monkeypatch.setattr(pc, "choose_prior", lambda *a, **k: again)
    build_network(cars / "cars", tmp_path / "net", BuildSettings(k=5), workers=1, progress=False)
    assert read_network_settings(net)["prior_choice"]["rule"] == pc.RULE
    # an explicit prior is never checked
    monkeypatch.setattr(pc, "choose_prior", lambda *a, **k: pytest.fail("checked"))
    st2, rec2 = nb.resolve_prior(BuildSettings(prior="depth"), cars / "cars", "car")
    assert st2.prior == "depth" and rec2 is None


def test_a_failed_candidate_is_named_and_a_full_disk_stops_the_check(cars, monkeypatch):
    # a candidate's own failure drops it and the record says why; a failure to write files (session
    # 22: a full disk failed every fold of both candidates, and the build took the depth prior
    # silently) is raised instead, so that the build stops with the disk's message
    import errno

    from vvn import io as vio
    from vvn.errors import VvnError
    from vvn.evaluate import reconstruction as er
    from vvn.network import build as nb

    def fake_eval(col, aligner, split, methods, settings, progress):
        return {"instances": len(split), "per_instance": {i: {"full": {"chamfer": 0.02}} for i in split}}

    def data_failure(collection, out, settings, **kw):
        if settings.prior == "tps":
            raise VvnError("fold too small for a thin-plate spline")
        Path(out).mkdir(parents=True)
        return Path(out)

    class FakeAligner:
        def __init__(self, net_dir, dock):
            pass

    monkeypatch.setattr(er, "evaluate_reconstruction", fake_eval)
    monkeypatch.setattr(sys.modules["vvn.network.align"], "Aligner", FakeAligner)
    monkeypatch.setattr(nb, "build_network", data_failure)
    ch = pc.choose_prior(cars / "cars", BuildSettings(k=5), progress=False)
    assert ch.chose == "depth" and ch.chamfer["tps"] is None
    assert "tps failed (fold too small for a thin-plate spline)" in ch.why

    def disk_full(collection, out, settings, **kw):
        with vio.os_errors(out):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(nb, "build_network", disk_full)
    with pytest.raises(VvnError, match="no space left on device"):
        pc.choose_prior(cars / "cars", BuildSettings(k=5), progress=False)
