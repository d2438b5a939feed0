"""Would held-out TRAINING models choose the docking weight? (session 23, docs/fidelity.md section 2x)

The network build's held-out check (:mod:`vvn.network.prior_choice`) chooses the edges' prior by the
Chamfer of reconstructions of held-out training models. Section 2x found the docking weight 0.25
better than 0.5 by Chamfer on six of eight solid tuning sets, but worse for keypoint transfer on the
cars. This diagnostic asks whether the same folds would have told: the collection's models are dealt
into folds (:func:`vvn.network.prior_choice.model_folds`), a network with the given prior is built on
the other models of each fold, and up to ``--max-views`` held-out views are docked with each weight,
then scored by the reconstructions' Chamfer, by the dense correspondence error of their matches
(:func:`vvn.evaluate.correspondence.evaluate_correspondence`) and, with ``--scores ...,keypoints``,
by their keypoint transfer to the fold network's objects (as ``vvn eval align``'s vvn method, each
view docked with its keypoint camera); all against the truth of TRAINING models of the collection's
network.

Usage (a network's training collection; its ``../net/settings.json`` names the prior it chose)::

    .venv/bin/python benchmarks/diag_check_dock_weight.py out/s22/solid.sofa/train --prior tps --weights 0.5,0.25

Prints one JSON object: per weight, the mean held-out Chamfer / diagonal, the dense error (mean of
the per-pair medians, px) per viewpoint bin, pooled over the folds by pairs, and the keypoint
transfer error (px) per bin over every fold's pairs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    from vvn.collection import load_collection
    from vvn.evaluate.alignment import _network_objects
    from vvn.evaluate.correspondence import evaluate_correspondence
    from vvn.evaluate.protocol import bin_index, bin_means, transfer_error
    from vvn.network.align import feature_box
    from vvn.evaluate.reconstruction import evaluate_reconstruction
    from vvn.features import compute_collection_features, default_stride, make_config
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings, build_network
    from vvn.network.dock import DockSettings
    from vvn.network.prior_choice import FOLDS, MAX_VIEWS, candidate_settings, fold_collection, model_folds
    from vvn.reconstruct import ReconstructionSettings

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection", help="a network's training collection (truth of every instance)")
    ap.add_argument("--prior", required=True, choices=("depth", "tps"), help="the edges' prior of the fold networks")
    ap.add_argument("--weights", default="0.5,0.25", help="comma-separated docking weights (x alpha)")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--weights-file", default=None, help="MobileNet weights (.tflite)")
    ap.add_argument("--stride", type=int, default=None)
    ap.add_argument("--k", type=int, default=30)
    ap.add_argument("--folds", type=int, default=FOLDS)
    ap.add_argument("--max-views", type=int, default=MAX_VIEWS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scores", default="chamfer,dense", help="comma-separated: chamfer, dense, keypoints")
    a = ap.parse_args()
    scores = {x for x in a.scores.split(",") if x}
    if not scores or scores - {"chamfer", "dense", "keypoints"}:
        raise SystemExit(f"--scores: choose from chamfer, dense, keypoints, got {a.scores!r}")
    weights = [float(w) for w in a.weights.split(",") if w]
    cpath = Path(a.collection)
    stride = a.stride if a.stride is not None else default_stride(cpath)
    settings = BuildSettings(k=a.k, features=make_config(a.features, stride, a.weights_file))
    col = load_collection(cpath, with_truth=True)
    compute_collection_features(cpath, settings.features, mirrors=True, progress=False)
    groups = model_folds(col.source_ids, a.folds, a.seed)
    tmp = Path(tempfile.mkdtemp(prefix=".vvn-diag-dock-", dir=cpath.parent))
    chamfer = {w: [] for w in weights}
    dense = {w: [] for w in weights}  # (fold summaries)
    kp = {w: ([], []) for w in weights}  # (errors, bins) of every (held-out view, network object) pair
    by_id = {i.id: i for i in col.instances}
    try:
        for f, held in enumerate(groups):
            inner = tmp / f"fold{f}"
            train, test = fold_collection(col, cpath, held, a.max_views, inner / "train")
            if not test:
                continue
            net = build_network(inner / "train", inner / "net", candidate_settings(settings, a.prior, len(train)),
                                progress=False)
            views = {}  # held-out view id -> (its grid features, their box): the same at every weight
            for w in weights:
                aligner = Aligner(net, DockSettings(prior="depth", alpha_scale=w))
                line = []
                if "chamfer" in scores:
                    rep = evaluate_reconstruction(col, aligner, split=test, methods=("full",),
                                                  settings=ReconstructionSettings(), progress=False)
                    ch = [float(r["full"]["chamfer"]) for r in rep["per_instance"].values()]
                    chamfer[w] += ch
                    line.append(f"chamfer {np.mean(ch):.4f}")
                if "dense" in scores:
                    d = evaluate_correspondence(col, aligner, test, progress=False, settings=ReconstructionSettings())
                    dense[w].append(d)
                    line.append("dense " + " ".join("-" if x is None else f"{x:.1f}" for x in d["median_error"]))
                if "keypoints" in scores:
                    objs = _network_objects(aligner.network, by_id, lambda i: i.truth.camera.R)
                    rows = {oid: j for j, oid in enumerate(aligner.network.object_ids)}
                    e, b = [], []
                    for iid in test:
                        inst = by_id[iid]
                        if iid not in views:
                            g = aligner.features(inst.image, inst.mask)
                            views[iid] = (g, feature_box(g, inst.mask))
                        g, box = views[iid]
                        al = aligner.align_features(g.positions, g.descriptors, box, inst.camera.R, test_id=iid)
                        tk = g.to_resized(inst.keypoints)
                        for oid, r in objs.items():
                            e.append(transfer_error(g.positions, tk, al.location[rows[oid]], r.keypoints))
                            b.append(bin_index(inst.truth.camera.R, r.true_R))
                    kp[w][0].extend(e)
                    kp[w][1].extend(b)
                    line.append("keypoints " + " ".join("-" if x is None or not np.isfinite(x) else f"{x:.1f}"
                                                        for x in bin_means(np.array(e), np.array(b))))
                print(f"fold {f + 1}/{len(groups)} ({', '.join(held)}), weight {w}: " + ", ".join(line),
                      file=sys.stderr, flush=True)
            shutil.rmtree(inner, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {"collection": str(cpath), "prior": a.prior, "stride": stride, "features": a.features,
           "folds": groups, "weights": {}}
    for w in weights:
        res = {}
        if chamfer[w]:
            res.update(chamfer=float(np.mean(chamfer[w])), views=len(chamfer[w]))
        if dense[w]:
            bins = []
            for b in range(len(dense[w][0]["median_error"])):
                vals = [(d["median_error"][b], d["pairs"][b]) for d in dense[w] if d["median_error"][b] is not None]
                n = sum(p for _, p in vals)
                bins.append(None if not n else float(sum(v * p for v, p in vals) / n))
            res["dense_median_error"] = bins
        if kp[w][0]:
            res["keypoint_transfer"] = [None if x is None or not np.isfinite(x) else float(x)
                                        for x in bin_means(np.array(kp[w][0]), np.array(kp[w][1]))]
            res["keypoint_pairs"] = len(kp[w][0])
        out["weights"][str(w)] = res
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
