"""Where the depth compression comes from (issue 13): reconstructions from partly-oracle matches.

DIAGNOSTIC ONLY, it uses truth as an input: for each test object of a tuning collection the
network's matches of the target view and of its mirror are replaced, in part, by the truth matches
of ``vvn eval dense`` (:mod:`vvn.evaluate.correspondence`: the true surface point carried into each
network model by the keypoint fit, then the nearest visible point), and the reconstruction is scored
as ``bench_levers.py`` does. Nothing here is a method; it only says which matches to fix.

Variants: ``network`` (as aligned); ``oracle`` (every match the truth match, hidden points
included: they land where the nearest visible point is); ``oracle_visible`` (truth where the point
is visible in the network image, dropped where hidden); ``network_visible`` (the network's matches,
hidden ones dropped); ``oracle_visible_network_hidden`` (truth where visible, the network's where
hidden); ``oracle_warp0.4`` (truth pulled 40% of the way to the 2D warp's prediction, the TPS from
the test image's own keypoints as in ``vvn eval dense``); ``oracle_noise`` (truth plus isotropic
Gaussian noise as large as the network's errors, per pair); ``network_debias_true_warpC`` (the
network's matches moved away from that true-keypoint warp by ``C / (1 - C)`` of their offset).

``oracle_docking`` (the network's own geodesics, but every test point docked by one edge per
docking object to the grid point nearest its truth match there, instead of the box-prior docking
match; ``oracle_docking_nearest``: to the nearest docking object only). ``truth_edges`` (session 7:
the converse, the method's own docking followed by EXACT edges: each test point's cheapest docking
match carried into every other network object by the truth correspondence, as if the network's
edges were perfect). ``oracle_plus_affine`` / ``oracle_plus_nonaffine`` (session 8): the truth plus
only the smooth part of the network's errors (their affine field over the test grid, per network
object), or plus only the rest; ``oracle_plus_smooth<s>`` / ``oracle_plus_rough<s>``: the same with
the smooth part a Gaussian-weighted mean of the errors (sigma s px: 16, 40);
``oracle_plus_common`` / ``oracle_plus_specific``: the truth plus only the part of the errors common
to all network objects (their mean over the objects, per test point) or plus only the rest
(``oracle_plus_rough40_common`` / ``_specific``: the same split of the rough part);
``oracle_plus_depthlike`` / ``oracle_plus_nondepth``: the truth plus only the part of the errors that
one depth change per test point explains (its least-squares fit over the network objects, each
moving the point along its image of the test camera's viewing direction), or plus only the rest.
``--true-camera`` (session 8, ORACLE): the test view docked and anchored with
its true camera instead of the keypoint-estimated one, for any variant.

Usage::

    .venv/bin/python benchmarks/diag_oracle.py DIR --out OUT [--anchor-targets] [--max-instances N] [--prior depth]
        [--variants network,oracle,...] [--true-camera] [--depth-figure PNG]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import numpy as np

import _diag  # noqa: E402  (benchmarks/, on the path when run as a script)

VARIANTS = ("network", "oracle", "oracle_visible", "network_visible", "oracle_visible_network_hidden",
            "oracle_warp0.4", "oracle_noise", "network_debias_true_warp0.4", "network_debias_true_warp0.25",
            "oracle_docking", "oracle_docking_nearest", "truth_edges", "local_affine1.5", "local_affine2.5",
            "oracle_plus_affine", "oracle_plus_nonaffine", "oracle_plus_smooth16", "oracle_plus_rough16",
            "oracle_plus_smooth40", "oracle_plus_rough40", "oracle_plus_common", "oracle_plus_specific",
            "oracle_plus_rough40_common", "oracle_plus_rough40_specific", "oracle_plus_depthlike",
            "oracle_plus_nondepth",
            *[f"network_only_{b}" for b in range(0, 180, 30)], *[f"oracle_only_{b}" for b in range(0, 180, 30)])


def truth_matches(view_inst, a, network, surfaces):
    """(N, T, 2) truth matches, (N, T) hidden flags and (N, T, 2) the true-keypoint 2D warp's
    predictions of one target view (NaN where not scored)."""
    from vvn.geometry.warps import fit_keypoint_warp
    from vvn.evaluate.correspondence import fit_keypoints_3d
    from vvn.evaluate.reconstruction import _surface_at

    N, T = a.location.shape[:2]
    G = np.full((N, T, 2), np.nan)
    H = np.zeros((N, T), bool)
    Wp = np.full((N, T, 2), np.nan)
    kp = (np.asarray(view_inst.keypoints, np.float64) - a.feature_offset) * a.feature_scale
    from vvn.geometry.warps import mask_box

    box = ((mask_box(view_inst.mask).reshape(2, 2) - a.feature_offset) * a.feature_scale).reshape(4)
    X = _surface_at(np.asarray(view_inst.truth.visible_points, np.float64), a.test_original())
    ok = np.isfinite(X).all(1)
    for j, surf in surfaces.items():
        fit = fit_keypoints_3d(view_inst.truth.keypoints_3d, surf.keypoints_3d)
        if fit is None:
            continue
        pix, dist = surf.nearest(fit(X[ok]))
        G[j, ok] = (pix - np.asarray(network.feature_offsets[j], np.float64)) * float(network.feature_scales[j])
        H[j, ok] = dist > 0.03 * surf.diagonal
        Wp[j, ok] = fit_keypoint_warp(kp, network.keypoints[j], box, network.boxes[j])(a.positions[ok])
    return G, H, Wp


def local_affine(positions, m, radius):
    """(N, T, 2) each match replaced by the least-squares affine map of its grid neighbourhood's matches."""
    from scipy.spatial import cKDTree

    nb = cKDTree(positions).query_ball_point(positions, radius)
    out = np.full_like(m, np.nan)
    for t, ids in enumerate(nb):
        ids = np.asarray(ids)
        X = np.c_[positions[ids], np.ones(len(ids))]  # (K, 3)
        for j in range(m.shape[0]):
            y = m[j, ids]
            ok = np.isfinite(y).all(1)
            if ok.sum() < 4 or not np.isfinite(m[j, t]).all():
                out[j, t] = m[j, t]
                continue
            coef, *_ = np.linalg.lstsq(X[ok], y[ok], rcond=None)
            out[j, t] = np.r_[positions[t], 1.0] @ coef
    return out


