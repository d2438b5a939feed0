"""Diagnostic (session 16): the test camera's yaw from the learned depth against the vote hull.

The keypoint-estimated test camera errs mostly in azimuth, a turn about the object's up axis
(docs/fidelity.md sections 2h, 2i, 2l, 2o: the demo's car001 9.4 degrees), and with the learned
depth the visible side no longer depends on the camera but the hidden side still does. The learned
depth (:mod:`vvn.reconstruct.learned_depth`) is an estimate of the visible surface's depth read from
the image alone; the vote hull seen with a candidate rotation is the class's depth for that
rotation. Where the net is good (procedural cars: correlation 0.98 with the truth), the yaw at which
the two agree is a camera cue that neither the keypoints nor the silhouette give. For every test
object of a prepared network this turns the estimated camera by ``psi`` in ``[-max, max]`` about the
object's up axis (``R0 Rz(psi)``), puts the hull's silhouette onto the mask's box as docking does
(:func:`vvn.network.depth_prior.docking_camera`), and scores the mean squared difference between the
hull's first-hit depth and the learned depth (both median-removed, over the grid points whose line
meets the hull, in box heights squared), for the image and, with ``--mirror``, its mirror image
turned by ``-psi``. It prints the cheapest yaw and the TRUE camera's yaw error (truth only scores)::

    .venv/bin/python benchmarks/diag_depth_yaw.py out/s16/tune-car40 --net out/s16/tune-car40.run/net \\
        [--max-yaw 25] [--step 1] [--mirror]

Prints one JSON object: per object the yaw error before and the yaw found, and their summary.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main() -> None:
    from vvn.collection import load_collection
    from vvn.evaluate.reconstruction import network_test_ids
    from vvn.geometry.rotations import rotation_z
    from vvn.network.align import Aligner, feature_box
    from vvn.network.depth_prior import docking_camera
    from vvn.network.dock import docking_objects
    from vvn.reconstruct.learned_depth import auto_depth_net, predict_depth

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from diag_target_yaw import object_yaw

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--net", required=True)
    ap.add_argument("--max-yaw", type=float, default=25.0)
    ap.add_argument("--step", type=float, default=1.0)
    ap.add_argument("--mirror", action="store_true", help="also score the mirror image (turned by -psi)")
    ap.add_argument("--max-instances", type=int, default=None)
    a = ap.parse_args()
    col = load_collection(a.collection)
    aligner = Aligner(a.net)
    net, prior = aligner.network, aligner.depth_prior
    insts = [col[i] for i in network_test_ids(col, net) if col[i].camera is not None][: a.max_instances]
    auto = auto_depth_net(net, col.class_name)
    if auto.net is None:
        raise SystemExit(f"no learned depth on this network: {auto.why_off}")
    psis = np.arange(-a.max_yaw, a.max_yaw + 1e-9, a.step)
    M = np.diag([-1.0, 1.0, 1.0])

    def cost(image, mask, R0, sign):
        f = aligner.features(image, mask)
        box = feature_box(f, mask)
        orig = f.positions / f.scale + f.offset
        z = predict_depth(auto.net, image, mask, orig)  # original pixels
        ys = np.nonzero(np.asarray(mask, bool).any(1))[0]
        bh = float(ys.max() - ys.min() + 1)
        out = np.full(len(psis), np.nan)
        for k, p in enumerate(psis):
            R = R0 @ rotation_z(np.deg2rad(sign * p))
            near = int(docking_objects(net, R, 5)[0])
            s, t = docking_camera(prior, R, near, box)
            H = prior.hull.first_hit(R, s, t, f.positions, np.ones(3))
            hit = np.isfinite(H).all(1)
            if hit.sum() < 10:
                continue
            g = (s * (H[hit] @ R[2]) / f.scale - z[hit]) / bh
            out[k] = float(np.mean((g - np.median(g)) ** 2))
        return out

    rows, per = [], {}
    for inst in insts:
        R0 = np.asarray(inst.camera.R, np.float64)
        err = object_yaw(R0, inst.truth.camera.R)
        c = cost(inst.image, inst.mask, R0, 1.0)
        if a.mirror:
            c = c + cost(np.ascontiguousarray(inst.image[:, ::-1]), np.ascontiguousarray(inst.mask[:, ::-1]),
                         M @ R0 @ M, -1.0)
        best = float(psis[int(np.nanargmin(c))])
        rows.append((err, best))
        per[inst.id] = {"true_yaw_error": round(err, 1), "found": best,
                        "curve": [None if not np.isfinite(x) else round(float(x), 6) for x in c]}
        print(f"{inst.id}: true yaw error {err:+.1f}, found {best:+.1f}", file=sys.stderr, flush=True)
    A = np.array(rows)
    out = {"collection": a.collection, "objects": len(A), "psis": psis.tolist(),
           "yaw_error_before_mean_abs": float(np.abs(A[:, 0]).mean()),
           "yaw_error_after_mean_abs": float(np.abs(A[:, 0] - A[:, 1]).mean()),
           "yaw_error_after_half_mean_abs": float(np.abs(A[:, 0] - 0.5 * A[:, 1]).mean()),
           "correlation": float(np.corrcoef(A[:, 0], A[:, 1])[0, 1]) if A[:, 1].std() > 0 else 0.0,
           "per_object": per}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
