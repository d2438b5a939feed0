"""Benchmark: one single-image reconstruction with a ~600-image network, alignments given (issue 7).

Target: ``reconstruct_from_alignment`` (resampling weights with appearance neighbours, the
observation matrix with synthetic inliers, the factorization, read-back, xy-snapping, colours)
<= 3 s median for a network of 600 images (300 training images and their mirrors), a target of
~300 grid points and its mirror (~300), 12 keypoints (540 synthetic inlier columns), SIFT-sized
descriptors (M = 300 per image, D = 128).

The data are synthetic, no images: a rigid 3D point object seen from random viewpoints, the
target's and its mirror's "grid points" are object points facing their camera, and the alignment of
each to every network image is the projection of the point there plus 2 px noise, with 20% of the
matches replaced by gross errors. The accuracy of the result (depth error over the bounding-box
diagonal, after fitting scale and translation) is printed beside the time. Prints one JSON object::

    .venv/bin/python benchmarks/bench_reconstruct.py [--images 600 --points 300 --repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

TARGET_S = 3.0


def _sphere_points(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on a car-like ellipsoid, symmetric across x = 0."""
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = np.array([0.22, 0.5, 0.15])
    X = u * r
    nrm = u / r
    return X, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _make_problem(n_images: int, n_points: int, seed: int):
    from vvn.collection import Camera
    from vvn.geometry.rotations import MIRROR, rotation_to_viewpoint, viewpoint_to_rotation
    from vvn.network.align import AlignmentResult, ImageAlignment
    from vvn.network.model import Network
    from vvn.geometry.rotations import mirror_rotation
    from vvn.network.dock import Docking

    rng = np.random.default_rng(seed)
    K3 = np.array([[sx * 0.18, y, 0.05] for y in (-0.35, -0.1, 0.15, 0.35) for sx in (-1, 1)]
                  + [[0.0, -0.5, 0.0], [0.0, 0.5, 0.0], [0.0, -0.1, 0.15], [0.0, 0.2, 0.15]])
    Z = len(K3)
    perm = np.arange(Z)
    perm[:8] = np.arange(8).reshape(4, 2)[:, ::-1].reshape(-1)
    cams, kps, mir = [], [], []
    for k in range(n_images // 2):
        R = viewpoint_to_rotation(rng.uniform(0, 360), rng.uniform(-5, 30), rng.normal(0, 3))
        cam = Camera(R, rng.uniform(250, 350), rng.uniform(60, 90, size=2))
        kp = cam.project(K3)
        kp[rng.random(Z) < 0.35] = np.nan  # occluded keypoints
        mcam = Camera(mirror_rotation(R), cam.s, np.array([220 - 1 - cam.t[0], cam.t[1]]))
        mkp = kp[perm].copy()
        mkp[:, 0] = 220 - 1 - mkp[:, 0]
        cams += [cam, mcam]
        kps += [kp, mkp]
        mir += [False, True]
    N = len(cams)
    M = 300
    net = Network(
        settings={"class": "car", "k": 30, "alpha": 1.0, "backend": "sift", "stride": 8},
        object_ids=tuple(f"obj{k // 2:04d}" + ("~m" if mir[k] else "") for k in range(N)),
        instance_ids=tuple(f"obj{k // 2:04d}" for k in range(N)),
        mirrored=np.array(mir),
        offsets=np.arange(N + 1, dtype=np.int64) * M,
        positions=rng.uniform(0, 150, size=(N * M, 2)),
        descriptors=rng.random((N * M, 128), dtype=np.float32),
        rotations=np.stack([c.R for c in cams]),
        camera_scales=np.array([c.s for c in cams]),
        camera_t=np.stack([c.t for c in cams]),
        viewpoints=np.array([rotation_to_viewpoint(c.R) for c in cams]),
        boxes=np.tile([0.0, 0.0, 150.0, 150.0], (N, 1)),
        keypoints=np.stack(kps),
        feature_scales=np.ones(N),
        feature_offsets=np.zeros((N, 2)),
        sizes=np.tile([150, 220], (N, 1)).astype(np.int64),
        pairs=np.zeros((0, 2), np.int64),
        edge_src=np.zeros(0, np.int64),
        edge_dst=np.zeros(0, np.int64),
        edge_cost=np.zeros(0),
    )
    # the target and its mirror
    R = viewpoint_to_rotation(40.0, 15.0, 0.0)
    tcam = Camera(R, 300.0, np.array([110.0, 75.0]))
    X, nrm = _sphere_points(6 * n_points, rng)
    facing = (nrm @ R[2]) < -0.2
    Xt = X[facing][:n_points]
    W = 220
    images, truths = [], []
    for mirrored in (False, True):
        c = tcam if not mirrored else Camera(mirror_rotation(R), tcam.s, np.array([W - 1 - tcam.t[0], tcam.t[1]]))
        Xv = Xt if not mirrored else Xt @ MIRROR
        pos = c.project(Xv)
        loc = np.stack([cc.project(Xv) for cc in cams]) + rng.normal(scale=2.0, size=(N, len(Xv), 2))
        bad = rng.random((N, len(Xv))) < 0.2
        loc[bad] = rng.uniform(0, 150, size=(int(bad.sum()), 2))
        T = len(Xv)
        images.append(ImageAlignment(
            test_id="target" + ("~m" if mirrored else ""), mirrored=mirrored, rotation=c.R, positions=pos,
            feature_scale=1.0, feature_offset=np.zeros(2), size=np.array([150, W]), object_ids=net.object_ids,
            index=np.zeros((N, T), np.int32), location=loc, cost=np.ones((N, T)),
            docking=Docking(np.arange(10), np.arange(T), np.zeros(T, np.int64), np.ones(T), T, "all"),
        ))
        truths.append(np.concatenate([c.project(Xv), (c.s * c.depth(Xv))[:, None]], 1) if not mirrored else None)
    alignment = AlignmentResult(images[0], images[1], "memory")
    descs = [rng.random((len(Xt), 128), dtype=np.float32) for _ in range(2)]
    image = rng.integers(0, 256, size=(150, W, 3), dtype=np.uint8)
    return net, alignment, descs, image, truths[0]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=int, default=600, help="network images (half of them mirrors)")
    p.add_argument("--points", type=int, default=300, help="target grid points (and as many mirror points)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--solver", default="anchored", choices=["anchored", "factorize"])
    p.add_argument("--robust-scale", type=float, default=None, help="the anchored solver's Cauchy scale [default: the library's]")
    p.add_argument("--match-quantile", type=float, default=None, help="share of matches kept [default: the library's; 1 = all]")
    a = p.parse_args()
    from vvn.evaluate.reconstruction import fit_scale_translation
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment

    net, al, descs, image, truth = _make_problem(a.images, a.points, a.seed)
    from vvn.cli.common import match_loss_settings

    st = ReconstructionSettings(solver=a.solver, **match_loss_settings(a.robust_scale, a.match_quantile))
    times, rec = [], None
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        rec = reconstruct_from_alignment(net, al, image, st, descriptors=descs)
        times.append(time.perf_counter() - t0)
    sel = rec.target
    got = rec.points[sel]
    want = truth[rec.index[sel]]
    s, t = fit_scale_translation(got, want)
    diag = float(np.linalg.norm(want.max(0) - want.min(0)))
    Q = len(net.keypoints[0]) * (len(net.keypoints[0]) - 1) // 2 * 8 + len(net.keypoints[0])
    med = float(np.median(times))
    res = {
        "benchmark": "reconstruct",
        "solver": a.solver,
        "network_images": int(net.num_objects),
        "target_points": int(al.original.num_points),
        "mirror_points": int(al.mirror.num_points),
        "inlier_columns": int(Q),
        "observation_matrix": [2 * (net.num_objects + 2), int(al.original.num_points + al.mirror.num_points + Q)],
        "repeats": a.repeats,
        "median_s": med,
        "min_s": float(np.min(times)),
        "iterations": int(rec.iterations),
        "depth_error": float(np.abs(s * got[:, 2] + t[2] - want[:, 2]).mean() / diag),
        "target_s": TARGET_S,
        "meets_target": bool(med <= TARGET_S),
        "cpu_count": os.cpu_count(),
        "note": "timings on a shared machine are taken under contention",
    }
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