def error_parts(positions, e, kind):
    """(N, T, 2) the smooth part of the match errors ``e`` (N, T, 2; NaN where not scored) over the
    test grid ``positions`` (T, 2), per network object: ``"affine"`` the least-squares affine field
    of the object's scored errors, a float ``sigma`` their Gaussian-weighted mean (sigma px)."""
    ok = np.isfinite(e).all(2)
    ez = np.where(ok[..., None], e, 0.0)
    if kind == "affine":
        X = np.c_[positions, np.ones(len(positions))]
        out = np.zeros_like(ez)
        for j in range(len(e)):
            if ok[j].sum() >= 6:
                coef, *_ = np.linalg.lstsq(X[ok[j]], ez[j, ok[j]], rcond=None)
                out[j] = X @ coef
        return out
    d2 = ((positions[:, None] - positions[None]) ** 2).sum(2)
    W = np.exp(-d2 / (2 * float(kind) ** 2))  # (T, T)
    num = np.einsum("st,jtc->jsc", W, ez)
    den = ok.astype(float) @ W.T  # (N, T)
    return num / np.maximum(den, 1e-9)[..., None]


def common_specific(G, e, m):
    """The truth plus only the part of the errors ``e`` (N, T, 2; NaN where not scored) common to all
    network objects (their mean over the objects, per test point), and plus only the rest; ``m``
    where not scored."""
    ok = np.isfinite(e).all(2)
    cnt = ok.sum(0)[:, None]
    mean = np.where(cnt > 0, np.nansum(np.where(ok[..., None], e, 0.0), 0) / np.maximum(cnt, 1), 0.0)  # (T, 2)
    return np.where(ok[..., None], G + mean[None], m), np.where(ok[..., None], G + e - mean[None], m)


def depth_directions(prior, rotation):
    """(N, 2) where a test point moves in each network object's frame per unit of its depth along
    the test camera's viewing direction (``rotation[2]`` in the object frame; the depth prior's
    cameras, the test view in the mean proportions)."""
    v = prior.views
    return np.stack([v.s[j] * (rotation[2] * prior.aspects[j]) @ v.R[j][:2].T for j in range(len(v.s))])


def depth_like(G, e, m, A):
    """The truth plus only the part of the errors ``e`` (N, T, 2; NaN where not scored) that one
    change of each test point's depth explains (least squares over the network objects, directions
    ``A`` (N, 2)), and plus only the rest; ``m`` where not scored; and (T,) that depth change of each
    point (in units of ``A``: resized-frame px of the mean shape's scale)."""
    ok = np.isfinite(e).all(2)
    ez = np.where(ok[..., None], e, 0.0)
    dz = np.einsum("jtc,jc->t", ez, A) / np.maximum((ok * (A * A).sum(1)[:, None]).sum(0), 1e-9)  # (T,)
    part = A[:, None, :] * dz[None, :, None]  # (N, T, 2)
    return np.where(ok[..., None], G + part, m), np.where(ok[..., None], G + e - part, m), dz


