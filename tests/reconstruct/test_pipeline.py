"""reconstruct_from_alignment: frames, colours, mirror handling, the flat baseline."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.evaluate.reconstruction import score_reconstruction
from vvn.geometry.rotations import rotation_angle_deg
from vvn.reconstruct import (
    ReconstructionSettings,
    flat_reconstruction,
    method_settings,
    reconstruct_from_alignment,
)

from recon_scene import exact_alignment, make_network


@pytest.fixture(scope="module")
def setup(scene, target):
    net = make_network(scene)
    al, descs, _ = exact_alignment(target, scene, net)
    return net, al, descs


def test_exact_alignment_gives_the_true_surface_in_the_original_frame(setup, target):
    net, al, descs = setup
    rec = reconstruct_from_alignment(net, al, target.image, descriptors=descs)
    sc = score_reconstruction(rec, target.truth)
    # bound: the evaluator's raster truth (bilinear between pixel centres) limits this to ~1e-3
    assert sc.point_error < 1e-3 and sc.depth_error < 1e-3 and sc.chamfer < 0.01
    assert abs(sc.scale - 1.0) < 3e-3  # the frame is the image's own pixels: nothing to rescale
    cam, true = rec.camera, target.truth.camera
    assert rotation_angle_deg(cam.R @ true.R.T) < 0.01
    # the camera maps the object points onto the points (scale and units of the shape are a gauge)
    assert np.allclose(cam.project(rec.object_points), rec.points[:, :2])
    assert np.allclose(cam.s * cam.depth(rec.object_points), rec.points[:, 2])
    # target points are snapped onto their grid positions, in original pixels
    o = al.original
    tgt = rec.target
    assert np.allclose(rec.points[tgt, :2], o.positions[rec.index[tgt]] / o.feature_scale + o.feature_offset)
    assert np.allclose(rec.positions[tgt], rec.points[tgt, :2])
    # colours come from the image at the point's pixel (mirror points: the mirrored pixel)
    W = target.width
    for k in np.flatnonzero(tgt)[:20].tolist() + np.flatnonzero(rec.mirror)[:20].tolist():
        x, y = rec.positions[k]
        if rec.mirror[k]:
            x = W - 1 - x
        assert np.array_equal(rec.colours[k], target.image[int(round(y)), int(round(x))])
    assert rec.mirror.sum() == al.mirror.num_points and tgt.sum() == o.num_points
    assert all(n in net.object_ids for ns in rec.neighbours for n in ns)
    json.dumps(rec.summary())


def test_mirror_off_and_flat(setup, target):
    net, al, descs = setup
    rec = reconstruct_from_alignment(net, al, target.image, method_settings("no_mirror"), descriptors=descs)
    assert not rec.mirror.any() and rec.view_names == (al.original.test_id,)
    full = reconstruct_from_alignment(net, al, target.image, descriptors=descs)
    flat = flat_reconstruction(full)
    assert flat.method == "flat" and not flat.mirror.any() and len(flat) == int(full.target.sum())
    assert np.allclose(flat.points[:, 2], flat.points[0, 2])
    assert np.allclose(flat.points[:, :2], full.positions[full.target])
    # object points agree with the camera
    pts = np.concatenate([flat.camera.project(flat.object_points),
                          (flat.camera.s * flat.camera.depth(flat.object_points))[:, None]], 1)
    assert np.allclose(pts, flat.points)
    sf = score_reconstruction(flat, target.truth)
    sc = score_reconstruction(full, target.truth)
    assert sf.depth_error > 0.02 and sc.depth_error < 1e-3


def test_noisy_alignment_and_no_descriptors(scene, target):
    net = make_network(scene, seed=1)
    al, _, _ = exact_alignment(target, scene, net, noise=1.0, seed=2)
    rec = reconstruct_from_alignment(net, al, target.image, ReconstructionSettings(), descriptors=None)
    sc = score_reconstruction(rec, target.truth)
    assert sc.depth_error < 0.01
    assert all(len(n) == 4 for n in rec.neighbours)


def test_mismatched_alignment(setup, target):
    net, al, descs = setup
    bad = replace(al.original, location=al.original.location[:-1])
    with pytest.raises(VvnError, match="network objects"):
        reconstruct_from_alignment(net, replace(al, original=bad), target.image)


def test_two_images_of_the_same_object(scene, target):
    """Each image and its mirror get their own blocks; all land on the truth in image 0's frame."""
    from recon_scene import make_instance

    from vvn.evaluate.reconstruction import fit_scale_translation

    other = make_instance("other_v000", 120.0, 20.0, -3.0)
    net = make_network(scene, seed=2)
    a0, d0, t0 = exact_alignment(target, scene, net)
    a1, d1, t1 = exact_alignment(other, scene, net)
    rec = reconstruct_from_alignment(net, [a0, a1], [target.image, other.image], descriptors=[d0, d1])
    assert set(rec.view.tolist()) == {0, 1, 2, 3} and set(rec.image_index.tolist()) == {0, 1}
    assert rec.mirror.tolist() == [v in (1, 3) for v in rec.view.tolist()]
    truths = {0: t0[0], 1: t0[1], 2: t1[0], 3: t1[1]}
    want = np.concatenate([target.truth.camera.to_camera_frame(truths[v][i][None]) for v, i in zip(rec.view, rec.index)])
    s, t = fit_scale_translation(rec.points, want)
    err = np.linalg.norm(s * rec.points + t - want, axis=1)
    assert err.max() < 1e-3 * np.linalg.norm(np.ptp(want, axis=0)) and abs(s - 1) < 1e-4
    # the second image's colours come from the second image
    k = int(np.flatnonzero(rec.view == 2)[0])
    x, y = np.round(rec.positions[k]).astype(int)
    assert np.array_equal(rec.colours[k], other.image[y, x])
    with pytest.raises(VvnError, match="image"):
        reconstruct_from_alignment(net, [a0, a1], [target.image])


