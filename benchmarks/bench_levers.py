"""Levers that make the matches carry depth (issue 13): reconstruction variants on one prepared network.

For a collection with truth, the network is prepared as ``vvn eval recon`` does (cameras estimated
from keypoints, split by model, network on the training split; an existing ``--out`` is reused), then
every test object is reconstructed with each variant's :class:`vvn.reconstruct.ReconstructionSettings`
and scored (chamfer, depth error, rotation once depth may scale, depth scale). Tune on a collection
that shares no model with an evaluation set (e.g. procedural car seed 7 for the procedural car
seed 0 acceptance set; the CAD classes are only ever scored).

Usage::

    .venv/bin/python benchmarks/bench_levers.py DIR --out OUT [--features sift|mobilenet] [--weights W]
        [--k 30] [--variants paper,view90] [--max-instances N]

Prints one JSON object: {variant: {metric: mean}} plus sizes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict

VARIANTS = {
    "paper": {},
    "view60": {"max_view_angle": 60.0},
    "view90": {"max_view_angle": 90.0},
    "view120": {"max_view_angle": 120.0},
    "cheap75": {"match_quantile": 0.75},
    "cheap50": {"match_quantile": 0.5},
    "robust5": {"robust_scale": 5.0},
    "robust20": {"robust_scale": 20.0},
    "plain_ls": {"robust_scale": None},
    "factorize": {"solver": "factorize"},
    "target0.2": {"target_weight": 0.2},
    "no_neighbours": {"neighbour_weight": 0.0},
}


def main() -> None:
    from vvn.evaluate.reconstruction import evaluate_reconstruction
    from vvn.evaluate.setup import prepare_network
    from vvn.features import make_config
    from vvn.network.build import BuildSettings
    from vvn.reconstruct import ReconstructionSettings

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--features", default="sift")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--k", type=int, default=30)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--max-instances", type=int, default=None)
    a = ap.parse_args()
    names = [v for v in a.variants.split(",") if v]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        raise SystemExit(f"unknown variants {bad} (choose from {', '.join(VARIANTS)})")
    t0 = time.perf_counter()
    prep = prepare_network(a.collection, a.out, BuildSettings(k=a.k, features=make_config(a.features, weights=a.weights)),
                           progress=False)
    out = {"collection": a.collection, "features": a.features, "k": a.k, "variants": {}}
    for v in names:
        st = ReconstructionSettings(**VARIANTS[v])
        t1 = time.perf_counter()
        rep = evaluate_reconstruction(prep.collection, prep.net_dir, split=prep.split, methods=("full",), settings=st,
                                      max_instances=a.max_instances, progress=False)
        out["variants"][v] = dict(rep["methods"]["full"], instances=rep["instances"], failures=len(rep["failures"]),
                                  seconds=round(time.perf_counter() - t1, 1), settings=VARIANTS[v])
        m = out["variants"][v]
        print(f"{v:10s} chamfer {m['chamfer']:.4f} depth {m['depth_error']:.4f} rot {m['rotation_deg']:.1f} "
              f"depth_scale {m['depth_scale']:.2f} ({m['instances']} objects, {m['seconds']} s)", file=sys.stderr,
              flush=True)
    out["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
