"""Tests of vvn.cameras (cameras of a collection from keypoints) and ``vvn cameras``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from vvn.cameras import CameraSettings, camera_errors, estimate_cameras, fit_class_cameras
from vvn.cli import main
from vvn.collection import Camera, Collection, Instance, Truth, load_collection, save_collection, with_camera
from vvn.errors import VvnError
from vvn.geometry.factorization import resect
from vvn.geometry.rotations import rotation_angle_deg, rotation_to_viewpoint, viewpoint_to_rotation

NAMES = ["left_a", "right_a", "left_b", "right_b", "left_c", "right_c", "left_d", "right_d", "nose", "tail"]
PAIRS = [("left_a", "right_a"), ("left_b", "right_b"), ("left_c", "right_c"), ("left_d", "right_d")]


def class_shape() -> np.ndarray:
    """(10, 3) symmetric keypoints (left members at x < 0), z up."""
    left = np.array([[-0.30, -0.35, -0.10], [-0.25, 0.30, -0.12], [-0.18, -0.10, 0.20], [-0.12, 0.35, 0.15]])
    right = left * [-1.0, 1.0, 1.0]
    pts = [left[0], right[0], left[1], right[1], left[2], right[2], left[3], right[3]]
    return np.array(pts + [[0.0, -0.5, 0.02], [0.0, 0.5, 0.25]])


def synthetic_collection(
    n: int = 80, seed: int = 0, noise: float = 0.0, proportions: float = 0.0, hide: float = 0.3,
    size: int = 40, occlusion: bool = True, flat: bool = False,
) -> Collection:
    """Instances of ``class_shape`` (optionally with per-instance proportions) seen from
    azimuth 0..360, elevation -5..30; the farthest ``hide`` fraction of keypoints is hidden
    (self-occlusion of a convex-ish object)."""
    rng = np.random.default_rng(seed)
    X = class_shape()
    if flat:
        X[:, 1] = 0.0
    mask = np.zeros((size, size), bool)
    mask[2:-2, 3:-3] = True
    image = np.zeros((size, size, 3), np.uint8)
    insts = []
    for i in range(n):
        a, e, th = rng.uniform(0, 360), rng.uniform(-5, 30), rng.normal(0, 3)
        R = viewpoint_to_rotation(a, e, th)
        Xi = X * np.exp(rng.normal(0.0, proportions, 3)) if proportions else X
        cam = Camera(R, size * 0.8, np.array([size / 2, size / 2]))
        kp = cam.project(Xi) + (rng.normal(0.0, noise, (len(X), 2)) if noise else 0.0)
        if occlusion:
            depth = Xi @ R[2]
            kp[depth > np.quantile(depth, 1.0 - hide)] = np.nan
        truth = Truth(cam, a, e, th, Xi, np.zeros((1, 1, 3), np.float32), np.zeros((1, 3), np.float32))
        insts.append(Instance(f"m{i % 5}_v{i:03d}", image, mask, kp, f"m{i % 5}", None, truth))
    return Collection("toyclass", list(NAMES), list(PAIRS), insts, {"source": "test"})


def angle(Ra, Rb) -> np.ndarray:
    return rotation_angle_deg(np.einsum("...ij,...kj->...ik", Ra, Rb))


@pytest.fixture(scope="module")
def rigid():
    col = synthetic_collection()
    return col, fit_class_cameras(col)


def test_recovers_rigid_cameras(rigid):
    col, fit = rigid
    e = camera_errors(col, fit.cameras)
    assert e["instances"] == len(col) and e["missing"] == 0
    assert e["median_rotation_error_deg"] < 0.5
    assert e["p90_rotation_error_deg"] < 1.0
    assert e["flip_share"] == 0.0
    # the class frame itself follows the conventions (x = mirror normal, left at x < 0, z up):
    # the global rotation to the true frame is small
    assert rotation_angle_deg(np.array(e["global_rotation"])) < 2.0
    # the mean shape is the true one up to scale (bounding-box diagonal 1), symmetric
    X = class_shape() - class_shape().mean(0)
    X = X / np.linalg.norm(X.max(0) - X.min(0))
    assert np.abs(fit.shape - X).max() < 0.02
    perm = col.mirror_permutation()
    assert np.allclose(fit.shape[perm] * [-1, 1, 1], fit.shape, atol=1e-9)


def test_cameras_reproject_the_keypoints(rigid):
    col, fit = rigid
    for inst in col.instances[:20]:
        cam = fit.cameras[inst.id]
        proj = cam.project(fit.instance_shape(inst.id))
        vis = inst.visible()
        assert np.abs(proj[vis] - inst.keypoints[vis]).max() < 0.05  # pixels, noise-free data
        assert cam.s > 0 and np.isclose(np.linalg.det(cam.R), 1.0)


def test_mirrored_cameras_follow_the_mirror_convention(rigid):
    col, fit = rigid
    assert set(fit.cameras) == {i.id for i in col.instances} | {i.id + "~m" for i in col.instances}
    for inst in col.instances[:10]:
        cam = fit.cameras[inst.id]
        mirrored = col.mirrored(with_camera(inst, cam))
        mcam = fit.cameras[inst.id + "~m"]
        assert mirrored.id == inst.id + "~m"
        assert np.allclose(mcam.R, mirrored.camera.R) and np.isclose(mcam.s, mirrored.camera.s)
        assert np.allclose(mcam.t, mirrored.camera.t)
        # the mirrored camera explains the mirrored keypoints with the same mean shape
        vis = mirrored.visible()
        proj = mcam.project(fit.instance_shape(inst.id))
        assert np.abs(proj[vis] - mirrored.keypoints[vis]).max() < 0.05
    e = camera_errors(col, fit.cameras, include_mirrors=True)
    assert e["instances"] == 2 * len(col) and e["median_rotation_error_deg"] < 0.5


def test_proportions_are_absorbed():
    col = synthetic_collection(n=120, seed=1, proportions=0.1)  # noise-free, every object different
    fit = fit_class_cameras(col)
    e = camera_errors(col, fit.cameras)
    assert e["median_rotation_error_deg"] < 0.5
    # the fitted aspects follow each object's true proportions (up to the prior's shrinkage)
    true = np.log([i.truth.keypoints_3d[0] / class_shape()[0] for i in col.instances])
    est = np.log([fit.aspects[i.id] for i in col.instances])
    true -= true.mean(1, keepdims=True)  # product 1
    for k in range(3):
        assert np.corrcoef(true[:, k], est[:, k])[0, 1] > 0.85


def test_noisy_cameras_beat_the_rigid_fit_from_the_truth():
    col = synthetic_collection(n=120, seed=1, noise=0.4, proportions=0.1)
    e = camera_errors(col, estimate_cameras(col))
    # reference: the true mean shape resected from the TRUE cameras (rigid, like a class-mean fit)
    kp = np.stack([i.keypoints for i in col.instances])
    Rt = np.stack([i.truth.camera.R for i in col.instances])
    R, _, _, _ = resect(kp, class_shape().T, init_rotations=Rt)
    reference = float(np.median(angle(R, Rt)))
    assert e["median_rotation_error_deg"] < reference
    assert e["flip_share"] < 0.03


def test_no_missing_keypoints_uses_the_elevation_prior():
    col = synthetic_collection(n=60, seed=2, occlusion=False)
    fit = fit_class_cameras(col)
    e = camera_errors(col, fit.cameras)
    assert e["median_rotation_error_deg"] < 0.5 and e["flip_share"] == 0.0
    assert fit.reversal_score > 0  # median sine of the elevation


def test_reference_cameras_fix_frame_and_reversal():
    col = synthetic_collection(n=60, seed=3)
    ref = {i.id: i.truth.camera for i in col.instances[:10]}
    fit = fit_class_cameras(col, reference=ref)
    errs = [angle(fit.cameras[i.id].R, i.truth.camera.R) for i in col.instances]
    assert np.median(errs) < 0.5  # no global rotation needed
    inst = col.instances[20]
    vis = inst.visible()
    proj = fit.cameras[inst.id].project(fit.instance_shape(inst.id))
    assert np.abs(proj[vis] - inst.keypoints[vis]).max() < 0.05
    # references that are front/back reversed select the reversed solution
    D, Y = np.diag([1.0, 1.0, -1.0]), np.diag([1.0, -1.0, 1.0])
    rev = {k: Camera(D @ c.R @ Y, c.s, c.t) for k, c in ref.items()}
    fit_r = fit_class_cameras(col, reference=rev)
    errs_r = [angle(fit_r.cameras[i.id].R, D @ i.truth.camera.R @ Y) for i in col.instances]
    assert np.median(errs_r) < 0.5
    with pytest.raises(VvnError, match="no reference camera"):
        fit_class_cameras(col, reference={"nope": ref[col.instances[0].id]})


def test_instances_with_few_keypoints():
    col = synthetic_collection(n=60, seed=4)
    kp2 = col.instances[0].keypoints.copy()
    kp2[np.flatnonzero(~np.isnan(kp2[:, 0]))[2:]] = np.nan  # 2 visible
    kp3 = col.instances[1].keypoints.copy()
    kp3[np.flatnonzero(~np.isnan(kp3[:, 0]))[3:]] = np.nan  # 3 visible
    col.instances[0] = Instance(**{**col.instances[0].__dict__, "keypoints": kp2})
    col.instances[1] = Instance(**{**col.instances[1].__dict__, "keypoints": kp3})
    fit = fit_class_cameras(col)
    i0, i1 = col.instances[0].id, col.instances[1].id
    assert fit.cameras[i0] is None and fit.cameras[i0 + "~m"] is None
    assert np.isnan(fit.residuals[i0]) and fit.weights[i0] == 0.0
    assert fit.cameras[i1] is not None and fit.weights[i1] == 0.0  # fitted, but not shaping the mean
    e = camera_errors(col, fit.cameras)
    assert e["missing"] == 1 and e["instances"] == len(col) - 1


def test_only_well_observed_frames_shape_the_mean():
    """4 visible keypoints: fitted to the mean but not shaping it (default min_factorize 5), unless
    fewer than 3 instances have 5, when the threshold is lowered instead of failing."""
    col = synthetic_collection(n=40, seed=8)

    def keep(inst, n):
        kp = inst.keypoints.copy()
        kp[np.flatnonzero(~np.isnan(kp[:, 0]))[n:]] = np.nan
        return Instance(**{**inst.__dict__, "keypoints": kp})

    col.instances[0] = keep(col.instances[0], 4)
    fit = fit_class_cameras(col)
    i0 = col.instances[0].id
    assert fit.cameras[i0] is not None and fit.weights[i0] == 0.0
    assert fit.weights[col.instances[1].id] > 0
    assert fit_class_cameras(col, CameraSettings(min_factorize=4)).weights[i0] > 0
    few = Collection(col.class_name, col.keypoint_names, col.mirror_pairs, [keep(i, 4) for i in col.instances],
                     col.meta)
    fit4 = fit_class_cameras(few)
    assert all(fit4.weights[i.id] > 0 for i in few.instances[:5])
    errs = list(camera_errors(few, fit4.cameras)["errors_deg"].values())
    assert len(errs) == len(few) and np.median(errs) < 20


def test_degenerate_collections_raise():
    col = synthetic_collection(n=2, seed=5)
    with pytest.raises(VvnError, match="need at least 3"):
        fit_class_cameras(col)
    with pytest.raises(VvnError, match="rank|planar"):  # every keypoint in one plane
        fit_class_cameras(synthetic_collection(n=30, seed=6, flat=True, occlusion=False))
    with pytest.raises(VvnError, match="min_visible"):
        CameraSettings(min_visible=2)
    with pytest.raises(VvnError, match="starts"):
        CameraSettings(starts=("nope",))


def test_same_input_same_bytes():
    col = synthetic_collection(n=40, seed=7, noise=0.3)
    a, b = estimate_cameras(col), estimate_cameras(col)
    for k in a:
        assert a[k].R.tobytes() == b[k].R.tobytes() and a[k].t.tobytes() == b[k].t.tobytes()


def test_camera_errors_conventions(rigid):
    col, _ = rigid
    truth = {i.id: i.truth.camera for i in col.instances}
    e = camera_errors(col, truth)
    assert e["median_rotation_error_deg"] < 1e-5 and e["flip_share"] == 0.0
    # a global rotation of the estimated frame changes nothing
    G = viewpoint_to_rotation(40.0, 20.0, 10.0)
    rotated = {k: Camera(c.R @ G, c.s, c.t) for k, c in truth.items()}
    e2 = camera_errors(col, rotated)
    assert e2["p90_rotation_error_deg"] < 1e-4
    # a camera turned to the opposite azimuth is a 180-degree error and a front/back flip
    inst = col.instances[0]
    a, el, th = rotation_to_viewpoint(inst.truth.camera.R)
    bad = dict(truth)
    bad[inst.id] = Camera(viewpoint_to_rotation(a + 180.0, el, th), 1.0, np.zeros(2))
    e3 = camera_errors(col, bad)
    assert np.isclose(e3["errors_deg"][inst.id], angle(viewpoint_to_rotation(a + 180.0, el, th), inst.truth.camera.R))
    assert np.isclose(e3["flip_share"], 1.0 / len(col))
    with pytest.raises(VvnError, match="no instance"):
        camera_errors(col, {})


def test_mirrored_camera():
    cam = Camera(viewpoint_to_rotation(30.0, 10.0, 5.0), 2.0, np.array([3.0, 4.0]))
    m = cam.mirrored(20)
    assert np.allclose(m.t, [16.0, 4.0]) and np.isclose(np.linalg.det(m.R), 1.0)
    assert np.allclose(m.mirrored(20).R, cam.R) and np.allclose(m.mirrored(20).t, cam.t)
    X = np.array([[0.1, -0.2, 0.3], [0.0, 0.5, -0.4]])
    XM = X * [-1.0, 1.0, 1.0]
    # the mirrored camera sees the mirrored object at x' = W - 1 - x with the same depth
    a, b = cam.to_camera_frame(X), m.to_camera_frame(XM)
    assert np.allclose(b[:, 0], 19 - a[:, 0]) and np.allclose(b[:, 1:], a[:, 1:])


# ----------------------------------------------------------------------------------------------
# CLI


def test_cli_stores_cameras_and_reports_errors(tmp_path):
    col = synthetic_collection(n=30, seed=8)
    path = save_collection(col, tmp_path / "col")
    res = CliRunner().invoke(main, ["cameras", str(path), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["instances"] == 30 and out["with_camera"] == 30
    assert out["median_rotation_error_deg"] < 0.5
    for key in ("p90_rotation_error_deg", "flip_share"):
        assert key in out
    loaded = load_collection(path)
    expected = estimate_cameras(col)
    for inst in loaded.instances:
        assert inst.camera is not None
        assert np.allclose(inst.camera.R, expected[inst.id].R, atol=1e-9)
        assert np.allclose(loaded.mirrored(inst).camera.R, expected[inst.id + "~m"].R, atol=1e-9)
    res = CliRunner().invoke(main, ["cameras", str(path)])  # cameras stored: replacing them needs --overwrite
    assert res.exit_code == 2 and "already has cameras (use --overwrite" in res.output
    res = CliRunner().invoke(main, ["cameras", str(path), "--overwrite"])
    assert res.exit_code == 0 and "median" in res.output
    assert out["hidden_keypoints"] == {"on": False, "moved": 0}  # auto: off for a collection not of renders
    res = CliRunner().invoke(main, ["cameras", str(path), "--overwrite", "--hidden-keypoints", "on", "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["hidden_keypoints"] == {"on": True, "moved": 0}


def test_hidden_keypoints_setting_by_source():
    from vvn.cameras import hidden_keypoints_on

    auto = CameraSettings()
    assert hidden_keypoints_on(auto, {"source": "cad"}) and hidden_keypoints_on(auto, {"source": "procedural"})
    assert not hidden_keypoints_on(auto, {"source": "coco"}) and not hidden_keypoints_on(auto, None)
    assert hidden_keypoints_on(CameraSettings(hidden_keypoints="on"), {"source": "coco"})
    assert not hidden_keypoints_on(CameraSettings(hidden_keypoints="off"), {"source": "cad"})
    with pytest.raises(VvnError, match="hidden_keypoints"):
        CameraSettings(hidden_keypoints=True)


def test_cli_without_truth(tmp_path):
    col = synthetic_collection(n=20, seed=9)
    col.instances = [Instance(**{**i.__dict__, "truth": None}) for i in col.instances]
    path = save_collection(col, tmp_path / "real")
    res = CliRunner().invoke(main, ["cameras", str(path), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert {k: out[k] for k in ("instances", "with_camera")} == {"instances": 20, "with_camera": 20}
    assert out["checks"]["mirror_pairs"]["flip_rate"] == 0.0  # truth-free checks replace the truth errors
    assert all(i.camera is not None for i in load_collection(path).instances)


def test_cli_bad_directory(tmp_path):
    res = CliRunner().invoke(main, ["cameras", str(tmp_path / "missing")])
    assert res.exit_code == 2
    assert "not a collection directory" in res.output


def _box_view(R, size=(200, 300)):
    """A box's 8 corners (length along x) seen by R: (corners (8, 3), keypoints (8, 2), mask (H, W),
    camera); the mask is the filled image of the whole box, the keypoints those of the 4 nearest corners."""
    from scipy.spatial import Delaunay

    X = np.array([[sx * 0.5, sy * 0.2, sz * 0.15] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    cam = Camera(R, 200.0, np.array([size[1] / 2, size[0] / 2]))
    q = cam.project(X)
    gy, gx = np.mgrid[0:size[0], 0:size[1]]
    mask = (Delaunay(q).find_simplex(np.stack([gx.ravel(), gy.ravel()], 1)) >= 0).reshape(size)
    kp = q.copy()
    kp[np.argsort(X @ R[2])[4:]] = np.nan  # the 4 farther corners hidden
    return X, kp, mask, cam


def test_hidden_keypoints_inside_the_mask_find_the_camera():
    """A view of a box's end: its 4 visible corners (one face, a plane) differ from those a camera
    turned 25 degrees in azimuth sees by a foreshortening of 9% only, but that camera puts the far
    corners outside the mask; the check searches again and finds the true camera. A camera that
    keeps them inside is kept as is (the same object)."""
    from vvn.cameras import _hold_hidden_keypoints

    R = viewpoint_to_rotation(90.0, 5.0, 0.0)
    X, kp, mask, cam = _box_view(R)
    vis = np.isfinite(kp).all(1)
    ys, xs = np.nonzero(mask)
    diag = float(np.hypot(np.ptp(xs) + 1, np.ptp(ys) + 1))
    wrong_R = viewpoint_to_rotation(65.0, 5.0, 0.0)
    wrong = Camera(wrong_R, 200.0, cam.t)
    fixed, r = _hold_hidden_keypoints(kp, mask, wrong, X, vis, ~vis, 0.01, 0.02, diag)
    assert angle(wrong_R, R) > 20.0
    assert fixed is not wrong and angle(fixed.R, R) < 1.0
    assert r < 1e-3 and np.allclose(fixed.project(X[vis]), kp[vis], atol=0.5)
    same, r_same = _hold_hidden_keypoints(kp, mask, cam, X, vis, ~vis, 0.01, 0.02, diag)
    assert same is cam and np.isnan(r_same)
    with pytest.raises(VvnError, match="hidden_margin"):
        CameraSettings(hidden_margin=-0.1)


def test_hidden_keypoint_check_leaves_consistent_frames_alone():
    """Frames with 4 visible keypoints whose hidden ones already project inside their mask (here the
    whole image but a border) keep exactly the cameras of the keypoint fit alone."""
    col = synthetic_collection(n=40, seed=8)

    def keep(inst, n):
        kp = inst.keypoints.copy()
        kp[np.flatnonzero(~np.isnan(kp[:, 0]))[n:]] = np.nan
        return Instance(**{**inst.__dict__, "keypoints": kp})

    col.instances[:6] = [keep(i, 4) for i in col.instances[:6]]
    on = fit_class_cameras(col, CameraSettings(hidden_keypoints="on"))
    off = fit_class_cameras(col, CameraSettings(hidden_keypoints="off"))
    assert on.hidden_moved == [] and off.hidden_moved == []
    for inst in col.instances:
        assert np.array_equal(on.cameras[inst.id].R, off.cameras[inst.id].R)
