"""Tests of vvn.network.depth_prior: the keypoint-depth warp prior of the network's edges."""

from __future__ import annotations

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.geometry.rotations import random_rotations
from vvn.network.build import BuildSettings, build_graph
from vvn.network.depth_prior import (
    HULL_FILE,
    DepthPriorSettings,
    VoteHull,
    carve_hull,
    build_depth_prior,
    fit_aspect,
    lift_points,
    Views,
    resized_camera,
    triangulate_keypoint_shape,
)
from vvn.network.edges import build_edges, pair_costs
from vvn.network.model import NetworkObject

S, T = 80.0, np.array([60.0, 55.0])


def _objects(shape, rotations, *, aspects=None, positions=None, hide=None, seed=0, fs=1.0, off=(0.0, 0.0)):
    """Network objects that see ``diag(aspect) shape`` exactly through their cameras.

    Cameras are in original pixels (scale S, translation T); the resized frame is
    ``(original - off) * fs``.
    """
    rng = np.random.default_rng(seed)
    objs = []
    for n, R in enumerate(rotations):
        a = np.ones(3) if aspects is None else aspects[n]
        kp = (S * (shape * a) @ R[:2].T + T - np.asarray(off)) * fs
        if hide is not None:
            kp[hide[n]] = np.nan
        pos = rng.uniform(20, 100, size=(30, 2)) if positions is None else positions
        objs.append(NetworkObject(f"o{n}", f"o{n}", False, pos, rng.normal(size=(len(pos), 8)).astype(np.float32),
                                  kp, np.array([0.0, 0.0, 120.0, 120.0]), R, camera_scale=S, camera_t=T,
                                  feature_scale=fs, feature_offset=np.asarray(off, float), size=np.array([150, 150]),
                                  mask=np.ones((150, 150), bool)))
    return objs


def test_resized_camera_maps_original_pixels_to_the_feature_frame():
    R = random_rotations(1, 3)[0]
    o = _objects(np.eye(3), [R], fs=0.5, off=(10.0, 4.0))[0]
    R2, s, t = resized_camera(o)
    X = np.array([[0.1, -0.2, 0.3]])
    orig = S * X @ R[:2].T + T
    np.testing.assert_allclose(s * X @ R2[:2].T + t, (orig - [10.0, 4.0]) * 0.5)


def test_triangulation_recovers_the_keypoint_shape():
    rng = np.random.default_rng(0)
    shape = rng.uniform(-0.5, 0.5, size=(8, 3))
    hide = [rng.random(8) < 0.25 for _ in range(12)]
    objs = _objects(shape, random_rotations(12, 1), hide=hide, fs=0.7, off=(5.0, 3.0))
    X = triangulate_keypoint_shape(Views.of_objects(objs))
    seen = np.array([sum(~h[z] for h in hide) >= 2 for z in range(8)])
    np.testing.assert_allclose(X[seen], shape[seen], atol=1e-9)
    # a keypoint nobody sees has no position
    hide = [np.r_[True, np.zeros(7, bool)] for _ in range(4)]
    assert np.isnan(triangulate_keypoint_shape(Views.of_objects(_objects(shape, random_rotations(4, 2), hide=hide)))[0]).all()


def test_aspect_fit_recovers_the_proportions_the_view_shows():
    rng = np.random.default_rng(1)
    shape = rng.uniform(-0.5, 0.5, size=(10, 3))
    a_true = np.array([1.2, 0.9, 1.1])
    R = random_rotations(1, 5)[0]
    o = _objects(shape, [R], aspects=[a_true])[0]
    # a weak prior: the two axes seen in the image are recovered; the line of sight is held by the prior
    a = fit_aspect(*resized_camera(o), o.keypoints, shape, DepthPriorSettings(aspect_sd=100.0))
    seen = R[:2] @ np.diag(a) - R[:2] @ np.diag(a_true)
    assert np.abs(seen).max() < 1e-6
    np.testing.assert_array_equal(fit_aspect(*resized_camera(o), o.keypoints, shape, DepthPriorSettings(aspect_sd=0.0)),
                                  np.ones(3))


