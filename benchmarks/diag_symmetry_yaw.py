"""Diagnostic (session 12): the hidden side reflected about a symmetry plane whose yaw is refitted at test time.

With the learned depth the target's visible points no longer depend on its camera, but the hidden
side (``learned_depth_mirror="reflect"``) is their mirror image about the object frame's plane
x = c, which the keypoint-estimated camera places: on the tuning car reflecting with the TRUE
camera gives Chamfer 0.0137 against 0.0164 with the estimated one. Here the plane's yaw (a rotation
of the estimated object frame about its up axis z, within +-``--max-yaw`` degrees) is chosen from
the method's own inputs only:

* ``spill``: the mean distance (pixels) by which the reflected points fall outside the target's mask;
* ``self``: the mean distance from each reflected visible point to the nearest visible point,
  truncated at two grid steps (the visible front, back and roof are their own mirror images);
* ``both``: their sum.

The plane's offset is the median of ``(n . P_mirror + n . P_source) / 2`` over the mirror points and
their source target points (as :func:`vvn.reconstruct.pipeline.symmetric_hidden_side`), the mirror
points as solved (``--base-mirror solved``) or, for a second pass, after the pipeline's own
reflection (``reflect``). ``truth_yaw`` is the ORACLE: the yaw between the estimated and the true
camera. Truth only scores. Session 12 (docs/fidelity.md section 2l): ``spill`` came close to the
oracle on the seed-7 tuning car (Chamfer 0.0164 -> 0.0144, oracle 0.0146) and failed on a second
tuning car (seed 3: 0.0191 -> 0.0224, oracle 0.0175): the spill is flat or one-sided in the yaw for
most views, so it was not made a setting. Usage::

    .venv/bin/python benchmarks/diag_symmetry_yaw.py out/fid/tune-car40 --net out/s5/or-car/net --report out/s5/or-car/report.json

Prints one JSON object: mean Chamfer, depth scale and rotation per rule, and the chosen yaws.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import cKDTree

    from vvn.collection import load_collection
    from vvn.evaluate.reconstruction import score_points
    from vvn.network.align import Aligner
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
    from vvn.reconstruct.pipeline import hold_in_silhouette

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--net", required=True)
    ap.add_argument("--report", required=True, help="the eval recon report.json (its split's test models)")
    ap.add_argument("--max-yaw", type=float, default=20.0)
    ap.add_argument("--step", type=float, default=1.0)
    ap.add_argument("--base-mirror", default="solved", choices=("solved", "reflect"),
                    help="the mirror points the plane's offset is read from: as solved, or after the pipeline's "
                         "reflection (learned_depth_mirror='reflect')")
    ap.add_argument("--curves", default=None, help="write each object's cost against yaw to this JSON file")
    a = ap.parse_args()
    rep = json.loads(open(a.report).read())
    test_models = set(rep["split"]["test_models"])
    col = load_collection(a.collection)
    aligner = Aligner(a.net)
    st = ReconstructionSettings(learned_depth=1.0, learned_depth_mirror=a.base_mirror, silhouette=False)
    yaws = np.arange(-a.max_yaw, a.max_yaw + 1e-9, a.step)
    rules = ("none", "spill", "self", "both", "truth_yaw")
    scores = {r: [] for r in rules}
    curves = {}
    chosen = {r: [] for r in rules}
    for inst in col.instances:
        if inst.source_id not in test_models or inst.camera is None:
            continue
        al, descs = aligner.align_views(inst.image, inst.mask, inst.camera.R, test_id=inst.id)
        rec = reconstruct_from_alignment(aligner.network, al, inst.image, st, descriptors=descs,
                                         class_name=col.class_name, mask=inst.mask)
        P = rec.points
        t, m = rec.target, rec.mirror
        W = inst.image.shape[1]
        src_px = rec.positions[m].copy()
        src_px[:, 0] = W - 1 - src_px[:, 0]
        tree = cKDTree(rec.positions[t])
        dsrc, k = tree.query(src_px)
        step = float(np.median(cKDTree(rec.positions[t]).query(rec.positions[t], k=2)[0][:, 1]))
        ok = dsrc <= 1.5 * step
        ti = np.flatnonzero(t)
        mi = np.flatnonzero(m)[ok]
        srcP = P[ti[k[ok]]]
        R = rec.camera.R
        out_dist = distance_transform_edt(~np.asarray(inst.mask, bool))
        H, Wm = out_dist.shape
        vis = P[t]
        vtree = cKDTree(vis)
        # the yaw of the true camera relative to the estimated one, about the object's z (ORACLE row)
        Rt = inst.truth.camera.R
        D = R.T @ Rt  # object-frame rotation between the two
        true_yaw = float(np.rad2deg(np.arctan2(D[1, 0], D[0, 0])))

        def reflect(yaw):
            c, s = np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw))
            n = R @ np.array([c, s, 0.0])
            n /= np.linalg.norm(n)
            d = float(np.median(0.5 * (P[mi] @ n + srcP @ n)))
            return n, d

        def costs(yaw):
            n, d = reflect(yaw)
            Q = srcP - 2.0 * (srcP @ n - d)[:, None] * n[None]
            xy = np.clip(np.rint(Q[:, :2]).astype(int), 0, [Wm - 1, H - 1])
            spill = float(out_dist[xy[:, 1], xy[:, 0]].mean())
            V = vis - 2.0 * (vis @ n - d)[:, None] * n[None]
            self_ = float(np.minimum(vtree.query(V)[0], 2.0 * step).mean())
            return spill, self_, Q

        table = {y: costs(y) for y in yaws}
        curves[inst.id] = {"true_yaw": true_yaw, "spill": [table[y][0] for y in yaws], "self": [table[y][1] for y in yaws]}
        pick = {"none": 0.0, "spill": min(yaws, key=lambda y: table[y][0]),
                "self": min(yaws, key=lambda y: table[y][1]),
                "both": min(yaws, key=lambda y: table[y][0] + table[y][1]),
                "truth_yaw": float(np.clip(true_yaw, -a.max_yaw, a.max_yaw))}
        for r in rules:
            y = pick[r]
            Q = table[y][2] if y in table else costs(y)[2]
            pts = P.copy()
            pts[mi] = Q
            pts, _ = hold_in_silhouette(pts, inst.mask)
            sc = score_points(pts, rec.positions, rec.mirror, rec.target, inst.truth)
            scores[r].append((sc.chamfer, sc.depth_scale, sc.rotation_deg))
            chosen[r].append(round(float(y), 1))
        print(inst.id, {r: (round(scores[r][-1][0], 4), chosen[r][-1]) for r in rules}, f"true yaw {true_yaw:.1f}",
              flush=True)
    out = {r: {"chamfer": float(np.mean([s[0] for s in scores[r]])),
               "depth_scale": float(np.mean([s[1] for s in scores[r]])),
               "rotation_deg": float(np.mean([s[2] for s in scores[r]])), "yaw": chosen[r]} for r in rules}
    if a.curves:
        Path(a.curves).write_text(json.dumps({"yaws": yaws.tolist(), "objects": curves}))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
