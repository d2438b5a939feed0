"""Network-centered factorization on exact and noisy correspondences; resampling; xy-snapping."""

from __future__ import annotations

import numpy as np
import pytest

from vvn.collection import Camera, mirror_instance
from vvn.errors import VvnError
from vvn.evaluate.reconstruction import score_points
from vvn.geometry.rotations import rotation_angle_deg, rotation_z, viewpoint_to_rotation
from vvn.reconstruct.observation import TargetView
from vvn.reconstruct.recon import (
    ReconstructionSettings,
    anchored_factorization,
    appearance_descriptor,
    method_settings,
    mirror_rotation,
    resampling_weights,
    snapping_default,
    solve_views,
    xy_snap,
)

from recon_scene import make_instance

PERM = np.array([1, 0, 3, 2, 4, 5, 6, 7])


def _grid(inst, stride=8):
    ys, xs = np.mgrid[stride // 2:inst.height:stride, stride // 2:inst.width:stride]
    pos = np.stack([xs.ravel(), ys.ravel()], 1).astype(float)
    return pos[inst.mask[pos[:, 1].astype(int), pos[:, 0].astype(int)]]


def _views(tgt, scene, noise=0.0, seed=0, mirror=True):
    """Target (and mirror) views with exact (or noisy) correspondences, original pixel frames."""
    rng = np.random.default_rng(seed)
    insts = [tgt] + ([mirror_instance(tgt, PERM)] if mirror else [])
    views, truth = [], []
    for k, inst in enumerate(insts):
        pos = _grid(inst)
        X = inst.truth.visible_points[pos[:, 1].astype(int), pos[:, 0].astype(int)].astype(float)
        m = scene.project(X) + noise * rng.normal(size=(len(scene.cameras), len(pos), 2))
        src = np.stack([tgt.width - 1 - pos[:, 0], pos[:, 1]], 1) if k else None
        views.append(TargetView(pos, m, mirror_of=0 if k else None, sources=src, name=inst.id))
        truth.append(X)
    return views, truth


def _score(vr, views, tgt):
    pts = vr.cameras[0].to_camera_frame(vr.object_points)
    pos = np.concatenate([views[t].positions[vr.index[vr.view == t]] for t in range(len(views))])
    return score_points(pts, pos, vr.view == 1, vr.view == 0, tgt.truth)


def _weights(tgt, scene, T=2, settings=ReconstructionSettings()):
    R = tgt.truth.camera.R
    Rt = np.stack([R, mirror_rotation(R)])[:T]
    return resampling_weights(Rt, scene.rotations, int((~scene.mirrored).sum()), settings).weights


@pytest.mark.parametrize("solver", ["anchored", "factorize"])
def test_exact_correspondences_recover_the_surface(scene, target, solver):
    """Bound: with exact matches every point is within 1e-3 (anchored: 1e-5) of the bbox diagonal."""
    views, _ = _views(target, scene)
    st = ReconstructionSettings(solver=solver)
    vr = solve_views(views, scene.keypoints, scene.rotations, _weights(target, scene), st)
    sc = _score(vr, views, target)
    bound = 1e-5 if solver == "anchored" else 1e-3
    assert sc.point_error < bound and sc.depth_error < bound
    assert sc.chamfer < 0.01  # the floor of stride-8 grid samples against the dense surface
    assert sc.rotation_deg < 0.05 and abs(sc.scale - 1) < 1e-3
    assert vr.residual < (1e-3 if solver == "anchored" else 0.05)
    # the target camera is the true one (no depth reversal, no frame rotation)
    assert rotation_angle_deg(vr.cameras[0].R @ target.truth.camera.R.T) < 0.05
    # both views are complete: every grid point was reconstructed
    assert len(vr.view) == sum(v.n_points for v in views)


def test_noisy_correspondences_small_error(scene, target):
    """Bound: 1 px Gaussian match noise gives a depth error under 1% of the bbox diagonal."""
    views, _ = _views(target, scene, noise=1.0, seed=1)
    vr = solve_views(views, scene.keypoints, scene.rotations, _weights(target, scene))
    sc = _score(vr, views, target)
    assert sc.depth_error < 0.01 and sc.point_error < 0.015 and sc.rotation_deg < 2.0
    # the flat baseline is far worse on this object
    tp = vr.cameras[0].to_camera_frame(vr.object_points)[vr.view == 0]
    tp[:, 2] = tp[:, 2].mean()
    flat = score_points(tp, views[0].positions[vr.index[vr.view == 0]], np.zeros(len(tp), bool),
                        np.ones(len(tp), bool), target.truth)
    assert flat.depth_error > 4 * sc.depth_error


def test_several_target_images_each_their_own_block(scene):
    """Two images of the same object (and a mirror): all blocks land on the true surface."""
    a = make_instance("a", 20.0, 10.0)
    b = make_instance("b", 110.0, 20.0)
    va, _ = _views(a, scene)
    vb, _ = _views(b, scene, mirror=False)
    views = va + vb
    R = np.stack([a.truth.camera.R, mirror_rotation(a.truth.camera.R), b.truth.camera.R])
    w = resampling_weights(R, scene.rotations, 20).weights
    vr = solve_views(views, scene.keypoints, scene.rotations, w)
    assert set(vr.view.tolist()) == {0, 1, 2}
    # view 2's points, expressed in view 0's camera frame, match their truth there
    Xb = b.truth.visible_points[views[2].positions[:, 1].astype(int), views[2].positions[:, 0].astype(int)]
    got = vr.cameras[0].to_camera_frame(vr.object_points[vr.view == 2])
    want = a.truth.camera.to_camera_frame(Xb.astype(float))
    off = (want - got).mean(0)
    assert np.abs(want - got - off).max() < 1e-3
    assert abs(off[0]) < 1e-3 and abs(off[1]) < 1e-3  # xy agree exactly; depth up to the common offset
    assert rotation_angle_deg(vr.cameras[2].R @ b.truth.camera.R.T) < 0.05


def test_resampling_weights(scene, target):
    R = target.truth.camera.R
    Rt = np.stack([R, mirror_rotation(R)])
    N = int((~scene.mirrored).sum())
    st = ReconstructionSettings(neighbour_angles=(30.0, 60.0))
    rs = resampling_weights(Rt, scene.rotations, 600, st)
    assert rs.weights.shape == (2 + len(scene.cameras),)
    assert np.allclose(rs.weights[:2], 0.05 * 600)
    nb = sorted({j for n in rs.neighbours for j in n})
    assert all(len(n) == 4 for n in rs.neighbours)
    assert np.allclose(rs.weights[2 + np.array(nb)], 0.02 * 600)
    others = np.setdiff1d(np.arange(len(scene.cameras)), nb)
    assert np.allclose(rs.weights[2 + others], 1.0)
    for t, n in enumerate(rs.neighbours):
        ang = rotation_angle_deg(Rt[t] @ np.swapaxes(scene.rotations[list(n)], 1, 2))
        assert np.all((ang >= 30) & (ang <= 60))
    # small collections: weights never drop below 1
    assert np.all(resampling_weights(Rt, scene.rotations, N, st).weights >= 1.0)
    # off: all ones
    off = resampling_weights(Rt, scene.rotations, 600, method_settings("no_resampling"))
    assert np.all(off.weights == 1.0) and off.neighbours == ((), ())


def test_neighbours_chosen_by_appearance():
    rots = np.stack([viewpoint_to_rotation(a, 0.0) for a in (0, 10, 35, 40, 45, 50, 55, 75, 180)])
    app = np.eye(9)
    target_app = np.eye(9)[[5]] * 0.9 + 0.1 * np.eye(9)[[3]]  # closest to 5, then 3
    st = ReconstructionSettings(neighbours=2)
    rs = resampling_weights(rots[:1], rots, 100, st, target_app, app)
    assert rs.neighbours == ((5, 3),)
    # a function giving the candidates' descriptors works the same (and is asked only candidates)
    asked = []

    def f(idx):
        asked.append(sorted(idx.tolist()))
        return app[idx]

    rs2 = resampling_weights(rots[:1], rots, 100, st, target_app, f)
    assert rs2.neighbours == rs.neighbours and asked == [[2, 3, 4, 5, 6]]
    # nothing in range: the images closest to the range (75 and 10 degrees away) fill up
    rs3 = resampling_weights(rots[:1], rots[[0, 1, 7, 8]], 100, st)
    assert sorted(rs3.neighbours[0]) == [1, 2]


def test_appearance_descriptor():
    d = np.random.default_rng(0).random((50, 16)).astype(np.float32)
    a = appearance_descriptor(d)
    assert a.shape == (16 * 17 // 2,) and np.isclose(np.linalg.norm(a), 1.0)
    assert np.allclose(a, appearance_descriptor(d[::-1]))  # orderless
    assert appearance_descriptor(np.random.default_rng(1).random((20, 300))).shape == (600,)
    with pytest.raises(VvnError):
        appearance_descriptor(np.zeros((0, 4)))


def test_xy_snap_semantics():
    rng = np.random.default_rng(0)
    R = viewpoint_to_rotation(30, 10, 0)
    cam = Camera(R, 2.0, np.array([5.0, 7.0]))
    pos = rng.uniform(0, 50, size=(6, 2))
    N = 3
    v0 = TargetView(pos, np.zeros((N, 6, 2)))
    src = pos[[2, 0, 5]] + 0.3  # mirror points came from near target points 2, 0, 5
    v1 = TargetView(rng.uniform(0, 50, size=(3, 2)), np.zeros((N, 3, 2)), mirror_of=0, sources=src)
    X = rng.normal(size=(9, 3))
    view = np.array([0] * 6 + [1] * 3)
    index = np.array(list(range(6)) + [0, 1, 2])
    cams = [cam, Camera(mirror_rotation(R), 1.5, np.zeros(2))]
    Y = xy_snap(X, view, index, [v0, v1], cams)
    # target points project exactly onto their grid positions, their depth is kept
    assert np.allclose(cam.project(Y[:6]), pos)
    assert np.allclose(cam.depth(Y[:6]), cam.depth(X[:6]))
    # mirror points moved by their originals' offsets, in the target's image plane
    d = pos - cam.project(X[:6])
    assert np.allclose(cam.project(Y[6:]) - cam.project(X[6:]), d[[2, 0, 5]])
    assert np.allclose(cam.depth(Y[6:]), cam.depth(X[6:]))


def test_snapping_defaults_and_methods():
    assert not snapping_default("aeroplane") and not snapping_default("bicycle") and snapping_default("car")
    st = ReconstructionSettings()
    assert st.snap("car") and not st.snap("aeroplane")
    assert ReconstructionSettings(snapping=True).snap("bicycle")
    assert not method_settings("no_snapping").snap("car") and method_settings("snapping").snap("aeroplane")
    assert not method_settings("no_mirror").mirror and not method_settings("no_inliers").inliers
    with pytest.raises(VvnError, match="unknown reconstruction method"):
        method_settings("bogus")
    with pytest.raises(VvnError, match="solver"):
        ReconstructionSettings(solver="magic")
    with pytest.raises(VvnError, match="neighbour_angles"):
        ReconstructionSettings(neighbour_angles=(60, 30))


def test_unmatched_points_and_lonely_inliers_are_dropped(scene, target):
    views, _ = _views(target, scene)
    m = views[0].matches.copy()
    m[:, :3] = np.nan  # three target points matched nowhere
    v0 = TargetView(views[0].positions, m)
    kp = scene.keypoints.copy()
    kp[1:, 6] = np.nan  # keypoint 6 seen in one image only: its inlier columns cannot be used
    vr = solve_views([v0, views[1]], kp, scene.rotations, _weights(target, scene))
    kept = vr.index[vr.view == 0]
    assert not np.isin([0, 1, 2], kept).any() and len(kept) == v0.n_points - 3
    with pytest.raises(VvnError, match="fewer than 3 of its points"):
        solve_views([TargetView(v0.positions, np.full_like(m, np.nan))], kp, scene.rotations)


def test_anchored_factorization_needs_an_anchor():
    W = np.random.default_rng(0).normal(size=(8, 6))
    with pytest.raises(VvnError, match="known rotation"):
        anchored_factorization(W, np.ones(4), np.full((4, 3, 3), np.nan))


def test_deterministic(scene, target):
    views, _ = _views(target, scene, noise=0.5, seed=3)
    a = solve_views(views, scene.keypoints, scene.rotations, _weights(target, scene))
    b = solve_views(views, scene.keypoints, scene.rotations, _weights(target, scene))
    assert np.array_equal(a.object_points, b.object_points)


def test_robust_loss_resists_gross_match_errors(scene, target):
    """Bound: 25% of the matches replaced by random points -> depth error < 0.5% (least squares: > 5%)."""
    views, _ = _views(target, scene, noise=1.0, seed=0)
    rng = np.random.default_rng(0)
    for v in views:
        bad = rng.random(v.matches.shape[:2]) < 0.25
        v.matches[bad] = rng.uniform(0, 300, size=(int(bad.sum()), 2))
    w = _weights(target, scene)
    robust = _score(solve_views(views, scene.keypoints, scene.rotations, w), views, target)
    ls = _score(solve_views(views, scene.keypoints, scene.rotations, w, ReconstructionSettings(robust_scale=None)),
                views, target)
    assert robust.depth_error < 0.005 and robust.point_error < 0.005
    assert ls.depth_error > 0.05


def test_anchored_tolerates_noisy_network_cameras(scene, target):
    """Bound: network rotations off by ~3 degrees -> depth error < 0.5%, tilt < 1 degree."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    pert = Rotation.from_rotvec(rng.normal(size=(len(scene.cameras), 3)) * np.deg2rad(3.0) / np.sqrt(3)).as_matrix()
    views, _ = _views(target, scene, noise=1.0, seed=4)
    sc = _score(solve_views(views, scene.keypoints, pert @ scene.rotations, _weights(target, scene)), views, target)
    assert sc.depth_error < 0.005 and sc.rotation_deg < 1.0


@pytest.mark.parametrize("mirror", [True, False])
def test_target_yaw_recovers_a_turned_docking_camera(scene, target, mirror):
    """Docked with a camera turned 8 degrees about the object's up axis (its mirror turned the other
    way), exact matches: held, the cameras stay as given; with ``target_yaw`` the shared yaw is
    fitted back (within 0.1 degree) and the shape is the true one again."""
    views, _ = _views(target, scene, mirror=mirror)
    R = target.truth.camera.R
    turn = rotation_z(np.deg2rad(8.0))
    given = np.stack([R @ turn.T, mirror_rotation(R) @ turn])[: len(views)]
    assert np.allclose(mirror_rotation(R @ turn.T), mirror_rotation(R) @ turn)  # M Rz(a) M = Rz(-a)
    w = _weights(target, scene, T=len(views))
    held = solve_views(views, scene.keypoints, scene.rotations, w, target_rotations=given)
    assert np.allclose(held.cameras[0].R, given[0])
    fit = solve_views(views, scene.keypoints, scene.rotations, w, ReconstructionSettings(target_yaw=20.0),
                      target_rotations=given)
    for t in range(len(views)):
        true_t = R if t == 0 else mirror_rotation(R)
        assert rotation_angle_deg(fit.cameras[t].R @ true_t.T) < 0.1
    assert _score(fit, views, target).point_error < 1e-3 < _score(held, views, target).point_error


def test_target_yaw_bound_and_setting():
    with pytest.raises(VvnError, match="target_yaw"):
        ReconstructionSettings(target_yaw=0.0)
    with pytest.raises(VvnError, match="target_yaw"):
        ReconstructionSettings(target_yaw=float("nan"))
    assert ReconstructionSettings().target_yaw is None  # held at the docking camera (the default)
