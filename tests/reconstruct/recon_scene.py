"""A rigid, bilaterally symmetric analytic object seen from many views, with exact truth.

The object is a union of ellipsoids (a car-like body and cabin), symmetric across x = 0, ray cast in
closed form, so the tests need no renderer. Target images carry full truth (visible points); network
images are represented by their cameras and keypoints, and the exact correspondence of a 3D point in
a network image is its projection there (what a perfect alignment would return).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vvn.collection import Camera, Instance, Truth, mirror_instance
from vvn.geometry.rotations import rotation_to_viewpoint, viewpoint_to_rotation

#: (centre (3,), radii (3,)) of the ellipsoids; every one symmetric across x = 0.
ELLIPSOIDS = (
    (np.array([0.0, 0.0, 0.0]), np.array([0.22, 0.5, 0.13])),
    (np.array([0.0, 0.06, 0.11]), np.array([0.17, 0.24, 0.11])),
    (np.array([0.0, -0.36, 0.02]), np.array([0.16, 0.12, 0.09])),
)
KEYPOINT_NAMES = ["left_front", "right_front", "left_back", "right_back", "roof_front", "roof_back", "nose", "tail"]
MIRROR_PAIRS = [("left_front", "right_front"), ("left_back", "right_back")]


def _surface_z(x: float, y: float, e: int = 0) -> float:
    c, r = ELLIPSOIDS[e]
    return float(c[2] + r[2] * np.sqrt(max(0.0, 1.0 - ((x - c[0]) / r[0]) ** 2 - ((y - c[1]) / r[1]) ** 2)))


KEYPOINTS_3D = np.array(
    [
        [-0.15, -0.3, _surface_z(-0.15, -0.3)],
        [0.15, -0.3, _surface_z(0.15, -0.3)],
        [-0.15, 0.3, _surface_z(-0.15, 0.3)],
        [0.15, 0.3, _surface_z(0.15, 0.3)],
        [0.0, -0.05, _surface_z(0.0, -0.05, 1)],
        [0.0, 0.2, _surface_z(0.0, 0.2, 1)],
        [0.0, -0.5, 0.0],
        [0.0, 0.5, 0.0],
    ]
)


def ray_cast(cam: Camera, H: int, W: int) -> np.ndarray:
    """(H, W, 3) float32 object-frame point seen at each pixel centre, NaN on background."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return ray_cast_at(cam, u, v).astype(np.float32)


