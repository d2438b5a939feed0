"""Leave-one-keypoint-out transfer between network objects: the 2D keypoint TPS against the vote hull lift.

No truth: for random ordered pairs (i, j) of a collection's objects (originals and mirrors, different
instances), each keypoint z seen by both is predicted in j from i, without z: by the TPS on the other
shared keypoints, and by lifting z's pixel in i to the vote hull (its keypoint depth, if the line
misses, from the other keypoints) and projecting it with j's camera. The cameras and proportions were
fitted with all keypoints, which favours the hull a little. Median error (px) per 30-degree bin of
the estimated cameras' pose difference, for each vote threshold (one carve at the lowest; shares at
or above it are exact). docs/fidelity.md section 2e and docs/real-photos.md use it.

Usage::

    .venv/bin/python benchmarks/diag_keypoint_loo.py DIR [--votes 0.5,0.7,0.85] [--max-pairs 1500] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np


def main() -> None:
    from vvn.collection import load_collection
    from vvn.features import compute_collection_features, make_config
    from vvn.geometry.rotations import pairwise_pose_distance
    from vvn.geometry.warps import ThinPlateSplineWarp, usable_control_points
    from vvn.network.build import collection_objects
    from vvn.network.depth_prior import DepthPriorSettings, build_depth_prior, lift_points

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--votes", default="0.5,0.7,0.85")
    ap.add_argument("--max-pairs", type=int, default=1500)
    ap.add_argument("--max-objects", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    votes = sorted(float(v) for v in a.votes.split(","))
    col = load_collection(a.collection)
    cfg = make_config("sift")
    compute_collection_features(col.path, cfg, mirrors=True, progress=False)
    objs, _ = collection_objects(col, backend=cfg.backend, stride=cfg.stride, progress=False)
    objs = objs[: a.max_objects]
    base = build_depth_prior(objs, DepthPriorSettings(hull_vote=votes[0]))
    R = np.stack([o.rotation for o in objs])
    D = np.degrees(pairwise_pose_distance(R, R))
    inst = [o.instance_id for o in objs]
    pairs = [(i, j) for i in range(len(objs)) for j in range(len(objs)) if inst[i] != inst[j]]
    rng = np.random.default_rng(a.seed)
    pairs = [pairs[k] for k in rng.choice(len(pairs), min(a.max_pairs, len(pairs)), replace=False)]
    out = {"collection": a.collection, "objects": len(objs), "pairs": len(pairs), "bins_deg": 30, "votes": {}}
    tps = None
    for vote in votes:
        prior = replace(base, hull=replace(base.hull, threshold=vote, _corners=None))
        v = prior.views
        err_t, err_h = [[] for _ in range(6)], [[] for _ in range(6)]
        for i, j in pairs:
            ki, kj = objs[i].keypoints, objs[j].keypoints
            both = np.flatnonzero(np.isfinite(ki).all(1) & np.isfinite(kj).all(1))
            if len(both) < 5:
                continue
            b = min(int(D[i, j] // 30), 5)
            for z in both:
                rest = np.full_like(ki, np.nan)
                rest[both[both != z]] = ki[both[both != z]]
                idx = usable_control_points(rest, kj)
                if idx is None:
                    continue
                if tps is None:
                    err_t[b].append(np.linalg.norm(ThinPlateSplineWarp(ki[idx], kj[idx])(ki[z:z + 1])[0] - kj[z]))
                without = ki.copy()
                without[z] = np.nan
                P = lift_points(v.R[i], float(v.s[i]), v.t[i], without, prior.shape * prior.aspects[i], ki[z:z + 1],
                                hull=prior.hull, aspect=prior.aspects[i])
                err_h[b].append(np.linalg.norm(prior.project(j, P, prior.aspects[i])[0] - kj[z]))
        if tps is None:
            tps = [round(float(np.median(e)), 1) if e else None for e in err_t]
            out["tps"] = tps
            out["keypoints_per_bin"] = [len(e) for e in err_t]
        out["votes"][str(vote)] = [round(float(np.median(e)), 1) if e else None for e in err_h]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
