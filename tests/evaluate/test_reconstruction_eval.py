"""Shape error against truth: the fit, the metrics, the truth of mirror points, the end-to-end run."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from vvn.collection import mirror_instance
from vvn.errors import VvnError
from vvn.evaluate.reconstruction import (
    chamfer_distance,
    fit_rotation_depth_scale,
    fit_scale_translation,
    reference_surface,
    score_points,
    true_points,
)
from vvn.geometry.rotations import MIRROR, rotation_angle_deg
from vvn.reconstruct import ReconstructionSettings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reconstruct"))
from recon_scene import make_instance, ray_cast_at  # noqa: E402  (the analytic object of tests/reconstruct)


@pytest.fixture(scope="module")
def target():
    return make_instance("t_v000", 35.0, 15.0, 2.0)


def _grid(inst, stride=8):
    ys, xs = np.mgrid[stride // 2:inst.height:stride, stride // 2:inst.width:stride]
    pos = np.stack([xs.ravel(), ys.ravel()], 1).astype(float)
    return pos[inst.mask[pos[:, 1].astype(int), pos[:, 0].astype(int)]]


def _truth_cloud(target):
    """Exact camera-frame points of the target's grid and of its mirror's grid."""
    mir = mirror_instance(target, np.array([1, 0, 3, 2, 4, 5, 6, 7]))
    pt, pm = _grid(target), _grid(mir)
    pos = np.concatenate([pt, pm])
    m = np.r_[np.zeros(len(pt), bool), np.ones(len(pm), bool)]
    return true_points(pos, m, target.truth), pos, m


def test_chamfer_and_fit_basics():
    assert chamfer_distance(np.zeros((1, 3)), np.array([[3.0, 4.0, 0.0]])) == 5.0
    a = np.random.default_rng(0).normal(size=(50, 3))
    assert chamfer_distance(a, a) == 0.0
    assert np.isnan(chamfer_distance(a[:0], a))
    q = 2.5 * a + np.array([1.0, -2.0, 3.0])
    s, t = fit_scale_translation(a, q)
    assert np.isclose(s, 2.5) and np.allclose(t, [1, -2, 3])


def test_fit_rotation_depth_scale_recovers_a_known_transform():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(300, 3)) * [3.0, 2.0, 1.0]
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.1, -0.15, 0.05]).as_matrix()
    p = (q @ R.T) * np.array([1.7, 1.7, 1.7 * 0.4]) + [3.0, 1.0, -2.0]
    Rf, d, a = fit_rotation_depth_scale(p, q)
    assert np.allclose(Rf, R, atol=1e-6) and np.isclose(d, 0.4) and np.isclose(a, 1.7)


def test_true_points_sub_pixel_and_mirror(target):
    cam = target.truth.camera
    rng = np.random.default_rng(1)
    pos = _grid(target) + rng.uniform(-0.5, 0.5, size=(len(_grid(target)), 2))
    got = true_points(pos, np.zeros(len(pos), bool), target.truth)
    X = ray_cast_at(cam, pos[:, 0], pos[:, 1])
    ok = np.isfinite(X).all(1) & np.isfinite(got).all(1)
    want = np.concatenate([cam.project(X[ok]), (cam.s * cam.depth(X[ok]))[:, None]], 1)
    err = np.linalg.norm(got[ok] - want, axis=1)
    # the raster's limit: bilinear between pixel centres (self-occlusion edges are the worst case)
    assert np.median(err) < 0.05 and err.mean() < 0.5
    # a mirror point shows M X of the point X visible at the mirrored pixel
    W = target.width
    p = _grid(target)[:10]
    mp = np.stack([W - 1 - p[:, 0], p[:, 1]], 1)
    tm = true_points(mp, np.ones(10, bool), target.truth)
    Xv = target.truth.visible_points[p[:, 1].astype(int), p[:, 0].astype(int)].astype(float) @ MIRROR
    assert np.allclose(tm, np.concatenate([cam.project(Xv), (cam.s * cam.depth(Xv))[:, None]], 1))
    ref = reference_surface(target.truth)
    assert len(ref) == 2 * int(target.mask.sum()) == 2 * len(reference_surface(target.truth, mirror=False))


def test_exact_points_score_zero_after_scale_and_translation(target):
    pts, pos, m = _truth_cloud(target)
    ok = np.isfinite(pts).all(1)
    pts, pos, m = pts[ok], pos[ok], m[ok]
    tgt = ~m
    sc = score_points(pts, pos, m, tgt, target.truth)
    assert sc.point_error < 1e-9 and sc.depth_error < 1e-9 and sc.rotation_deg < 1e-6
    assert sc.chamfer < 0.01 and sc.chamfer_visible < 0.01  # grid samples vs the dense surface
    # the fit removes a global scale and translation (the factorization's gauge)
    sc2 = score_points(0.3 * pts + np.array([5.0, -7.0, 100.0]), pos, m, tgt, target.truth)
    assert sc2.point_error < 1e-9 and np.isclose(sc2.scale, 1 / 0.3)
    # ... but not a depth reversal, nor a tilt, which it reports
    rev = pts.copy()
    rev[:, 2] *= -1
    assert score_points(rev, pos, m, tgt, target.truth).depth_error > 0.05
    a = np.deg2rad(10.0)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c = pts.mean(0)
    tilt = score_points((pts - c) @ Ry.T + c, pos, m, tgt, target.truth)
    assert abs(tilt.rotation_deg - 10.0) < 0.5 and tilt.depth_error > 0.01
    assert abs(tilt.depth_scale - 1.0) < 0.02 and abs(tilt.similarity_rotation_deg - 10.0) < 0.5
    # the signed tilt names the axis: a turn about the camera's y axis (a yaw), and its sign
    assert abs(tilt.tilt_y_deg - 10.0) < 0.5 and abs(tilt.tilt_x_deg) < 0.5 and abs(tilt.tilt_z_deg) < 0.5
    back = score_points((pts - c) @ Ry + c, pos, m, tgt, target.truth)
    assert abs(back.tilt_y_deg + 10.0) < 0.5


def _squashed_by_half(target):
    """The truth cloud's finite points, their grid positions, mirror and target flags, centroid, and
    the score of the cloud with its depth squashed to half about the centroid."""
    pts, pos, m = _truth_cloud(target)
    ok = np.isfinite(pts).all(1)
    pts, pos, m = pts[ok], pos[ok], m[ok]
    c = pts.mean(0)
    squash = (pts - c) * np.array([1.0, 1.0, 0.5]) + c
    return pts, pos, m, ~m, c, score_points(squash, pos, m, ~m, target.truth)


def test_depth_scale_separates_flattening_from_tilt(target):
    """A reconstruction squashed in depth and tilted: the similarity's rotation mixes the two, the
    depth-scale fit returns each (the issue's measurement)."""
    pts, pos, m, tgt, c, sq = _squashed_by_half(target)
    assert abs(sq.depth_scale - 0.5) < 1e-6 and sq.rotation_deg < 1e-3
    a = np.deg2rad(8.0)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    both = score_points(((pts - c) @ Rx.T) * np.array([1.0, 1.0, 0.6]) + c, pos, m, tgt, target.truth)
    assert abs(both.depth_scale - 0.6) < 0.02 and abs(both.rotation_deg - 8.0) < 0.5
    assert abs(both.tilt_x_deg - 8.0) < 0.5 and abs(both.tilt_y_deg) < 0.5  # a pitch: depth along the image vertical
    # flat: depth scale 0
    flat = pts.copy()
    flat[:, 2] = flat[tgt, 2].mean()
    assert abs(score_points(flat, pos, m, tgt, target.truth).depth_scale) < 1e-9
    assert score_points(flat, pos, m, tgt, target.truth).depth_correlation == 0.0


def test_depth_correlation_tells_compression_from_a_shrunk_estimate(target):
    """Both reconstructions have depth scale 0.5. The compressed one has the true depth's shape
    (correlation 1: scaling it back cures it); the other is half the true depth plus depth that has
    nothing to do with the truth (a prior's), so its correlation is lower."""
    pts, pos, m, tgt, c, sq = _squashed_by_half(target)
    assert abs(sq.depth_scale - 0.5) < 1e-6 and abs(sq.depth_correlation - 1.0) < 1e-9
    z = pts[:, 2] - c[2]
    other = np.random.default_rng(0).normal(size=len(z))
    other -= other[tgt].mean()
    other -= other[tgt] @ z[tgt] / (z[tgt] @ z[tgt]) * z  # unrelated to the true depth on the fitted points
    other *= z[tgt].std() / other[tgt].std()
    shrunk = pts.copy()
    shrunk[:, 2] = c[2] + 0.5 * z + 0.5 * other
    sh = score_points(shrunk, pos, m, tgt, target.truth)
    assert abs(sh.depth_scale - 0.5) < 0.05
    assert abs(sh.depth_correlation - 1 / np.sqrt(2)) < 0.05  # 0.5 / sqrt(0.5^2 + 0.5^2)
    assert sh.rotation_deg < 3.0


def test_flat_and_no_mirror_are_penalised(target):
    pts, pos, m = _truth_cloud(target)
    ok = np.isfinite(pts).all(1)
    pts, pos, m = pts[ok], pos[ok], m[ok]
    full = score_points(pts, pos, m, ~m, target.truth)
    t = ~m
    flat = pts[t].copy()
    flat[:, 2] = flat[:, 2].mean()
    sf = score_points(flat, pos[t], m[t], t[t], target.truth)
    assert sf.depth_error > 0.03 and sf.chamfer > 3 * full.chamfer
    # the target's points alone miss the hidden side: the Chamfer to V u MV says so
    sv = score_points(pts[t], pos[t], m[t], t[t], target.truth)
    assert sv.chamfer > 2 * full.chamfer and sv.chamfer_visible < 0.01


def test_too_few_points(target):
    pos = _grid(target)[:2]
    with pytest.raises(VvnError, match="fewer than 3"):
        score_points(np.zeros((2, 3)), pos, np.zeros(2, bool), np.ones(2, bool), target.truth)


@pytest.mark.slow
def test_evaluate_reconstruction_end_to_end(tmp_path):
    """A small procedural collection: network on the training models, every method scored."""
    from dataclasses import replace

    from vvn.collection import Collection, save_collection
    from vvn.evaluate.protocol import split_by_source
    from vvn.evaluate.reconstruction import evaluate_reconstruction
    from vvn.network.build import BuildSettings, build_network
    from vvn.sources.procedural import make_procedural_collection

    col = make_procedural_collection("car", 14, seed=3, progress=False)
    # true cameras stand in for estimated ones: this test is about the stage, not the cameras
    col.instances = [replace(i, camera=i.truth.camera) for i in col.instances]
    sp = split_by_source(col, 0.2, seed=0)
    train = set(sp.train)
    parts = {}
    for name, keep in (("train", True), ("test", False)):
        sub = Collection(col.class_name, col.keypoint_names, col.mirror_pairs,
                         [i for i in col.instances if (i.id in train) == keep], col.meta)
        parts[name] = save_collection(sub, tmp_path / name)
    net = build_network(parts["train"], tmp_path / "net", BuildSettings(k=4), progress=False)
    res = evaluate_reconstruction(parts["test"], net, progress=False, max_instances=2)
    assert res["instances"] == 2 and not res["failures"] and res["class"] == "car"
    assert set(res["methods"]) == {"full", "no_inliers", "no_resampling", "no_snapping", "no_mirror", "flat"}
    for m, v in res["methods"].items():
        assert all(np.isfinite(v[k]) for k in ("chamfer", "depth_error", "chamfer_visible", "point_error"))
    assert res["per_class"]["car"] == res["methods"] and len(res["per_instance"]) == 2
    assert res["methods"]["flat"]["depth_error"] > 0.01
    # the CLI on the same network: all outputs written, summary printed as JSON
    import json

    from click.testing import CliRunner

    from vvn.cli import main
    from vvn.viz.pointcloud import read_ply

    inst = next(i for i in col.instances if i.id not in train)
    vp = f"{inst.truth.azimuth},{inst.truth.elevation},{inst.truth.theta}"
    out = tmp_path / "rec"
    r = CliRunner().invoke(main, ["reconstruct", str(net), "--image", str(parts["test"] / f"images/{inst.id}.png"),
                                  "--mask", str(parts["test"] / f"masks/{inst.id}.png"), "--viewpoint", vp,
                                  "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output)
    pts, _ = read_ply(out / "reconstruction.ply")
    assert len(pts) == summary["points"] > 0 and summary["mirror_points"] > 0 and summary["class"] == "car"
    assert (out / "reconstruction.html").exists() and (out / "reconstruction.png").exists()
    # the silhouette hold (default): every written point's pixel lies inside the mask; the text says how many moved
    x, y = np.rint(pts[:, 0]).astype(int), np.rint(pts[:, 1]).astype(int)
    assert inst.mask[y, x].all() and summary["silhouette_held_points"] >= 0
    r = CliRunner().invoke(main, ["reconstruct", str(net), "--image", str(parts["test"] / f"images/{inst.id}.png"),
                                  "--mask", str(parts["test"] / f"masks/{inst.id}.png"), "--viewpoint", vp,
                                  "--out", str(tmp_path / "rec-text")])
    assert r.exit_code == 0 and f"{summary['silhouette_held_points']} moved into the mask" in r.output, r.output
    # depth transfer from the training truth the build stored; without the bank a one-line error
    args = ["reconstruct", str(net), "--image", str(parts["test"] / f"images/{inst.id}.png"),
            "--mask", str(parts["test"] / f"masks/{inst.id}.png"), "--viewpoint", vp, "--depth-transfer", "0.5", "--json"]
    r = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "rec-dt")])
    assert r.exit_code == 0, r.output
    moved = json.loads(r.output)
    assert moved["settings"]["depth_transfer"] == 0.5 and moved["points"] == summary["points"]
    (Path(net) / "depth_bank.npz").unlink()
    r = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "rec-nobank")])
    assert r.exit_code == 2 and "no depth bank" in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "rec-nobank").exists()
    # an instance of the network cannot be a test instance
    with pytest.raises(VvnError, match="is in the network"):
        evaluate_reconstruction(parts["train"], net, [sorted(train)[0]], progress=False)


