"""Benchmark: network build (pose kNN, warp priors, matching costs, argmin edges) on synthetic objects.

Target (issue 5): 1,000 objects x 300 points, k = 30, SIFT-sized descriptors (D = 128) -> <= 10 min
on the 2-core development machine. The objects are synthetic (no images): random poses, 300 grid
points each, random unit descriptors and 12 keypoints projected from a fixed 3D template with about
a quarter of them missing, and masks that are the boxes of the projected template; the default depth prior (``--prior depth``) triangulates
the keypoint shape, carves the vote hull and lifts every grid; ``--prior tps`` fits the paper's TPS
warps (and some box-affine fallbacks).

Prints one JSON object: sizes, wall time of the build (median of ``--repeats``), pairs, edges,
warps by kind and peak resident memory.

    .venv/bin/python benchmarks/bench_build.py [--objects 1000] [--points 300] [--k 30] [--repeats 1] [--prior depth]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

import numpy as np

from vvn.geometry.rotations import random_rotations
from vvn.network.build import BuildSettings, build_graph
from vvn.network.model import NetworkObject


def synthetic_objects(n: int, m: int, dim: int = 128, z: int = 12, seed: int = 0) -> list[NetworkObject]:
    """n synthetic network objects of m points (positions in a 150-px frame), deterministic by seed."""
    rng = np.random.default_rng(seed)
    R = random_rotations(n, seed)
    template = rng.uniform(-0.5, 0.5, size=(z, 3))
    side = int(np.ceil(np.sqrt(m)))
    gx, gy = np.meshgrid(np.arange(side) * 8 + 4.0, np.arange(side) * 8 + 4.0)
    grid = np.c_[gx.ravel(), gy.ravel()][:m]
    objs = []
    for i in range(n):
        d = rng.normal(size=(m, dim)).astype(np.float32)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        kp = (template @ R[i][:2].T) * 120 + 75
        lo, hi = np.floor(kp.min(0)).astype(int), np.ceil(kp.max(0)).astype(int)
        mask = np.zeros((150, 150), bool)  # the box of the whole projected template
        mask[max(lo[1], 0):hi[1] + 1, max(lo[0], 0):hi[0] + 1] = True
        kp[rng.random(z) < 0.25] = np.nan
        objs.append(
            NetworkObject(
                object_id=f"obj{i:04d}",
                instance_id=f"obj{i:04d}",
                mirrored=False,
                positions=grid.copy(),
                descriptors=d,
                keypoints=kp,
                box=np.array([0.0, 0.0, grid[:, 0].max() + 4, grid[:, 1].max() + 4]),
                rotation=R[i],
                camera_scale=120.0,  # the camera the keypoints show
                camera_t=np.array([75.0, 75.0]),
                size=np.array([150, 150]),
                mask=mask,
            )
        )
    return objs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=1000)
    ap.add_argument("--points", type=int, default=300)
    ap.add_argument("--k", type=int, default=30)
    ap.add_argument("--dim", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--prior", default="depth", help="the edges' warp prior: depth (default) or tps (the paper's)")
    a = ap.parse_args()
    objs = synthetic_objects(a.objects, a.points, a.dim)
    times = []
    net = None
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        net = build_graph(objs, BuildSettings(k=a.k, prior=a.prior), progress=False)
        times.append(time.perf_counter() - t0)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(
        json.dumps(
            {
                "benchmark": "network_build",
                "objects": a.objects,
                "points_per_object": a.points,
                "nodes": a.objects * a.points,
                "descriptor_dim": a.dim,
                "k": a.k,
                "pairs": net.settings["pairs"],
                "edges": net.settings["edges"],
                "warps": net.settings["warps"],
                "prior": a.prior,
                "build_s": float(np.median(times)),
                "repeats": a.repeats,
                "target_s": 600.0,
                "peak_rss_mb": round(peak_mb, 1),
                "threads": os.cpu_count(),
                "load_avg_1m": round(os.getloadavg()[0], 2),
                "note": "synthetic objects; one process, one worker thread per CPU (BLAS 1 thread each); shared machine",
            }
        )
    )


if __name__ == "__main__":
    main()
