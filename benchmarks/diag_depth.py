"""What the reconstructions' depth is made of (docs/fidelity.md section 2f).

DIAGNOSTIC, for TUNING collections only (truth scores; nothing here is a method of the package).
The network is prepared as ``vvn eval recon`` does (an existing ``--out`` is reused), every test
object is reconstructed with the default settings, and three questions are asked of the results:

* ``rescale``: is the depth compressed (then scaling it back along each view's line of sight, by
  k, would lower the error) or a shrunk estimate (then it raises it)? Chamfer, depth scale, depth
  correlation and rotation for k in ``--scales``. The target's points are scaled about their centroid
  along the target camera's axis, the mirror's along the mirror view's (its mirror image).
* ``lift``: how much of the reconstruction's depth is the test grid's lift through the class's vote
  hull at docking (:func:`vvn.network.depth_prior.lift_test_view`, the prior the matches are pulled
  to)? Per object and on average: the slope and correlation of the lift's and of the reconstruction's
  depth against the true depth, the correlation between the two, their mean absolute depth errors (over
  the true depth's standard deviation), and the correlation of what the network adds to the lift
  (reconstruction - lift) with what the lift misses (truth - lift).
* ``symmetry``: depth from the target's OWN symmetric counterparts. A target point X whose mirror
  image M X is visible in the same image gives, with the pair of pixels (u, u') and a camera, its 3D
  position (``(u + u') / 2`` and ``(u - u') / 2`` are the projections of (c, y, z) and (x - c, 0, 0)
  for the symmetry plane x = c). The triangulated depth replaces the reconstruction's at those points
  (up to one depth offset) and the mirror points at their sources follow. Counterparts from:
  ``oracle`` the truth (exact pixels; the reconstruction's camera and plane), ``oracle_true_camera``
  (the true camera), ``oracle_grid`` (the truth's pixel moved to the nearest grid point of the mirror
  view: a matcher's resolution); or found in the image by descriptor (the mirror view's grid
  descriptors against the target point's): ``window`` near the reconstruction's own prediction
  ``M X``, ``epipolar`` along the line of the counterparts of every depth on the point's line of
  sight, both with a mutual check, ``epipolar_all`` without it; or ``network``: the mirror grid
  point whose matches in the network images within 90 degrees of both views lie nearest to the
  target point's (median distance; the network as the hub that ties the two views), mutual. Front
  and back views (the plane seen edge-on) are left as they are.

Usage::

    .venv/bin/python benchmarks/diag_depth.py DIR --out OUT [--max-instances N] [--png FIG] \\
        [--min-det 0.2] [--fusion 1]

Prints one JSON object; ``--png`` draws the true, lifted and reconstructed depth of
``--png-objects`` test objects and the reconstruction's error (blue = nearer than the truth).
"""

from __future__ import annotations

import json
import sys
import warnings
from dataclasses import replace

import numpy as np

import _diag

SHAPE_KEYS = ("chamfer", "rotation_deg", "depth_scale", "depth_correlation", "tilt_x_deg")


def _mean_scores(scores) -> dict:
    return {k: float(np.mean([getattr(s, k) for s in scores])) for k in SHAPE_KEYS}


def rescale(rec, k: float):
    """The reconstruction with each view's depth scaled by k about its centroid (see the docstring)."""
    from vvn.geometry.rotations import mirror_rotation

    R0 = rec.camera.R
    X = rec.object_points.copy()
    for v, R in ((0, R0), (1, mirror_rotation(R0))):
        m = rec.view == v
        if m.any():
            d = R[2]
            X[m] += ((k - 1.0) * ((X[m] - X[m].mean(0)) @ d))[:, None] * d[None]
    return replace(rec, object_points=X, points=rec.camera.to_camera_frame(X))