def test_eval_recon_writes_the_report(tmp_path):
    """``run_reconstruction_experiment``: report.json, saved examples and an offline report.html."""
    import json

    from vvn.collection import save_collection
    from vvn.evaluate.reconstruction import run_reconstruction_experiment
    from vvn.network.build import BuildSettings
    from vvn.sources.procedural import make_procedural_collection

    c = save_collection(make_procedural_collection("chair", 12, seed=2, progress=False), tmp_path / "C")
    out = tmp_path / "R"
    rep = run_reconstruction_experiment(c, out, BuildSettings(k=4, prior="depth"), test_fraction=0.25, workers=1,
                                        methods=("full", "flat"), max_instances=2, examples=1, progress=False)
    assert json.loads((out / "report.json").read_text())["instances"] == rep["instances"] >= 1
    # the network's warp prior as built (the depth prior asked for: with "auto" the held-out check
    # chooses, tests/network/test_prior_choice.py), its surface ("auto" resolved) and the hull's fit
    assert rep["prior"] == "depth" and rep["prior_surface"] in ("hull", "keypoints") and 0 <= rep["hull_hit"] <= 1
    first = next(iter(rep["per_instance"]))
    assert (out / "examples" / first / "reconstruction.ply").exists()
    page = (out / "report.html").read_text()
    assert "vvn-viewer-1" in page and "vvn-viewer-2" not in page and "missing picture" not in page
    assert ">Error against viewpoint</h2>" in page and ">Metrics</h2>" in page
    assert page.count("data:image/png;base64,") >= 3  # the plot and the two renders


