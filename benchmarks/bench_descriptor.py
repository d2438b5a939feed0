"""Learned descriptor and feature levers (issue 13): dense and keypoint errors, reconstructions.

Two modes, both on a collection with truth, split by model as ``vvn eval recon`` does (cameras
estimated from keypoints when absent; test models are only ever scored):

* ``--quick``: no network. The argmin edges of the matching cost (paper eq. 1, alpha from the
  descriptors' median distance as the build does) between every test object and every training
  object (and mirror), scored against the truth correspondence of
  :mod:`vvn.evaluate.correspondence` by viewpoint bin (``--prior box``: the docking cost instead,
  one box-affine term and no test keypoints; ``--concat``: also the base descriptor concatenated
  with others at the same grid points, raw and projected), for the base descriptor and for the learned
  projection trained on the TRAINING split's truth (or loaded with ``--learned-from``); with
  ``--learned`` also the separation on held-out pairs among the TEST models: the share of
  (matching, non-matching) pairs whose match is the closer one in descriptor space, for random and
  for hard (nearest in base descriptor) negatives; with ``--cnn PT`` also the CNN descriptor trained
  by ``diag_cnn_descriptor.py``, alone and concatenated to the base one. Minutes.
* default: the network of ``vvn eval`` built with the given feature settings (``--learned``: the
  projection trained at build time on the training split), then ``vvn eval dense`` (dense error
  by bin), ``vvn eval align`` (keypoint-transfer error by bin, method vvn) and ``vvn eval recon``
  (method full: chamfer, depth error, rotation_deg, depth_scale), default docking (5 objects).

Usage::

    .venv/bin/python benchmarks/bench_descriptor.py DIR --out OUT [--features sift|mobilenet]
        [--weights W] [--layers s8+s16] [--stride S] [--learned] [--learned-from NET] [--dim 64] [--quick] [--cnn PT]
        [--max-instances N]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import _diag  # noqa: E402  (benchmarks/, on the path when run as a script)


def _fmt(xs):
    return " ".join("-" if v is None else f"{v:.1f}" for v in xs)


def _config(a):
    from vvn.features import make_config

    kw = {}
    if a.layers:
        kw["layers"] = a.layers
    if a.sift_size:
        kw["size"] = a.sift_size
    if a.stride:
        return make_config(a.features, a.stride, weights=a.weights, **kw)
    return make_config(a.features, weights=a.weights, **kw)


def _learned(a):
    from vvn.features.learned import LearnedSettings

    return LearnedSettings(dim=a.dim, reg=a.reg, max_angle=a.max_angle, negatives=a.negatives,
                           neg_min=a.neg_min, neg_max=a.neg_max, mining=a.mining, seed=a.seed) if a.learned else None


def quick(a) -> dict:
    from vvn.cameras import run_cameras
    from vvn.collection import load_collection
    from vvn.evaluate.correspondence import VisibleSurface, pair_correspondence, summarise_pairs
    from vvn.evaluate.protocol import split_by_source
    from vvn.evaluate.reconstruction import _surface_at
    from vvn.features import compute_collection_features, load_collection_features
    from vvn.features.learned import LearnedProjection, learn_projection, load_projection
    from vvn.geometry.warps import box_affine, mask_box
    from vvn.network.edges import default_alpha, median_descriptor_distance, pair_costs
    from vvn.network.model import NetworkObject

    col = load_collection(a.collection)
    if any(i.camera is None for i in col.instances):
        run_cameras(a.collection)
        col = load_collection(a.collection)
    split = split_by_source(col, 0.2, 0)
    config = _config(a)
    compute_collection_features(a.collection, config, progress=False)
    feats = load_collection_features(a.collection, config.backend, config.stride)
    by_id = {i.id: i for i in col.instances}
    train = [by_id[i] for i in split.train]
    tests = [by_id[i] for i in split.test]
    if a.max_instances:  # evenly spread over the test instances (models and views)
        tests = tests[:: max(1, len(tests) // a.max_instances)][: a.max_instances]
    train_objs = train + [col.mirrored(i) for i in train]
    variants = {"base": None}
    if a.concat:  # extra descriptors at the same grid points, concatenated (each block unit norm)
        from vvn.features import make_config as mk

        specs = {"sift6": ("sift", {"size": 6.0}), "sift18": ("sift", {"size": 18.0}),
                 "sift24": ("sift", {"size": 24.0}), "mnet16": ("mobilenet", {"layers": "s16+s16"}),
                 "mnet8": ("mobilenet", {"layers": "s8+s16"})}
        extra = [mk(specs[n][0], config.stride, a.weights if specs[n][0] == "mobilenet" else None, **specs[n][1])
                 for n in a.concat.split(",")]
        objs_all = {o.id: o for o in col.instances} | {m.id: m for m in (col.mirrored(i) for i in col.instances)}
        base_feats = feats
        feats = {}
        for iid, f in base_feats.items():
            o = objs_all[iid]
            blocks = [f.descriptors] + [c.extract(o.image, o.mask).descriptors for c in extra]
            feats[iid] = replace(f, descriptors=np.concatenate(blocks, 1) / np.sqrt(len(blocks)))
        D0 = base_feats[next(iter(base_feats))].dim
        first = type("First", (), {"apply": staticmethod(lambda d: d[:, :D0] * np.sqrt(len(extra) + 1))})
        variants = {"base": first, "concat": None}
    if a.learned:
        tcol = replace(col, instances=train)
        variants["learned"] = learn_projection(tcol, feats, config.record(), _learned(a))
    if a.learned_from:
        variants["learned_from"] = load_projection(a.learned_from)
    cnn = {}
    if a.cnn:  # the CNN descriptor of diag_cnn_descriptor.py at the same grid points, alone and beside the base
        from diag_cnn_descriptor import describe, frame, load_model

        model, _ = load_model(a.cnn)
        objs_all = {o.id: o for o in train_objs + tests}
        ids = list(objs_all)
        descs = describe(model, [frame(objs_all[i])[:2] for i in ids], [feats[i].positions for i in ids])
        cnn = dict(zip(ids, descs))
        variants["cnn"] = "cnn"
        variants["base+cnn"] = "base+cnn"
    surfaces = {o.id: VisibleSurface(o) for o in train_objs}
    separation = {}
    if a.learned:  # held-out separation: pairs among the TEST models (scored only, never trained on)
        from vvn.features.learned import training_pairs

        tst = replace(col, instances=[by_id[i] for i in split.test])
        for mining in ("random", "hard"):
            s = training_pairs(tst, feats, replace(_learned(a), mining=mining, pairs_per_object=20))
            row = {}
            for name, proj in variants.items():
                f = (lambda d: d) if proj is None else proj.apply
                p = np.linalg.norm(f(s.pos_a) - f(s.pos_b), axis=1)
                q = np.linalg.norm(f(s.neg_a) - f(s.neg_b), axis=1)
                row[name] = float((p[:, None] < q[None, :: max(1, len(q) // 4000)]).mean())
            separation[mining] = dict(row, positives=len(s.pos_a))
            print(f"separation ({mining} negatives, {len(s.pos_a)} held-out matches): "
                  + ", ".join(f"{k} {v:.3f}" for k, v in row.items()), file=sys.stderr, flush=True)

    def nobj(inst, f, desc):
        return NetworkObject(inst.id, inst.id, bool(inst.mirrored), f.positions, desc, f.to_resized(inst.keypoints),
                             f.to_resized(mask_box(inst.mask).reshape(2, 2)).reshape(4), inst.truth.camera.R,
                             feature_scale=f.scale, feature_offset=f.offset, size=np.array(f.size))

    out = {"collection": a.collection, "features": config.record(), "tests": len(tests),
           "train_objects": len(train_objs), "separation": separation, "variants": {}}
    for name, proj in variants.items():
        t0 = time.perf_counter()
        if proj == "cnn":
            def desc(oid):
                return cnn[oid]
        elif proj == "base+cnn":
            def desc(oid):
                return np.concatenate([feats[oid].descriptors, cnn[oid]], 1) / np.sqrt(2.0)
        else:
            tf = (lambda d: d) if proj is None else proj.apply

            def desc(oid, tf=tf):
                return tf(feats[oid].descriptors)
        objs = {o.id: nobj(o, feats[o.id], desc(o.id)) for o in train_objs}
        allD = np.concatenate([o.descriptors for o in objs.values()])
        offs = np.concatenate([[0], np.cumsum([len(o.descriptors) for o in objs.values()])])
        alpha = default_alpha(median_descriptor_distance(allD, offs), 150.0, a.alpha_scale)
        pairs = []
        for t in tests:
            ft = feats[t.id]
            to = nobj(t, ft, desc(t.id))
            X = _surface_at(np.asarray(t.truth.visible_points, np.float64), ft.to_original(ft.positions))
            for o in train_objs:
                j = objs[o.id]
                if a.prior == "tps":
                    E = pair_costs(to, j, alpha, exact=False)
                else:  # the docking cost: one box-affine term, no test keypoints (vvn.network.dock)
                    h = box_affine(to.box, j.box)(to.positions)
                    dd = np.linalg.norm(to.descriptors[:, None, :] - j.descriptors[None, :, :], axis=-1)
                    E = dd + alpha * np.linalg.norm(h[:, None, :] - j.positions[None, :, :], axis=-1)
                m = j.positions[np.argmin(E, axis=1)]
                p = pair_correspondence(X, t.truth.camera.R, t.truth.keypoints_3d, ft.positions, to.keypoints, to.box,
                                        m, surfaces[o.id], j.keypoints, j.box, feats[o.id].scale, feats[o.id].offset,
                                        test_id=t.id, object_id=o.id)
                if p is not None:
                    pairs.append(p)
        rep = summarise_pairs(pairs)
        out["variants"][name] = {k: rep[k] for k in ("median_error", "median_error_visible", "tps_error",
                                                      "warp_coefficient", "pairs")}
        out["variants"][name]["overall_median_error"] = rep["overall"]["median_error"]
        out["variants"][name]["alpha"] = alpha
        if isinstance(proj, LearnedProjection):
            out["variants"][name]["projection"] = {"dim": proj.dim, "info": proj.info,
                                                   "top_eigenvalues": proj.eigenvalues[:5].tolist()}
        print(f"{name:12s} edge error by bin {_fmt(rep['median_error'])} (visible {_fmt(rep['median_error_visible'])};"
              f" warp {_fmt(rep['tps_error'])}) {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return out


def full(a) -> dict:
    from vvn.evaluate.alignment import AlignEvalSettings, evaluate_alignment
    from vvn.evaluate.correspondence import evaluate_correspondence
    from vvn.evaluate.reconstruction import evaluate_reconstruction
    from vvn.evaluate.setup import prepare_network
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings
    from vvn.network.dock import DockSettings

    build = BuildSettings(k=a.k, alpha_scale=a.alpha_scale, features=_config(a), learned=_learned(a),
                          learned_from=a.learned_from)
    t0 = time.perf_counter()
    prep = prepare_network(a.collection, a.out, build, workers=1, progress=False)
    out = {"collection": a.collection, "out": a.out, "seconds": {"network": round(time.perf_counter() - t0, 1)}}
    aligner = Aligner(prep.net_dir, DockSettings())
    out["features"] = aligner.network.settings["features"]
    out["learned_info"] = aligner.network.settings.get("learned_info")
    t1 = time.perf_counter()
    d = evaluate_correspondence(prep.collection, aligner, prep.split, max_instances=a.max_instances, progress=False)
    out["dense"] = {k: d[k] for k in ("median_error", "median_error_visible", "tps_error", "warp_coefficient", "pairs")}
    out["dense"]["overall_median_error"] = d["overall"]["median_error"]
    out["seconds"]["dense"] = round(time.perf_counter() - t1, 1)
    print(f"dense error by bin {_fmt(d['median_error'])}", file=sys.stderr, flush=True)
    t1 = time.perf_counter()
    al = evaluate_alignment(a.collection, a.out, AlignEvalSettings(build=build, methods=("vvn",), examples=0,
                                                                   workers=1), progress=False)
    out["keypoint"] = {"vvn": al["methods"]["vvn"], "pairs_per_bin": al["pairs_per_bin"]}
    out["seconds"]["align"] = round(time.perf_counter() - t1, 1)
    print(f"keypoint error by bin {_fmt(al['methods']['vvn'])}", file=sys.stderr, flush=True)
    if not a.skip_recon:
        t1 = time.perf_counter()
        rep = evaluate_reconstruction(prep.collection, aligner, split=prep.split, methods=("full",),
                                      settings=_diag.settings(a), max_instances=a.max_instances, progress=False)
        per = [r["full"] for r in rep["per_instance"].values()]
        out["recon"] = dict(rep["methods"]["full"], instances=rep["instances"], failures=len(rep["failures"]),
                            median_depth_scale=float(np.median([r["depth_scale"] for r in per])),
                            median_rotation_deg=float(np.median([r["rotation_deg"] for r in per])))
        out["seconds"]["recon"] = round(time.perf_counter() - t1, 1)
        m = out["recon"]
        print(f"recon chamfer {m['chamfer']:.4f} rot {m['rotation_deg']:.1f} depth_scale {m['depth_scale']:.2f} "
              f"({m['instances']} objects)", file=sys.stderr, flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--features", default="sift")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--layers", default=None, help="mobilenet layers preset")
    ap.add_argument("--sift-size", type=float, default=None)
    ap.add_argument("--stride", type=int, default=None, help="grid step [default: the paper's 8; the library's default for renders is 6]")
    ap.add_argument("--k", type=int, default=30)
    ap.add_argument("--alpha-scale", type=float, default=4.0, help="the warp weight's constant (network build; --quick: the edges')")
    ap.add_argument("--learned", action="store_true")
    ap.add_argument("--learned-from", default=None)
    ap.add_argument("--dim", type=int, default=64)
    ap.add_argument("--reg", type=float, default=0.05)
    ap.add_argument("--max-angle", type=float, default=60.0)
    ap.add_argument("--negatives", type=int, default=4)
    ap.add_argument("--neg-min", type=float, default=1.5)
    ap.add_argument("--neg-max", type=float, default=6.0)
    ap.add_argument("--mining", default="random")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--concat", default=None, help="(--quick) extra descriptors concatenated to the base one: "
                    "comma-separated from sift6, sift18, sift24, mnet16, mnet8")
    ap.add_argument("--cnn", default=None, help="(--quick) also the CNN descriptor of diag_cnn_descriptor.py "
                    "(its cnn_descriptor.pt), alone and concatenated to the base one")
    ap.add_argument("--prior", choices=("tps", "box"), default="tps",
                    help="(--quick) the 2D prior: the network edges' keypoint TPS, or docking's box map")
    ap.add_argument("--skip-recon", action="store_true")
    ap.add_argument("--max-instances", type=int, default=None)
    a = _diag.add_loss_arguments(ap).parse_args()
    if a.cnn and not a.quick:
        ap.error("--cnn scores edges only: use it with --quick")
    Path(a.out).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = quick(a) if a.quick else full(a)
    res["total_seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
