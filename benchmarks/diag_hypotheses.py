"""Several docking hypotheses, one kept by the factorization's residual (docs/fidelity.md section 2f).

DIAGNOSTIC, for TUNING collections only (truth scores). Every test object is docked and
reconstructed with its estimated rotation and with that rotation turned by +-D degrees of pitch and
of yaw (about the camera's x and y axes: 5 hypotheses); the reconstruction with the lowest RMS
reprojection residual (a truth-free choice) is scored against the default (the estimated rotation)
and against the hypothesis a truth oracle would pick (lowest Chamfer: the ceiling of the choice).

Usage::

    .venv/bin/python benchmarks/diag_hypotheses.py DIR --out OUT [--degrees 8] [--max-instances N]

Prints one JSON object: the mean chamfer / rotation_deg / depth_scale of each choice, the residual
and Chamfer of every hypothesis per object, and which hypothesis the residual picked.
"""

from __future__ import annotations

import json
import sys

import numpy as np

import _diag


def main() -> None:
    from scipy.spatial.transform import Rotation

    from vvn.evaluate.reconstruction import score_reconstruction
    from vvn.reconstruct import reconstruct_from_alignment

    ap = _diag.parser(__doc__)
    ap.add_argument("--degrees", type=float, default=8.0)
    a = ap.parse_args()
    prep, al = _diag.prepared(a)
    col = prep.collection
    turns = [np.zeros(3)] + [sign * a.degrees * axis for axis in np.eye(3)[:2] for sign in (1.0, -1.0)]
    names = ["estimated", f"pitch +{a.degrees:g}", f"pitch -{a.degrees:g}", f"yaw +{a.degrees:g}", f"yaw -{a.degrees:g}"]
    rows, per = [], {}
    for iid in list(prep.split.test)[: a.max_instances]:
        inst = col[iid]
        if inst.camera is None:
            continue
        res = []
        for w in turns:
            R = Rotation.from_rotvec(np.deg2rad(w)).as_matrix() @ inst.camera.R  # turned in the camera frame
            alignment, descs = al.align_views(inst.image, inst.mask, R, test_id=iid)
            rec = reconstruct_from_alignment(al.network, alignment, inst.image, _diag.settings(a),
                                             descriptors=descs, class_name=col.class_name, mask=inst.mask)
            sc = score_reconstruction(rec, inst.truth)
            res.append((rec.residual, sc.chamfer, sc.rotation_deg, sc.depth_scale))
        rows.append(res)
        per[iid] = {n: {"residual_px": r[0], "chamfer": r[1]} for n, r in zip(names, res)}
        print(iid, " ".join(f"{r[0]:.2f}px/{r[1]:.4f}" for r in res), file=sys.stderr, flush=True)
    A = np.asarray(rows)  # (objects, hypotheses, 4)
    o = np.arange(len(A))
    pick, best = A[:, :, 0].argmin(1), A[:, :, 1].argmin(1)
    keys = ("chamfer", "rotation_deg", "depth_scale")
    out = {"collection": a.collection, "degrees": a.degrees, "hypotheses": names, "instances": len(A),
           "estimated": dict(zip(keys, A[:, 0, 1:].mean(0).tolist())),
           "lowest_residual": dict(zip(keys, A[o, pick, 1:].mean(0).tolist())),
           "oracle_lowest_chamfer": dict(zip(keys, A[o, best, 1:].mean(0).tolist())),
           "picked": [names[k] for k in pick], "per_instance": per}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