def test_max_view_angle_leaves_out_far_views(setup, target):
    """Matches in network images seen from far away are left out: exact matches still give the truth,
    and garbage in far views stops mattering."""
    net, al, descs = setup
    st = ReconstructionSettings(max_view_angle=90.0)
    sc = score_reconstruction(reconstruct_from_alignment(net, al, target.image, st, descriptors=descs), target.truth)
    assert sc.depth_error < 1e-3
    rng = np.random.default_rng(0)

    def spoil(a):
        far = rotation_angle_deg(np.asarray(net.rotations) @ a.rotation.T) > 90.0
        assert far.any() and (~far).sum() >= 3
        loc = a.location.copy()
        loc[far] = rng.uniform(0, 150, size=loc[far].shape)
        return replace(a, location=loc)

    bad = replace(al, original=spoil(al.original), mirror=spoil(al.mirror))
    loose = ReconstructionSettings(robust_scale=10.0, match_quantile=None)  # the defaults before session 6
    paper = score_reconstruction(reconstruct_from_alignment(net, bad, target.image, loose, descriptors=descs),
                                 target.truth)
    cut = score_reconstruction(reconstruct_from_alignment(net, bad, target.image, replace(loose, max_view_angle=90.0),
                                                          descriptors=descs), target.truth)
    assert cut.depth_error < 1e-3 < paper.depth_error
    # today's tighter robust loss and match quantile shrug the garbage off by themselves
    now = score_reconstruction(reconstruct_from_alignment(net, bad, target.image, descriptors=descs), target.truth)
    assert now.depth_error < 1e-3
    with pytest.raises(VvnError, match="max_view_angle"):
        ReconstructionSettings(max_view_angle=0.0)


def test_match_quantile_keeps_the_cheapest_matches(setup, target):
    net, al, descs = setup
    rng = np.random.default_rng(1)

    def spoil(a):
        loc, cost = a.location.copy(), np.asarray(a.cost, float).copy()
        bad = rng.random(cost.shape) < 0.2
        loc[bad] = rng.uniform(0, 150, size=loc[bad].shape)
        cost = np.where(bad, 1e6, np.where(np.isfinite(cost), cost, 1.0))
        return replace(a, location=loc, cost=cost)

    bad = replace(al, original=spoil(al.original), mirror=spoil(al.mirror))
    st = ReconstructionSettings(match_quantile=0.75)
    cut = score_reconstruction(reconstruct_from_alignment(net, bad, target.image, st, descriptors=descs), target.truth)
    assert cut.depth_error < 1e-3
    with pytest.raises(VvnError, match="match_quantile"):
        ReconstructionSettings(match_quantile=1.5)


