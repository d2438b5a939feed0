"""Diagnostic (session 18): a learned depth from a CAD class's own TRAINING meshes, measured on a
training mesh it did not see, with and without shape augmentation.

Sessions 11 and 17 found that the learned depth (:mod:`vvn.reconstruct.learned_depth`) does not
reach the CAD sets: a net on their four to eight meshes memorises them, nets on other shapes
(procedural cars, other classes' meshes) correlate 0.57-0.76 with the CAD cars' depth. Untried:
the class's own meshes *deformed*, so that the net sees more shapes of the class than there are
meshes. Here each mesh is also rendered with its three axes scaled independently by
``exp(U(-r, r))`` (a bilateral mirror stays a mirror; a long low sedan becomes a tall short one),
every copy with its own albedo.

Leave one model out: for every model of ``collection`` (a network's training collection: truth of
TRAINING models only), a net is trained on renders of the others and scored on the held-out model's
views in the collection, with the numbers the automatic gate reads (mean per-image correlation with
the true depth, the MSE over the box height; gate: correlation 0.9). Both arms get the same number
of training maps.

``--install NET`` then trains one net on all of the collection's models (the last ``--shapes``) and
writes it as the network's learned depth (``NET/depth_net.npz``; the collection must be the
network's own), for ``bench_levers.py --base learned_depth=W`` on a tuning set (``--folds 0``: no
left-out scores).

Usage::

    .venv/bin/python benchmarks/diag_depth_lomo.py out/s17/acc-sofa.auto/train --views 40 --shapes 1 8 --range 0.25
    .venv/bin/python benchmarks/diag_depth_lomo.py out/s17/tune-chair.sift/train --shapes 8 --folds 0 --install out/s17/tune-chair.sift/net

Prints one JSON object: per arm (shapes per mesh), per held-out model and the mean.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np


def deformed(X: np.ndarray, a: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(n, 3) object-frame points (x across the mirror plane x = 0, y along, z up) with the axes
    scaled by ``a`` (3,) and bent by ``c`` (5,): the width tapered along the length and the height
    (c0, c1), the length sheared with the height (c2: a leaning front and back), the height tapered
    along the length (c3) and arched (c4); u, w = y, z over the half extents, about the box centre.
    Even in x, so a mirror-symmetric mesh stays mirror-symmetric."""
    ctr, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-9)
    u, w = (X[:, 1] - ctr[1]) / half[1], (X[:, 2] - ctr[2]) / half[2]
    x = X[:, 0] * (1 + c[0] * u + c[1] * w)
    y = X[:, 1] + c[2] * w * half[1]
    z = ctr[2] + (X[:, 2] - ctr[2]) * (1 + c[3] * u) + c[4] * (1 - u * u) * half[2]
    return np.stack([x, y, z], 1) * a


