"""Benchmark: dense grid features per instance (targets: sift <= 40 ms, mobilenet <= 60 ms at strides 6 and 8, and at 3 on thin objects).

Run: ``.venv/bin/python benchmarks/bench_features.py [--repeat 5] [--figure matches.png]``

Instances: renders of the shared PASCAL3D+ car CAD models (5 models x 4 views, 150 px tall, 155-520
px wide: the width decides how many 224-px tiles the network needs) and one synthetic textured object
(300 x 450 px, frame 150 x 223); and, at stride 3 (the default for renders of thin objects since
session 21), renders of the shared chair CAD models (10 models x 2 views). Each instance is extracted ``--repeat`` times after a warm-up (the
MobileNetV2 interpreter is built once, outside the timing); the per-instance time is the median of its
repeats and the reported figure is the median over instances. Prints one JSON object.

``--figure PATH`` also writes the nearest-neighbour matches of both backends between the two renders
of different car models with the closest viewpoints (top: sift, bottom: mobilenet).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / ".." / "shared"
WEIGHTS = SHARED / "models" / "mobilenet_v2_1.0_224_quant.tflite"
TARGETS_MS = {"sift": 40.0, "mobilenet": 60.0}


def _synthetic(h: int = 300, w: int = 450, seed: int = 0):
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for sigma in (2, 5, 11, 23):
        n = cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (0, 0), sigma)
        img += n / n.std()
    img = (255 * (img - img.min()) / (img.max() - img.min())).astype(np.uint8)
    yy, xx = np.mgrid[:h, :w]
    mask = ((xx - w / 2) / (0.42 * w)) ** 2 + ((yy - h / 2) / (0.4 * h)) ** 2 <= 1
    return np.repeat(img[..., None], 3, axis=2), mask


def _instances():
    from vvn.sources.cad import make_cad_collection

    col = make_cad_collection(SHARED / "data" / "pascal3d_cad", "car", views=4, seed=0, progress=False)
    items = [(i.id, i.image, i.mask) for i in col.instances]
    img, mask = _synthetic()
    items.append(("synthetic_300x450", img, mask))
    return col, items


def _chairs():
    from vvn.sources.cad import make_cad_collection

    col = make_cad_collection(SHARED / "data" / "pascal3d_cad", "chair", views=2, seed=0, progress=False)
    return [(i.id, i.image, i.mask) for i in col.instances]


def _time(fn, repeat: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _figure(col, path: Path) -> dict:
    from vvn.geometry.rotations import pose_distance
    from vvn.features import make_config
    from vvn.viz.matches import feature_match_figure

    best = min(
        ((a, b) for a, b in itertools.combinations(col.instances, 2) if a.source_id != b.source_id),
        key=lambda p: pose_distance(p[0].truth.camera.R, p[1].truth.camera.R),
    )
    a, b = best
    rows = []
    for backend in ("sift", "mobilenet"):
        rows.append(
            feature_match_figure(
                a.image, a.mask, b.image, b.mask, config=make_config(backend, 8, WEIGHTS),
                titles=(f"{backend}: {a.id}", f"nearest neighbours in {b.id}"),
            )
        )
    W = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 8), (0, W - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)
    angle = float(np.degrees(pose_distance(a.truth.camera.R, b.truth.camera.R) / np.sqrt(2)))
    return {"path": str(path), "pair": [a.id, b.id], "viewpoint_difference_deg": round(angle, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args()

    from vvn.features import extract_features, preprocess
    from vvn.features.mobilenet import get_extractor

    get_extractor(WEIGHTS)  # built once, outside the timings
    col, items = _instances()
    result: dict = {
        "benchmark": "features",
        "machine": {"cpus": os.cpu_count(), "loadavg_1min": round(os.getloadavg()[0], 2), "python": platform.python_version(),
                    "opencv_threads": cv2.getNumThreads()},
        "note": "shared machine: timings are taken under contention from other processes (see loadavg)",
        "instances": [
            {"id": iid, "image": list(img.shape[:2]), "frame": list(preprocess(img, mask).size)} for iid, img, mask in items
        ],
    }
    chairs = _chairs()
    # stride 6: the default for renders since session 20 (these are renders); 8: the paper's and photographs';
    # 3 on the chairs: the default for renders of thin objects since session 21
    runs = [(b, st, "", items) for b, st in (("sift", 6), ("mobilenet", 6), ("sift", 8), ("mobilenet", 8), ("sift", 2),
                                              ("mobilenet", 2))]
    runs += [(b, 3, "_chair", chairs) for b in ("sift", "mobilenet")]
    for backend, stride, tag, insts in runs:
        kw = {"weights": WEIGHTS} if backend == "mobilenet" else {}
        per, points = [], []
        for iid, img, mask in insts:
            per.append(_time(lambda: extract_features(img, mask, backend, stride, **kw), args.repeat))
            points.append(len(extract_features(img, mask, backend, stride, **kw)))
        key = f"{backend}_s{stride}{tag}"
        result[key] = {
            "median_ms": round(1000 * float(np.median(per)), 2),
            "max_ms": round(1000 * float(np.max(per)), 2),
            "min_ms": round(1000 * float(np.min(per)), 2),
            "median_points": int(np.median(points)),
            "descriptor_dim": int(extract_features(insts[0][1], insts[0][2], backend, stride, **kw).dim),
        }
        if stride in (6, 8) or tag:
            result[key]["target_ms"] = TARGETS_MS[backend]
            result[key]["meets_target"] = bool(result[key]["median_ms"] <= TARGETS_MS[backend])
    result["machine"]["loadavg_1min_end"] = round(os.getloadavg()[0], 2)
    if args.figure is not None:
        result["figure"] = _figure(col, args.figure)
    json.dump(result, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
