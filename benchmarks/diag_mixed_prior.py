"""The edges' warp prior chosen per pair by the two views' viewpoint difference (session 19, a lead
measured on the CAD tuning splits; docs/fidelity.md section 2t).

The paper's keypoint TPS is exact at the keypoints and good between near views; the depth prior
predicts far views better (section 2d). Here a depth-prior network is built whose linked pairs
closer than ``--theta`` degrees (the angle of ``R_i R_j^T`` between the two views' estimated
cameras) take the paper's TPS instead, the others the depth prior; docking is the depth prior's, as
for the depth-prior network. Otherwise this is ``benchmarks/bench_levers.py COLL --out OUT --prior
depth --variants default`` (the same split, reconstruction and report), so its rows compare with
the TPS and depth-prior runs of the same split.

Usage::

    .venv/bin/python benchmarks/diag_mixed_prior.py out/s17/tune-car --out out/s19/mix-car.s1 --split-seed 1 --theta 20

Prints bench_levers' JSON, with ``theta`` and the share of TPS warps added.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from contextlib import redirect_stdout
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> None:
    import bench_levers

    from vvn.geometry.rotations import rotation_angle_deg
    from vvn.geometry.warps import fit_keypoint_warp
    from vvn.network import depth_prior as dp

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--theta", type=float, default=20.0, help="pairs closer than this many degrees take the TPS")
    a = ap.parse_args()
    counts = {"tps": 0, "depth": 0}
    own = dp.DepthPrior.predict

    def predict(self, i, j, points=None):
        v = self.views
        if points is None and float(rotation_angle_deg(v.R[i] @ v.R[j].T)) < a.theta:
            counts["tps"] += 1
            g = fit_keypoint_warp(v.keypoints[i], v.keypoints[j], v.boxes[i], v.boxes[j])
            return g(v.positions[i]), "depth"
        counts["depth"] += 1
        return own(self, i, j, points)

    dp.DepthPrior.predict = predict
    sys.argv = [sys.argv[0], a.collection, "--out", a.out, "--prior", "depth", "--split-seed", str(a.split_seed),
                "--variants", "default"]
    buf = io.StringIO()
    with redirect_stdout(buf):
        bench_levers.main()
    rep = json.loads(buf.getvalue()[buf.getvalue().index("{"):])
    rep["theta"] = a.theta
    n = counts["tps"] + counts["depth"]
    rep["tps_share"] = float(counts["tps"] / n) if n else None
    print(json.dumps(rep, indent=1, default=float))


if __name__ == "__main__":
    main()
