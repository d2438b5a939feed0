"""Levers that make the matches carry depth (issue 13): reconstruction variants on one prepared network.

For a collection with truth, the network is prepared as ``vvn eval recon`` does (cameras estimated
from keypoints, split by model, network on the training split; an existing ``--out`` is reused), then
every test object is reconstructed with each variant's :class:`vvn.reconstruct.ReconstructionSettings`
and scored (chamfer, depth error, rotation once depth may scale, depth scale). Tune on a collection
that shares no model with an evaluation set (e.g. procedural car seed 7 for the procedural car
seed 0 acceptance set; the CAD classes are only ever scored).

Usage::

    .venv/bin/python benchmarks/bench_levers.py DIR --out OUT [--features sift|mobilenet] [--weights W]
        [--k 30] [--variants paper,view90] [--max-instances N] [--current] [--base KEY=VALUE,...]

Prints one JSON object: {variant: {metric: mean}} plus sizes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

VARIANTS = {
    "default": {},  # the current defaults (5 docking objects, target rotations held at the docking camera)
    "paper": {"_objects": 10, "anchor_targets": False},  # the paper's 10 docking objects, fitted target rotations
    "no_silhouette": {"silhouette": False},  # the points as solved (the default before session 9; use --current)
    "depth_transfer": {"depth_transfer": 0.5},  # half way to the training exemplars' true depth (session 10; --current)
    "depth_transfer1": {"depth_transfer": 1.0},  # all the way
    "depth_transfer_k10": {"depth_transfer": 0.5, "depth_transfer_k": 10},
    "inliers8": {"inliers_per_pair": 8, "anchor_targets": False},  # the layout before issue 13 (8 new points per pair)
    "view60": {"max_view_angle": 60.0},
    "view90": {"max_view_angle": 90.0},
    "view120": {"max_view_angle": 120.0},
    "symmetric": {"symmetric_hidden": True},
    "cheap75": {"match_quantile": 0.75},
    "cheap50": {"match_quantile": 0.5},
    "robust5": {"robust_scale": 5.0},
    "robust20": {"robust_scale": 20.0},
    "robust7.5": {"robust_scale": 7.5},
    "robust3": {"robust_scale": 3.0},
    "robust2": {"robust_scale": 2.0},
    "robust1": {"robust_scale": 1.0},
    "robust3_cheap75": {"robust_scale": 3.0, "match_quantile": 0.75},
    "robust2_cheap75": {"robust_scale": 2.0, "match_quantile": 0.75},
    "cheap85": {"match_quantile": 0.85},
    "robust5_cheap75": {"robust_scale": 5.0, "match_quantile": 0.75},
    "robust5_cheap85": {"robust_scale": 5.0, "match_quantile": 0.85},
    "plain_ls": {"robust_scale": None},
    "factorize": {"solver": "factorize"},
    "target0.2": {"target_weight": 0.2},
    "no_neighbours": {"neighbour_weight": 0.0},
    # consistency and test-time levers (docs/fidelity.md, "Consistency and test-time levers")
    "cycle5": {"cycle_tol": 5.0},
    "cycle10": {"cycle_tol": 10.0},
    "cycle10_s25": {"cycle_tol": 10.0, "cycle_min_share": 0.25},
    "cycle20": {"cycle_tol": 20.0},
    "debias0.2": {"warp_debias": 0.2},
    "debias0.35": {"warp_debias": 0.35},
    "debias0.5": {"warp_debias": 0.5},
    "debias0.65": {"warp_debias": 0.65},
    "anchor_targets": {"anchor_targets": True},
    "fitted_targets": {"anchor_targets": False},  # the default before issue 13's section 2b
    "anchor_debias0.5": {"anchor_targets": True, "warp_debias": 0.5},
    "anchor_no_neighbours": {"anchor_targets": True, "neighbour_weight": 0.0},
    "minview15": {"min_view_angle": 15.0},
    "minview30": {"min_view_angle": 30.0},
    "anchor_minview15": {"anchor_targets": True, "min_view_angle": 15.0},
    "anchor_minview30": {"anchor_targets": True, "min_view_angle": 30.0},
    "anchor_minview45": {"anchor_targets": True, "min_view_angle": 45.0},
    "anchor_cycle10": {"anchor_targets": True, "cycle_tol": 10.0},
    "anchor_cycle20": {"anchor_targets": True, "cycle_tol": 20.0},
    "anchor_cycle20_s25": {"anchor_targets": True, "cycle_tol": 20.0, "cycle_min_share": 0.25},
    # alignment levers (keys starting with "_" go to the aligner's DockSettings)
    "dock_all": {"_rule": "all"},
    "dock20": {"_objects": 20},
    "dock5": {"_objects": 5},
    "dock3": {"_objects": 3},
    "dock1": {"_objects": 1},
    "aniso": {"anisotropic_network": True},
    "anchor_aniso": {"anchor_targets": True, "anisotropic_network": True},
    "dock_alpha0.5": {"_alpha_scale": 0.5},
    "dock_alpha0.25": {"_alpha_scale": 0.25},
    "dock_alpha2": {"_alpha_scale": 2.0},
    "anchor_dock_alpha0.5": {"anchor_targets": True, "_alpha_scale": 0.5},
    "anchor_dock_alpha0.25": {"anchor_targets": True, "_alpha_scale": 0.25},
    "anchor_dock_alpha2": {"anchor_targets": True, "_alpha_scale": 2.0},
    "dock5_cheap75": {"_objects": 5, "match_quantile": 0.75},
    # the keypoint-depth docking prior (vvn.network.depth_prior.lift_test_view) instead of the box map
    "dock_depth": {"anchor_targets": True, "_prior": "depth"},
    "dock_depth_alpha0.5": {"anchor_targets": True, "_prior": "depth", "_alpha_scale": 0.5},
    "dock_depth_alpha0.25": {"anchor_targets": True, "_prior": "depth", "_alpha_scale": 0.25},
    "dock_depth_alpha0.125": {"anchor_targets": True, "_prior": "depth", "_alpha_scale": 0.125},
    "dock_depth_alpha1": {"anchor_targets": True, "_prior": "depth", "_alpha_scale": 1.0},
    "dock_depth_alpha2": {"anchor_targets": True, "_prior": "depth", "_alpha_scale": 2.0},
    "dock_depth_objects3": {"anchor_targets": True, "_prior": "depth", "_objects": 3},
    "dock_depth_objects10": {"anchor_targets": True, "_prior": "depth", "_objects": 10},
    "dock_depth_fitted": {"anchor_targets": False, "_prior": "depth"},
}
#: Each variant's own settings, over today's defaults (``--current``).
CURRENT_VARIANTS = dict(VARIANTS)
# Variants from before the depth priors (docs/fidelity.md sections 2-2c) dock with the paper's box prior
# (at its weight 1 unless they set one); their networks were built with --prior tps.
_DEPTH_ERA = {"default"} | {k for k in VARIANTS if k.startswith("dock_depth")}
VARIANTS = {k: (v if k in _DEPTH_ERA or "_prior" in v else {"_prior": "box", **v}) for k, v in VARIANTS.items()}
VARIANTS["box_dock"] = {"anchor_targets": True, "_prior": "box"}  # the docking of the default before section 2d
# Every variant but "default" keeps the target rotations fitted (the default before docs/fidelity.md
# section 2b, which its rows were measured with) unless it says otherwise.
VARIANTS = {k: (v if k == "default" or "anchor_targets" in v else {"anchor_targets": False, **v})
            for k, v in VARIANTS.items()}


def reconstruction_base(text: str) -> dict:
    """ReconstructionSettings keywords from ``key=value,...`` (``none`` for None; numbers as floats,
    ``true``/``false`` for booleans, anything else a string: ``learned_depth=auto``): the base every
    variant is applied over (``--base``; ``learned_depth=0`` gives the defaults before session 13)."""
    out = {}
    for item in filter(None, text.split(",")):
        k, v = item.split("=", 1)
        low = v.strip().lower()
        if low in ("none", "true", "false"):
            out[k] = {"none": None, "true": True, "false": False}[low]
            continue
        try:
            out[k] = float(v)
        except ValueError:
            out[k] = v.strip()
    return out


def depth_prior_settings(text: str):
    """DepthPriorSettings from ``key=value,...`` (numbers as floats or ints, booleans as 0/1, else strings)."""
    from dataclasses import fields

    from vvn.network.depth_prior import DepthPriorSettings

    types = {f.name: str(f.type).replace(" | None", "") for f in fields(DepthPriorSettings)}  # "float | None" -> "float"
    kw = {}
    for item in filter(None, text.split(",")):
        k, v = item.split("=", 1)
        t = types[k]
        kw[k] = bool(int(v)) if t in ("bool", "<class 'bool'>") else int(v) if t in ("int", "<class 'int'>") \
            else float(v) if t in ("float", "<class 'float'>") else v
    return DepthPriorSettings(**kw)


def main() -> None:
    from vvn.evaluate.reconstruction import evaluate_reconstruction
    from vvn.evaluate.setup import prepare_network
    from vvn.features import default_stride, make_config
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings
    from vvn.network.dock import DockSettings
    from vvn.reconstruct import ReconstructionSettings

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--features", default="sift")
    ap.add_argument("--stride", type=int, default=None,
                    help="grid stride of the features (default: the collection's: 6 for renders, 3 for thin ones, 8 for photographs; 8 before session 20)")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--k", type=int, default=30)
    ap.add_argument("--alpha-scale", type=float, default=None, help="network build: the warp weight's constant")
    ap.add_argument("--prior", default=None, help="network build: the edges' warp prior (tps or depth)")
    ap.add_argument("--depth-prior", default="", metavar="KEY=VALUE,...",
                    help="network build: DepthPriorSettings fields, e.g. correct=1,hull_vote=0.7")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--max-instances", type=int, default=None)
    ap.add_argument("--split-seed", type=int, default=0,
                    help="seed of the split by model (0: the standard split; others: more folds of a tuning set)")
    ap.add_argument("--dense", action="store_true", help="also the dense correspondence error of each variant's matches")
    ap.add_argument("--current", action="store_true",
                    help="each variant's own settings over today's defaults (without it, the variants from "
                         "before the depth priors dock with the box map and fit the target rotations, as "
                         "their docs rows were measured)")
    ap.add_argument("--base", default="", metavar="KEY=VALUE,...",
                    help="reconstruction settings every variant is applied over, e.g. "
                         "robust_scale=10,match_quantile=none (the defaults before session 6)")
    a = ap.parse_args()
    table = CURRENT_VARIANTS if a.current else VARIANTS
    base = reconstruction_base(a.base)
    names = [v for v in a.variants.split(",") if v]
    bad = [v for v in names if v not in table]
    if bad:
        raise SystemExit(f"unknown variants {bad} (choose from {', '.join(table)})")
    t0 = time.perf_counter()
    stride = a.stride if a.stride is not None else default_stride(a.collection)
    bkw = {} if a.alpha_scale is None else {"alpha_scale": a.alpha_scale}
    if a.prior is not None:
        bkw["prior"] = a.prior
    if a.depth_prior:
        bkw["depth_prior"] = depth_prior_settings(a.depth_prior)
    prep = prepare_network(a.collection, a.out,
                           BuildSettings(k=a.k, features=make_config(a.features, stride, a.weights), **bkw),
                           seed=a.split_seed, progress=False)
    out = {"collection": a.collection, "features": a.features, "stride": stride, "k": a.k, "alpha_scale": a.alpha_scale,
           "prior": a.prior,
           "variants": {}}
    dense_done: dict[str, dict] = {}
    for v in names:
        kw = {k: x for k, x in table[v].items() if not k.startswith("_")}
        dock = {k[1:]: x for k, x in table[v].items() if k.startswith("_")}
        st = ReconstructionSettings(**{**base, **kw})
        t1 = time.perf_counter()
        aligner = Aligner(prep.net_dir, DockSettings(**dock))
        rep = evaluate_reconstruction(prep.collection, aligner, split=prep.split, methods=("full",), settings=st,
                                      max_instances=a.max_instances, progress=False)
        per = [r["full"] for r in rep["per_instance"].values()]
        out["variants"][v] = dict(rep["methods"]["full"], instances=rep["instances"], failures=len(rep["failures"]),
                                  seconds=round(time.perf_counter() - t1, 1), settings=table[v],
                                  dock_prior=aligner.dock_settings.prior, dock_weight=aligner.dock_settings.weight,
                                  median_depth_scale=float(np.median([r["depth_scale"] for r in per])),
                                  median_rotation_deg=float(np.median([r["rotation_deg"] for r in per])),
                                  per_instance={i: {k: r["full"][k] for k in ("chamfer", "rotation_deg", "depth_scale")}
                                                for i, r in rep["per_instance"].items()})
        m = out["variants"][v]
        # the dense error depends only on the matches: variants that share the docking and the match
        # treatment share it
        mkey = json.dumps([dock, st.cycle_tol, st.cycle_min_share, st.warp_debias])
        if a.dense and mkey in dense_done:
            m["dense"] = dense_done[mkey]
        elif a.dense:
            from vvn.evaluate.correspondence import evaluate_correspondence

            d = evaluate_correspondence(prep.collection, aligner, prep.split, max_instances=a.max_instances,
                                        progress=False, settings=st)
            m["dense"] = {k: d[k] for k in ("median_error", "median_error_visible", "warp_coefficient", "pairs")}
            m["dense"]["overall_median_error"] = d["overall"]["median_error"]
            dense_done[mkey] = m["dense"]
            print(f"{v:10s} dense median error by bin " + " ".join("-" if x is None else f"{x:.1f}"
                                                             for x in d["median_error"]), file=sys.stderr, flush=True)
        held = m.get("silhouette_held_share")
        print(f"{v:10s} chamfer {m['chamfer']:.4f} depth {m['depth_error']:.4f} rot {m['rotation_deg']:.1f} "
              f"depth_scale {m['depth_scale']:.2f}" + ("" if held is None else f" held {100 * held:.1f}%")
              + f" ({m['instances']} objects, {m['seconds']} s)", file=sys.stderr, flush=True)
    out["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