def truth_edges(ia, network, surfaces, views):
    """(N, T, 2) matches through EXACT network edges from the method's own docking: each test point's
    cheapest docking match, carried into every other network object by the truth correspondence of
    ``vvn eval dense`` (3D keypoint fit, nearest visible surface point); NaN where not scored.
    ``views`` maps a network object index to its (possibly mirrored) collection instance."""
    from vvn.evaluate.correspondence import fit_keypoints_3d
    from vvn.evaluate.reconstruction import _surface_at

    N, T = ia.location.shape[:2]
    out = np.full((N, T, 2), np.nan)
    d = ia.docking
    order = np.lexsort((d.cost, d.src))
    first = np.ones(len(order), bool)
    first[1:] = d.src[order][1:] != d.src[order][:-1]
    src, dst = d.src[order[first]], d.dst[order[first]]
    pos = np.asarray(network.positions, np.float64)
    owner = np.searchsorted(np.asarray(network.offsets), dst, side="right") - 1
    scales, offsets = np.asarray(network.feature_scales, np.float64), np.asarray(network.feature_offsets, np.float64)
    for k in np.unique(owner).tolist():
        sel = owner == k
        t, xy = src[sel], pos[dst[sel]]
        inst = views[k]
        X = _surface_at(np.asarray(inst.truth.visible_points, np.float64), xy / scales[k] + offsets[k])
        ok = np.isfinite(X).all(1)
        out[k, t] = xy
        for j, surf in surfaces.items():
            if j == k:
                continue
            fit = fit_keypoints_3d(inst.truth.keypoints_3d, surf.keypoints_3d)
            if fit is None or not ok.any():
                continue
            pix, _ = surf.nearest(fit(X[ok]))
            out[j, t[ok]] = (pix - offsets[j]) * scales[j]
    return out


def oracle_docking(aligner, ia, G, objects):
    """(N, T, 2) geodesic matches from docking edges to the grid points nearest the truth matches."""
    from scipy.spatial import cKDTree

    from vvn.network.geodesics import align
    from vvn.network.graph import DockingEdges

    net = aligner.network
    T = G.shape[1]
    src, dst = [], []
    for d in objects:
        d = int(d)
        ok = np.flatnonzero(np.isfinite(G[d]).all(1))
        a, b = int(net.offsets[d]), int(net.offsets[d + 1])
        k = cKDTree(np.asarray(net.positions[a:b])).query(G[d, ok])[1]
        src.append(ok)
        dst.append(a + k)
    src, dst = np.concatenate(src), np.concatenate(dst)
    edges = DockingEdges.from_arrays(src, dst, np.full(len(src), 1e-3), T)
    return align(aligner.table, edges, positions=np.asarray(net.positions)).location


