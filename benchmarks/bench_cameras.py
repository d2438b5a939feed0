"""Benchmark: cameras from keypoints (issue 3).

Accuracy: CAD renders of the six PASCAL3D+ classes in ``../shared/data/pascal3d_cad`` (60 views per
model, azimuth uniform over the circle, elevation -5..30 degrees, true keypoints with
self-occlusion), cameras estimated from the keypoints alone by :func:`vvn.cameras.fit_class_cameras`
and scored by :func:`vvn.cameras.camera_errors` (after the best global rotation). Each class is run
clean and with 2 px Gaussian keypoint noise plus 20% of the visible keypoints removed at random.

Targets (median rotation error): <= 7 degrees for aeroplane, car and chair, <= 10 for bicycle,
<= 18 for sofa (tvmonitor reported); the noisy run at most 3 degrees above the clean one.
Small collections (issue 13): at ``--views 12``, median <= 8 degrees and flips <= 2% on car, chair
and aeroplane; ``--render-seed 1`` renders other views (a held-out check of the settings).

Speed: 1,000 synthetic instances x 12 keypoints (a random symmetric shape with per-instance
proportions, 1 px noise, the farthest 30% of keypoints hidden), median wall time of 3 runs,
target <= 2 s. Also timed, for the reconstruction stage: one factorization of 1,200 frames x 3,000
points with 25% missing and row weights.

Run: ``.venv/bin/python benchmarks/bench_cameras.py [--classes car,chair] [--noise-seeds 1,2,3]``;
prints one JSON object on stdout and the per-class table on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from vvn.cameras import CameraSettings, camera_errors, fit_class_cameras
from vvn.collection import Camera, Collection, Instance, Truth
from vvn.geometry.factorization import factorize
from vvn.geometry.rotations import random_rotations, rotation_angle_deg, viewpoint_to_rotation
from vvn.sources.cad import make_cad_collection

ROOT = Path(__file__).resolve().parents[1]
CAD = ROOT / ".." / "shared" / "data" / "pascal3d_cad"
CLASSES = ("aeroplane", "bicycle", "car", "chair", "sofa", "tvmonitor")
TARGETS = {"aeroplane": 7.0, "car": 7.0, "chair": 7.0, "bicycle": 10.0, "sofa": 18.0, "tvmonitor": None}
NOISE_MAX_INCREASE = 3.0
SPEED_TARGET_S = 2.0


def perturb(col: Collection, seed: int, noise_px: float = 2.0, drop: float = 0.2) -> Collection:
    """Copy of ``col`` with Gaussian keypoint noise and a fraction of visible keypoints removed."""
    rng = np.random.default_rng(seed)
    insts = []
    for inst in col.instances:
        kp = inst.keypoints + rng.normal(0.0, noise_px, inst.keypoints.shape)
        kp[rng.random(len(kp)) < drop] = np.nan
        insts.append(replace(inst, keypoints=kp))
    return replace(col, instances=insts)


def score(col: Collection, settings: CameraSettings) -> dict:
    t0 = time.perf_counter()
    fit = fit_class_cameras(col, settings)
    dt = time.perf_counter() - t0
    e = camera_errors(col, fit.cameras)
    return {
        "instances": e["instances"],
        "without_camera": e["missing"],
        "median_rotation_error_deg": round(e["median_rotation_error_deg"], 2),
        "p90_rotation_error_deg": round(e["p90_rotation_error_deg"], 2),
        "flip_share": round(e["flip_share"], 4),
        "share_over_30_deg": round(e["share_over_30_deg"], 4),
        "seconds": round(dt, 3),
    }


def synthetic(n: int, Z: int = 12, seed: int = 0) -> Collection:
    """n instances of a random symmetric Z-keypoint shape with per-instance proportions."""
    rng = np.random.default_rng(seed)
    half = Z // 2
    left = rng.uniform(-0.5, 0.5, (half, 3))
    left[:, 0] = -np.abs(left[:, 0]) - 0.1
    X = np.concatenate([left, left * [-1.0, 1.0, 1.0]])
    names = [f"left_k{i}" for i in range(half)] + [f"right_k{i}" for i in range(half)]
    pairs = [(f"left_k{i}", f"right_k{i}") for i in range(half)]
    mask = np.zeros((150, 150), bool)
    mask[10:140, 10:140] = True
    image = np.zeros((150, 150, 3), np.uint8)
    insts = []
    for i in range(n):
        a, e, th = rng.uniform(0, 360), rng.uniform(-5, 30), rng.normal(0, 4)
        R = viewpoint_to_rotation(a, e, th)
        Xi = X * np.exp(rng.normal(0.0, 0.1, 3))
        cam = Camera(R, 120.0, np.array([75.0, 75.0]))
        kp = cam.project(Xi) + rng.normal(0.0, 1.0, (Z, 2))
        depth = Xi @ R[2]
        kp[depth > np.quantile(depth, 0.7)] = np.nan
        truth = Truth(cam, a, e, th, Xi, np.zeros((1, 1, 3), np.float32), np.zeros((1, 3), np.float32))
        insts.append(Instance(f"s_v{i:04d}", image, mask, kp, f"s{i}", None, truth))
    return Collection("synthetic", names, pairs, insts, {"source": "bench_cameras synthetic"})


def factorize_large(F: int = 1200, P: int = 3000, missing: float = 0.25, seed: int = 0) -> dict:
    """Reconstruction-scale factorization: F frames x P points, 1 px noise, weights 1..3."""
    rng = np.random.default_rng(seed)
    S = rng.normal(size=(3, P))
    R = random_rotations(F, seed + 1)
    s = rng.uniform(50, 100, F)
    t = rng.uniform(0, 150, (F, 2))
    W = ((s[:, None, None] * R[:, :2]) @ S + t[:, :, None]).reshape(2 * F, P) + rng.normal(0, 1, (2 * F, P))
    W[np.repeat(rng.random((F, P)) < missing, 2, axis=0)] = np.nan
    w = rng.integers(1, 4, F).astype(float)
    t0 = time.perf_counter()
    fac = factorize(W, w, reference_rotations=R)
    dt = time.perf_counter() - t0
    err = rotation_angle_deg(np.einsum("fij,fkj->fik", fac.rotations, R))
    return {
        "frames": F,
        "points": P,
        "missing": missing,
        "seconds": round(dt, 3),
        "sweeps": fac.iterations,
        "residual_px": round(fac.residual, 4),
        "max_rotation_error_deg": round(float(err.max()), 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--classes", default=",".join(CLASSES))
    ap.add_argument("--noise-seeds", default="1", help="comma-separated seeds of the noisy runs")
    ap.add_argument("--views", type=int, default=60)
    ap.add_argument("--render-seed", type=int, default=0, help="seed of the rendered views (another seed: held-out views)")
    ap.add_argument("--min-factorize", type=int, default=None, help="override CameraSettings.min_factorize")
    ap.add_argument("--aspect-sd", type=float, default=None, help="override CameraSettings.aspect_sd")
    ap.add_argument("--no-hidden-keypoints", action="store_true",
                    help="CameraSettings.hidden_keypoints off (the keypoint fit alone, before session 15)")
    ap.add_argument("--skip-speed", action="store_true")
    args = ap.parse_args()
    over = {k: v for k, v in (("min_factorize", args.min_factorize), ("aspect_sd", args.aspect_sd)) if v is not None}
    if args.no_hidden_keypoints:
        over["hidden_keypoints"] = "off"
    settings = CameraSettings(**over)
    seeds = [int(s) for s in args.noise_seeds.split(",") if s]
    classes = [c for c in args.classes.split(",") if c]

    table = {}
    for cls in classes:
        t0 = time.perf_counter()
        col = make_cad_collection(CAD, cls, views=args.views, seed=args.render_seed, progress=False)
        render_s = time.perf_counter() - t0
        clean = score(col, settings)
        noisy = [score(perturb(col, s), settings) for s in seeds]
        worst = max(n["median_rotation_error_deg"] for n in noisy)
        target = TARGETS.get(cls)
        table[cls] = {
            "models": len(col.source_ids),
            "keypoints": len(col.keypoint_names),
            "mean_visible_keypoints": round(float(np.mean([i.visible().sum() for i in col.instances])), 2),
            "render_seconds": round(render_s, 1),
            "clean": clean,
            "noisy": noisy[0] if len(noisy) == 1 else noisy,
            "noise_increase_deg": round(worst - clean["median_rotation_error_deg"], 2),
            "target_median_deg": target,
            "meets_target": None if target is None else bool(clean["median_rotation_error_deg"] <= target),
            "meets_noise_target": bool(worst - clean["median_rotation_error_deg"] <= NOISE_MAX_INCREASE),
        }
        print(
            f"{cls:10s} clean med {clean['median_rotation_error_deg']:6.2f} p90 {clean['p90_rotation_error_deg']:6.2f} "
            f"flip {clean['flip_share']:.3f} | noisy med {worst:6.2f} (+{worst - clean['median_rotation_error_deg']:.2f}) "
            f"| target {target} | {clean['seconds']:.2f}s",
            file=sys.stderr,
            flush=True,
        )

    out: dict = {
        "benchmark": "cameras from keypoints",
        "data": f"PASCAL3D+ CAD renders, {args.views} views/model, azimuth 0..360, elevation -5..30, "
                f"seed {args.render_seed}",
        "min_factorize": settings.min_factorize,
        "aspect_sd": settings.aspect_sd,
        "hidden_keypoints": settings.hidden_keypoints,
        "noise": f"2 px Gaussian + 20% of visible keypoints removed (seeds {seeds})",
        "error": "rotation angle after the best global rotation (robust chordal fit); flip = azimuth off by > 90 deg",
        "classes": table,
    }
    if not args.skip_speed:
        col = synthetic(1000)
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            fit = fit_class_cameras(col, settings)
            times.append(time.perf_counter() - t0)
        e = camera_errors(col, fit.cameras)
        out["speed"] = {
            "instances": 1000,
            "keypoints": 12,
            "median_seconds": round(float(np.median(times)), 3),
            "target_seconds": SPEED_TARGET_S,
            "meets_target": bool(np.median(times) <= SPEED_TARGET_S),
            "median_rotation_error_deg": round(e["median_rotation_error_deg"], 2),
            "note": "wall time on a shared 2-core machine (other jobs running)",
        }
        print(f"speed: 1000 x 12 in {np.median(times):.2f} s (median of 3)", file=sys.stderr)
        out["factorize_large"] = factorize_large()
        print(f"factorize 2400 x 3000: {out['factorize_large']['seconds']:.2f} s", file=sys.stderr)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
