"""Dense correspondence against truth: the 3D keypoint fit, the truth match, the warp diagnostics,
the stage end to end."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.evaluate.correspondence import (
    VisibleSurface,
    evaluate_correspondence,
    fit_keypoints_3d,
    pair_correspondence,
    summarise_pairs,
)
from vvn.evaluate.reconstruction import _surface_at
from vvn.geometry.warps import mask_box
from vvn.sources.procedural import make_procedural_collection


@pytest.fixture(scope="module")
def col():
    c = make_procedural_collection("car", 14, seed=3, progress=False)
    # true cameras stand in for estimated ones: these tests are about the metric, not the cameras
    c.instances = [replace(i, camera=i.truth.camera) for i in c.instances]
    return c


def _grid(inst, stride=6):
    ys, xs = np.mgrid[stride // 2:inst.height:stride, stride // 2:inst.width:stride]
    pos = np.stack([xs.ravel(), ys.ravel()], 1).astype(float)
    return pos[inst.mask[pos[:, 1].astype(int), pos[:, 0].astype(int)]]


def _pair(t, o, matches_fn, pos=None):
    """pair_correspondence of test t vs object o in their ORIGINAL frames (scale 1, offset 0)."""
    pos = _grid(t) if pos is None else pos
    X = _surface_at(np.asarray(t.truth.visible_points, float), pos)
    surf = VisibleSurface(o)
    m = matches_fn(pos, X, surf)
    return pair_correspondence(X, t.truth.camera.R, t.truth.keypoints_3d, pos, t.keypoints, mask_box(t.mask), m, surf,
                               o.keypoints, mask_box(o.mask), 1.0, np.zeros(2))


def test_fit_keypoints_3d():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(8, 3))
    b = a * [1.5, 0.8, 1.1] + [0.2, -0.1, 0.3]
    f = fit_keypoints_3d(a, b)
    assert np.allclose(f.scale, [1.5, 0.8, 1.1]) and np.allclose(f(a), b) and f.n_keypoints == 8
    a2 = a.copy()
    a2[3:] = np.nan
    assert fit_keypoints_3d(a2, b) is not None and fit_keypoints_3d(a2[:, :], b, min_keypoints=4) is None
    a2[2:] = np.nan
    assert fit_keypoints_3d(a2, b) is None
    with pytest.raises(VvnError, match="shape"):
        fit_keypoints_3d(a[:, :2], b[:, :2])


def test_an_image_against_itself_scores_zero(col):
    """Same image on both sides: identity matches are the truth, to the raster's precision."""
    t = col.instances[0]
    p = _pair(t, t, lambda pos, X, s: pos)
    assert p is not None and len(p.error) > 100
    assert np.median(p.error) < 0.75 and p.error.mean() < 1.0 and not p.hidden.any()
    # ... and so does its mirror against itself (the mirrored truth is consistent)
    tm = col.mirrored(t)
    pm = _pair(tm, tm, lambda pos, X, s: pos)
    assert np.median(pm.error) < 0.75
    # a shifted match is off by the shift
    ps = _pair(t, t, lambda pos, X, s: pos + [4.0, -3.0])
    assert abs(np.median(ps.error) - 5.0) < 1.0


def test_truth_and_warp_diagnostics_across_models(col):
    """Across two models: truth matches score ~0 and do not follow the warp; warp matches follow it
    with coefficient 1 and explain all of the error."""
    by_src = {}
    for i in col.instances:
        by_src.setdefault(i.source_id, i)
    t, o = list(by_src.values())[:2]
    assert t.source_id != o.source_id
    fit = fit_keypoints_3d(t.truth.keypoints_3d, o.truth.keypoints_3d)

    def truth(pos, X, s):
        m = np.full((len(pos), 2), np.nan)
        ok = np.isfinite(X).all(1)
        m[ok] = s.nearest(fit(X[ok]))[0]
        return m

    pt = _pair(t, o, truth)
    assert np.allclose(pt.error, 0) and np.allclose(pt.match_error, 0)
    from vvn.geometry.warps import fit_keypoint_warp

    warp = fit_keypoint_warp(t.keypoints, o.keypoints, mask_box(t.mask), mask_box(o.mask))
    pw = _pair(t, o, lambda pos, X, s: warp(pos))
    assert np.allclose(pw.match_error, pw.warp_error)
    s = summarise_pairs([pw])
    b = pw.bin
    assert np.isclose(s["warp_coefficient"][b], 1.0) and np.isclose(s["warp_share"][b], 1.0)
    assert s["pairs"][b] == 1 and s["overall"]["pairs"] == 1
    assert all(v is None for k, v in enumerate(s["median_error"]) if k != b)
    s2 = summarise_pairs([pt, pw])
    assert s2["overall"]["pairs"] == 2
    # 3D keypoints too few: the pair is not scored
    t2 = replace(t, truth=replace(t.truth, keypoints_3d=np.full_like(t.truth.keypoints_3d, np.nan)))
    assert _pair(t2, o, lambda pos, X, s: pos) is None


