"""A small CNN that predicts a view's depth from its image and mask, trained on renders of the TRAINING models (session 10).

DIAGNOSTIC, for TUNING collections (docs/fidelity.md section 2j); session 11 moved its data, model
and training into the package (:mod:`vvn.reconstruct.learned_depth`, ``vvn network learn-depth``,
``ReconstructionSettings.learned_depth``), which this script now calls; training needs PyTorch (the
``learned-depth`` extra; here ``.venv/bin/pip install torch==2.13.0``, the CPU build). Depth transfer from the
training exemplars (``ReconstructionSettings.depth_transfer``) showed that a second estimate of the
visible side's depth pays, and its ORACLE (the test object's true depth) that the ceiling is large;
this asks how much of it a learned monocular estimate reaches:

* **data**: the collection's TRAINING models (the evaluation's split by model) rendered again from
  ``--views`` viewpoints each (the collection's own generator and ranges, another seed): procedural
  classes by :func:`vvn.sources.procedural.make_procedural_collection` (the same model seeds), CAD
  by :func:`vvn.sources.cad.make_cad_collection` (only the training models kept). Each render's
  image and mask, resampled into the mask's bounding box (64 x 64), and its TRUE depth there (over
  the box height, median removed), with the horizontal mirror of each as well. Truth of training
  models only;
* **model**: a 4-level U-Net (24-192 channels, batch norm), input RGB + mask, output the depth map;
  loss the L1 error of the mask's depths after removing each map's mean (depth has no origin);
  Adam 1e-3, batch 32, ``--epochs``, seeded;
* **test**: every test object is reconstructed with the default settings, the CNN predicts its
  depth map, read at the target's grid points (times the box height), and the target points move
  ``w`` of the way to it, mirror points following or staying
  (:func:`diag_transfer.apply`, the fusion of :func:`vvn.reconstruct.depth_transfer.fuse_depth`).

Usage::

    .venv/bin/python benchmarks/diag_depth_cnn.py DIR --out OUT [--views 40] [--epochs 12] [--seed 11] \\
        [--model FILE.npz] [--load] [--procedural N] [--threads 2] [--png FIG --png-objects 4]

Prints one JSON object: {variant: mean scores}, the depth correlation of the reconstruction and of
the CNN with the truth, and the training curve. ``--png`` draws ``--png-objects`` test objects from
the side and from above: the truth, the default reconstruction and the CNN's depth alone (mirror
points as solved); blue = the image's points, red = the mirror's.
"""

from __future__ import annotations

import json
import sys

import numpy as np

import _diag


def predict(net, image, mask, positions: np.ndarray) -> np.ndarray:
    """(K,) the CNN's depth at pixels ``positions`` (K, 2) of the image, in its pixels (no origin)."""
    from vvn.reconstruct.learned_depth import predict_depth

    return predict_depth(net, image, mask, positions)


