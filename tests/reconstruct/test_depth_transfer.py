"""Depth transfer from the network's training exemplars (vvn.reconstruct.depth_transfer)."""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.evaluate.reconstruction import score_reconstruction, true_points
from vvn.geometry.rotations import MIRROR, viewpoint_to_rotation
from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
from vvn.reconstruct.depth_transfer import (
    BANK_FILE,
    DepthBank,
    box_mask,
    build_depth_bank,
    choose_exemplars,
    fuse_depth,
    load_depth_bank,
    transfer_depth,
    write_depth_bank,
)

from recon_scene import exact_alignment, make_network


def test_box_mask_compares_shapes_whatever_their_size_and_place():
    a = np.zeros((40, 60), bool)
    a[5:15, 10:30] = True
    b = np.zeros((100, 100), bool)
    b[50:90, 0:80] = True  # the same rectangle, 4x larger, elsewhere
    assert box_mask(a).all() and box_mask(b).all() and box_mask(a).shape == (48, 48)
    c = b.copy()
    c[50:70, 40:80] = False  # an L: its top right quarter is empty
    m = box_mask(c)
    assert not m[:24, 24:].any() and m[24:, :].all() and m[:24, :24].all()
    with pytest.raises(VvnError, match="empty"):
        box_mask(np.zeros((5, 5), bool))


def _bank_world(T=6):
    """Four network objects: three near the target's pose, one 90 degrees away; masks of three shapes."""
    R0 = viewpoint_to_rotation(30, 10, 0)
    rots = np.stack([viewpoint_to_rotation(a, 10, 0) for a in (30, 40, 50, 120)])
    full = np.ones((48, 48), bool)
    half = full.copy()
    half[:, 24:] = False
    masks = np.stack([half, full, full, full])
    depth = np.concatenate([np.full(T, 9.0), np.arange(T, dtype=float), 2 * np.arange(T, dtype=float), np.full(T, -5.0)])
    net = SimpleNamespace(rotations=rots, offsets=np.arange(5) * T, num_objects=4)
    return R0, net, DepthBank(depth, masks)


def test_exemplars_are_near_in_pose_and_best_in_mask_overlap():
    R0, net, bank = _bank_world()
    target = np.zeros((30, 20), bool)
    target[5:25, 2:18] = True  # a full box
    assert choose_exemplars(bank, net.rotations, R0, target, k=2).tolist() == [1, 2]
    # the 90-degree object is never among those within 30 degrees; with k larger than them, the nearest in pose
    assert sorted(choose_exemplars(bank, net.rotations, R0, target, k=3).tolist()) == [0, 1, 2]
    assert sorted(choose_exemplars(bank, net.rotations, R0, target, k=4).tolist()) == [0, 1, 2, 3]
    # fewer than k within max_pose: the k nearest in pose, still ranked by overlap
    assert choose_exemplars(bank, net.rotations, R0, target, k=2, max_pose=5).tolist() == [1, 0]


def test_transfer_is_the_median_over_exemplars_at_the_matched_nodes_times_the_box_height():
    T = 6
    R0, net, bank = _bank_world(T)
    target = np.zeros((30, 20), bool)
    target[5:25, 2:18] = True  # box height 20
    index = np.tile(np.arange(T), (4, 1))
    index[2, 3] = -1  # object 2 did not match test point 3
    index[1, 4] = 0  # object 1 matched test point 4 to its node 0
    al = SimpleNamespace(index=index, rotation=R0)
    z = transfer_depth(bank, net, al, target, k=2)
    want = np.median(np.stack([np.arange(T), 2 * np.arange(T)]), 0)
    want[3] = 3.0  # object 1 alone
    want[4] = np.median([0.0, 8.0])
    np.testing.assert_allclose(z, 20 * want)
    al.index = np.full((4, T), -1)
    assert np.isnan(transfer_depth(bank, net, al, target, k=2)).all()


def _toy_points(n=12, seed=0):
    rng = np.random.default_rng(seed)
    from vvn.collection import Camera

    cam = Camera(viewpoint_to_rotation(40, 15, 3), 2.0, np.array([50.0, 40.0]))
    X = rng.normal(size=(n, 3))
    return cam, X


