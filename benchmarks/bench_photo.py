"""Benchmark: one real photo through features, pose, docking, alignment and reconstruction (issue 11).

Target: ``vvn.photo.run_photo`` (SIFT grid features of the photo and its mirror, the 24-bin pose
classifier, and for each of the top pose hypotheses docking + exact fast alignment of the photo and
its mirror to every network object + the reconstruction, the best-scoring one kept) <= 2 s median in
one process once the network is loaded, with a 1,000-object network. Loading (opening the network,
its geodesic table and pose classifier) and the first call (numba compilation, caches) are timed
separately.

The network is procedural in size only (:func:`vvn.network.synthetic.synthetic_network`: random
poses, points on an ellipsoid in a 150-px frame, its 8-D appearance lifted to SIFT-sized 128-D
descriptors by a fixed random map, k = 30
pose neighbours, 12 keypoints projected from a symmetric keypoint shape), stored like a built
network (``nodes.npz``, ``descriptors.npy``, ``edges.npz``, ``settings.json`` with a SIFT stride-8
feature record), its exact table precomputed and a pose classifier trained on it. It is built once
into ``--work-dir`` (default: a temporary folder) and reused when the folder already holds it.
Its matches are meaningless for a real photo: only the timing is measured. The photo is a real car
photo of ``../shared/data/car_parts_photos`` segmented by GrabCut (timed apart too). The hypotheses' reconstructions run in threads (``run_photo(threads=...)``); every repeat is
also timed with one thread, and the two results are checked to be the same. Prints one
JSON object::

    .venv/bin/python benchmarks/bench_photo.py [--objects 1000 --points 300 --hypotheses 4 --repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_S = 2.0
ROOT = Path(__file__).resolve().parents[1]
PHOTO = ROOT.parent / "shared" / "data" / "car_parts_photos" / "JPEGImages" / "train300.jpg"

#: A symmetric car-like keypoint shape on the synthetic ellipsoid (left members at x < 0).
_K3 = np.array([[sx * 0.8, y, z] for (y, z) in ((0.6, 0.0), (-0.6, 0.0), (0.3, -0.3), (-0.3, -0.3),
                                               (0.5, 0.25), (-0.5, 0.25)) for sx in (-1, 1)])
_NAMES = [f"{s}_{n}" for n in ("front_light", "back_light", "front_wheel", "back_wheel", "front_top", "back_top")
          for s in ("left", "right")]


def build_bench_network(out: Path, objects: int, points: int, k: int = 30, seed: int = 0, workers: int = 2) -> Path:
    """Store a synthetic network of ``objects`` x ``points`` nodes in ``out`` (table and pose included)."""
    from vvn.features import make_config
    from vvn.geometry.rotations import rotation_to_viewpoint
    from vvn.network.build import precompute_network
    from vvn.network.model import NETWORK_FORMAT, NETWORK_VERSION, Network, save_network
    from vvn.network.synthetic import synthetic_network
    from vvn.pose import train_network_pose
    from vvn.sources.render import mirror_pairs

    syn = synthetic_network(objects, points, k, seed=seed)  # 8-D appearance: the links are cheap to make
    # SIFT-sized node descriptors (128-D): a fixed random lift of the 8-D ones, so docking costs the
    # same as with real SIFT descriptors
    lift = np.random.default_rng(seed).normal(size=(syn.descriptors.shape[1], 128)) / np.sqrt(128)
    descriptors = np.ascontiguousarray(syn.descriptors @ lift, dtype=np.float32)
    N, V = objects, objects * points
    offsets = np.arange(N + 1, dtype=np.int64) * points
    R = syn.rotations
    kp = np.empty((N, len(_K3), 2))
    boxes = np.empty((N, 4))
    for j in range(N):
        cam = (_K3 * np.array([1.0, 0.6, 0.4])) @ R[j].T
        kp[j] = cam[:, :2] * 60.0 + 75.0
        kp[j][cam[:, 2] > 0.1] = np.nan  # the far side is hidden
        p = syn.positions[offsets[j]:offsets[j + 1]]
        boxes[j] = [p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()]
    A = syn.graph.adjacency
    rows = np.repeat(np.arange(V, dtype=np.int64), np.diff(np.asarray(A.indptr, dtype=np.int64)))
    pairs = np.unique(np.sort(np.c_[np.repeat(np.arange(N), syn.neighbours.shape[1]), syn.neighbours.ravel()], 1),
                      axis=0)
    settings = {"format": NETWORK_FORMAT, "version": NETWORK_VERSION, "k": int(k), "alpha": float(syn.alpha), "backend": "sift", "stride": 8, "objects": N, "nodes": V,
                "edges": int(len(rows)), "pairs": int(len(pairs)), "features": make_config("sift").record(),
                "weights": None, "class": "car", "keypoint_names": _NAMES,
                "mirror_pairs": [list(p) for p in mirror_pairs(_NAMES)], "collection": None,
                "synthetic": {"objects": N, "points": points, "seed": seed}}
    net = Network(
        settings=settings, object_ids=tuple(f"o{j:04d}" for j in range(N)), instance_ids=tuple(f"o{j:04d}" for j in range(N)),
        mirrored=np.zeros(N, bool), offsets=offsets, positions=syn.positions, descriptors=descriptors,
        rotations=R, camera_scales=np.full(N, 60.0), camera_t=np.full((N, 2), 75.0),  # the cameras the keypoints show
        viewpoints=np.array([rotation_to_viewpoint(r) for r in R]), boxes=boxes, keypoints=kp,
        feature_scales=np.ones(N), feature_offsets=np.zeros((N, 2)), sizes=np.tile([150, 150], (N, 1)),
        pairs=pairs.astype(np.int64), edge_src=rows, edge_dst=np.asarray(A.indices, dtype=np.int64),
        edge_cost=A.data.astype(np.float64),
    )
    save_network(net, out, overwrite=True)
    train_network_pose(out, seed=seed)
    precompute_network(out, workers=workers, progress=False)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=1000)
    ap.add_argument("--points", type=int, default=300)
    ap.add_argument("--hypotheses", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--photo", type=Path, default=PHOTO)
    ap.add_argument("--work-dir", type=Path, default=None, help="Keep (and reuse) the network here.")
    ap.add_argument("--workers", type=int, default=2, help="Processes for the one-off precompute.")
    ap.add_argument("--threads", type=int, default=None, help="Reconstruction threads (default: the CPU count).")
    args = ap.parse_args()

    from vvn.network.align import Aligner
    from vvn.photo import load_photo, run_photo
    from vvn.pose import load_network_pose

    work = args.work_dir or Path(tempfile.mkdtemp(prefix="vvn-bench-photo-"))
    net_dir = work / f"net-{args.objects}x{args.points}"
    t = time.perf_counter()
    built = False
    if not (net_dir / "table").is_dir() or not (net_dir / "pose.npz").exists():
        build_bench_network(net_dir, args.objects, args.points, workers=args.workers)
        built = True
    t_build = time.perf_counter() - t

    t = time.perf_counter()
    photo = load_photo(args.photo)
    t_grabcut = time.perf_counter() - t

    t = time.perf_counter()
    aligner = Aligner(net_dir)
    clf = load_network_pose(net_dir)
    t_load = time.perf_counter() - t

    t = time.perf_counter()
    first = run_photo(aligner, photo, hypotheses=args.hypotheses, classifier=clf, threads=args.threads)
    t_first = time.perf_counter() - t
    times, times_1 = [], []
    for _ in range(args.repeats):  # alternate the default threads and one thread (the same result)
        t = time.perf_counter()
        res = run_photo(aligner, photo, hypotheses=args.hypotheses, classifier=clf, threads=args.threads)
        times.append(time.perf_counter() - t)
        t = time.perf_counter()
        one = run_photo(aligner, photo, hypotheses=args.hypotheses, classifier=clf, threads=1)
        times_1.append(time.perf_counter() - t)
    same = bool(np.array_equal(res.residuals, one.residuals, equal_nan=True) and res.chosen == one.chosen
                and np.array_equal(res.reconstruction.points, one.reconstruction.points))
    med = float(np.median(times))
    out = {
        "benchmark": "photo",
        "objects": args.objects, "points_per_object": args.points, "nodes": aligner.network.num_nodes,
        "photo": str(args.photo), "photo_grid_points": int(first.alignment.original.num_points),
        "hypotheses": len(res.hypotheses), "chosen": res.chosen, "reconstructed_points": len(res.reconstruction),
        "network_built_s": round(t_build, 2) if built else None,
        "grabcut_s": round(t_grabcut, 3), "load_s": round(t_load, 3), "first_call_s": round(t_first, 3),
        "threads": args.threads or os.cpu_count(), "median_s": round(med, 3), "times_s": [round(x, 3) for x in times],
        "median_one_thread_s": round(float(np.median(times_1)), 3), "same_result_one_thread": same,
        "target_s": TARGET_S,
        "meets_target": med <= TARGET_S,
        "machine": {"cpus": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2)},
    }
    print(json.dumps(out))
    if args.work_dir is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