def _fit_depths(rec, truth, lift, R):
    """Target points' centred true, lifted and reconstructed depths (K,), in true-camera pixels."""
    from vvn.evaluate.reconstruction import true_points

    t = rec.target
    q = true_points(rec.positions, rec.mirror, truth)[t]
    p = rec.points[t]
    ok = np.isfinite(q).all(1) & np.isfinite(p).all(1)
    p, q, L = p[ok], q[ok], lift[rec.index[t][ok]]

    def xy_scale(a):  # the least-squares scale of a's xy onto the truth's
        a0, q0 = a - a.mean(0), q[:, :2] - q[:, :2].mean(0)
        return float((a0 * q0).sum() / (a0 * a0).sum())

    zq = q[:, 2] - q[:, 2].mean()
    zr = xy_scale(p[:, :2]) * (p[:, 2] - p[:, 2].mean())
    lz = L @ R[2]
    zl = xy_scale(L @ R[:2].T) * (lz - lz.mean())
    return zq, zl, zr


def lift_rows(kept) -> dict:
    rows = {}
    for inst, rec, lift, R in kept:
        zq, zl, zr = _fit_depths(rec, inst.truth, lift, R)
        sd = float(zq.std())
        rows[inst.id] = {
            "slope_lift": float(zl @ zq / (zq @ zq)), "slope_rec": float(zr @ zq / (zq @ zq)),
            "corr_lift": float(np.corrcoef(zl, zq)[0, 1]), "corr_rec": float(np.corrcoef(zr, zq)[0, 1]),
            "corr_rec_lift": float(np.corrcoef(zr, zl)[0, 1]),
            "error_lift": float(np.abs(zl - zq).mean() / sd), "error_rec": float(np.abs(zr - zq).mean() / sd),
            "corr_added_missed": float(np.corrcoef(zr - zl, zq - zl)[0, 1]),
        }
    keys = next(iter(rows.values())).keys() if rows else ()
    return {"mean": {k: float(np.mean([r[k] for r in rows.values()])) for k in keys}, "per_instance": rows}


# ------------------------------------------------------------------ symmetric counterparts