def renders(models: list, views: int, shapes: int, rng_range: float, meta: dict, seed: int,
            deform: float = 0.0) -> list:
    """``views`` renders of each model spread over ``shapes`` copies (copy 0: the mesh as it is; the
    others with the axes scaled by exp(U(-r, r)) each and, with ``deform`` d, bent by
    :func:`deformed` with coefficients U(-d, d))."""
    from vvn.sources.cad import _derived_seed, model_color, sample_surface
    from vvn.sources.render import RenderSettings, Renderer, class_keypoint_names, sample_viewpoints

    names = class_keypoint_names(models)
    out = []
    for i, model in enumerate(models):
        per = [views // shapes + (1 if k < views % shapes else 0) for k in range(shapes)]
        for k, nv in enumerate(per):
            if nv == 0:
                continue
            rng = np.random.default_rng(_derived_seed(seed, 7, i, k))
            a = np.ones(3) if k == 0 else np.exp(rng.uniform(-rng_range, rng_range, 3))
            c = np.zeros(5) if k == 0 else rng.uniform(-deform, deform, 5)
            lo, hi = model.vertices.min(0), model.vertices.max(0)

            def warp(X, a=a, c=c, lo=lo, hi=hi):
                return deformed(X, a, c, lo, hi)

            m = replace(model, vertices=warp(model.vertices),
                        keypoints={n: warp(p[None])[0] for n, p in model.keypoints.items()},
                        face_colors=np.tile(model_color(_derived_seed(seed, 8, i), k), (len(model.faces), 1)))
            r = Renderer(m, RenderSettings())
            samples = sample_surface(m, 500, _derived_seed(seed, 9, i, k))
            vps = sample_viewpoints(nv, _derived_seed(seed, 10, i, k), tuple(meta["azimuth"]), tuple(meta["elevation"]),
                                    meta["theta_sd"], meta["theta_max"])
            for j, (az, el, th) in enumerate(vps):
                out.append(r.render(float(az), float(el), float(th), instance_id=f"{model.model_id}_s{k}_v{j:03d}",
                                    keypoint_names=names, surface_samples=samples))
    return out


def score(dn, instances) -> dict:
    """:func:`vvn.reconstruct.learned_depth.maps_depth_error` on ``instances`` (the gate's numbers), rounded."""
    from vvn.reconstruct import learned_depth as ld

    err = ld.maps_depth_error(dn, ld.depth_maps(instances, dn.size))
    return {"mse": round(err["mse"], 5), "correlation": round(err["correlation"], 4), "images": err["images"]}


def main() -> None:
    from vvn.collection import load_collection
    from vvn.reconstruct import learned_depth as ld
    from vvn.sources.cad import load_models

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection", help="a network's training collection of CAD renders (truth)")
    ap.add_argument("--views", type=int, default=40, help="training renders per mesh")
    ap.add_argument("--shapes", type=int, nargs="+", default=[1, 8], help="copies per mesh (1: no augmentation)")
    ap.add_argument("--range", type=float, default=0.25, help="r: each axis scaled by exp(U(-r, r))")
    ap.add_argument("--deform", type=float, default=0.0, help="d: bending coefficients U(-d, d) (deformed())")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--eval-views", type=int, default=16, help="held-out views scored per model")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--folds", type=int, default=1, help="0: no left-one-out scores")
    ap.add_argument("--install", metavar="NET", help="train on every model and install the net in NET")
    a = ap.parse_args()
    col = load_collection(a.collection, with_truth=True)
    meta = col.meta or {}
    if meta.get("source") != "cad":
        raise SystemExit(f"{a.collection}: not a collection of CAD renders")
    models = {m.model_id: m for m in load_models(meta["mesh_path"], col.class_name) if m.model_id in set(col.source_ids)}
    out = {"collection": a.collection, "models": sorted(models), "views": a.views, "range": a.range, "deform": a.deform,
           "epochs": a.epochs, "arms": {}}
    for shapes in (a.shapes if a.folds else []):
        arm = {}
        for held in sorted(models):
            t0 = time.perf_counter()
            train = [models[m] for m in sorted(models) if m != held]
            insts = renders(train, a.views, shapes, a.range, meta, a.seed, a.deform)
            dn = ld.train_depth_net(ld.depth_maps(insts), epochs=a.epochs, seed=a.seed)
            test = [i for i in col.instances if i.source_id == held]
            test = [test[int(j)] for j in np.linspace(0, len(test) - 1, min(a.eval_views, len(test))).round().astype(int)]
            arm[held] = dict(score(dn, test), maps=len(insts), seconds=round(time.perf_counter() - t0, 1))
            print(f"shapes {shapes}, {held} held out: {arm[held]}", file=sys.stderr, flush=True)
        arm["mean_correlation"] = round(float(np.mean([v["correlation"] for v in arm.values()])), 4)
        out["arms"][str(shapes)] = arm
    if a.install:
        import tempfile
        from pathlib import Path

        shapes = a.shapes[-1]
        insts = renders([models[m] for m in sorted(models)], a.views, shapes, a.range, meta, a.seed, a.deform)
        dn = ld.train_depth_net(ld.depth_maps(insts), epochs=a.epochs, seed=a.seed, progress=True,
                                info={"class": col.class_name, "models": sorted(models), "views": a.views,
                                      "shapes": shapes, "range": a.range, "deform": a.deform, "diagnostic": "diag_depth_lomo.py"})
        with tempfile.TemporaryDirectory() as tmp:
            dn.save(Path(tmp) / "net.npz")
            out["installed"] = str(ld.install_depth_net(a.install, Path(tmp) / "net.npz", overwrite=True))
        out["install_info"] = {k: v for k, v in dn.info.items() if k != "loss"}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
