"""Three test-time levers measured in session 19 on the CAD tuning splits (docs/fidelity.md section 2t;
all dropped). Each reconstructs a network's test objects (the collection's models the network does
not hold) with today's default :class:`vvn.reconstruct.ReconstructionSettings`, docked through the
depth prior's lift as the held-out check docks, and scores them against truth; truth only scores.

``plane COLL NET``: the hidden side as the mirror image of the target's own points about the class
keypoint shape's symmetry plane, placed along the line of sight by the visible keypoints (the
reconstruction's depth offset is fitted to the keypoint shape's depth at them; the plane is then
the shape's, in the keypoint camera): "plane" replaces the mirror points by the reflections,
"blend" moves each solved mirror point half way to the reflection of the target point it shows,
"offset" keeps the solved mirror points and moves them together along the mirror view's line of
sight (their mirrored pixels stay) until their midplane with the target points they show is the
keypoint plane (only where ``|R[2, 0]|`` > 0.3: the width is not in the image).
Also reports each view's ``|R[2, 0]|`` (1: the symmetry plane faces the camera, a side view).

``hull-dock COLL TPS_NET HULL_NET``: a network of TPS edges docked through the vote hull's lift
(the hull of HULL_NET, a depth-prior network built on the same training collection with
``surface="hull"``) instead of its keypoint-depth lift.

``ensemble COLL NET_A NET_B``: the reconstructions of two networks of one training collection (the
check's TPS and depth-prior candidates) averaged point by point (same view and grid index; B's
depth offset fitted to A's on the target points).

Usage::

    .venv/bin/python benchmarks/diag_hidden_side.py plane out/s17/tune-chair out/s17/tune-chair.s1.auto/net
    .venv/bin/python benchmarks/diag_hidden_side.py hull-dock out/s17/tune-sofa out/s17/tune-sofa.s1.tps/net out/s17/tune-sofa.s1.depth/net
    .venv/bin/python benchmarks/diag_hidden_side.py ensemble out/s17/tune-car out/s17/tune-car.s1.tps/net out/s17/tune-car.s1.depth/net

Prints one JSON object: the means and one row per test view.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


#: "offset" moves the mirror points only where ``|R[2, 0]|`` (the line of sight along the symmetry
#: plane's normal) exceeds this: elsewhere the image already fixes their distance from the plane.
OFFSET_MIN = 0.3


def keypoint_plane_mirror(rec, inst, prior, names, pairs):
    """``(plane, blend, offset)``: three (points, positions, mirror, target) sets for
    :func:`vvn.evaluate.reconstruction.score_points`, or None when fewer than two visible
    keypoints have a reconstructed target point near them (see the module docstring)."""
    from scipy.spatial import cKDTree

    from vvn.network.depth_prior import fit_aspect

    cam = inst.camera
    S = prior.shape
    kp = inst.keypoints
    aspect = fit_aspect(cam.R, cam.s, cam.t, kp, S, prior.settings)  # as the network's prior fits its views
    X = S * aspect
    P = cam.s * X @ cam.R.T  # the keypoint shape in the target camera frame (x, y pixels; z depth)
    P[:, :2] += cam.t
    H, W = inst.image.shape[:2]
    step = 8.0 * H / 150.0  # the grid stride in original pixels (150-px frames, stride 8)
    tgt = rec.target & np.isfinite(rec.points).all(1)
    pts = rec.points[tgt]
    tree = cKDTree(pts[:, :2])
    dz = []
    for k in np.flatnonzero(np.isfinite(kp).all(1) & np.isfinite(X).all(1)):
        d, j = tree.query(kp[k], k=3)
        j = j[d <= 1.5 * step]
        if len(j):
            dz.append(np.median(pts[j, 2]) - P[k, 2])
    if len(dz) < 2:
        return None
    delta = float(np.median(dz))
    idx = {n: i for i, n in enumerate(names)}
    mids, paired = [], set()
    for a, b in pairs:
        i, j = idx[a], idx[b]
        paired |= {i, j}
        if np.isfinite(S[[i, j], 0]).all():
            mids.append(0.5 * (S[i, 0] + S[j, 0]))
    mids += [S[i, 0] for i in range(len(names)) if i not in paired and np.isfinite(S[i, 0])]
    n = cam.R[:, 0]  # the camera-frame normal of the object's x axis
    offset = cam.s * float(aspect[0]) * float(np.median(mids)) + n[:2] @ cam.t  # the plane: n . p = offset
    q = pts - [0.0, 0.0, delta]
    m = q - 2.0 * ((q @ n) - offset)[:, None] * n[None, :]
    m[:, 2] += delta
    mpos = rec.positions[tgt].copy()
    mpos[:, 0] = W - 1 - mpos[:, 0]
    flag = np.r_[np.zeros(len(pts), bool), np.ones(len(pts), bool)]
    plane = (np.concatenate([pts, m]), np.concatenate([rec.positions[tgt], mpos]), flag, ~flag)
    mir = rec.mirror & np.isfinite(rec.points).all(1)
    src = rec.positions[mir].copy()
    src[:, 0] = W - 1 - src[:, 0]  # the target pixel each mirror point shows
    d, j = cKDTree(rec.positions[tgt]).query(src)
    near = d <= 0.75 * step
    Y = rec.points[mir].copy()
    Y[near] = 0.5 * (Y[near] + m[j[near]])
    flag = np.r_[np.zeros(len(pts), bool), np.ones(len(Y), bool)]
    blend = (np.concatenate([pts, Y]), np.concatenate([rec.positions[tgt], rec.positions[mir]]), flag, ~flag)
    # "offset": the solved mirror points kept, moved together along the mirror view's line of sight
    # (which keeps their mirror-image pixels) until their midplane with the target points they show
    # is the keypoint plane; only where that line has a component along the plane's normal
    u = cam.R @ (np.diag([-1.0, 1.0, 1.0]) @ cam.R[2])  # camera frame: the mirror view's line of sight
    nu = float(n @ u)  # = -R[2, 0]
    Z = rec.points[mir].copy()
    if abs(nu) > OFFSET_MIN and near.sum() >= 3:
        o = offset + n[2] * delta  # the plane in the reconstruction's own depth offset
        lam = float(np.median((2.0 * o - (Z[near] + pts[j[near]]) @ n) / nu))
        Z = Z + lam * u
    offset_set = (np.concatenate([pts, Z]), np.concatenate([rec.positions[tgt], rec.positions[mir]]), flag, ~flag)
    return plane, blend, offset_set


def _reconstruct(aligner, inst, class_name):
    from vvn.reconstruct import ReconstructionSettings
    from vvn.reconstruct.pipeline import reconstruct_from_alignment

    alignment, descs = aligner.align_views(inst.image, inst.mask, inst.camera.R, test_id=inst.id, mirror=True)
    return reconstruct_from_alignment(aligner.network, alignment, inst.image, ReconstructionSettings(),
                                      descriptors=descs, class_name=class_name, method="full", mask=inst.mask)


def main() -> None:
    from vvn.collection import load_collection
    from vvn.evaluate.reconstruction import network_test_ids, score_points, score_reconstruction
    from vvn.network.align import Aligner
    from vvn.network.depth_prior import network_depth_prior
    from vvn.network.dock import DockSettings
    from vvn.network.model import load_network

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("lever", choices=("plane", "hull-dock", "ensemble"))
    ap.add_argument("collection")
    ap.add_argument("nets", nargs="+", help="plane: NET; hull-dock: TPS_NET HULL_NET; ensemble: NET_A NET_B")
    a = ap.parse_args()
    want = {"plane": 1, "hull-dock": 2, "ensemble": 2}[a.lever]
    if len(a.nets) != want:
        raise SystemExit(f"error: {a.lever} takes {want} network(s), got {len(a.nets)}")
    col = load_collection(a.collection, with_truth=True)
    if a.lever == "hull-dock":  # the TPS network twice: its own keypoint lift, then HULL_NET's vote hull
        als = [Aligner(a.nets[0], DockSettings(prior="depth")) for _ in range(2)]
        hull = load_network(a.nets[1], mmap=True)
        if tuple(hull.object_ids) != tuple(als[0].network.object_ids):
            raise SystemExit("error: the two networks hold different objects")
        als[1]._depth_prior = network_depth_prior(hull)
        if als[1].depth_prior.hull is None:
            raise SystemExit(f"error: {a.nets[1]} has no vote hull (build it with --prior depth --depth-surface hull)")
    else:
        als = [Aligner(n, DockSettings(prior="depth")) for n in a.nets]
    ids = network_test_ids(col, als[0].network)
    cols = {"plane": ("solved", "plane", "blend", "offset"), "hull-dock": ("keypoint_lift", "hull_lift"),
            "ensemble": ("a", "b", "mean")}[a.lever]
    rows = []
    for iid in ids:
        inst = col[iid]
        row = {"id": iid}
        if a.lever == "plane":
            rec = _reconstruct(als[0], inst, col.class_name)
            got = keypoint_plane_mirror(rec, inst, als[0].depth_prior, col.keypoint_names, col.mirror_pairs)
            base = score_reconstruction(rec, inst.truth)
            sc = [base] + ([score_points(*g, inst.truth) for g in got] if got else [base, base, base])
            row["side"] = abs(float(inst.camera.R[2, 0]))
        elif a.lever == "hull-dock":
            sc = [score_reconstruction(_reconstruct(al, inst, col.class_name), inst.truth) for al in als]
        else:
            A, B = (_reconstruct(al, inst, col.class_name) for al in als)
            at = {(int(v), int(i)): j for j, (v, i) in enumerate(zip(A.view, A.index))}
            ia, ib = map(np.asarray, zip(*[(at[(int(v), int(i))], j) for j, (v, i) in enumerate(zip(B.view, B.index))
                                          if (int(v), int(i)) in at]))
            pa, pb = A.points[ia].copy(), B.points[ib].copy()
            ok = np.isfinite(pa).all(1) & np.isfinite(pb).all(1)
            ia, pa, pb = ia[ok], pa[ok], pb[ok]
            tg = A.target[ia]
            pb[:, 2] += pa[tg, 2].mean() - pb[tg, 2].mean()
            sc = [score_reconstruction(A, inst.truth), score_reconstruction(B, inst.truth),
                  score_points(0.5 * (pa + pb), A.positions[ia], A.mirror[ia], tg, inst.truth)]
        for c, s in zip(cols, sc):
            row[c] = {"chamfer": s.chamfer, "depth_scale": s.depth_scale, "rotation_deg": s.rotation_deg}
        rows.append(row)
        print(iid, *(f"{row[c]['chamfer']:.4f}" for c in cols), file=sys.stderr, flush=True)
    means = {c: {k: float(np.mean([r[c][k] for r in rows])) for k in ("chamfer", "depth_scale", "rotation_deg")}
             for c in cols}
    print(json.dumps({"lever": a.lever, "collection": a.collection, "nets": a.nets, "views": len(rows),
                      "means": means, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
