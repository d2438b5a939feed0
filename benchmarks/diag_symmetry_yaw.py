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
* ``both``: their sum;
* ``front`` (session 14): occlusion, the mean depth (pixels) by which reflected points that fall
  inside the mask on the visible surface (within 1.5 grid steps of a visible point in the image)
  lie in front of it (the nearest visible point's depth) by more than ``--front-tol`` grid steps;
  turning the plane either way from the right yaw brings reflected points forward (the hidden flank
  on one side, the object's own symmetric parts on the other), so the curve is a bowl, but jagged;
* ``front_fit`` (session 14): the vertex of a parabola fitted to the ``front`` curve.

The plane's offset is the median of ``(n . P_mirror + n . P_source) / 2`` over the mirror points and
their source target points (as :func:`vvn.reconstruct.pipeline.symmetric_hidden_side`), the mirror
points as solved (``--base-mirror solved``) or, for a second pass, after the pipeline's own
reflection (``reflect``). ``truth_yaw`` is the ORACLE: the yaw between the estimated and the true
camera. Truth only scores. Session 12 (docs/fidelity.md section 2l): ``spill`` came close to the
oracle on the seed-7 tuning car (Chamfer 0.0164 -> 0.0144, oracle 0.0146) and failed on a second
tuning car (seed 3: 0.0191 -> 0.0224, oracle 0.0175): the spill is flat or one-sided in the yaw for
most views, so it was not made a setting. Session 14 (section 2n): with W = 1 ``front_fit``
lowers the yaw error (mean 3.8 -> 2.2 and 4.2 -> 2.9 degrees) and Chamfer (0.0164 -> 0.0155, 0.0191
-> 0.0181) against reflecting at yaw 0, but under the default automatic share (W about 0.6-0.7) the
visible depth is too rough for it (0.0165 -> 0.0189, 0.0197 -> 0.0192), and the mirror points as
solved are as good or better on seed 3 either way; ``--redock`` (the target camera turned by
``front_fit``'s yaw read from W = 1, docked and reconstructed again under auto) gives 0.0167 and
0.0191 against 0.0169 and 0.0190 as solved, the TRUE camera 0.0166 and 0.0181: not made a setting. Usage::

    .venv/bin/python benchmarks/diag_symmetry_yaw.py out/fid/tune-car40 --net out/s5/or-car/net --report out/s5/or-car/report.json \
        [--learned-depth auto [--yaw-depth 1 [--redock]]] [--curves out/s14/yaw7.json]

Prints one JSON object: mean Chamfer, depth scale and rotation per rule, and the chosen yaws.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np


def parabola_vertex(yaws, costs) -> float:
    """The vertex of the parabola fitted to a cost curve (clipped to the yaws searched), 0 without a minimum."""
    a, b, _ = np.polyfit(np.asarray(yaws, float), np.asarray(costs, float), 2)
    return float(np.clip(-b / (2.0 * a), yaws[0], yaws[-1])) if a > 0 else 0.0


def main() -> None:
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import cKDTree

    from vvn.collection import load_collection
    from vvn.evaluate.reconstruction import score_points
    from vvn.geometry.rotations import rotation_z
    from vvn.network.align import Aligner
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
    from vvn.reconstruct.pipeline import hold_in_silhouette
    from vvn.reconstruct.recon import parse_learned_depth

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--net", required=True)
    ap.add_argument("--report", required=True, help="the eval recon report.json (its split's test models)")
    ap.add_argument("--max-yaw", type=float, default=20.0)
    ap.add_argument("--step", type=float, default=1.0)
    ap.add_argument("--base-mirror", default="solved", choices=("solved", "reflect"),
                    help="the mirror points the plane's offset is read from: as solved, or after the pipeline's "
                         "reflection (learned_depth_mirror='reflect')")
    ap.add_argument("--learned-depth", default="1", help="auto or a share W (default 1, session 12's runs)")
    ap.add_argument("--yaw-depth", default=None,
                    help="read the occlusion cost (front, front_fit) from the reconstruction at this learned-depth "
                         "share instead (the yaw then applied to the --learned-depth one)")
    ap.add_argument("--redock", action="store_true",
                    help="also turn the target camera by front_fit's yaw, dock and reconstruct again (redock_fit), "
                         "the same with the TRUE camera (redock_truth, ORACLE), against the mirror points as solved")
    ap.add_argument("--front-tol", type=float, default=1.0,
                    help="grid steps a reflected point may lie in front of the visible surface before it counts")
    ap.add_argument("--curves", default=None, help="write each object's cost against yaw to this JSON file")
    a = ap.parse_args()
    rep = json.loads(open(a.report).read())
    test_models = set(rep["split"]["test_models"])
    col = load_collection(a.collection)
    aligner = Aligner(a.net)
    st = ReconstructionSettings(learned_depth=parse_learned_depth(a.learned_depth), learned_depth_mirror=a.base_mirror, silhouette=False)
    st1 = None if a.yaw_depth is None else replace(st, learned_depth=parse_learned_depth(a.yaw_depth))
    yaws = np.arange(-a.max_yaw, a.max_yaw + 1e-9, a.step)
    rules = ("none", "spill", "self", "both", "front", "front_fit", "truth_yaw")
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
        P1 = P
        if a.yaw_depth is not None:  # the occlusion cost read from the same alignment at another share
            P1 = reconstruct_from_alignment(aligner.network, al, inst.image, st1, descriptors=descs,
                                            class_name=col.class_name, mask=inst.mask).points
        W = inst.image.shape[1]
        src_px = rec.positions[m].copy()
        src_px[:, 0] = W - 1 - src_px[:, 0]
        tree = cKDTree(rec.positions[t])
        dsrc, k = tree.query(src_px)
        step = float(np.median(tree.query(rec.positions[t], k=2)[0][:, 1]))
        ok = dsrc <= 1.5 * step
        mi = np.flatnonzero(m)[ok]
        src = np.flatnonzero(t)[k[ok]]  # the target point each mirror point comes from
        srcP = P[src]
        R = rec.camera.R
        out_dist = distance_transform_edt(~np.asarray(inst.mask, bool))
        H, Wm = out_dist.shape
        vis = P[t]
        vtree = cKDTree(vis)
        vis1 = P1[t]
        vtree2 = cKDTree(vis1[:, :2])
        inside = np.asarray(inst.mask, bool)
        # the yaw of the true camera relative to the estimated one, about the object's z (ORACLE row)
        Rt = inst.truth.camera.R
        D = R.T @ Rt  # object-frame rotation between the two
        true_yaw = float(np.rad2deg(np.arctan2(D[1, 0], D[0, 0])))

        def plane(yaw, X):
            """The symmetry plane turned by ``yaw``: unit normal (camera frame) and the offset read
            from the mirror points of ``X`` and their sources."""
            c, s = np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw))
            n = R @ np.array([c, s, 0.0])
            n /= np.linalg.norm(n)
            return n, float(np.median(0.5 * (X[mi] @ n + X[src] @ n)))

        def mirror(S, n, d):
            return S - 2.0 * (S @ n - d)[:, None] * n[None]

        def pixels(Q):
            return np.clip(np.rint(Q[:, :2]).astype(int), 0, [Wm - 1, H - 1])

        def costs(yaw):
            n, d = plane(yaw, P)
            Q = mirror(srcP, n, d)
            xy = pixels(Q)
            spill = float(out_dist[xy[:, 1], xy[:, 0]].mean())
            self_ = float(np.minimum(vtree.query(mirror(vis, n, d))[0], 2.0 * step).mean())
            # occlusion: a reflected point seen inside the mask must not lie in front of the visible
            # surface there (camera frame: larger z is farther); the surface's depth at its pixel is
            # the nearest visible point's
            Q1 = Q if P1 is P else mirror(P1[src], n, plane(yaw, P1)[1])
            xy1 = pixels(Q1)
            dq, kq = vtree2.query(Q1[:, :2])
            seen = inside[xy1[:, 1], xy1[:, 0]] & (dq <= 1.5 * step)
            ahead = np.where(seen, vis1[kq, 2] - Q1[:, 2] - a.front_tol * step, 0.0)
            front = float(np.maximum(ahead, 0.0).mean())
            return spill, self_, Q, front

        table = {y: costs(y) for y in yaws}
        curves[inst.id] = {"true_yaw": true_yaw, "spill": [table[y][0] for y in yaws], "self": [table[y][1] for y in yaws],
                          "front": [table[y][3] for y in yaws]}
        pick = {"none": 0.0, "spill": min(yaws, key=lambda y: table[y][0]),
                "self": min(yaws, key=lambda y: table[y][1]),
                "both": min(yaws, key=lambda y: table[y][0] + table[y][1]),
                "front": min(yaws, key=lambda y: (table[y][3], abs(y))),
                "front_fit": parabola_vertex(yaws, [table[y][3] for y in yaws]),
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
        if a.redock:  # the target camera itself turned: docked and reconstructed again (mirror points as solved)
            R0 = np.asarray(inst.camera.R, np.float64)
            for r, Rn in (("solved", None), ("redock_fit", R0 @ rotation_z(np.deg2rad(pick["front_fit"]))),
                          ("redock_truth", np.asarray(inst.truth.camera.R, np.float64))):
                r2 = rec
                if Rn is not None:
                    al2, d2 = aligner.align_views(inst.image, inst.mask, Rn, test_id=inst.id)
                    r2 = reconstruct_from_alignment(aligner.network, al2, inst.image, st, descriptors=d2,
                                                    class_name=col.class_name, mask=inst.mask)
                pts, _ = hold_in_silhouette(r2.points, inst.mask)
                sc = score_points(pts, r2.positions, r2.mirror, r2.target, inst.truth)
                scores.setdefault(r, []).append((sc.chamfer, sc.depth_scale, sc.rotation_deg))
                chosen.setdefault(r, []).append(round(float(pick["front_fit"] if r == "redock_fit" else 0.0), 1))
        print(inst.id, {r: (round(scores[r][-1][0], 4), chosen[r][-1]) for r in scores}, f"true yaw {true_yaw:.1f}",
              flush=True)
    out = {r: {"chamfer": float(np.mean([s[0] for s in scores[r]])),
               "depth_scale": float(np.mean([s[1] for s in scores[r]])),
               "rotation_deg": float(np.mean([s[2] for s in scores[r]])), "yaw": chosen[r]} for r in scores}
    if a.curves:
        Path(a.curves).write_text(json.dumps({"yaws": yaws.tolist(), "objects": curves}))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