def main() -> None:
    from diag_dock_match import network_views

    from vvn.evaluate.reconstruction import score_reconstruction
    from vvn.evaluate.setup import prepare_network
    from vvn.features import make_config
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings
    from vvn.reconstruct import reconstruct_from_alignment

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--k", type=int, default=30)
    ap.add_argument("--anchor-targets", action="store_true")
    ap.add_argument("--max-instances", type=int, default=None)
    ap.add_argument("--prior", default="tps", help="network build: the edges' warp prior (tps or depth)")
    ap.add_argument("--true-camera", action="store_true",
                    help="ORACLE: dock (and anchor) the test view with its TRUE camera instead of the estimated one")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated subset of the variants")
    ap.add_argument("--depth-figure", default=None,
                    help="PNG: the first 8 test images, each grid point coloured by the depth change its matches' errors imply")
    a = _diag.add_loss_arguments(ap).parse_args()
    variants = [v for v in a.variants.split(",") if v]
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"unknown variant(s) {', '.join(unknown)} (known: {', '.join(VARIANTS)})")
    prep = prepare_network(a.collection, a.out, BuildSettings(k=a.k, features=make_config("sift"), prior=a.prior),
                           progress=False)
    aligner = Aligner(prep.net_dir)
    net = aligner.network
    col = prep.collection
    by_id, views, surfaces, _ = network_views(prep, net)
    st = _diag.settings(a, anchor_targets=a.anchor_targets)
    rows = {v: [] for v in variants}
    panels = []  # --depth-figure: (id, image, test grid (T, 2) original px, depth change (T,) px, scored (T,), true depth (T,))
    sizes = {"total": [], "depthlike": [], "nondepth": []}  # |error| of the network's scored matches, and of its parts (px)
    tests = list(prep.split.test)[: a.max_instances]
    for iid in tests:
        inst = by_id[iid]
        R = (inst.truth.camera if a.true_camera else inst.camera).R
        al, descs = aligner.align_views(inst.image, inst.mask, R, test_id=iid)
        parts = {}
        for name, view_inst, ia in (("original", inst, al.original), ("mirror", col.mirrored(inst), al.mirror)):
            G, H, Wp = truth_matches(view_inst, ia, net, surfaces)
            m = np.asarray(ia.location, np.float64)
            scored = np.isfinite(G).all(2)
            vis = scored & ~H
            loc = {
                "network": m,
                "oracle": np.where(scored[..., None], G, m),
                "oracle_visible": np.where(vis[..., None], G, np.where(H[..., None], np.nan, m)),
                "network_visible": np.where(H[..., None], np.nan, m),
                "oracle_visible_network_hidden": np.where(vis[..., None], G, m),
                "oracle_warp0.4": np.where(scored[..., None], G + 0.4 * (Wp - G), m),
            }
            err = np.linalg.norm(m - G, axis=2)
            sig = np.nanmedian(np.where(scored, err, np.nan), axis=1) / np.sqrt(2 * np.log(2))  # Rayleigh median
            rng = np.random.default_rng(0)
            loc["oracle_noise"] = np.where(scored[..., None], G + sig[:, None, None] * rng.normal(size=G.shape), m)
            for c in (0.4, 0.25):
                loc[f"network_debias_true_warp{c}"] = np.where(scored[..., None], m + c / (1 - c) * (m - Wp), m)
            E = truth_edges(ia, net, surfaces, views)
            loc["truth_edges"] = np.where(np.isfinite(E).all(2)[..., None], E, m)
            for v, objs in (("oracle_docking", ia.docking.objects), ("oracle_docking_nearest", ia.docking.objects[:1])):
                loc[v] = oracle_docking(aligner, ia, G, objs)
            from vvn.geometry.rotations import rotation_angle_deg

            ang = rotation_angle_deg(np.asarray(net.rotations) @ np.asarray(ia.rotation).T)
            for b in range(0, 180, 30):
                inb = ((ang >= b) & (ang < b + 30))[:, None, None]
                loc[f"network_only_{b}"] = np.where(inb | ~scored[..., None], m, G)
                loc[f"oracle_only_{b}"] = np.where(inb & scored[..., None], G, m)
            for r in (1.5, 2.5):
                if f"local_affine{r}" in variants:
                    loc[f"local_affine{r}"] = local_affine(ia.positions, m, r * 8.0)
            e = np.where(scored[..., None], m - G, np.nan)
            for kind, smooth, rough in (("affine", "oracle_plus_affine", "oracle_plus_nonaffine"),
                                        (16.0, "oracle_plus_smooth16", "oracle_plus_rough16"),
                                        (40.0, "oracle_plus_smooth40", "oracle_plus_rough40")):
                sm = error_parts(np.asarray(ia.positions, np.float64), e, kind)
                loc[smooth] = np.where(scored[..., None], G + sm, m)
                loc[rough] = np.where(scored[..., None], m - sm, m)
                if kind == 40.0:
                    r = e - sm  # the rough part (NaN where not scored)
                    loc["oracle_plus_rough40_common"], loc["oracle_plus_rough40_specific"] = common_specific(G, r, m)
            loc["oracle_plus_common"], loc["oracle_plus_specific"] = common_specific(G, e, m)
            ok = np.isfinite(e).all(2)
            sizes["total"].extend(np.linalg.norm(e[ok], axis=1).tolist())
            # the depth prior's cameras (a tps network's aligner has the keypoint-surface prior's)
            loc["oracle_plus_depthlike"], loc["oracle_plus_nondepth"], dz = depth_like(
                G, e, m, depth_directions(aligner.depth_prior, np.asarray(ia.rotation, np.float64)))
            sizes["depthlike"].extend(np.linalg.norm((loc["oracle_plus_depthlike"] - G)[ok], axis=1).tolist())
            sizes["nondepth"].extend(np.linalg.norm((loc["oracle_plus_nondepth"] - G)[ok], axis=1).tolist())
            if name == "original" and a.depth_figure and len(panels) < 8:  # in px: the network views' median scale
                xo = ia.test_original()
                H, W = inst.truth.depth.shape
                px = np.clip(np.rint(xo).astype(int), 0, [W - 1, H - 1])
                panels.append((iid, view_inst.image, xo, dz * float(np.median(aligner.depth_prior.views.s)),
                               ok.any(0), inst.truth.depth[px[:, 1], px[:, 0]].astype(np.float64)))
            parts[name] = {v: replace(ia, location=x) for v, x in loc.items()}
        for v in variants:
            alv = replace(al, original=parts["original"][v], mirror=parts["mirror"][v])
            rec = reconstruct_from_alignment(net, alv, inst.image, st, descriptors=descs, mask=inst.mask)
            sc = score_reconstruction(rec, inst.truth)
            rows[v].append({"chamfer": sc.chamfer, "rotation_deg": sc.rotation_deg, "depth_scale": sc.depth_scale,
                            "depth_error": sc.depth_error, "tilt_x_deg": sc.tilt_x_deg, "tilt_y_deg": sc.tilt_y_deg})
    out = {"collection": a.collection, "anchor_targets": a.anchor_targets, "true_camera": a.true_camera,
           "instances": len(tests), "variants": {},
           "error_px": {k: {"median": float(np.median(x)), "mean": float(np.mean(x))} for k, x in sizes.items()}}
    print("error (px, median / mean): " + ", ".join(f"{k} {np.median(x):.2f} / {np.mean(x):.2f}" for k, x in sizes.items()),
          file=sys.stderr)
    for v, rs in rows.items():
        m = {k: float(np.mean([r[k] for r in rs])) for k in rs[0]}
        m.update({f"median_{k}": float(np.median([r[k] for r in rs])) for k in ("rotation_deg", "depth_scale")})
        out["variants"][v] = m
        print(f"{v:30s} chamfer {m['chamfer']:.4f} rot {m['rotation_deg']:.1f} (median {m['median_rotation_deg']:.1f}) "
              f"depth_scale {m['depth_scale']:.2f} (median {m['median_depth_scale']:.2f}) "
              f"pitch {m['tilt_x_deg']:+.1f} yaw {m['tilt_y_deg']:+.1f}", file=sys.stderr, flush=True)
    if a.depth_figure:
        depth_figure(panels, a.depth_figure)
    print(json.dumps(out, indent=1))


