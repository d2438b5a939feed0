"""Diagnostic (session 15): the target view and its mirror turned by one shared yaw fitted in the factorization.

The keypoint-estimated test camera is off mostly in azimuth (docs/fidelity.md sections 2h, 2i, 2l:
the demo's cars 9.4 and 14.6 degrees, a turn about the object's up axis). Held at that camera, the
anchored factorization maps the network's shape into the target frame turned by the error, and the
mirror view, held at the mirror image of the same camera, turns the other way: the hidden side
parts from the visible one in a V. ``ReconstructionSettings.target_yaw`` lets the solver turn the
target view by a yaw ``psi`` about the object's up axis and its mirror by ``-psi`` (``M Rz(psi) M =
Rz(-psi)``), fitted by resecting them against the shape the network images alone give their points,
then held in the usual solve. Per test object of a prepared network (an ``vvn eval recon`` report's
split), this prints the Chamfer, depth scale and rotation with the yaw held (today) and fitted, with
``--redock N`` also after docking again N times with the camera turned by the fitted yaw (fitting
again each time), with ``--truth-camera`` docked with the TRUE camera (ORACLE), and the camera's yaw
error against the TRUE camera before and after (truth only scores). Session 15 (docs/fidelity.md
section 2o): the fit is shrunk (about 0.4 of a large error per docking: the matches were docked with
the estimated camera) and noisy; no variant is better on all seven tuning sets (sofa +8%, +15%), so
``target_yaw`` stays off. Usage::

    .venv/bin/python benchmarks/diag_target_yaw.py out/fid/tune-car40 --net out/s5/or-car/net --report out/s5/or-car/report.json \\
        [--max-yaw 20] [--redock 2] [--truth-camera] [--base KEY=VALUE,...] [--max-instances N]

Prints one JSON object: the means per variant and the per-object yaws.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np


def object_yaw(R_from: np.ndarray, R_to: np.ndarray) -> float:
    """Degrees: the turn about the object's up axis z taking camera ``R_from`` to ``R_to`` (``R_to ~ R_from Rz``)."""
    D = np.asarray(R_from, np.float64).T @ np.asarray(R_to, np.float64)
    return float(np.rad2deg(np.arctan2(D[1, 0], D[0, 0])))


def main() -> None:
    from vvn.collection import load_collection
    from vvn.evaluate.reconstruction import score_reconstruction
    from vvn.network.align import Aligner
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_levers import reconstruction_base

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--net", required=True)
    ap.add_argument("--report", required=True, help="the eval recon report.json (its split's test models)")
    ap.add_argument("--max-yaw", default="20", help="comma-separated bounds (degrees) to try")
    ap.add_argument("--base", default="", help="reconstruction settings over the defaults (bench_levers.py --base)")
    ap.add_argument("--max-instances", type=int, default=None)
    ap.add_argument("--redock", type=int, default=0,
                    help="also dock again with the camera turned by the fitted yaw, this many times (variant redockN)")
    ap.add_argument("--truth-camera", action="store_true", help="also dock with the TRUE camera (ORACLE)")
    a = ap.parse_args()
    rep = json.loads(open(a.report).read())
    test_models = set(rep["split"]["test_models"])
    col = load_collection(a.collection)
    insts = [i for i in col.instances if i.source_id in test_models]
    insts = [i for i in insts if i.camera is not None][: a.max_instances]
    aligner = Aligner(a.net)
    base = ReconstructionSettings(**reconstruction_base(a.base))
    variants = {"held": base}
    for m in a.max_yaw.split(","):
        variants[f"yaw{m}"] = replace(base, target_yaw=float(m))
    names = list(variants) + [f"redock{k}" for k in range(1, a.redock + 1)] + (["truth_camera"] if a.truth_camera else [])
    rows = {v: [] for v in names}
    last = list(variants)[-1]
    for inst in insts:
        al, descs = aligner.align_views(inst.image, inst.mask, inst.camera.R, test_id=inst.id)
        err0 = object_yaw(inst.camera.R, inst.truth.camera.R)
        line = {"true_yaw_error": round(err0, 1)}
        for v, st in variants.items():
            rec = reconstruct_from_alignment(aligner.network, al, inst.image, st, descriptors=descs,
                                             class_name=col.class_name, mask=inst.mask)
            sc = score_reconstruction(rec, inst.truth)
            fitted = object_yaw(inst.camera.R, rec.camera.R)
            rows[v].append((sc.chamfer, sc.depth_scale, sc.rotation_deg, fitted, err0))
            line[v] = (round(sc.chamfer, 4), round(fitted, 1))
        Rk = np.asarray(rec.camera.R, np.float64)  # the last variant's fitted camera
        for k in range(1, a.redock + 1):
            alk, dk = aligner.align_views(inst.image, inst.mask, Rk, test_id=inst.id)
            rec = reconstruct_from_alignment(aligner.network, alk, inst.image, variants[last], descriptors=dk,
                                             class_name=col.class_name, mask=inst.mask)
            sc = score_reconstruction(rec, inst.truth)
            Rk = np.asarray(rec.camera.R, np.float64)
            fitted = object_yaw(inst.camera.R, Rk)
            rows[f"redock{k}"].append((sc.chamfer, sc.depth_scale, sc.rotation_deg, fitted, err0))
            line[f"redock{k}"] = (round(sc.chamfer, 4), round(fitted, 1))
        if a.truth_camera:
            alt, dt = aligner.align_views(inst.image, inst.mask, inst.truth.camera.R, test_id=inst.id)
            rec = reconstruct_from_alignment(aligner.network, alt, inst.image, base, descriptors=dt,
                                             class_name=col.class_name, mask=inst.mask)
            sc = score_reconstruction(rec, inst.truth)
            rows["truth_camera"].append((sc.chamfer, sc.depth_scale, sc.rotation_deg, err0, err0))
            line["truth_camera"] = round(sc.chamfer, 4)
        print(inst.id, line, flush=True)
    out = {}
    for v, r in rows.items():
        A = np.array(r)
        resid = A[:, 4] - A[:, 3]  # the true camera's yaw error left after the fit
        out[v] = {"chamfer": float(A[:, 0].mean()), "depth_scale": float(A[:, 1].mean()),
                  "rotation_deg": float(A[:, 2].mean()), "yaw_error_mean_abs": float(np.abs(resid).mean()),
                  "yaw_error_before": float(np.abs(A[:, 4]).mean()),
                  "yaw_corr": float(np.corrcoef(A[:, 3], A[:, 4])[0, 1]) if A[:, 3].std() > 1e-6 else 0.0,
                  "yaws": [round(float(x), 1) for x in A[:, 3]]}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
