"""Depth transfer from the training exemplars: its variants and its ceiling (docs/fidelity.md section 2j).

DIAGNOSTIC, for TUNING collections (truth scores; the ``oracle`` rows use the TEST object's true
depth as an input, the others the TRAINING objects' only, as ``ReconstructionSettings.depth_transfer``
does). The network is prepared as ``vvn eval recon`` does (an existing ``--out`` is reused; its
depth bank is written when missing), every test object is reconstructed once with the default
settings, and its target points' depth is then replaced, ``--weights`` of the way, by:

* ``oracle``: the test object's TRUE depth at each grid point (ORACLE: the ceiling of any depth
  estimate for the visible side);
* ``matched``: the package's transfer (:func:`vvn.reconstruct.depth_transfer.transfer_depth`: the
  median over the ``--k`` exemplars of the bank depth at the matched nodes);
* ``box``: the exemplars' true depth maps sampled at the grid point's place in the mask's bounding
  box (no matches);
* ``hull``: truth-free, the exemplars' own depth as the network's depth prior lifts it (the vote
  hull with the exemplar's camera and proportions, :meth:`vvn.network.depth_prior.DepthPrior.lift`)
  at the matched points;
* ``rescaled``: ``matched`` with its spread scaled to the reconstruction's own depth spread;
* ``gated``: ``matched`` only where the exemplars agree (median absolute deviation below 0.05 of
  the mask's box height).

Mirror points: ``follow`` (the package's rule: each follows the target point it was mirrored from),
``stay`` (left as solved) or ``symmetric`` (replaced by the mirror image of that target point about
the symmetry plane x = c, c from the medians as in :func:`vvn.reconstruct.symmetric_hidden_side`).

Usage::

    .venv/bin/python benchmarks/diag_transfer.py DIR --out OUT [--k 5] [--max-pose 30] [--weights 0.5,1]

Prints one JSON object: {variant: mean chamfer, depth_scale, rotation_deg, depth_correlation,
depth_error, and the per-object chamfer}.
"""

from __future__ import annotations

import json
import sys
import warnings

import numpy as np

import _diag

KEYS = ("chamfer", "depth_scale", "rotation_deg", "depth_correlation", "depth_error")