def true_counterparts(truth, u: np.ndarray, tol: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (K, 2) where the mirror image M X of each grid point's true surface point X is seen in
    the same image, and (K,) whether it is visible there (the visible surface within ``tol`` of the
    bounding-box diagonal). Truth: for the oracle variants only."""
    from vvn.evaluate.reconstruction import _surface_at
    from vvn.geometry.rotations import MIRROR

    vp = np.asarray(truth.visible_points, np.float64)
    X = _surface_at(vp, u)
    MX = X @ MIRROR
    up = truth.camera.project(np.nan_to_num(MX))
    S = np.asarray(truth.surface_samples, np.float64)
    diag = float(np.linalg.norm(S.max(0) - S.min(0)))
    Y = _surface_at(vp, up)
    gap = np.linalg.norm(np.nan_to_num(Y - MX, nan=np.inf), axis=1)
    return up, np.isfinite(X).all(1) & (gap < tol * diag)


def symmetric_depth(camera, u: np.ndarray, up: np.ndarray, c: float = 0.0) -> np.ndarray:
    """Depth (K,) of points seen at u whose mirror images (about the plane x = c of the camera's
    object frame) are seen at up: ``(u + u') / 2`` is the projection of (c, y, z), ``(u - u') / 2``
    that of (x - c, 0, 0)."""
    R, s, t = camera.R, camera.s, camera.t
    yz = np.linalg.solve(R[:2, 1:3], ((((u + up) / 2 - t) / s) - c * R[:2, 0]).T).T
    e = R[:2, 0]
    x = (((u - up) / (2 * s)) @ e) / (e @ e) + c
    return s * camera.depth(np.c_[x, yz])


class Views:
    """A reconstruction's target and mirror grids in the target's original pixels, with descriptors."""

    def __init__(self, alignment, descriptors, width: int, stride: float):
        a0, a1 = alignment.original, alignment.mirror
        self.stride = float(stride) / a0.feature_scale  # grid step, original px
        self.scale = float(a0.feature_scale)
        self.u = a0.positions / a0.feature_scale + a0.feature_offset  # (T0, 2) target grid
        f = a1.positions / a1.feature_scale + a1.feature_offset  # mirror grid in the mirrored image
        self.src = np.c_[width - 1 - f[:, 0], f[:, 1]]  # ... and where it came from in the target
        self.m0, self.m1 = np.asarray(a0.location, np.float64), np.asarray(a1.location, np.float64)  # (N, T, 2)
        self.near = None  # (N,) network images within 90 degrees of both views (set by the caller)
        self.d0 = np.asarray(descriptors[0], np.float64)
        self.d1 = np.asarray(descriptors[1], np.float64)
        self.width = width


def plane_offset(rec, views: Views) -> float:
    """x = c of the symmetry plane in the reconstruction's object frame: the median of (X_x + Y_x) / 2
    over mirror points Y and the target points X at their sources."""
    from scipy.spatial import cKDTree

    t, m = np.flatnonzero(rec.view == 0), np.flatnonzero(rec.view == 1)
    dist, k = cKDTree(rec.positions[t]).query(views.src[rec.index[m]])
    ok = (dist < 0.5 * views.stride) & np.isfinite(rec.object_points[m]).all(1) & \
        np.isfinite(rec.object_points[t[k]]).all(1)
    if not ok.any():
        return float("nan")
    return float(np.median(0.5 * (rec.object_points[t[k[ok]], 0] + rec.object_points[m[ok], 0])))


def matched_counterparts(rec, views: Views, c: float, alpha: float, mode: str, spatial: float = 0.5,
                         window: float = 2.5, depth_range: float = 0.5, mutual: bool = True):
    """Counterparts found in the image: for target point i the mirror grid point k (its source pixel
    in the target image) of least ``||d_i - d_k|| + spatial * alpha * offset`` (offset in resized px),
    searched within ``window`` grid steps of the reconstruction's own prediction (``mode="window"``:
    M X_i projected) or along the symmetric epipolar line through it (``"epipolar"``: the
    counterpart of every depth on i's line of sight; offset = distance along the line, within
    ``depth_range`` of the grid's diagonal), or (``"network"``) the mirror grid point whose network
    matches lie nearest to i's (median over ``views.near``). With ``mutual`` the target point at the
    counterpart must find i back (within 1.5 steps). Returns (rows into t, (K, 2) counterpart pixels,
    t: the indices of rec's finite target points)."""
    from scipy.spatial import cKDTree

    from vvn.geometry.rotations import MIRROR

    t = np.flatnonzero(rec.view == 0)
    t = t[np.isfinite(rec.object_points[t]).all(1)]
    X, cam = rec.object_points[t], rec.camera
    u, z = views.u[rec.index[t]], rec.points[t, 2]
    MX = X.copy()
    MX[:, 0] = 2 * c - X[:, 0]
    pred = cam.project(MX)
    diag = float(np.linalg.norm(np.ptp(u, 0)))
    tree_u = cKDTree(u)
    step = views.stride
    best = np.full(len(t), -1)
    if mode == "window":
        dn, kn = tree_u.query(pred)
        visible = (dn < 1.5 * step) & (cam.s * cam.depth(MX) <= z[kn] + 0.05 * diag)
        tree_s = cKDTree(views.src)
        for i in np.flatnonzero(visible):
            cand = np.asarray(tree_s.query_ball_point(pred[i], window * step), np.int64)
            if len(cand):
                cost = np.linalg.norm(views.d1[cand] - views.d0[rec.index[t[i]]], axis=1) + \
                    spatial * alpha * views.scale * np.linalg.norm(views.src[cand] - pred[i], axis=1)
                best[i] = cand[np.argmin(cost)]
    elif mode in ("epipolar", "epipolar_network"):
        v = cam.s * (cam.R[:2] @ (MIRROR @ cam.R[2]))  # the counterpart's image motion per unit depth
        if np.linalg.norm(v) < 1e-9:
            return np.zeros(0, np.int64), np.zeros((0, 2)), t
        v = v / np.linalg.norm(v)
        n = np.array([-v[1], v[0]])
        m0, m1 = views.m0[views.near][:, rec.index[t]], views.m1[views.near]
        for i in range(len(t)):
            off = views.src - pred[i]
            along = off @ v
            cand = np.flatnonzero((np.abs(off @ n) <= 0.75 * step) & (np.abs(along) <= depth_range * diag))
            if not len(cand):
                continue
            if mode == "epipolar":
                cost = np.linalg.norm(views.d1[cand] - views.d0[rec.index[t[i]]], axis=1) + \
                    spatial * alpha * views.scale * np.abs(along[cand])
            else:  # the candidates' network matches against the point's
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    cost = np.nanmedian(np.linalg.norm(m1[:, cand] - m0[:, i:i + 1], axis=2), axis=0)
                if not np.isfinite(cost).any():
                    continue
                cost = np.where(np.isfinite(cost), cost, np.inf)
            best[i] = cand[np.argmin(cost)]
    elif mode == "network":
        m0, m1 = views.m0[views.near][:, rec.index[t]], views.m1[views.near]
        for i in range(len(t)):
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # pairs never matched in the same image
                med = np.nanmedian(np.linalg.norm(m1 - m0[:, i:i + 1], axis=2), axis=0)
            if np.isfinite(med).any():
                best[i] = int(np.nanargmin(med))
    else:
        raise ValueError(mode)
    keep = best >= 0
    if mutual:
        for i in np.flatnonzero(keep):
            dj, j = tree_u.query(views.src[best[i]])
            keep[i] = dj < step and best[j] >= 0 and np.linalg.norm(views.src[best[j]] - u[i]) <= 1.5 * step
    sel = np.flatnonzero(keep)
    return sel, views.src[best[sel]], t


def symmetric_snap(rec, rows, t, up, camera, c: float, max_change: float | None, width: int, min_det: float = 0.2,
                   fusion: float = 1.0):
    """The reconstruction with the depth of its target points ``t[rows]`` (seen at their grid pixels)
    replaced by their symmetric triangulation with counterparts ``up`` (up to one depth offset, the
    median change), and each mirror point whose source is one of them moved by the mirrored change;
    ``fusion`` < 1 moves them only that share of the way. Views whose (y, z) system has |det| below
    ``min_det`` (near front and back views) are left alone. Returns (rec, number of points changed)."""
    from scipy.spatial import cKDTree

    from vvn.geometry.rotations import MIRROR

    if len(rows) < 5 or abs(np.linalg.det(camera.R[:2, 1:3])) < min_det:
        return rec, 0
    u = rec.positions[t[rows]]
    dz = symmetric_depth(camera, u, up, c) - rec.points[t[rows], 2]
    dz -= np.median(dz)
    if max_change is not None:
        ok = np.abs(dz) < max_change * float(np.linalg.norm(np.ptp(rec.positions[t], 0)))
        rows, u, dz = rows[ok], u[ok], dz[ok]
    dz = fusion * dz
    R, s = rec.camera.R, rec.camera.s
    X = rec.object_points.copy()
    X[t[rows]] += (dz / s)[:, None] * R[2][None]
    m = np.flatnonzero(rec.mirror)
    if len(m) and len(rows):
        src = rec.positions[m].copy()
        src[:, 0] = width - 1 - src[:, 0]
        dist, k = cKDTree(u).query(src)
        near = dist < 1.0
        X[m[near]] += (dz[k[near]] / s)[:, None] * (MIRROR @ R[2])[None]
    return replace(rec, object_points=X, points=rec.camera.to_camera_frame(X)), int(len(rows))


SYMMETRY_VARIANTS = ("oracle", "oracle_true_camera", "oracle_grid", "window", "epipolar", "epipolar_all", "network",
                     "epipolar_network")


def symmetry_variant(name: str, inst, rec, views: Views, alpha: float, min_det: float = 0.2, fusion: float = 1.0):
    """One variant of the symmetric counterparts' depth (module docstring): (rec, points changed, and
    for the matchers the distance in grid steps of each pair whose point's counterpart the truth
    sees, from that true counterpart)."""
    from scipy.spatial import cKDTree

    t = np.flatnonzero((rec.view == 0) & np.isfinite(rec.object_points).all(1))
    if name.startswith("oracle"):
        up, ok = true_counterparts(inst.truth, rec.positions[t])
        rows = np.flatnonzero(ok)
        up = up[rows]
        if name == "oracle_grid":  # the nearest mirror grid point: the matcher's resolution
            dist, k = cKDTree(views.src).query(up)
            rows, up = rows[dist < 0.75 * views.stride], views.src[k[dist < 0.75 * views.stride]]
        if name == "oracle_true_camera":
            return (*symmetric_snap(rec, rows, t, up, inst.truth.camera, 0.0, None, views.width, min_det, fusion), None)
        c = plane_offset(rec, views)
        if not np.isfinite(c):
            return rec, 0, None
        return (*symmetric_snap(rec, rows, t, up, rec.camera, c, None, views.width, min_det, fusion), None)
    c = plane_offset(rec, views)
    if not np.isfinite(c):
        return rec, 0, None
    mode = "epipolar" if name == "epipolar_all" else name
    rows, up, t = matched_counterparts(rec, views, c, alpha, mode, mutual=name != "epipolar_all")
    true_up, visible = true_counterparts(inst.truth, rec.positions[t[rows]])  # scores the matcher only
    miss = np.linalg.norm(up - true_up, axis=1)[visible] / views.stride
    rec2, n = symmetric_snap(rec, rows, t, up, rec.camera, c, 0.15, views.width, min_det, fusion)
    return rec2, n, miss


def figure(kept, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(kept)
    fig, ax = plt.subplots(n, 4, figsize=(10, 2.2 * n), squeeze=False)
    for k, (inst, rec, lift, R) in enumerate(kept):
        from vvn.evaluate.reconstruction import true_points

        t = rec.target
        q = true_points(rec.positions, rec.mirror, inst.truth)[t]
        ok = np.isfinite(q).all(1) & np.isfinite(rec.points[t]).all(1)
        xy = rec.positions[t][ok]
        zq, zl, zr = _fit_depths(rec, inst.truth, lift, R)
        lim = float(np.abs(zq).max())
        for c, (z, name) in enumerate(((zq, "truth"), (zl, "hull lift"), (zr, "reconstruction"),
                                       (zr - zq, "reconstruction - truth"))):
            a = ax[k, c]
            a.scatter(xy[:, 0], xy[:, 1], c=z, cmap="coolwarm", vmin=-lim, vmax=lim, s=9)
            a.invert_yaxis()
            a.set_aspect("equal")
            a.set_xticks([])
            a.set_yticks([])
            a.set_title(f"{inst.id}: {name}" if c == 0 else name, fontsize=8)
    fig.suptitle("depth of the target's grid points (red = farther; each row on the truth's colour scale)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main() -> None:
    import vvn.evaluate.reconstruction as er
    from vvn.network.align import Aligner
    from vvn.network.depth_prior import lift_test_view

    ap = _diag.parser(__doc__)
    ap.add_argument("--scales", default="1,1.15,1.3,1.5,2")
    ap.add_argument("--min-det", type=float, default=0.2, help="symmetry: views with a worse-conditioned pair system are left alone")
    ap.add_argument("--fusion", type=float, default=1.0, help="symmetry: share of the way to the triangulated depth")
    ap.add_argument("--png", default=None)
    ap.add_argument("--png-objects", type=int, default=4, help="objects drawn, spread over the test set")
    a = ap.parse_args()
    prep, al = _diag.prepared(a)
    if al.depth_prior is None:
        raise SystemExit("the network has no depth prior: the lift diagnostic needs one")
    seen = {}
    align0, recon0 = Aligner.align_features, er.reconstruct_from_alignment

    def align_features(self, positions, descriptors, box, rotation, **kw):
        res = align0(self, positions, descriptors, box, rotation, **kw)
        if not kw.get("mirrored"):
            seen["view"] = (np.asarray(positions, np.float64), box, np.asarray(rotation, np.float64),
                            int(res.docking.objects[0]))
        return res

    def reconstruct(net, alignment, image, settings, descriptors=None, **kw):
        seen["match"] = (alignment, descriptors, int(np.asarray(image).shape[1]))
        return recon0(net, alignment, image, settings, descriptors=descriptors, **kw)

    kept, views = [], []
    stride = float(al.network.settings["stride"])

    def keep(inst, rec):
        from vvn.geometry.rotations import rotation_angle_deg

        positions, box, R, nearest = seen["view"]
        kept.append((inst, rec, lift_test_view(al.depth_prior, R, positions, nearest, box=box), R))
        v = Views(*seen["match"], stride)
        Rn, al0 = np.asarray(al.network.rotations), seen["match"][0]
        v.near = (rotation_angle_deg(Rn @ al0.original.rotation.T) < 90) & \
            (rotation_angle_deg(Rn @ al0.mirror.rotation.T) < 90)
        views.append(v)

    Aligner.align_features, er.reconstruct_from_alignment = align_features, reconstruct
    try:
        er.evaluate_reconstruction(prep.collection, al, split=prep.split, methods=("full",),
                                   settings=_diag.settings(a), max_instances=a.max_instances, progress=False,
                                   on_reconstruction=keep)
    finally:
        Aligner.align_features, er.reconstruct_from_alignment = align0, recon0
    score = er.score_reconstruction
    out = {"collection": a.collection, "instances": len(kept), "rescale": {}, "symmetry": {}}
    for k in (float(x) for x in a.scales.split(",")):
        out["rescale"][str(k)] = _mean_scores([score(rescale(r, k), i.truth) for i, r, _, _ in kept])
        print(f"rescale {k:5.2f} " + " ".join(f"{n} {v:.4f}" for n, v in out["rescale"][str(k)].items()),
              file=sys.stderr, flush=True)
    out["lift"] = lift_rows(kept)
    print("lift " + " ".join(f"{n} {v:.2f}" for n, v in out["lift"]["mean"].items()), file=sys.stderr, flush=True)
    alpha = float(al.network.alpha)
    base = [score(r, i.truth) for i, r, _, _ in kept]
    out["symmetry"]["default"] = _mean_scores(base)
    for name in SYMMETRY_VARIANTS:
        res = [symmetry_variant(name, i, r, v, alpha, a.min_det, a.fusion) for (i, r, _, _), v in zip(kept, views)]
        after = [score(r2, i.truth) if n else b for (r2, n, _), (i, _, _, _), b in zip(res, kept, base)]
        out["symmetry"][name] = {**_mean_scores(after), "points_changed": [n for _, n, _ in res]}
        miss = [m for _, _, m in res if m is not None]
        if miss:
            miss = np.concatenate(miss)
            out["symmetry"][name]["pairs_scored"] = int(len(miss))
            out["symmetry"][name]["median_miss_steps"] = float(np.median(miss)) if len(miss) else None
            out["symmetry"][name]["share_within_1_step"] = float(np.mean(miss <= 1.0)) if len(miss) else None
        changed = [k for k, (_, n, _) in enumerate(res) if n]
        sub = (f"{_mean_scores([base[k] for k in changed])['chamfer']:.4f} -> "
               f"{_mean_scores([after[k] for k in changed])['chamfer']:.4f}") if changed else "-"
        hit = (f"; pairs {out['symmetry'][name]['pairs_scored']}, median miss "
               f"{out['symmetry'][name]['median_miss_steps']:.1f} steps") if "pairs_scored" in out["symmetry"][name] \
            and out["symmetry"][name]["pairs_scored"] else ""
        print(f"symmetry {name:18s} " + " ".join(f"{n} {v:.4f}" for n, v in _mean_scores(after).items())
              + f"  ({len(changed)} objects changed: chamfer {sub}{hit})", file=sys.stderr, flush=True)
    if a.png:
        pick = np.unique(np.linspace(0, len(kept) - 1, min(a.png_objects, len(kept))).round().astype(int))
        figure([kept[k] for k in pick], a.png)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