def test_symmetric_hidden_side(setup, target):
    """Mirror points become mirror images of their source target points about the fitted plane."""
    from vvn.reconstruct import symmetric_hidden_side
    from vvn.reconstruct.observation import TargetView

    net, al, descs = setup
    st = ReconstructionSettings(symmetric_hidden=True)
    rec = reconstruct_from_alignment(net, al, target.image, st, descriptors=descs)
    sc = score_reconstruction(rec, target.truth)
    assert sc.point_error < 0.01 and sc.chamfer < 0.01
    # direct: a target view of 4 points and its mirror view (sources = the target's positions)
    pos = np.array([[10.0, 10.0], [20.0, 10.0], [10.0, 30.0], [25.0, 40.0]])
    N = 1
    tv = TargetView(pos, np.zeros((N, 4, 2)), name="t")
    mv = TargetView(pos[::-1].copy(), np.zeros((N, 4, 2)), mirror_of=0, sources=pos[::-1].copy(), name="t~m")
    Xt = np.array([[1.0, 2.0, 3.0], [2.0, 0.0, 1.0], [0.5, 1.0, -1.0], [3.0, 3.0, 0.0]])
    c = 5.0
    Ym = np.stack([2 * c - Xt[::-1, 0], Xt[::-1, 1], Xt[::-1, 2]], 1) + [0.0, 0.3, -0.2]  # the mirror's own, off
    X = np.concatenate([Xt, Ym])
    out = symmetric_hidden_side(X, np.r_[np.zeros(4, int), np.ones(4, int)], np.r_[np.arange(4), np.arange(4)],
                                [tv, mv])
    assert np.allclose(out[:4], Xt)
    assert np.allclose(out[4:], np.stack([2 * c - Xt[::-1, 0], Xt[::-1, 1], Xt[::-1, 2]], 1))


def test_hold_in_silhouette_moves_outside_points_to_the_nearest_mask_pixel():
    from vvn.reconstruct import hold_in_silhouette

    m = np.zeros((20, 30), bool)
    m[5:15, 10:25] = True
    P = np.array([[12.0, 7.0, 3.0],     # inside: unchanged
                  [5.4, 9.6, -2.0],     # left of the mask -> (10, 10)
                  [27.0, 16.0, 1.5],    # below right -> (24, 14)
                  [-40.0, 50.0, 0.0],   # outside the image -> the corner (10, 14)
                  [np.nan, 3.0, 1.0]])  # not finite: left as it is
    Q, moved = hold_in_silhouette(P, m)
    assert moved.tolist() == [False, True, True, True, False]
    assert np.array_equal(Q[0], P[0]) and np.isnan(Q[4, 0]) and Q[4, 1] == 3.0
    assert Q[1, :2].tolist() == [10.0, 10.0] and Q[2, :2].tolist() == [24.0, 14.0] and Q[3, :2].tolist() == [10.0, 14.0]
    assert np.array_equal(Q[:4, 2], P[:4, 2])  # depth kept
    xi, yi = Q[:4, 0].astype(int), Q[:4, 1].astype(int)
    assert m[yi, xi].all()
    with pytest.raises(VvnError, match="silhouette"):
        hold_in_silhouette(P, np.zeros((20, 30), bool))


def test_silhouette_setting_holds_every_point_inside_the_mask(setup, target):
    """With a mask every point's pixel is inside it (depth kept, object points moved alike); without
    one, or with the setting off, the points are the factorization's."""
    from scipy import ndimage

    net, al, descs = setup
    free = reconstruct_from_alignment(net, al, target.image, ReconstructionSettings(silhouette=False), descriptors=descs)
    assert np.array_equal(reconstruct_from_alignment(net, al, target.image, descriptors=descs).points, free.points)
    off = reconstruct_from_alignment(net, al, target.image, ReconstructionSettings(silhouette=False), descriptors=descs,
                                     mask=target.mask)
    assert np.array_equal(off.points, free.points)
    small = ndimage.binary_erosion(target.mask, iterations=6)  # a tighter silhouette: some points leave it
    rec = reconstruct_from_alignment(net, al, target.image, descriptors=descs, mask=small)
    x, y = np.rint(rec.points[:, 0]).astype(int), np.rint(rec.points[:, 1]).astype(int)
    assert small[y, x].all()
    moved = (rec.points[:, :2] != free.points[:, :2]).any(1)
    assert 0 < moved.sum() < len(moved)
    assert rec.held == moved.sum() and free.held == 0 and rec.summary()["silhouette_held_points"] == rec.held
    assert np.array_equal(rec.points[:, 2], free.points[:, 2])
    assert np.allclose(rec.camera.project(rec.object_points), rec.points[:, :2])
    assert np.allclose(rec.camera.s * rec.camera.depth(rec.object_points), rec.points[:, 2])
    with pytest.raises(VvnError, match="mask shape"):
        reconstruct_from_alignment(net, al, target.image, descriptors=descs, mask=small[:-1])