def test_lifting_a_planar_object_is_exact():
    # a thin-plate spline reproduces affine functions: on a planar keypoint shape the interpolated
    # depth is the plane's, so lifted points lie on the plane and project back where they came from
    rng = np.random.default_rng(2)
    uv = rng.uniform(-0.5, 0.5, size=(7, 2))
    shape = np.c_[uv, 0.3 * uv[:, 0] - 0.2 * uv[:, 1] + 0.1]  # z = 0.3 x - 0.2 y + 0.1
    R = random_rotations(1, 7)[0]
    o = _objects(shape, [R])[0]
    inside = (S * shape[:4] @ R[:2].T + T)  # points within the keypoints' span
    P = lift_points(*resized_camera(o), o.keypoints, shape, inside)
    np.testing.assert_allclose(P, shape[:4], atol=1e-9)
    centre = S * shape.mean(0) @ R[:2].T + T
    P = lift_points(*resized_camera(o), o.keypoints, shape, centre[None])
    np.testing.assert_allclose(P[0, 2], 0.3 * P[0, 0] - 0.2 * P[0, 1] + 0.1, atol=1e-9)


def test_lifting_clamps_depth_and_handles_few_keypoints():
    rng = np.random.default_rng(3)
    shape = rng.uniform(-0.5, 0.5, size=(6, 3))
    R = random_rotations(1, 8)[0]
    o = _objects(shape, [R])[0]
    far = np.array([[1e4, 1e4], [-1e4, 3.0]])
    d = lift_points(*resized_camera(o), o.keypoints, shape, far) @ R[2]
    z = shape @ R[2]
    assert np.all(d >= z.min() - 1e-9) and np.all(d <= z.max() + 1e-9)
    # two visible keypoints: their mean depth everywhere
    o2 = _objects(shape, [R], hide=[np.r_[False, False, True, True, True, True]])[0]
    d2 = lift_points(*resized_camera(o2), o2.keypoints, shape, rng.uniform(0, 100, size=(5, 2))) @ R[2]
    np.testing.assert_allclose(d2, (shape[:2] @ R[2]).mean())
    with pytest.raises(VvnError, match="no 3D keypoint"):
        lift_points(*resized_camera(o), o.keypoints, np.full((6, 3), np.nan), far)


def test_prior_is_the_true_transfer_between_views_of_a_planar_shape():
    # a planar shape seen from two very different views: the prior predicts every point exactly,
    # where the paper's 2D TPS on the same keypoints cannot (it is not a homography)
    rng = np.random.default_rng(4)
    uv = rng.uniform(-0.5, 0.5, size=(8, 2))
    shape = np.c_[uv[:, 0], 0.4 * uv[:, 0] + 0.1 * uv[:, 1], uv[:, 1]]
    Rs = random_rotations(6, 11)
    w = rng.dirichlet(np.ones(8), size=20)
    pts3 = w @ shape  # points of the plane inside the keypoints' span (the depth is not clamped)
    objs = _objects(shape, Rs, positions=S * pts3 @ Rs[0][:2].T + T)
    prior = build_depth_prior(objs, DepthPriorSettings(aspect_sd=0.0, surface="keypoints"))
    np.testing.assert_allclose(prior.shape, shape, atol=1e-9)
    for j in range(1, 6):
        g, kind = prior.predict(0, j)
        assert kind == "depth"
        np.testing.assert_allclose(g, S * pts3 @ Rs[j][:2].T + T, atol=1e-6)


def test_correction_makes_the_prior_exact_at_shared_keypoints():
    rng = np.random.default_rng(5)
    shape = rng.uniform(-0.5, 0.5, size=(9, 3))
    objs = _objects(shape, random_rotations(5, 12))
    # annotation noise: the keypoints no longer lie exactly on the projected shape
    objs = [NetworkObject(o.object_id, o.instance_id, o.mirrored, o.positions, o.descriptors,
                          o.keypoints + rng.normal(scale=2.0, size=o.keypoints.shape), o.box, o.rotation,
                          o.camera_scale, o.camera_t, o.feature_scale, o.feature_offset, o.size) for o in objs]
    prior = build_depth_prior(objs, DepthPriorSettings(correct=True, surface="keypoints"))
    g, kind = prior.predict(1, 3, objs[1].keypoints)
    assert kind == "depth_tps"
    np.testing.assert_allclose(g, objs[3].keypoints, atol=1e-6)
    g0, kind0 = build_depth_prior(objs, DepthPriorSettings(surface="keypoints")).predict(1, 3, objs[1].keypoints)
    assert kind0 == "depth" and np.abs(g0 - objs[3].keypoints).max() > 0.1


