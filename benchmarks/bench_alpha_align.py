"""Keypoint-transfer error (``vvn eval align``'s protocol, method "vvn") of networks built with
several warp weights ``alpha_scale`` on one collection (issue 13's alpha lever). Each network lives in
``OUT-a<alpha>`` (shared with bench_levers.py --alpha-scale).

Usage: .venv/bin/python benchmarks/bench_alpha_align.py DIR --out OUT --alphas 4,1,0.25 [--dock-objects 10,5]
    [--dock-alpha 1,0.25] [--features sift] [--prior depth|tps] [--depth-prior KEY=VALUE,...] [--dock-prior depth|box]
    [--depth-camera auto|off] [--stride 6]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main() -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_levers import depth_prior_settings

    from vvn.evaluate.alignment import AlignEvalSettings, evaluate_alignment
    from vvn.features import default_stride, make_config
    from vvn.network.build import BuildSettings

    ap = argparse.ArgumentParser()
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--alphas", default="4,1,0.25")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--stride", type=int, default=None,
                    help="grid stride of the features (default: the collection's: 6 for renders, 3 for thin ones, 8 for photographs; 8 before session 20)")
    ap.add_argument("--dock-objects", default="10", help="comma-separated docking-object counts")
    ap.add_argument("--dock-alpha", default="default",
                    help="comma-separated docking prior weights (x the network's alpha); 'default': DockSettings'")
    ap.add_argument("--prior", default=None, help="network build: the edges' warp prior (tps or depth)")
    ap.add_argument("--depth-prior", default="", metavar="KEY=VALUE,...",
                    help="network build: DepthPriorSettings fields, e.g. correct=1,hull_vote=0.7")
    ap.add_argument("--dock-prior", default=None, help="docking prior (box or depth; default DockSettings')")
    ap.add_argument("--out-as-is", action="store_true", help="use --out itself (one alpha), not OUT-a<alpha>")
    ap.add_argument("--depth-camera", default=None,
                    help="auto: dock with the test cameras refitted with the learned depth (default AlignEvalSettings')")
    a = ap.parse_args()
    stride = a.stride if a.stride is not None else default_stride(a.collection)
    res = {}
    runs = [(al, nd, da) for al in a.alphas.split(",") for nd in a.dock_objects.split(",")
            for da in a.dock_alpha.split(",")]
    for al, nd, da in runs:
        pkw = {} if a.prior is None else {"prior": a.prior}
        if a.depth_prior:
            pkw["depth_prior"] = depth_prior_settings(a.depth_prior)
        st = AlignEvalSettings(build=BuildSettings(alpha_scale=float(al),
                                                   features=make_config(a.features, stride, a.weights), **pkw),
                               methods=("vvn",), examples=0, dock_objects=int(nd),
                               dock_alpha_scale=None if da == "default" else float(da),
                               **({} if a.dock_prior is None else {"dock_prior": a.dock_prior}),
                               **({} if a.depth_camera is None else {"depth_camera": a.depth_camera}))
        rep = evaluate_alignment(a.collection, a.out if a.out_as_is else f"{a.out}-a{al}", st, progress=False,
                                 overwrite=True)  # one report.json per network folder: each run rewrites it
        key = f"alpha{al}_dock{nd}" + ("" if da == "default" else f"_dockalpha{da}")
        res[key] = {"bins_deg": rep["bins_deg"], "vvn": rep["methods"]["vvn"], "pairs": rep["pairs"]}
        print(f"alpha_scale {al} dock objects {nd} dock alpha x{da}: "
              + " ".join("-" if v is None else f"{v:.1f}" for v in rep["methods"]["vvn"]), file=sys.stderr, flush=True)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
