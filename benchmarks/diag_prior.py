"""How good is the edges' warp prior on its own? The paper's 2D keypoint TPS against the depth priors.

DIAGNOSTIC: truth only scores. For every ordered pair (i, j) of TRAINING objects of a collection
with truth (originals and mirrors, different models, split by model as ``vvn eval recon`` does), the
prior's prediction ``g_ij(x_u)`` for each grid point u of i is compared with the truth match of
``vvn eval dense`` (:func:`vvn.evaluate.correspondence.pair_correspondence`: the true surface point
carried into j's model by the 3D keypoint fit, then the nearest visible surface point of j). Per
viewpoint bin of the TRUE cameras: the mean over pairs of the per-pair median error (px of the
150-px frame), all points and visible points only. Cameras are the collection's estimated ones
(``vvn cameras``), as the network build uses them. Also, per prior, how much depth its lifted grids
carry: the median over the training originals of the slope (and correlation) of the lifted depth
on the true depth at the same grid points (1 = true depth, 0 = flat).

Usage::

    .venv/bin/python benchmarks/diag_prior.py DIR [--features sift] [--max-pairs N] [--seed 0]
        [--hull-vote 0.85] [--hull-size 96] [--aspect-sd 0.15]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np


def main() -> None:
    from vvn.collection import load_collection
    from vvn.evaluate.correspondence import VisibleSurface, pair_correspondence, summarise_pairs
    from vvn.evaluate.protocol import split_by_source
    from vvn.evaluate.reconstruction import _surface_at
    from vvn.features import compute_collection_features, make_config
    from vvn.network.build import collection_objects
    from vvn.network.depth_prior import RENDER_HULL_VOTE, DepthPriorSettings, build_depth_prior

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--max-pairs", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--aspect-sd", type=float, default=DepthPriorSettings.aspect_sd)
    ap.add_argument("--hull-vote", type=float, default=RENDER_HULL_VOTE)
    ap.add_argument("--hull-size", type=int, default=DepthPriorSettings.hull_size)
    a = ap.parse_args()
    t0 = time.perf_counter()
    col = load_collection(a.collection, with_truth=True)
    split = split_by_source(col)
    train = replace(col.subset([i for i in col.instances if i.id in set(split.train)]), path=col.path)
    config = make_config(a.features)
    compute_collection_features(col.path, config, mirrors=True, progress=False)
    objects, _ = collection_objects(train, backend=config.backend, stride=config.stride, progress=False)
    by_id = {i.id: i for i in col.instances}
    insts = [col.mirrored(by_id[o.instance_id]) if o.mirrored else by_id[o.instance_id] for o in objects]
    surfaces = [VisibleSurface(i) for i in insts]
    hull = {"hull_vote": a.hull_vote, "hull_size": a.hull_size}
    variants = {
        "hull": build_depth_prior(objects, DepthPriorSettings(aspect_sd=a.aspect_sd, **hull)),  # the default
        "hull_corrected": build_depth_prior(objects, DepthPriorSettings(aspect_sd=a.aspect_sd, correct=True, **hull)),
        "keypoints": build_depth_prior(objects, DepthPriorSettings(aspect_sd=a.aspect_sd, surface="keypoints")),
        "keypoints_corrected": build_depth_prior(objects, DepthPriorSettings(aspect_sd=a.aspect_sd, surface="keypoints",
                                                                             correct=True)),
        "keypoints_rigid": build_depth_prior(objects, DepthPriorSettings(aspect_sd=0.0, surface="keypoints")),
    }
    pairs = [(i, j) for i in range(len(objects)) for j in range(len(objects))
             if i != j and insts[i].source_id != insts[j].source_id]
    rng = np.random.default_rng(a.seed)
    if len(pairs) > a.max_pairs:
        pairs = [pairs[k] for k in np.sort(rng.choice(len(pairs), a.max_pairs, replace=False))]
    res = {v: [] for v in ("tps", *variants)}
    for i, j in pairs:
        oi, oj = objects[i], objects[j]
        orig = np.asarray(oi.positions) / oi.feature_scale + oi.feature_offset
        X = _surface_at(np.asarray(insts[i].truth.visible_points, np.float64), orig)
        args = (X, insts[i].truth.camera.R, insts[i].truth.keypoints_3d, oi.positions, oi.keypoints, oi.box)
        tail = (surfaces[j], oj.keypoints, oj.box, float(oj.feature_scale), oj.feature_offset)
        first = None
        for v, prior in variants.items():
            g, _ = prior.predict(i, j)
            p = pair_correspondence(*args, g, *tail)
            if p is None:
                break
            res[v].append(p)
            first = p
        if first is not None:  # the TPS's own prediction error is the pair's warp_error
            res["tps"].append(type(first)(first.test_id, first.object_id, first.bin,
                                          np.linalg.norm(first.warp_error, axis=1), first.warp_error,
                                          first.warp_error, first.hidden))
    out = {"collection": a.collection, "objects": len(objects), "pairs": len(res["tps"]), **hull,
           "seconds": round(time.perf_counter() - t0, 1), "priors": {}}
    for v, ps in res.items():
        s = summarise_pairs(ps)
        out["priors"][v] = {k: s[k] for k in ("pairs", "median_error", "median_error_visible")}
    # how much depth the lifted grids carry: the slope of their depth on the true depth (camera
    # frames), per original training object; 1 = true depth, 0 = flat
    for v, prior in variants.items():
        slopes, corrs = [], []
        for j, o in enumerate(objects):
            if o.mirrored:
                continue
            orig = np.asarray(o.positions) / o.feature_scale + o.feature_offset
            X = _surface_at(np.asarray(insts[j].truth.visible_points, np.float64), orig)
            ok = np.isfinite(X).all(1)
            zt = X[ok] @ insts[j].truth.camera.R[2]
            ze = prior.lifted(j)[ok] @ o.rotation[2]
            slopes.append(float(np.polyfit(zt, ze, 1)[0]))
            corrs.append(float(np.corrcoef(zt, ze)[0, 1]))
        out["priors"][v]["lift_depth_slope_median"] = float(np.median(slopes))
        out["priors"][v]["lift_depth_corr_median"] = float(np.median(corrs))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