def test_eval_recon_pose_truth_docks_with_the_true_camera(tmp_path, monkeypatch):
    """``--pose truth`` (an oracle, only when asked) docks every test object with its TRUE camera and
    says so in the report; the default docks with the estimated one. A separate test collection
    cannot take it (its true cameras are in its own frame)."""
    from vvn.collection import load_collection, save_collection
    from vvn.evaluate.reconstruction import run_reconstruction_experiment
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings
    from vvn.sources.procedural import make_procedural_collection

    c = save_collection(make_procedural_collection("car", 12, seed=3, progress=False), tmp_path / "C")
    used = []
    views0 = Aligner.align_views

    def align_views(self, image, mask, rotation, **kw):
        used.append((kw.get("test_id"), np.asarray(rotation)))
        return views0(self, image, mask, rotation, **kw)

    monkeypatch.setattr(Aligner, "align_views", align_views)
    reps = {}
    for pose in ("estimated", "truth"):
        used.clear()
        reps[pose] = run_reconstruction_experiment(c, tmp_path / pose, BuildSettings(k=4), test_fraction=0.25, workers=1,
                                                   methods=("full",), max_instances=1, examples=0, progress=False,
                                                   pose=pose, settings=ReconstructionSettings(depth_camera="plane"))
        col = load_collection(c, with_truth=True)
        (iid, R), = used
        cam = col[iid].truth.camera if pose == "truth" else col[iid].camera
        assert np.allclose(R, cam.R) and reps[pose]["pose"] == pose
    assert not np.allclose(col[iid].truth.camera.R, col[iid].camera.R)  # the two runs did differ
    # depth_camera "plane" refits the camera with the learned depth at its keypoints (a car network: the
    # packaged prior) for the hidden side only; the default "auto" also docks with the refit, never with truth
    assert reps["estimated"]["depth_camera"]["refitted"] == 1 and reps["truth"]["depth_camera"]["of"] == 0
    used.clear()
    rep = run_reconstruction_experiment(c, tmp_path / "estimated", BuildSettings(k=4), test_fraction=0.25, workers=1,
                                        methods=("full",), max_instances=1, examples=0, progress=False, overwrite=True)
    (iid2, R), = used
    turned = rep["per_instance"][iid2]["full"]["camera_refit_deg"]
    assert iid2 == iid and rep["depth_camera"]["refitted"] == 1 and turned > 0
    assert turned == reps["estimated"]["per_instance"][iid]["full"]["camera_refit_deg"]
    assert np.isclose(float(rotation_angle_deg(R.T @ col[iid].camera.R)), turned)
    assert not np.allclose(R, col[iid].truth.camera.R)
    with pytest.raises(VvnError, match="pose setting"):
        run_reconstruction_experiment(c, tmp_path / "x", BuildSettings(k=4), pose="true")
    with pytest.raises(VvnError, match="own frame"):
        run_reconstruction_experiment(c, tmp_path / "y", BuildSettings(k=4), pose="truth", test=c)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_eval_recon_cli_takes_the_reconstruction_loss(tmp_path):
    """``vvn eval recon --robust-scale --match-quantile --no-silhouette --depth-transfer`` reach the
    reconstruction and its report (``--robust-scale 10 --match-quantile 1``: the settings before
    session 6; 0 = least squares; ``--no-silhouette``: before session 9; ``--depth-transfer``: the
    training truth's depth, off by default); the defaults are the library's."""
    import json

    from click.testing import CliRunner

    from vvn.cli import main
    from vvn.collection import save_collection
    from vvn.reconstruct import ReconstructionSettings
    from vvn.sources.procedural import make_procedural_collection

    c = save_collection(make_procedural_collection("car", 12, seed=4, progress=False), tmp_path / "C")
    reps = {}
    for name, extra in (("default", []), ("before", ["--robust-scale", "10", "--match-quantile", "1"]),
                        ("ls", ["--robust-scale", "0"]), ("free", ["--no-silhouette"]),
                        ("transfer", ["--depth-transfer", "0.5"])):
        r = CliRunner().invoke(main, ["eval", "recon", str(c), "--out", str(tmp_path / name), "--k", "4",
                                      "--methods", "full", "--max-instances", "1", "-q", "--json", *extra])
        assert r.exit_code == 0, r.output
        full = json.loads((tmp_path / name / "report.json").read_text())
        reps[name] = full["settings"]
        assert 0 <= full["methods"]["full"]["silhouette_held_share"] <= 1
    d = ReconstructionSettings()
    assert (reps["default"]["robust_scale"], reps["default"]["match_quantile"]) == (d.robust_scale, d.match_quantile)
    assert (reps["before"]["robust_scale"], reps["before"]["match_quantile"]) == (10.0, None)
    assert reps["ls"]["robust_scale"] is None
    assert reps["default"]["silhouette"] is True and reps["free"]["silhouette"] is False  # session 9's hold, and before
    assert json.loads((tmp_path / "free" / "report.json").read_text())["methods"]["full"]["silhouette_held_share"] == 0
    assert reps["default"]["depth_transfer"] == 0 and reps["transfer"]["depth_transfer"] == 0.5
    assert (tmp_path / "transfer" / "net" / "depth_bank.npz").is_file()  # a rendered collection: the bank is built
    ch = {n: json.loads((tmp_path / n / "report.json").read_text())["methods"]["full"]["chamfer"] for n in ("default", "transfer")}
    assert ch["default"] != ch["transfer"]
    r = CliRunner().invoke(main, ["eval", "recon", str(c), "--out", str(tmp_path / "bad"), "--match-quantile", "0"])
    assert r.exit_code == 2 and "match-quantile" in r.output
    r = CliRunner().invoke(main, ["eval", "recon", str(c), "--out", str(tmp_path / "bad"), "--depth-transfer", "2"])
    assert r.exit_code == 2 and "depth-transfer" in r.output