def test_fuse_moves_target_points_along_the_axis_and_their_mirrors_with_them():
    cam, Xt = _toy_points(12)
    Xm = Xt @ MIRROR  # the mirror points: mirror images of the target points
    X = np.concatenate([Xt, Xm])
    pts = cam.to_camera_frame(X)
    target = np.r_[np.ones(12, bool), np.zeros(12, bool)]
    index = np.r_[np.arange(12), np.arange(12)]
    pixels = np.concatenate([pts[:12, :2], pts[:12, :2] + 0.1])  # each mirror point's source pixel
    want = pts[:12, 2] * 0.5 + 3.0  # a transferred depth: half as deep, another origin
    P, Y, moved = fuse_depth(pts, X, cam, target, index, want, 1.0, pixels, ~target)
    np.testing.assert_allclose(P[:, :2][:12], pts[:12, :2], atol=1e-9)  # pixels kept
    dz = P[:12, 2] - want
    np.testing.assert_allclose(dz, dz.mean(), atol=1e-9)  # the target depth is the transferred one, up to an offset
    np.testing.assert_allclose(Y[12:], Y[:12] @ MIRROR, atol=1e-9)  # the mirrors followed
    np.testing.assert_allclose(cam.to_camera_frame(Y), P)
    assert moved.all()
    half, _, _ = fuse_depth(pts, X, cam, target, index, want, 0.5, pixels, ~target)
    d_half, d_full = half[:12, 2] - pts[:12, 2], P[:12, 2] - pts[:12, 2]
    np.testing.assert_allclose(d_half - d_half.mean(), 0.5 * (d_full - d_full.mean()), atol=1e-9)
    same, _, none = fuse_depth(pts, X, cam, target, index, want, 0.0, pixels, ~target)
    assert np.array_equal(same, pts) and not none.any()
    # a mirror point whose source is far from every target point stays; unknown depths stay
    far = pixels.copy()
    far[12] += 100.0
    w = want.copy()
    w[5] = np.nan
    P2, _, moved2 = fuse_depth(pts, X, cam, target, index, w, 1.0, far, ~target)
    assert not moved2[12] and np.allclose(P2[12], pts[12]) and not moved2[5] and np.allclose(P2[5], pts[5])
    with pytest.raises(VvnError, match="weight"):
        fuse_depth(pts, X, cam, target, index, want, 1.5, pixels, ~target)


@pytest.fixture(scope="module")
def exemplar_setup(scene, target):
    """The analytic scene with a bank in which every network object holds the TARGET's true depth
    at node t, matched to test point t: the transferred depth is then the truth."""
    net0 = make_network(scene)
    al, descs, truths = exact_alignment(target, scene, net0, noise=4.0, seed=1)
    o = al.original
    T = o.num_points
    net = make_network(scene, stride_points=T)
    N = net.num_objects
    al = replace(al, original=replace(o, index=np.tile(np.arange(T, dtype=np.int32), (N, 1))))
    cam = target.truth.camera
    z = cam.s * cam.depth(truths[0])  # (T,) true depth of the grid points, original pixels
    h = np.flatnonzero(target.mask.any(1))
    h = float(h[-1] + 1 - h[0])
    depth = np.tile((z - np.median(z)) / h, N)
    bank = DepthBank(depth, np.ones((N, 48, 48), bool))
    return net, al, descs, bank


