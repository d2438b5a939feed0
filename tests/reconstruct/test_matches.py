"""Match treatment before the observation matrix: cycle consistency, warp de-biasing, anchored targets."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.geometry.rotations import rotation_angle_deg, viewpoint_to_rotation
from vvn.geometry.warps import fit_keypoint_warp
from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
from vvn.reconstruct.matches import cycle_consistency, cycle_filter, edge_csr, warp_debias
from vvn.reconstruct.pipeline import treat_matches

from recon_scene import exact_alignment, make_network


def _three_images():
    """3 images of 4 nodes each on a line x = 10 * point; edges map point p to point p (consistent)."""
    offsets = np.array([0, 4, 8, 12])
    positions = np.stack([np.tile(np.arange(4) * 10.0, 3), np.zeros(12)], axis=1)
    src, dst = [], []
    for j in range(3):
        for k in range(3):
            if j != k:
                for p in range(4):
                    src.append(offsets[j] + p)
                    dst.append(offsets[k] + p)
    return offsets, positions, np.array(src), np.array(dst)


def test_edge_csr_holds_both_directions():
    indptr, indices = edge_csr(3, np.array([0, 0]), np.array([1, 2]))
    assert indptr.tolist() == [0, 2, 3, 4]
    assert indices.tolist() == [1, 2, 0, 0]
    indptr, indices = edge_csr(3, np.array([0, 0]), np.array([1, 2]), symmetric=False)
    assert indptr.tolist() == [0, 2, 2, 2] and indices.tolist() == [1, 2]


def test_cycle_filter_drops_a_planted_inconsistent_match_and_keeps_the_others():
    offsets, positions, src, dst = _three_images()
    csr = edge_csr(12, src, dst, symmetric=False)
    # target points 0..3 match point p in every image; point 2's match in image 1 is planted at point 0
    index = np.tile(np.arange(4), (3, 1))
    index[1, 2] = 0
    loc = positions[offsets[:3, None] + index]
    agree, checks = cycle_consistency(index, offsets, positions, csr, tol=1.0)
    assert checks[1, 2] == 2 and agree[1, 2] == 0  # both edges out of the planted match disagree
    assert agree[0, 2] == 1 and checks[0, 2] == 2  # image 0's edge into image 1 lands away from the plant
    assert (agree[:, [0, 1, 3]] == checks[:, [0, 1, 3]]).all()
    out = cycle_filter(loc, index, offsets, positions, csr, tol=1.0, min_share=0.75, min_checks=2)
    dropped = np.isnan(out).any(axis=2)
    # the planted match goes; at this strict share so do the two matches it disagrees with (1 of 2)
    assert dropped[:, 2].all()
    assert not dropped[:, [0, 1, 3]].any()
    assert np.array_equal(out[~dropped], loc[~dropped])
    # at share 0.5 only the planted one (0 of 2 agree) goes
    out = cycle_filter(loc, index, offsets, positions, csr, tol=1.0, min_share=0.5, min_checks=2)
    assert np.isnan(out).any(axis=2).sum() == 1 and np.isnan(out[1, 2]).all()
    # a tolerance covering the plant's offset (20 px) keeps everything; too few checks keep it too
    assert np.isfinite(cycle_filter(loc, index, offsets, positions, csr, tol=25.0)).all()
    assert np.isfinite(cycle_filter(loc, index, offsets, positions, csr, tol=1.0, min_checks=3)).all()


def test_cycle_check_ignores_unmatched_points():
    offsets, positions, src, dst = _three_images()
    csr = edge_csr(12, src, dst)
    index = np.tile(np.arange(4), (3, 1))
    index[2, :] = -1
    agree, checks = cycle_consistency(index, offsets, positions, csr, tol=1.0)
    assert (checks[2] == 0).all() and (checks[:2] == 2).all() and (agree == checks).all()


def _affine_images(rng):
    """Keypoints of 3 images related by affine maps (so every keypoint warp is that affine map)."""
    kd = rng.uniform(0, 150, size=(8, 2))
    A = [np.eye(2), np.array([[0.8, 0.1], [-0.05, 1.1]]), np.array([[1.2, -0.2], [0.1, 0.9]])]
    b = [np.zeros(2), np.array([5.0, -3.0]), np.array([-10.0, 4.0])]
    kp = np.stack([kd @ a.T + t for a, t in zip(A, b)])
    boxes = np.tile([0.0, 0.0, 150.0, 150.0], (3, 1))
    R = np.stack([viewpoint_to_rotation(az, 10.0, 0.0) for az in (0.0, 40.0, 120.0)])
    return kp, boxes, R, A, b


def test_warp_debias_recovers_matches_pulled_towards_the_warp():
    rng = np.random.default_rng(0)
    kp, boxes, R, A, b = _affine_images(rng)
    T = 30
    md = rng.uniform(20, 130, size=(T, 2))
    truth = rng.uniform(0, 150, size=(3, T, 2))
    truth[0] = md
    c0 = 0.5
    theta = rotation_angle_deg(R @ R[0].T)
    loc = truth.copy()
    for n in (1, 2):
        w = fit_keypoint_warp(kp[0], kp[n], boxes[0], boxes[n])(md)
        assert np.allclose(w, md @ A[n].T + b[n])  # the keypoint warp is the affine map
        c = c0 * (1 - theta[n] / 180)
        loc[n] = (1 - c) * truth[n] + c * w
    loc[2, 3] = np.nan
    out = warp_debias(loc, 0, kp, boxes, R, c0)
    ok = np.isfinite(loc).all(2)
    assert np.allclose(out[ok], truth[ok], atol=1e-9)
    assert np.isnan(out[2, 3]).all()
    assert np.array_equal(out[0], loc[0])  # the docking image itself is unchanged
    assert np.array_equal(warp_debias(loc, 0, kp, boxes, R, 0.0), loc, equal_nan=True)
    with pytest.raises(VvnError, match="warp_debias"):
        warp_debias(loc, 0, kp, boxes, R, 1.0)


def test_off_settings_leave_the_matches_as_aligned(scene, target):
    net = make_network(scene)
    al, _, _ = exact_alignment(target, scene, net, noise=2.0)
    loc = al.original.location
    assert treat_matches(net, al.original, loc, ReconstructionSettings()) is loc


def test_anchor_targets_holds_the_docking_rotation(scene, target):
    net = make_network(scene)
    al, descs, _ = exact_alignment(target, scene, net, noise=1.0)
    R5 = viewpoint_to_rotation(40.0, 15.0, 2.0)  # the target is seen at (35, 15, 2): 5 degrees off
    o = replace(al.original, rotation=R5)
    al5 = replace(al, original=o)
    rec = reconstruct_from_alignment(net, al5, target.image, ReconstructionSettings(anchor_targets=True),
                                     descriptors=descs)
    assert rotation_angle_deg(rec.camera.R @ R5.T) < 1e-9
    assert ReconstructionSettings().anchor_targets  # the default since issue 13
    free = reconstruct_from_alignment(net, al5, target.image, ReconstructionSettings(anchor_targets=False),
                                      descriptors=descs)
    assert rotation_angle_deg(free.camera.R @ target.truth.camera.R.T) < 1.0  # fitted: back to the truth


def test_new_settings_are_validated():
    for kw, word in (({"cycle_tol": 0.0}, "cycle_tol"), ({"cycle_min_share": 1.5}, "cycle_min_share"),
                     ({"warp_debias": 1.0}, "warp_debias"), ({"warp_debias": -0.1}, "warp_debias"),
                     ({"min_view_angle": 0.0}, "min_view_angle"), ({"min_view_angle": 180.0}, "min_view_angle")):
        with pytest.raises(VvnError, match=word):
            ReconstructionSettings(**kw)


def test_min_view_angle_leaves_out_the_near_views(scene, target):
    from vvn.evaluate.reconstruction import score_reconstruction

    net = make_network(scene)
    al, descs, _ = exact_alignment(target, scene, net, noise=0.5)
    ang = rotation_angle_deg(np.asarray(net.rotations) @ al.original.rotation.T)
    near = ang < 40
    assert near.any() and (~near).sum() >= 3
    # the near views' matches of the target view are flattened onto the 2D warp (here: the match
    # in image n is the target point's own position, scaled into n's frame): only they are wrong
    o = al.original
    loc = o.location.copy()
    loc[near] = o.positions[None] * 0.8
    bad = replace(al, original=replace(o, location=loc))
    # with the mild robust loss and all matches (the defaults before session 6) the near views weigh
    # in; the defaults' tighter loss would down-weight them by itself and hide the setting's effect
    base = ReconstructionSettings(robust_scale=10.0, match_quantile=None)
    paper = reconstruct_from_alignment(net, bad, target.image, base, descriptors=descs)
    cut = reconstruct_from_alignment(net, bad, target.image, replace(base, min_view_angle=40.0),
                                     descriptors=descs)
    e_paper = score_reconstruction(paper, target.truth).depth_error
    e_cut = score_reconstruction(cut, target.truth).depth_error
    assert e_cut < 0.5 * e_paper


def test_anisotropic_network_frames_absorb_a_per_view_squeeze(scene, target):
    from vvn.evaluate.reconstruction import score_reconstruction

    net = make_network(scene)
    al, descs, _ = exact_alignment(target, scene, net, noise=0.2)
    # every network image's matches squeezed along its image x by 0.8 about the image centre (75 px)
    views = []
    for o in (al.original, al.mirror):
        loc = o.location.copy()
        loc[..., 0] = 75.0 + 0.8 * (loc[..., 0] - 75.0)
        views.append(replace(o, location=loc))
    sq = replace(al, original=views[0], mirror=views[1])
    base = ReconstructionSettings(inliers=False)
    one = reconstruct_from_alignment(net, sq, target.image, base, descriptors=descs)
    two = reconstruct_from_alignment(net, sq, target.image, replace(base, anisotropic_network=True),
                                     descriptors=descs)
    e_one = score_reconstruction(one, target.truth).depth_error
    e_two = score_reconstruction(two, target.truth).depth_error
    assert e_two < 0.5 * e_one


def test_off_settings_reproduce_the_reconstruction_bit_for_bit(scene, target):
    net = make_network(scene)
    al, descs, _ = exact_alignment(target, scene, net, noise=1.0)
    st = ReconstructionSettings(anchor_targets=False)
    a = reconstruct_from_alignment(net, al, target.image, st, descriptors=descs)
    b = reconstruct_from_alignment(net, al, target.image, replace(st, cycle_tol=None, warp_debias=0.0,
                                                                  min_view_angle=None, anisotropic_network=False),
                                   descriptors=descs)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.camera.R, b.camera.R)