def ray_cast_at(cam: Camera, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(..., 3) float64 object-frame point seen at image points (u, v) (any shape), NaN on background."""
    a = (u - cam.t[0]) / cam.s
    b = (v - cam.t[1]) / cam.s
    X0 = np.stack([a, b, np.zeros_like(a)], -1) @ cam.R  # R^T p for p = (a, b, 0)
    d = cam.R[2]  # direction of increasing depth, object frame
    best = np.full(np.shape(u), np.inf)
    for c, r in ELLIPSOIDS:
        p = (X0 - c) / r
        q = d / r
        A = float(q @ q)
        B = 2.0 * p @ q
        C = (p * p).sum(-1) - 1.0
        disc = B * B - 4 * A * C
        z = np.where(disc >= 0, (-B - np.sqrt(np.maximum(disc, 0.0))) / (2 * A), np.inf)
        best = np.minimum(best, z)
    hit = np.isfinite(best)
    X = X0 + np.where(hit, best, 0.0)[..., None] * d
    X[~hit] = np.nan
    return X


def _shade(vp: np.ndarray) -> np.ndarray:
    """A simple colour image: albedo by height and side, NaN background -> black."""
    img = np.zeros(vp.shape[:2] + (3,), np.uint8)
    ok = ~np.isnan(vp[..., 0])
    X = vp[ok].astype(np.float64)
    col = np.stack([0.55 + 0.4 * (X[:, 0] > 0), 0.3 + 2.0 * np.clip(X[:, 2], 0, 0.3), 0.5 + 0.8 * X[:, 1]], 1)
    img[ok] = (np.clip(col, 0, 1) * 255).astype(np.uint8)
    return img


def keypoints_in(cam: Camera, vp: np.ndarray | None, tol: float = 0.03) -> np.ndarray:
    """(Z, 2) projected keypoints, NaN where hidden (when a visible-point map is given)."""
    kp = cam.project(KEYPOINTS_3D)
    if vp is None:
        return kp
    H, W = vp.shape[:2]
    for z, (x, y) in enumerate(kp):
        xi, yi = int(round(x)), int(round(y))
        if not (0 <= xi < W and 0 <= yi < H) or np.isnan(vp[yi, xi, 0]) or np.linalg.norm(vp[yi, xi] - KEYPOINTS_3D[z]) > tol:
            kp[z] = np.nan
    return kp


def make_instance(iid: str, az: float, el: float, th: float = 0.0, height: int = 150) -> Instance:
    """A target image with full truth, the object ~``height`` px tall."""
    R = viewpoint_to_rotation(az, el, th)
    # the object's extent in this view, to size and centre the image
    U = np.random.default_rng(0).normal(size=(4000, 3))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    pts = np.concatenate([c + r * U for c, r in ELLIPSOIDS])
    p = pts @ R[:2].T
    lo, hi = p.min(0), p.max(0)
    s = height / (hi[1] - lo[1])
    W = int(np.ceil((hi[0] - lo[0]) * s)) + 8
    H = height + 8
    t = np.array([4.0 - lo[0] * s, 4.0 - lo[1] * s])
    cam = Camera(R, s, t)
    vp = ray_cast(cam, H, W)
    mask = ~np.isnan(vp[..., 0])
    kp = keypoints_in(cam, vp)
    samples = pts[::8].astype(np.float32)
    truth = Truth(cam, *rotation_to_viewpoint(R), KEYPOINTS_3D.copy(), vp, samples)
    return Instance(iid, _shade(vp), mask, kp, "ellipsoids", cam, truth)


@dataclass
class Scene:
    """Network images of the same rigid object: cameras (N) and their keypoints (N, Z, 2)."""

    cameras: list[Camera]
    keypoints: np.ndarray
    mirrored: np.ndarray

    @property
    def rotations(self) -> np.ndarray:
        return np.stack([c.R for c in self.cameras])

    def project(self, X: np.ndarray) -> np.ndarray:
        """(N, P, 2) exact correspondences of object points X (P, 3) in every network image."""
        return np.stack([c.project(X) for c in self.cameras])


def make_scene(n: int = 40, seed: int = 0, visibility: bool = True) -> Scene:
    """n network images (n/2 views plus their mirrors) of the analytic object, 150 px tall frames."""
    rng = np.random.default_rng(seed)
    cams, kps, mir = [], [], []
    perm = np.arange(len(KEYPOINT_NAMES))
    perm[[0, 1, 2, 3]] = [1, 0, 3, 2]
    for k in range(n // 2):
        az, el, th = rng.uniform(0, 360), rng.uniform(-5, 35), rng.normal(0, 3)
        R = viewpoint_to_rotation(az, el, th)
        cam = Camera(R, rng.uniform(120, 180), rng.uniform(60, 90, size=2))
        # visibility of keypoints by the same ray cast on a coarse image
        vp = ray_cast(cam, 220, 260) if visibility else None
        inst = Instance(f"net{k:03d}", np.zeros((220, 260, 3), np.uint8), np.ones((220, 260), bool),
                        keypoints_in(cam, vp), "ellipsoids", cam)
        m = mirror_instance(inst, perm)
        for i in (inst, m):
            cams.append(i.camera)
            kps.append(i.keypoints)
            mir.append(i.mirrored)
    return Scene(cams, np.stack(kps), np.array(mir))


# ----------------------------------------------------------------------------------------------
# a Network and an exact AlignmentResult built from truth (no feature extraction, no graph)


def resized_grid(mask: np.ndarray, scale: float, offset: np.ndarray, stride: int = 8) -> np.ndarray:
    """(M, 2) grid points of a resized frame ``(original - offset) * scale`` inside the mask."""
    H, W = mask.shape
    h, w = int(np.ceil(H * scale)) + 1, int(np.ceil(W * scale)) + 1
    ys, xs = np.mgrid[stride // 2:h:stride, stride // 2:w:stride]
    pos = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    orig = pos / scale + offset
    xi, yi = np.round(orig[:, 0]).astype(int), np.round(orig[:, 1]).astype(int)
    ok = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
    ok[ok] = mask[yi[ok], xi[ok]]
    return pos[ok]


def grid_truth(inst: Instance, pos: np.ndarray, scale: float, offset: np.ndarray) -> np.ndarray:
    """(M, 3) class-frame point seen exactly at each resized grid point (ray cast there).

    For a mirrored instance: the mirror image of the point seen at the mirrored location of the
    original (the object is symmetric, so it lies on the object).
    """
    orig = pos / scale + offset
    cam = inst.truth.camera
    if not inst.mirrored:
        X = ray_cast_at(cam, orig[:, 0], orig[:, 1])
    else:
        F = np.diag([-1.0, 1.0, 1.0])
        W = inst.width
        cam0 = Camera(F @ cam.R @ F, cam.s, np.array([W - 1 - cam.t[0], cam.t[1]]))  # the original's camera
        X = ray_cast_at(cam0, W - 1 - orig[:, 0], orig[:, 1]) * np.array([-1.0, 1.0, 1.0])
    # a grid point on the mask but (by the sub-pixel offset) just off the surface: nearest pixel
    miss = np.isnan(X[:, 0])
    xi, yi = np.round(orig[miss, 0]).astype(int), np.round(orig[miss, 1]).astype(int)
    X[miss] = inst.truth.visible_points[yi, xi]
    return X


def make_network(scene: Scene, stride_points: int = 40, seed: int = 0):
    """A :class:`vvn.network.model.Network` whose objects are the scene's images.

    Each object gets a resized frame (scale, offset), its keypoints in that frame, and
    ``stride_points`` random descriptors (only used for the appearance of resampling neighbours).
    """
    from vvn.geometry.rotations import rotation_to_viewpoint
    from vvn.network.model import Network

    rng = np.random.default_rng(seed)
    N = len(scene.cameras)
    scales = rng.uniform(0.6, 0.9, size=N)
    offsets = rng.uniform(0, 20, size=(N, 2))
    kp = (scene.keypoints - offsets[:, None]) * scales[:, None, None]
    M = stride_points
    ids = [f"net{k // 2:03d}" + ("~m" if scene.mirrored[k] else "") for k in range(N)]
    return Network(
        settings={"class": "toy", "k": 5, "alpha": 1.0, "backend": "sift", "stride": 8},
        object_ids=tuple(ids),
        instance_ids=tuple(i.replace("~m", "") for i in ids),
        mirrored=np.asarray(scene.mirrored, bool),
        offsets=np.arange(N + 1, dtype=np.int64) * M,
        positions=rng.uniform(0, 150, size=(N * M, 2)),
        descriptors=rng.random((N * M, 16)).astype(np.float32),
        rotations=scene.rotations,
        camera_scales=np.array([c.s for c in scene.cameras]),
        camera_t=np.stack([c.t for c in scene.cameras]),
        viewpoints=np.array([rotation_to_viewpoint(c.R) for c in scene.cameras]),
        boxes=np.tile([0.0, 0.0, 150.0, 150.0], (N, 1)),
        keypoints=kp,
        feature_scales=scales,
        feature_offsets=offsets,
        sizes=np.tile([150, 150], (N, 1)).astype(np.int64),
        pairs=np.zeros((0, 2), np.int64),
        edge_src=np.zeros(0, np.int64),
        edge_dst=np.zeros(0, np.int64),
        edge_cost=np.zeros(0),
    )


def exact_alignment(target: Instance, scene: Scene, net, stride: int = 8, noise: float = 0.0, seed: int = 0):
    """An :class:`vvn.network.align.AlignmentResult` of the target and its mirror with exact matches.

    The match of a grid point in network image n is the projection there of the 3D point it shows
    (the mirror's points show the mirror images of the target's visible points, which lie on the
    object because it is symmetric), mapped to image n's resized frame; ``noise`` adds Gaussian
    pixel noise. Returns ``(alignment, (descriptors, mirror descriptors), (truth points, mirror truth
    points))``.
    """
    from vvn.network.align import AlignmentResult, ImageAlignment
    from vvn.network.dock import Docking

    rng = np.random.default_rng(seed)
    perm = np.arange(len(KEYPOINT_NAMES))
    perm[[0, 1, 2, 3]] = [1, 0, 3, 2]
    mir = mirror_instance(target, perm)
    out, descs, truths = [], [], []
    for inst, R in ((target, target.truth.camera.R), (mir, mir.truth.camera.R)):
        ys, xs = np.nonzero(inst.mask)
        scale = 150.0 / (ys.max() - ys.min() + 1)
        offset = np.array([xs.min() - 0.5 + 0.5 / scale, ys.min() - 0.5 + 0.5 / scale])
        pos = resized_grid(inst.mask, scale, offset, stride)
        X = grid_truth(inst, pos, scale, offset)
        loc = (scene.project(X) - net.feature_offsets[:, None]) * net.feature_scales[:, None, None]
        loc = loc + noise * rng.normal(size=loc.shape)
        T = len(pos)
        N = net.num_objects
        out.append(ImageAlignment(
            test_id=inst.id, mirrored=inst.mirrored, rotation=R, positions=pos, feature_scale=scale,
            feature_offset=offset, size=np.array([150, int(np.ceil(inst.width * scale))]),
            object_ids=net.object_ids, index=np.zeros((N, T), np.int32), location=loc, cost=np.ones((N, T)),
            docking=Docking(np.arange(1), np.arange(T), np.zeros(T, np.int64), np.ones(T), T, "all"),
        ))
        descs.append(rng.random((T, 16)).astype(np.float32))
        truths.append(X)
    return AlignmentResult(out[0], out[1], "memory"), descs, truths