def test_edges_with_the_depth_prior_are_argmins_of_its_cost():
    rng = np.random.default_rng(6)
    shape = rng.uniform(-0.5, 0.5, size=(8, 3))
    objs = _objects(shape, random_rotations(5, 13), aspects=rng.uniform(0.9, 1.1, (5, 3)))
    prior = build_depth_prior(objs, DepthPriorSettings(surface="keypoints"))
    pairs = np.array([[0, 1], [1, 4], [2, 3]])
    alpha = 0.03
    src, dst, cost, stats = build_edges(objs, pairs, alpha, progress=False, prior=prior)
    assert stats == {"depth_tps": 0, "depth": 6}
    sizes = np.array([len(o.positions) for o in objs])
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    edges = {(int(u), int(v)): c for u, v, c in zip(src, dst, cost)}
    for i, j in pairs:
        E = pair_costs(objs[i], objs[j], alpha, exact=True, prior=prior, ij=(i, j))
        for u in range(sizes[i]):
            v = int(np.argmin(E[u]))
            assert edges[(offsets[i] + u, offsets[j] + v)] == pytest.approx(E[u, v], rel=1e-9)
        for v in range(sizes[j]):
            u = int(np.argmin(E[:, v]))
            assert edges[(offsets[j] + v, offsets[i] + u)] == pytest.approx(E[u, v], rel=1e-9)
    # the prior changes the edges: the paper's TPS gives other argmins on this non-planar shape
    src0, dst0, _, _ = build_edges(objs, pairs, alpha, progress=False)
    assert not np.array_equal(dst0, dst)


def test_build_settings_name_the_prior():
    with pytest.raises(VvnError, match="prior must be one of"):
        BuildSettings(prior="homography")
    with pytest.raises(VvnError, match="noise_px"):
        DepthPriorSettings(noise_px=0)
    rng = np.random.default_rng(7)
    objs = _objects(rng.uniform(-0.5, 0.5, size=(8, 3)), random_rotations(4, 14))
    net = build_graph(objs, BuildSettings(k=2, prior="depth"), progress=False, threads=1)
    assert net.settings["prior"] == {"kind": "depth", **DepthPriorSettings().to_json()}
    assert set(net.settings["warps"]) == {"depth", "depth_tps"}
    assert build_graph(objs, BuildSettings(k=2, prior="tps"), progress=False, threads=1).settings["prior"] is None
    # the default "auto" is resolved from the collection (vvn.network.build.build_network_dir); given
    # objects alone it is the depth prior
    assert BuildSettings().prior == "auto"
    assert build_graph(objs, BuildSettings(k=2), progress=False, threads=1).settings["prior"] == net.settings["prior"]


def test_hull_vote_by_collection_kind():
    """The vote threshold left None is 85% for renders and 50% for photographs or unknown sources."""
    from vvn.network.depth_prior import PHOTO_HULL_VOTE, RENDER_HULL_VOTE, collection_hull_vote

    assert RENDER_HULL_VOTE == 0.85 and PHOTO_HULL_VOTE == 0.5
    assert collection_hull_vote({"source": "cad"}) == collection_hull_vote({"source": "procedural"}) == 0.85
    assert collection_hull_vote({"source": "coco"}) == collection_hull_vote({"source": "pascal"}) == 0.5
    assert collection_hull_vote(None) == collection_hull_vote({}) == collection_hull_vote([]) == 0.5
    st = DepthPriorSettings()
    assert st.hull_vote is None and st.vote == 0.85 and st.to_json()["hull_vote"] == 0.85
    assert st.for_collection({"source": "coco"}).vote == 0.5
    assert DepthPriorSettings(hull_vote=0.7).for_collection({"source": "coco"}).vote == 0.7  # given: kept


def test_depth_prior_needs_three_triangulated_keypoints():
    rng = np.random.default_rng(8)
    shape = rng.uniform(-0.5, 0.5, size=(4, 3))
    hide = [np.r_[False, False, True, True], np.r_[False, False, True, True]]
    with pytest.raises(VvnError, match="at least 3 keypoints"):
        build_depth_prior(_objects(shape, random_rotations(2, 15), hide=hide))


HALF = np.array([0.3, 0.2, 0.15])  # a cuboid's half extents
CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF


def _cuboid_mask(R, size=150, half=None):
    """(size, size) bool: the pixels whose line of sight (camera S, T) meets the cuboid (half extents
    ``half``, default HALF)."""
    h = HALF if half is None else np.asarray(half, float)
    ys, xs = np.mgrid[0:size, 0:size]
    xy = (np.stack([xs.ravel(), ys.ravel()], 1) - T) / S
    o = np.c_[xy, np.zeros(len(xy))] @ R  # ray origins, object frame
    d = R[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-h - o) / d, (h - o) / d
    lo, hi = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
    return (lo <= hi).reshape(size, size)