def main() -> None:
    import vvn.evaluate.reconstruction as er
    from diag_transfer import apply
    from vvn.reconstruct.learned_depth import DepthNet, depth_maps, procedural_views, train_depth_net, training_views

    ap = _diag.parser(__doc__)
    ap.add_argument("--views", type=int, default=40, help="renders per training model")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=11, help="the renders' viewpoints (CAD) and the training")
    ap.add_argument("--model", default=None, help="save the trained net here (.npz, vvn.reconstruct.learned_depth.DepthNet)")
    ap.add_argument("--procedural", type=int, default=0,
                    help="also train on this many procedural models of the class (another seed; no test model)")
    ap.add_argument("--load", action="store_true", help="load --model instead of training")
    ap.add_argument("--threads", type=int, default=2, help="PyTorch threads")
    ap.add_argument("--png", default=None, help="figure: truth, default and the CNN's depth, side and top")
    ap.add_argument("--png-objects", type=int, default=4)
    a = ap.parse_args()
    prep, al = _diag.prepared(a)
    if a.load:
        net = DepthNet.load(a.model)
    else:
        views = training_views(prep.collection.of_sources(prep.split.train_sources), a.views, a.seed)
        if a.procedural:
            views += procedural_views(prep.collection.class_name, a.procedural, a.views, seed=1000 + a.seed)
        maps = depth_maps(views)
        print(f"{len(maps.x)} renders of {len(prep.split.train_sources)} training models", file=sys.stderr, flush=True)
        net = train_depth_net(maps, epochs=a.epochs, seed=a.seed, threads=a.threads, progress=True)
        if a.model:
            net.save(a.model)
    curve = net.info.get("loss", [])
    kept = []
    # the base its own depth is fused on: the reconstruction without the learned depth (the default since session 13)
    er.evaluate_reconstruction(prep.collection, al, split=prep.split, methods=("full",), settings=_diag.settings(a, learned_depth=0.0),
                               max_instances=a.max_instances, progress=False,
                               on_reconstruction=lambda inst, rec: kept.append((inst, rec)))
    rows: dict[str, list] = {}
    corr = {"reconstruction": [], "cnn": []}
    tiles = []
    pick = set(np.unique(np.linspace(0, len(kept) - 1, min(a.png_objects, len(kept))).round().astype(int)).tolist())
    for n_obj, (inst, rec) in enumerate(kept):
        t = rec.target
        z = np.full(int(rec.index.max()) + 1, np.nan)
        z[rec.index[t]] = predict(net, inst.image, inst.mask, rec.positions[t])
        q = er.true_points(rec.positions, rec.mirror, inst.truth)[t]
        ok = np.isfinite(q).all(1)
        corr["reconstruction"].append(float(np.corrcoef(rec.points[t][ok, 2], q[ok, 2])[0, 1]))
        corr["cnn"].append(float(np.corrcoef(z[rec.index[t]][ok], q[ok, 2])[0, 1]))
        rows.setdefault("default", []).append(er.score_reconstruction(rec, inst.truth))
        for w in (0.5, 1.0):
            for mirror in ("follow", "stay"):
                rows.setdefault(f"cnn w={w:g} mirror={mirror}", []).append(
                    er.score_reconstruction(apply(rec, z, w, mirror, inst.width), inst.truth))
        if a.png and n_obj in pick:
            tiles.append(_tiles(inst, rec, apply(rec, z, 1.0, "stay", inst.width)))
    keys = ("chamfer", "depth_scale", "rotation_deg", "depth_correlation", "depth_error")
    out = {"collection": a.collection, "instances": len(kept), "views": a.views, "epochs": a.epochs, "curve": curve,
           "depth_correlation_target": {k: float(np.mean(v)) for k, v in corr.items()}, "variants": {}}
    for name, scores in rows.items():
        m = {k: float(np.mean([getattr(s, k) for s in scores])) for k in keys}
        m["per_instance_chamfer"] = [round(float(s.chamfer), 5) for s in scores]
        out["variants"][name] = m
        print(f"{name:26s} " + " ".join(f"{k} {m[k]:.4f}" for k in keys), file=sys.stderr, flush=True)
    print("depth correlation with the truth (target points): " + ", ".join(
        f"{k} {v:.3f}" for k, v in out["depth_correlation_target"].items()), file=sys.stderr, flush=True)
    if a.png:
        from fidelity_figure import write_figure

        write_figure(a.png, tiles)
    print(json.dumps(out, indent=1))


def _tiles(inst, rec, cnn) -> list:
    """Side and top renders of the truth, the default reconstruction and the CNN's."""
    from vvn.evaluate.reconstruction import fit_scale_translation, score_reconstruction, true_points
    from vvn.viz.pointcloud import render_views

    out = []
    for n, (label, r) in enumerate((("today", rec), ("CNN depth (training renders)", cnn))):
        tru = true_points(r.positions, r.mirror, inst.truth)
        ok = np.isfinite(tru).all(1) & np.isfinite(r.points).all(1)
        sg, tau = fit_scale_translation(r.points[ok & r.target], tru[ok & r.target])
        colour = np.where(r.mirror[ok, None], [[214, 39, 40]], [[31, 119, 180]]).astype(np.uint8)
        if n == 0:
            out.append(render_views(tru[ok], colour, azimuths=(90.0,), elevations=(90.0,), image=inst.image,
                                    title=f"{inst.id}: truth", tile_px=220))
        sc = score_reconstruction(r, inst.truth)
        out.append(render_views(sg * r.points[ok] + tau, colour, azimuths=(90.0,), elevations=(90.0,),
                                title=f"{label}\nChamfer {sc.chamfer:.3f}, depth scale {sc.depth_scale:.2f}", tile_px=220))
    return out


if __name__ == "__main__":
    main()