def _median(Z: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(Z, axis=0)


def _box(mask):
    from vvn.reconstruct.depth_transfer import box_grid

    return np.array(box_grid(mask, 1)[2], np.float64)


def box_depth(exemplars, u: np.ndarray, mask) -> np.ndarray:
    """(K,) the exemplars' true depth (list of (depth map (H, W) px, mask)) at the grid pixels u
    (K, 2) mapped box to box, over their box heights, median, times the target's box height."""
    bt = _box(mask)
    rel = (u - bt[:2]) / (bt[2:] - bt[:2])
    Z = []
    for d, m in exemplars:
        b = _box(m)
        p = b[:2] + rel * (b[2:] - b[:2])
        x = np.clip(np.rint(p[:, 0]).astype(int), 0, d.shape[1] - 1)
        y = np.clip(np.rint(p[:, 1]).astype(int), 0, d.shape[0] - 1)
        Z.append((d[y, x] - np.nanmedian(d)) / (b[3] - b[1]))
    return _median(np.array(Z)) * (bt[3] - bt[1])


def hull_depth(prior, net, ex, index: np.ndarray, location: np.ndarray, mask) -> np.ndarray:
    """(T,) truth-free: the exemplars' depth lifted through the vote hull at their matched points."""
    bt = _box(mask)
    Z = []
    for n in ex:
        R = prior.views.R[n]
        grid = prior.lifted(n)
        q = grid @ R[:2].T
        h = float(np.ptp(q[np.isfinite(q).all(1), 1]))
        z = np.full(index.shape[1], np.nan)
        ok = (index[n] >= 0) & np.isfinite(location[n]).all(1)
        if ok.any():
            z[ok] = prior.lift(n, location[n][ok]) @ R[2]
        Z.append((z - np.nanmedian(grid @ R[2])) / h)
    return _median(np.array(Z)) * (bt[3] - bt[1])


def matched_spread(bank, net, ex, index: np.ndarray) -> np.ndarray:
    """(T,) median absolute deviation of the exemplars' matched depth, over the target's box height."""
    Z = np.full((len(ex), index.shape[1]), np.nan)
    for r, n in enumerate(ex):
        ok = index[n] >= 0
        Z[r, ok] = bank.depth[int(net.offsets[n]) + index[n][ok]]
    return _median(np.abs(Z - _median(Z)))


def apply(rec, z_grid: np.ndarray, weight: float, mirror: str, width: int):
    """The reconstruction with its target depth moved ``weight`` of the way to ``z_grid`` (T,)."""
    from dataclasses import replace

    from vvn.reconstruct.depth_transfer import fuse_depth, mirror_sources

    px = rec.positions.copy()
    px[rec.mirror, 0] = width - 1 - px[rec.mirror, 0]
    P, X, _ = fuse_depth(rec.points, rec.object_points, rec.camera, rec.target, rec.index, z_grid, weight, px,
                         rec.mirror if mirror == "follow" else None)
    if mirror == "symmetric":
        m, k = mirror_sources(px, rec.target, rec.mirror)
        src = np.flatnonzero(rec.target)[k]
        c = float(np.median(0.5 * (rec.object_points[m, 0] + rec.object_points[src, 0])))
        Xs = X[src]
        X[m] = np.stack([2 * c - Xs[:, 0], Xs[:, 1], Xs[:, 2]], 1)
        P = rec.camera.to_camera_frame(X)
    return replace(rec, points=P, object_points=X)


def main() -> None:
    import vvn.evaluate.reconstruction as er
    from vvn.reconstruct.depth_transfer import choose_exemplars, load_depth_bank, transfer_depth

    ap = _diag.parser(__doc__)
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--max-pose", type=float, default=30.0)
    ap.add_argument("--weights", default="0.5,1")
    a = ap.parse_args()
    prep, al = _diag.prepared(a)  # the build writes the network's depth bank when it is missing
    net = al.network
    bank = load_depth_bank(net)
    prior = al.depth_prior
    by_id = {i.id: i for i in prep.collection.instances}
    maps: dict[int, tuple] = {}

    def exemplar_map(n: int):
        if n not in maps:
            inst = by_id[net.instance_ids[n]]
            if bool(net.mirrored[n]):
                inst = prep.collection.mirrored(inst)
            maps[n] = (inst.truth.depth.astype(np.float64) * inst.truth.camera.s, inst.mask)
        return maps[n]

    seen, kept = {}, []
    recon0 = er.reconstruct_from_alignment

    def reconstruct(net_, alignment, image, settings, descriptors=None, **kw):
        seen["alignment"] = alignment
        return recon0(net_, alignment, image, settings, descriptors=descriptors, **kw)

    er.reconstruct_from_alignment = reconstruct
    try:
        # the base its own depth is fused on: the reconstruction without the learned depth (the default since session 13)
        er.evaluate_reconstruction(prep.collection, al, split=prep.split, methods=("full",), settings=_diag.settings(a, learned_depth=0.0),
                                   max_instances=a.max_instances, progress=False,
                                   on_reconstruction=lambda inst, rec: kept.append((inst, rec, seen["alignment"].original)))
    finally:
        er.reconstruct_from_alignment = recon0
    weights = [float(w) for w in a.weights.split(",")]
    rows: dict[str, list] = {"default": []}
    for inst, rec, o in kept:
        rows["default"].append(er.score_reconstruction(rec, inst.truth))
        T = o.index.shape[1]
        grid = o.positions / o.feature_scale + o.feature_offset  # (T, 2) target grid, original pixels
        t = rec.target
        z_true = np.full(T, np.nan)
        q = er.true_points(rec.positions, rec.mirror, inst.truth)[t]
        p = rec.points[t]
        ok = np.isfinite(q).all(1)
        p0, q0 = p[ok, :2] - p[ok, :2].mean(0), q[ok, :2] - q[ok, :2].mean(0)
        z_true[rec.index[t][ok]] = q[ok, 2] * float((p0 * p0).sum() / (p0 * q0).sum())  # in the reconstruction's pixels
        ex = choose_exemplars(bank, net.rotations, o.rotation, inst.mask, k=a.k, max_pose=a.max_pose)
        z_m = transfer_depth(bank, net, o, inst.mask, k=a.k, max_pose=a.max_pose)
        z_r = np.full(T, np.nan)
        z_r[rec.index[t]] = p[:, 2]
        both = np.isfinite(z_m) & np.isfinite(z_r)
        resc = (z_m - np.nanmean(z_m[both])) * (np.std(z_r[both]) / max(np.std(z_m[both]), 1e-9))
        sources = {
            "oracle": z_true,
            "matched": z_m,
            "box": box_depth([exemplar_map(n) for n in ex], grid, inst.mask),
            "hull": hull_depth(prior, net, ex, np.asarray(o.index), np.asarray(o.location), inst.mask),
            "rescaled": resc,
            "gated": np.where(matched_spread(bank, net, ex, np.asarray(o.index)) < 0.05, z_m, np.nan),
        }
        for name, z in sources.items():
            for w in weights:
                for mirror in ("follow", "stay", "symmetric") if name in ("oracle", "matched") else ("follow",):
                    if name == "oracle" and w != 1.0:
                        continue
                    key = f"{name} w={w:g} mirror={mirror}"
                    rows.setdefault(key, []).append(er.score_reconstruction(apply(rec, z, w, mirror, inst.width), inst.truth))
    out = {"collection": a.collection, "instances": len(kept), "k": a.k, "max_pose": a.max_pose, "variants": {}}
    for name, scores in rows.items():
        m = {k: float(np.mean([getattr(s, k) for s in scores])) for k in KEYS}
        m["per_instance_chamfer"] = [round(float(s.chamfer), 5) for s in scores]
        out["variants"][name] = m
        print(f"{name:32s} " + " ".join(f"{k} {m[k]:.4f}" for k in KEYS), file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