def _cuboid_views(n, seed):
    Rs = random_rotations(n, seed)
    objs = _objects(CORNERS, Rs)
    from vvn.geometry.warps import mask_box

    masks = [_cuboid_mask(o.rotation) for o in objs]
    return [NetworkObject(o.object_id, o.instance_id, o.mirrored, o.positions, o.descriptors, o.keypoints, mask_box(m),
                          o.rotation, o.camera_scale, o.camera_t, o.feature_scale, o.feature_offset, o.size, m)
            for o, m in zip(objs, masks)]


def test_vote_hull_of_a_cuboid_is_the_cuboid(tmp_path):
    objs = _cuboid_views(24, 21)
    hull = carve_hull(objs, CORNERS, np.ones((len(objs), 3)), DepthPriorSettings(hull_size=48, hull_vote=1.0))
    rng = np.random.default_rng(0)
    inner = rng.uniform(-0.85, 0.85, size=(500, 3)) * HALF
    outer = rng.uniform(-1, 1, size=(2000, 3)) * 0.8
    outer = outer[(np.abs(outer) > HALF * 1.25).any(1)]
    assert hull.inside(inner).all()
    assert hull.inside(outer).mean() < 0.02  # 24 views carve away what lies outside
    # the first inside point along a line of sight is on the cuboid's near face (to a voxel)
    R = objs[0].rotation
    centre = S * np.zeros((1, 3)) @ R[:2].T + T
    P = hull.first_hit(R, S, T, centre, np.ones(3))
    d = np.min(HALF / np.abs(R[2]))  # where the line of sight through the centre enters the cuboid
    assert abs(P[0] @ R[2] + d) < 2 * hull.step
    assert np.isnan(hull.first_hit(R, S, T, np.array([[-500.0, -500.0]]), np.ones(3))).all()
    hull.save(tmp_path / HULL_FILE)
    back = VoteHull.load(tmp_path / HULL_FILE)
    np.testing.assert_array_equal(back.votes, hull.votes)
    assert back.step == hull.step and back.threshold == hull.threshold
    with pytest.raises(VvnError, match="missing"):
        VoteHull.load(tmp_path / "nothing.npz")


def test_hull_lifting_puts_points_on_the_cuboid():
    # the keypoints alone (a cuboid's 8 corners) interpolate depth smoothly; the hull puts every
    # lifted point on the visible faces
    objs = _cuboid_views(24, 22)
    prior = build_depth_prior(objs, DepthPriorSettings(hull_size=64, hull_vote=1.0, aspect_sd=0.0, surface="hull"))
    for j in (0, 5):
        P = prior.lifted(j)
        on_face = np.abs(np.abs(P) / HALF - 1.0).min(1) * HALF.min()  # distance to the nearest face plane
        inside = (np.abs(P) <= HALF + 2 * prior.hull.step).all(1)
        seen = objs[j].mask[np.rint(objs[j].positions[:, 1]).astype(int), np.rint(objs[j].positions[:, 0]).astype(int)]
        assert (on_face[seen] < 2.5 * prior.hull.step).mean() > 0.95 and inside[seen].all()


def test_test_view_lifting_without_keypoints_finds_the_cuboid():
    # a new view of the cuboid, known only by its rotation, mask box and grid: the hull's silhouette
    # box (calibrated on the nearest view's mask box) gives its scale and translation, and the lifted
    # grid lies on the cuboid's faces
    from vvn.geometry.warps import mask_box
    from vvn.network.depth_prior import lift_test_view

    objs = _cuboid_views(24, 23)
    prior = build_depth_prior(objs, DepthPriorSettings(hull_size=64, hull_vote=1.0, aspect_sd=0.0, surface="hull"))
    R = random_rotations(1, 99)[0]
    mask = _cuboid_mask(R)
    ys, xs = np.nonzero(mask)
    grid = np.stack([xs, ys], 1)[::7].astype(float)
    P = lift_test_view(prior, R, grid, 0, box=mask_box(mask))
    on_face = np.abs(np.abs(P) / HALF - 1.0).min(1) * HALF.min()
    assert (on_face < 3 * prior.hull.step).mean() > 0.9
    lo, hi = prior.hull.silhouette_box(R)
    b = mask_box(mask)
    np.testing.assert_allclose(S * (hi - lo), b[2:] - b[:2], rtol=0.1)