def test_depth_transfer_in_the_pipeline_gives_the_exemplars_depth(exemplar_setup, target):
    net, al, descs, bank = exemplar_setup
    base = reconstruct_from_alignment(net, al, target.image, descriptors=descs, mask=target.mask)
    st = ReconstructionSettings(depth_transfer=1.0, depth_transfer_pose=180.0)
    rec = reconstruct_from_alignment(net, al, target.image, st, descriptors=descs, mask=target.mask, depth_bank=bank)
    t = rec.target
    q = true_points(rec.positions, rec.mirror, target.truth)[t]
    def spread(d):  # 95th percentile of |d - median|: a few points on self-occlusion edges differ in the raster truth
        return float(np.nanpercentile(np.abs(d - np.nanmedian(d)), 95))

    d = rec.points[t, 2] - q[:, 2]
    assert spread(d) < 0.01 * np.nanstd(q[:, 2])  # the target's depth is the true one up to an offset
    assert spread(base.points[t, 2] - q[:, 2]) > 10 * spread(d)  # and it was not before (noisy matches)
    np.testing.assert_allclose(rec.points[t, :2], base.points[t, :2])  # pixels unchanged
    assert score_reconstruction(rec, target.truth).chamfer < score_reconstruction(base, target.truth).chamfer
    assert rec.summary()["settings"]["depth_transfer"] == 1.0
    json.dumps(rec.summary())
    off = reconstruct_from_alignment(net, al, target.image, ReconstructionSettings(depth_transfer=0.0),
                                     descriptors=descs, mask=target.mask, depth_bank=bank)
    assert np.array_equal(off.points, base.points)
    with pytest.raises(VvnError, match="mask"):
        reconstruct_from_alignment(net, al, target.image, st, descriptors=descs, depth_bank=bank)
    with pytest.raises(VvnError, match="stored network"):  # in memory, no bank given
        reconstruct_from_alignment(net, al, target.image, st, descriptors=descs, mask=target.mask)


def test_settings_check_the_depth_transfer_values():
    for kw in ({"depth_transfer": -0.1}, {"depth_transfer": 1.5}, {"depth_transfer_k": 0},
               {"depth_transfer_pose": 0.0}, {"depth_transfer_k": 2.5}):
        with pytest.raises(VvnError, match="depth_transfer"):
            ReconstructionSettings(**kw)


def test_the_bank_of_a_built_network_holds_the_training_truth(tmp_path, shared):
    from vvn.cameras import run_cameras
    from vvn.collection import load_collection, save_collection
    from vvn.network.build import BuildSettings, build_network
    from vvn.network.model import load_network
    from vvn.sources.cad import make_cad_collection

    col = make_cad_collection(shared / "data" / "pascal3d_cad", "car", 3, seed=5, progress=False)
    train = col.of_sources(col.source_ids[:2])
    save_collection(train, tmp_path / "train")
    run_cameras(tmp_path / "train")
    out = build_network(tmp_path / "train", tmp_path / "net", BuildSettings(k=2), precompute=False, progress=False)
    net = load_network(out)
    bank = load_depth_bank(net)
    assert bank.depth.shape == (int(net.offsets[-1]),) and bank.masks.shape == (net.num_objects, 48, 48)
    tcol = load_collection(tmp_path / "train")
    for n in (0, 1):  # an instance and its mirror
        inst = tcol[net.instance_ids[n]]
        if net.mirrored[n]:
            inst = tcol.mirrored(inst)
        lo, hi = net.offsets[n], net.offsets[n + 1]
        pos = net.positions[lo:hi] / net.feature_scales[n] + net.feature_offsets[n]
        d = inst.truth.depth[np.rint(pos[:, 1]).astype(int), np.rint(pos[:, 0]).astype(int)] * inst.truth.camera.s
        rows = np.flatnonzero(inst.mask.any(1))
        want = (d - np.nanmedian(d)) / (rows[-1] + 1 - rows[0])
        np.testing.assert_allclose(bank.depth[lo:hi], want, rtol=1e-5, atol=1e-6)
        assert np.array_equal(bank.masks[n], box_mask(inst.mask))
    np.testing.assert_array_equal(build_depth_bank(net, tcol).depth, bank.depth)
    # a collection without truth (photographs) gets no bank; a network without one says so
    m = json.loads((tmp_path / "train" / "manifest.json").read_text())
    for e in m["instances"]:
        e.pop("truth", None)
    (tmp_path / "train" / "manifest.json").write_text(json.dumps(m))
    (out / BANK_FILE).unlink()
    assert write_depth_bank(out, tmp_path / "train") is False and not (out / BANK_FILE).exists()
    with pytest.raises(VvnError, match="no depth bank"):
        load_depth_bank(load_network(out))