def test_evaluate_correspondence_end_to_end(col, tmp_path):
    from vvn.collection import Collection, save_collection
    from vvn.evaluate.protocol import split_by_source
    from vvn.network.build import BuildSettings, build_network

    sp = split_by_source(col, 0.2, seed=0)
    train = Collection(col.class_name, col.keypoint_names, col.mirror_pairs,
                       [i for i in col.instances if i.id in set(sp.train)], col.meta)
    net = build_network(save_collection(train, tmp_path / "train"), tmp_path / "net", BuildSettings(k=4),
                        progress=False)
    rep = evaluate_correspondence(col, net, sp, max_instances=1, progress=False)
    assert rep["instances"] == 1 and not rep["failures"]
    assert rep["overall"]["pairs"] == sum(rep["pairs"]) == 2 * len(train.instances)  # originals and mirrors
    assert 0 < rep["overall"]["median_error"] < 150 and 0 <= rep["overall"]["hidden_share"] < 1
    # near views match better than far ones, and far views hide more of the surface
    assert rep["median_error"][0] < 40 and rep["median_error"][0] < min(v for v in rep["median_error"][3:] if v)
    assert rep["hidden_share"][0] < max(v for v in rep["hidden_share"][3:] if v)
    assert np.isfinite(rep["overall"]["warp_coefficient"])
    orig = evaluate_correspondence(col, net, sp, max_instances=1, originals_only=True, progress=False)
    assert orig["overall"]["pairs"] == len(train.instances)
    # the reconstruction's match treatment: a cycle check that every edge passes changes nothing; a
    # strict one drops matches (the network's edges are read from its directory)
    from vvn.reconstruct import ReconstructionSettings

    loose = evaluate_correspondence(col, net, sp, max_instances=1, progress=False,
                                    settings=ReconstructionSettings(cycle_tol=1e6))
    assert loose["overall"] == rep["overall"]
    strict = evaluate_correspondence(col, net, sp, max_instances=1, progress=False,
                                     settings=ReconstructionSettings(cycle_tol=1e-3, cycle_min_share=1.0))
    assert 0 < strict["overall"]["points"] < rep["overall"]["points"]
    with pytest.raises(VvnError, match="in the network"):
        evaluate_correspondence(col, net, sp.train[:1], progress=False)
    with pytest.raises(VvnError, match="pose"):
        evaluate_correspondence(col, net, sp, pose="auto", progress=False)


def test_eval_dense_cli(tmp_path):
    import json

    from click.testing import CliRunner

    from vvn.cli import main
    from vvn.collection import save_collection

    d = save_collection(make_procedural_collection("car", 10, seed=4, progress=False), tmp_path / "C")
    out = tmp_path / "R"
    r = CliRunner().invoke(main, ["eval", "dense", str(d), "--out", str(out), "--k", "4", "--max-instances", "1",
                                  "--workers", "1", "-q"])
    assert r.exit_code == 0, r.output
    assert "median error" in r.output and "warp share" in r.output
    rep = json.loads((out / "dense.json").read_text())
    assert rep["instances"] == 1 and rep["class"] == "car" and len(rep["median_error"]) == 6
    assert set(rep["split"]["train_models"]).isdisjoint(rep["split"]["test_models"])
    r = CliRunner().invoke(main, ["eval", "dense", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "vvn: error:" in r.output