def depth_figure(panels, path):
    """Save the test images with each scored grid point coloured by the depth change (the
    ``oracle_plus_depthlike`` fit of its matches' errors less its median over the object, in px of a
    network view at their median scale; red: the errors place the point farther from the camera
    than the truth, blue: nearer), with the correlation of that change with the point's true depth
    in the title (negative: the errors compress the depth). Written via a temporary sibling."""
    import matplotlib

    from vvn.io import atomic_write

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # each object's depth change relative to its median (a common shift of the depth is no error of the shape)
    panels = [(iid, img, x, dz - np.median(dz[ok]), ok, depth) for iid, img, x, dz, ok, depth in panels]
    lim = float(np.nanpercentile(np.abs(np.concatenate([p[3][p[4]] for p in panels])), 95)) or 1.0
    corr = []
    cols = 4
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (iid, img, x, dz, ok, depth) in zip(axes.ravel(), panels):
        ax.imshow(img)
        sc = ax.scatter(x[ok, 0], x[ok, 1], c=dz[ok], cmap="coolwarm", vmin=-lim, vmax=lim, s=9)
        k = ok & np.isfinite(depth)
        r = float(np.corrcoef(dz[k], depth[k])[0, 1]) if k.sum() > 2 else float("nan")
        corr.append(r)
        ax.set_title(f"{iid}\n|dz| {np.median(np.abs(dz[ok])):.1f} px, r {r:+.2f}", fontsize=7)
    fig.suptitle("depth change each point's match errors imply (|dz|: median; r: its correlation with the true depth)",
                 fontsize=8)
    fig.colorbar(sc, ax=axes.ravel().tolist(), shrink=0.8,
                 label="depth change the errors imply, less its median (px of a 150-px view)")
    try:
        with atomic_write(path) as f:
            fig.savefig(f, format="png", dpi=110)
    finally:
        plt.close(fig)
    print(f"wrote {path}; correlation of the implied depth change with the true depth: "
          + " ".join(f"{r:+.2f}" for r in corr), file=sys.stderr)


if __name__ == "__main__":
    main()
