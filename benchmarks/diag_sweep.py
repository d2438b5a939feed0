"""Does descriptor agreement along a test point's line of sight say where its depth is? (issue 13)

DIAGNOSTIC, for TUNING collections (docs/fidelity.md section 2i); truth only scores. A plane sweep
with the virtual views: each test grid point is lifted as docking lifts it (the depth prior's hull,
the keypoint-estimated test camera, the class's mean proportions), then moved along the test
camera's line of sight by each of ``--steps`` depths in +-``--range`` of the lift's depth extent;
at each depth it is projected into the ``--objects`` network objects nearest in pose (within
``--near`` degrees; each with its own camera and proportions, as the depth prior projects) and its
cost is the mean over those objects of ``min(||d_test - d_j||, tau)``, ``d_j`` the descriptor of
object j's grid point nearest the projection (``tau`` when none lies within 6 px or it falls
outside the grid), optionally averaged over the grid points within ``--radius`` grid steps.

Printed per collection: the correlation with the true depth (camera frame, the grid points with a
true surface point) of the lift's depth and of the sweep's (the cheapest depth per point), and
``cost_gain_true``, the mean cost at the true depth (the truth brought to the lift's scale by the
image-plane scale) minus the cost at the lift's depth: negative when the descriptors prefer the
truth.

Usage::

    .venv/bin/python benchmarks/diag_sweep.py DIR --out OUT [--radius 0,3] [--range 0.6]
"""

from __future__ import annotations

import json
import sys

import numpy as np

import _diag


def lifted_view(aligner, inst, nearest):
    """``(positions (T, 2) resized, positions (T, 2) original, descriptors (T, D), lifted (T, 3))``."""
    from vvn.network.align import feature_box
    from vvn.network.depth_prior import lift_test_view

    f = aligner.features(inst.image, inst.mask)
    x = np.asarray(f.positions, np.float64)
    P = lift_test_view(aligner.depth_prior, inst.camera.R, x, nearest, box=feature_box(f, inst.mask))
    return x, x / f.scale + f.offset, np.asarray(f.descriptors, np.float64), P


def sweep_costs(aligner, R, P, dt, near, deltas, tau, trees):
    """(S, T) mean truncated descriptor distance of each lifted point ``P + delta R[2]`` in ``near``."""
    from scipy.spatial import cKDTree

    net, pr = aligner.network, aligner.depth_prior
    C = np.zeros((len(deltas), len(P)))
    for j in near:
        if j not in trees:
            lo, hi = int(net.offsets[j]), int(net.offsets[j + 1])
            trees[j] = (cKDTree(np.asarray(net.positions[lo:hi])), np.asarray(net.descriptors[lo:hi], np.float64))
        tree, dj = trees[j]
        for k, dl in enumerate(deltas):
            dist, idx = tree.query(pr.project(j, P + dl * R[2]), distance_upper_bound=6.0)
            ok = np.isfinite(dist)
            c = np.full(len(P), tau)
            c[ok] = np.minimum(np.linalg.norm(dt[ok] - dj[idx[ok]], axis=1), tau)
            C[k] += c
    return C / len(near)


def main() -> None:
    from scipy.spatial import cKDTree

    from vvn.evaluate.reconstruction import true_points
    from vvn.geometry.rotations import pairwise_pose_distance

    ap = _diag.parser(__doc__)
    ap.add_argument("--near", type=float, default=45.0, help="network objects within this many degrees of the test pose")
    ap.add_argument("--objects", type=int, default=40, help="at most this many of them (nearest first)")
    ap.add_argument("--tau", type=float, default=0.6, help="truncation of the descriptor distance")
    ap.add_argument("--range", type=float, default=0.6, help="depths swept: +- this share of the lift's depth extent")
    ap.add_argument("--steps", type=int, default=31)
    ap.add_argument("--radius", default="0,3", help="cost averaged over grid points within R grid steps (0: none)")
    a = ap.parse_args()
    prep, al = _diag.prepared(a)
    net = al.network
    radii = [float(r) for r in a.radius.split(",") if r]
    rows = {r: [] for r in radii}
    trees: dict = {}
    for iid in list(prep.split.test)[: a.max_instances]:
        inst = prep.collection[iid]
        R = inst.camera.R
        d = pairwise_pose_distance(R[None], np.asarray(net.rotations))[0]
        near = [int(j) for j in np.argsort(d, kind="stable") if d[j] <= a.near][: a.objects]
        if not near:
            continue
        x, orig, dt, P = lifted_view(al, inst, near[0])
        zl = P @ R[2]
        ext = float(np.nanpercentile(zl, 95) - np.nanpercentile(zl, 5))
        deltas = np.linspace(-a.range, a.range, a.steps) * max(ext, 1e-9)
        C0 = sweep_costs(al, R, P, dt, near, deltas, a.tau, trees)
        tru = true_points(orig, np.zeros(len(orig), bool), inst.truth)
        ok = np.isfinite(tru).all(1) & np.isfinite(P).all(1)
        zt = tru[ok, 2]
        # the truth in the lift's units: the image-plane scale between them
        px, tx = P[ok] @ R[:2].T, tru[ok, :2]
        sxy = float(np.sqrt(((tx - tx.mean(0)) ** 2).sum() / ((px - px.mean(0)) ** 2).sum()))
        dtrue = (zt - zt.mean()) / sxy + zl[ok].mean() - zl[ok]
        ktrue = np.abs(deltas[None, :] - dtrue[:, None]).argmin(1)
        k0 = int(np.abs(deltas).argmin())
        for r in radii:
            C = C0
            if r > 0:  # the cost averaged over the grid points within r grid steps (resized frame)
                nb = cKDTree(x).query_ball_point(x, r * 8.0)
                C = np.stack([C0[:, n].mean(1) for n in nb], 1)
            best = C.argmin(0)
            zs = zl + deltas[best]
            rows[r].append({"corr_lift": float(np.corrcoef(zl[ok], zt)[0, 1]),
                            "corr_sweep": float(np.corrcoef(zs[ok], zt)[0, 1]),
                            "cost_gain_true": float(np.mean(C[ktrue, np.flatnonzero(ok)] - C[k0, ok])),
                            "at_range_end": float(np.mean((best == 0) | (best == len(deltas) - 1)))})
    out = {"collection": a.collection, "objects": a.objects, "near_deg": a.near, "range": a.range,
           "test_objects": len(rows[radii[0]]),
           "by_radius": {f"{r:g}": {k: float(np.mean([x[k] for x in v])) for k in v[0]} for r, v in rows.items() if v}}
    for r, m in out["by_radius"].items():
        print(f"radius {r}: depth correlation lift {m['corr_lift']:.2f} sweep {m['corr_sweep']:.2f}; cost at the true "
              f"depth minus at the lift's {m['cost_gain_true']:+.5f}; at the range's end {m['at_range_end']:.2f}",
              file=sys.stderr)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
