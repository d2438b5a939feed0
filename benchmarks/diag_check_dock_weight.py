"""Would held-out TRAINING models choose the docking weight? (session 23, docs/fidelity.md section 2x)

The network build's held-out check (:mod:`vvn.network.prior_choice`) chooses the edges' prior by the
Chamfer of reconstructions of held-out training models. Section 2x found the docking weight 0.25
better than 0.5 by Chamfer on six of eight solid tuning sets, but worse for keypoint transfer on the
cars. This diagnostic asks whether the same folds would have told: the collection's models are dealt
into folds (:func:`vvn.network.prior_choice.model_folds`), a network with the given prior is built on
the other models of each fold, and up to ``--max-views`` held-out views are docked with each weight,
then scored by the reconstructions' Chamfer and by the dense correspondence error of their matches
(:func:`vvn.evaluate.correspondence.evaluate_correspondence`; against the held-out and network
models' truth, all TRAINING models of the collection's network).

Usage (a network's training collection; its ``../net/settings.json`` names the prior it chose)::

    .venv/bin/python benchmarks/diag_check_dock_weight.py out/s22/solid.sofa/train --prior tps --weights 0.5,0.25

Prints one JSON object: per weight, the mean held-out Chamfer / diagonal and the dense error (mean of
the per-pair medians, px) per viewpoint bin, pooled over the folds by pairs.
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
    from vvn.collection import load_collection, save_collection
    from vvn.evaluate.correspondence import evaluate_correspondence
    from vvn.evaluate.reconstruction import evaluate_reconstruction
    from vvn.features import compute_collection_features, default_stride, make_config
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings, build_network
    from vvn.network.dock import DockSettings
    from vvn.network.prior_choice import FOLDS, MAX_VIEWS, _link_features, candidate_settings, model_folds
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
    a = ap.parse_args()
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
    try:
        for f, held in enumerate(groups):
            keep = set(held)
            train = [i for i in col.instances if i.source_id not in keep and i.camera is not None]
            test = [i.id for i in col.instances if i.source_id in keep and i.camera is not None]
            if len(test) > a.max_views:
                test = [test[int(j)] for j in np.linspace(0, len(test) - 1, a.max_views).round().astype(int)]
            inner = tmp / f"fold{f}"
            save_collection(col.subset(train, split="prior-check"), inner / "train")
            _link_features(cpath, inner / "train", {i.id for i in train})
            net = build_network(inner / "train", inner / "net", candidate_settings(settings, a.prior, len(train)),
                                progress=False)
            for w in weights:
                aligner = Aligner(net, DockSettings(prior="depth", alpha_scale=w))
                rep = evaluate_reconstruction(col, aligner, split=test, methods=("full",),
                                              settings=ReconstructionSettings(), progress=False)
                chamfer[w] += [float(r["full"]["chamfer"]) for r in rep["per_instance"].values()]
                d = evaluate_correspondence(col, aligner, test, progress=False, settings=ReconstructionSettings())
                dense[w].append(d)
                print(f"fold {f + 1}/{len(groups)} ({', '.join(held)}), weight {w}: chamfer "
                      f"{np.mean([float(r['full']['chamfer']) for r in rep['per_instance'].values()]):.4f}, dense "
                      + " ".join("-" if x is None else f"{x:.1f}" for x in d["median_error"]), file=sys.stderr, flush=True)
            shutil.rmtree(inner, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {"collection": str(cpath), "prior": a.prior, "stride": stride, "features": a.features,
           "folds": groups, "weights": {}}
    for w in weights:
        bins = []
        for b in range(len(dense[w][0]["median_error"])):
            vals = [(d["median_error"][b], d["pairs"][b]) for d in dense[w] if d["median_error"][b] is not None]
            n = sum(p for _, p in vals)
            bins.append(None if not n else float(sum(v * p for v, p in vals) / n))
        out["weights"][str(w)] = {"chamfer": float(np.mean(chamfer[w])), "views": len(chamfer[w]), "dense_median_error": bins}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