def test_test_view_camera_survives_a_hull_that_lost_thin_parts():
    # carve with a vote threshold no voxel reaches except the cuboid's upper half: the silhouette box
    # is too short, and the nearest view's mask box restores the missing margin
    from vvn.geometry.warps import mask_box
    from vvn.network.depth_prior import lift_test_view

    objs = _cuboid_views(24, 24)
    prior = build_depth_prior(objs, DepthPriorSettings(hull_size=48, hull_vote=1.0, aspect_sd=0.0, surface="hull"))
    v = prior.hull.votes.copy()
    G = v.shape[0]
    v[:, :, : G // 2] = 0.0  # the lower half (class frame z < 0) carved away
    prior.hull = VoteHull(v, prior.hull.origin, prior.hull.step, prior.hull.threshold)
    R = objs[3].rotation @ np.array([[np.cos(0.1), -np.sin(0.1), 0], [np.sin(0.1), np.cos(0.1), 0], [0, 0, 1]])
    mask = _cuboid_mask(R)
    ys, xs = np.nonzero(mask)
    grid = np.stack([xs, ys], 1)[::7].astype(float)
    P = lift_test_view(prior, R, grid, 3, box=mask_box(mask))
    back = S * P @ R[:2].T + T  # the lifted points seen again: they must come back to the grid
    assert np.median(np.linalg.norm(back - grid, axis=1)) < 3.0


def _box_views(halves, rotations):
    """Network objects each seeing a cuboid of half extents ``halves[n]`` (their masks), all annotated
    with the keypoints of the one cuboid CORNERS (so the keypoint shape is shared), grid points on
    the mask."""
    from vvn.geometry.warps import mask_box

    out = []
    for n, R in enumerate(rotations):
        m = _cuboid_mask(R, half=halves[n])
        ys, xs = np.nonzero(m)
        grid = np.stack([xs, ys], 1)[::11].astype(float)
        o = _objects(CORNERS, [R], positions=grid, seed=n)[0]
        out.append(NetworkObject(f"o{n}", f"o{n}", False, grid, o.descriptors, o.keypoints, mask_box(m), R,
                                 S, T, 1.0, np.zeros(2), np.array([150, 150]), m))
    return out


def test_hull_hit_share_tells_a_fitting_hull_from_one_carved_from_unlike_instances():
    from vvn.network.depth_prior import HULL_MIN_HIT, hull_hit_share

    Rs = random_rotations(36, 31)
    same = _box_views([HALF] * 36, Rs)
    prior = build_depth_prior(same, DepthPriorSettings(hull_size=48, aspect_sd=0.0))  # surface "auto"
    assert prior.settings.surface == "hull" and prior.hull is not None
    assert prior.hull_hit > 0.95
    # three kinds of "instance": long along x, along y, along z; the votes keep only their common core
    arms = [np.array([0.35, 0.07, 0.07]), np.array([0.07, 0.35, 0.07]), np.array([0.07, 0.07, 0.35])]
    unlike = _box_views([arms[n % 3] for n in range(36)], Rs)
    st = DepthPriorSettings(hull_size=48, aspect_sd=0.0)
    prior = build_depth_prior(unlike, st)
    assert prior.hull_hit < HULL_MIN_HIT
    assert prior.settings.surface == "keypoints" and prior.hull is None
    hull = carve_hull(unlike, CORNERS, np.ones((36, 3)), st)
    assert hull_hit_share(hull, Views.of_objects(unlike), np.ones((36, 3))) == pytest.approx(prior.hull_hit)
    # an explicit surface is kept as it is, and measured by no one
    forced = build_depth_prior(unlike, DepthPriorSettings(hull_size=48, aspect_sd=0.0, surface="hull"))
    assert forced.settings.surface == "hull" and forced.hull is not None and forced.hull_hit is None


def test_the_network_records_the_surface_auto_chose_and_loads_it_back():
    from vvn.network.depth_prior import HULL_MIN_HIT, network_depth_prior

    Rs = random_rotations(36, 32)
    arms = [np.array([0.35, 0.07, 0.07]), np.array([0.07, 0.35, 0.07]), np.array([0.07, 0.07, 0.35])]
    objs = _box_views([arms[n % 3] for n in range(36)], Rs)
    st = BuildSettings(k=4, depth_prior=DepthPriorSettings(hull_size=48, aspect_sd=0.0))
    net = build_graph(objs, st, progress=False, threads=1)
    assert net.settings["prior"]["surface"] == "auto"  # what was asked (the build's key)
    assert net.settings["prior_surface"] == "keypoints" and net.settings["hull_hit"] < HULL_MIN_HIT
    back = network_depth_prior(net)
    assert back.settings.surface == "keypoints" and back.hull is None
    with pytest.raises(VvnError, match="automatic depth prior surface"):
        build_depth_prior(Views.of_network(net), DepthPriorSettings())
