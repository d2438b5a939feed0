"""Test-time docking levers of docs/fidelity.md section 2e, each swapped into the default pipeline.

DIAGNOSTIC, for TUNING collections only: the network is prepared as ``vvn eval recon`` does (an
existing ``--out`` is reused), then every test object is reconstructed with the default settings
and with each ``--lever``, and scored (chamfer, rotation_deg, depth_scale, the pitch tilt_x_deg).
Nothing here is a method of the package; each lever replaces one piece of docking or of the
matches for the duration of its run:

* ``dock_vote=V``: dock through a vote hull carved at V from the training objects' masks (the
  edges keep the network's);
* ``blend=W``: every match moved to ``(1 - W) match + W prediction``, the prediction being the test
  grid's lift (:func:`vvn.network.depth_prior.lift_test_view`) projected into that network object;
* ``transfer``: the test grid's depth taken from the docking objects' own lifts at the matched points;
* ``aspect_fit``: the test object's axis proportions, 25 ratio hypotheses, chosen by how well the
  hull's silhouette overlaps the test grid's cells;
* ``model_hull``: dock through the visual hull of one training model, carved from its own views
  (multi-view collections), the one whose silhouette overlaps the test grid best;
* ``learned`` / ``learned_desc``: the test lift's depth from a regressor trained on the TRAINING
  objects' true depth (gradient-boosted trees on the box-normalised grid position and the estimated
  rotation; ``_desc`` adds 16 PCA components of the descriptor). Truth of training models only;
* ``box_norm=W``: the depth prior's projection into a docking object moved ``W`` of the way to its
  box-to-box map onto that object's mask box;
* ``shape_dock=P``: the docking objects are the n (5) of the P nearest in pose whose grids, mapped
  box to box onto the test grid, lie nearest to it (a silhouette match) instead of the n nearest;
* ``detilt`` / ``detilt_pitch``: after the reconstruction, the target points' linear depth gradient
  (along x and y, or y only) replaced by that of the test grid's hull lift;
* ``soft=TAU`` / ``soft=TAU/K`` (session 7): soft assignment. Each match becomes the mean of the
  end points of every docking path of its test point into that network object, weighted by
  ``exp(-(c - c_min) / TAU)`` of the paths' geodesic costs c (``index`` and ``cost`` stay the exact
  minimum's). With ``/K`` each test point gets the K cheapest candidates in every docking object
  (instead of the docking rule's one), each a path;
* ``dock_refine=LAM`` / ``dock_refine=LAM/A0`` (session 7): the docking prior refined by the data.
  Each docking object is matched once (with ``A0`` times the docking weight, default 1), a smooth
  thin-plate spline (smoothing ``LAM`` x the number of points) is fitted to the offsets of the
  cheaper half of those matches from the prior's prediction, and the object is matched again with
  the prediction moved by that field (at the docking weight);
* ``kp_dock=W`` / ``kp_dock=W/B`` (session 7): docking through the test image's keypoints as the
  network itself predicts them. A first alignment (the default) transfers every keypoint of the 15
  network objects nearest in pose to the test grid point whose match lies nearest to it (within 1.5
  grid steps); a keypoint seen so by at least 5 of them is put at the median. The test is then
  docked again with the paper's edge cost: a thin-plate spline from those keypoints to each docking
  object's (the prior's prediction where fewer than 3 are shared), blended ``B`` of the way from
  the prior's prediction (default 1), at ``W`` times the network's alpha;
* ``kp_lift`` (session 7): the test lift placed by those predicted keypoints instead of the mask
  box: its scale, translation and axis proportions fitted to them (as a network object's lift is
  to its annotated keypoints; ``kp_lift=box``: the scale and translation only), then the test is
  docked again;
* ``true_lift`` / ``true_lift=W`` (session 7): an ORACLE, the test lift's depth replaced by ``W``
  (default 1) of the way to the test view's TRUE depth (its visible surface at each grid point, in
  the lift's units, about the lift's median depth); x and y stay the lift's. Truth as an input:
  it measures what a better test lift could give, never a method.

Usage::

    .venv/bin/python benchmarks/diag_docking.py DIR --out OUT [--max-instances N] \\
        --levers dock_vote=0.7,blend=0.5,transfer,aspect_fit,model_hull,learned,box_norm=0.5

Prints one JSON object {lever: metrics}; "default" is the unmodified pipeline.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import sys
import warnings
from dataclasses import replace

import numpy as np

import _diag

CELL = 8.0  # the grid stride (px of the resized frame): silhouette overlaps are counted in its cells


def _cells(points: np.ndarray) -> set:
    return {tuple(c) for c in np.floor(np.asarray(points) / CELL).astype(int)}


def _overlap(cells: set, points: np.ndarray) -> float:
    """Intersection over union of the grid cells ``cells`` and those the image points fall in."""
    other = _cells(points)
    return len(cells & other) / max(len(cells | other), 1)


def _inside(hull) -> np.ndarray:
    """(V, 3) centres of the hull's inside voxels."""
    return hull.origin + hull.step * np.argwhere(hull.votes >= hull.threshold)


def _box_camera(prior, R, nearest, box, hull=None, aspect=None, calibrate=True):
    from vvn.network.depth_prior import docking_camera

    return docking_camera(prior, R, nearest, box, aspect=aspect, hull=hull, calibrate=calibrate)


def _lift_with(prior, R, x, nearest, s, t, hull, aspect):
    from vvn.network.depth_prior import lift_points

    kp = s * (prior.shape * aspect) @ R[:2].T + t
    kp[~np.isfinite(prior.views.keypoints[nearest]).all(1)] = np.nan
    return lift_points(R, s, t, kp, prior.shape * aspect, x, where="test object", hull=hull, aspect=aspect) / aspect


class Levers:
    """The levers over one prepared network (training objects with masks, the aligner's prior)."""

    def __init__(self, prep, aligner):
        from vvn.network.build import collection_objects

        self.prep, self.al = prep, aligner
        col = prep.collection
        train = replace(col.subset([i for i in col.instances if i.id in set(prep.split.train)]), path=col.path)
        st = aligner.network.settings
        self.objs, _ = collection_objects(train, backend=st["backend"], stride=int(st["stride"]), progress=False)
        if [o.object_id for o in self.objs] != list(aligner.network.object_ids):
            raise SystemExit("the network's objects are not the training split's")
        self.by_id = {i.id: i for i in col.instances}
        self.descriptors = None  # the current test view's (set while aligning)
        self.view_meta = (None, False, 1.0, np.zeros(2))  # the view being aligned: id, mirrored, feature frame
        self.inner, self.test_keypoints = False, None  # kp_dock: the second alignment and its keypoints
        self.kp_errors = []  # kp_dock, kp_lift: predicted-to-true keypoint distances of the test images (scored only)

    # ---------------------------------------------------------------- the swaps
    @contextlib.contextmanager
    def patched(self, lever: str):
        import vvn.network.depth_prior as dp
        from vvn.network.align import Aligner

        dk = sys.modules["vvn.network.dock"]  # the module (vvn.network re-exports a function of that name)
        va = sys.modules["vvn.network.align"]
        dock0 = va.dock
        name, _, arg = lever.partition("=")
        lift0, project0, align0 = dp.lift_test_view, dp.DepthPrior.project, Aligner.align_features
        objects0 = dk.docking_objects
        me = self

        def align_features(al, positions, descriptors, box, rotation, **kw):
            me.descriptors = np.asarray(descriptors, np.float64)
            me.view_meta = (kw.get("test_id"), bool(kw.get("mirrored")), float(kw.get("feature_scale", 1.0)),
                            np.asarray(kw.get("feature_offset", np.zeros(2)), np.float64))
            me.docking_view = (np.asarray(positions, np.float64), np.asarray(box, np.float64))
            a = align0(al, positions, descriptors, box, rotation, **kw)
            if not kw.get("mirrored"):
                me.view = (np.asarray(positions, np.float64), box, np.asarray(rotation, np.float64),
                           int(a.docking.objects[0]))
            if name in ("kp_dock", "kp_lift") and not me.inner:
                me.inner = True
                try:
                    me.test_keypoints = me._predict_keypoints(a, rotation)
                    a = align0(al, positions, descriptors, box, rotation, **kw)
                finally:
                    me.inner, me.test_keypoints = False, None
            if name == "blend":
                a = me._blend(a, positions, box, rotation, float(arg))
            if name == "soft":
                tau, _, k = arg.partition("/")
                a = me._soft(a, positions, descriptors, box, rotation, float(tau), int(k or 1))
            return a

        Aligner.align_features = align_features
        import vvn.evaluate.reconstruction as er

        score0 = er.score_reconstruction
        if name in ("detilt", "detilt_pitch"):
            er.score_reconstruction = lambda rec, truth: score0(self._detilt(rec, name == "detilt_pitch"), truth)
        if name in ("dock_vote", "transfer", "aspect_fit", "model_hull", "learned", "learned_desc"):
            lift = self._lift_factory(name, arg, lift0)
            dp.lift_test_view = lift
        elif name == "box_norm":
            w = float(arg)

            def project(prior, j, P, aspect=None):
                from vvn.geometry.warps import box_affine

                g = project0(prior, j, P, aspect)
                h = box_affine(np.r_[g.min(0), g.max(0)], prior.views.boxes[j])(g)
                return (1 - w) * g + w * h

            dp.DepthPrior.project = project
        elif name == "shape_dock":
            dk.docking_objects = self._shape_docking(int(arg), objects0)
        elif name == "kp_dock":
            w, _, b = arg.partition("/")
            va.dock = _keypoint_dock(self, dock0, float(w), float(b or 1.0))
        elif name == "true_lift":
            dp.lift_test_view = self._true_lift(lift0, float(arg or 1.0))
        elif name == "kp_lift":
            dp.lift_test_view = self._keypoint_lift(lift0, arg != "box")
        elif name == "dock_refine":
            lam, _, a0 = arg.partition("/")
            va.dock = _refined_dock(float(lam), float(a0 or 1.0))
        elif name not in ("default", "blend", "detilt", "detilt_pitch", "soft"):
            raise SystemExit(f"unknown lever {lever!r}")
        try:
            yield
        finally:
            dp.lift_test_view, dp.DepthPrior.project, Aligner.align_features = lift0, project0, align0
            er.score_reconstruction = score0
            dk.docking_objects = objects0
            va.dock = dock0

    def _predict_keypoints(self, a, rotation, near: int = 15, votes: int = 5, reach: float = 1.5 * CELL):
        """(Z, 2) test keypoints (resized frame, NaN where unknown) transferred from the alignment ``a``."""
        from vvn.network.dock import docking_objects

        net = self.al.network
        K = np.asarray(net.keypoints, np.float64)
        est = np.full((near, K.shape[1], 2), np.nan)
        for n, j in enumerate(docking_objects(net, rotation, near).tolist()):
            loc = a.location[j]
            ok = np.isfinite(loc).all(1)
            if not ok.any():
                continue
            for z in np.flatnonzero(np.isfinite(K[j]).all(1)).tolist():
                dist = np.linalg.norm(loc[ok] - K[j, z], axis=1)
                if dist.min() <= reach:
                    est[n, z] = a.positions[np.flatnonzero(ok)[int(np.argmin(dist))]]
        seen = np.isfinite(est).all(2).sum(0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            kp = np.nanmedian(est, axis=0)
        kp[seen < votes] = np.nan
        inst = self.by_id.get(a.test_id.removesuffix("~m")) if not a.mirrored else None
        if inst is not None and inst.keypoints is not None:  # scored only: never fed back
            true = (np.asarray(inst.keypoints, np.float64) - a.feature_offset) * a.feature_scale
            d = np.linalg.norm(kp - true, axis=1)
            self.kp_errors.extend(d[np.isfinite(d)].tolist())
        return kp

    def _true_lift(self, lift0, w: float):
        """``true_lift``: ``lift_test_view`` with its depth moved ``w`` of the way to the view's true depth."""
        from vvn.evaluate.reconstruction import _surface_at

        me, col = self, self.prep.collection

        def lift(prior, rotation, positions, nearest, box=None):
            P = lift0(prior, rotation, positions, nearest, box)
            test_id, mirrored, fs, fo = me.view_meta
            inst = me.by_id.get(str(test_id).removesuffix("~m"))
            if inst is None or inst.truth is None:
                return P
            if mirrored:
                inst = col.mirrored(inst)
            R, x = np.asarray(rotation, np.float64), np.asarray(positions, np.float64)
            X = _surface_at(np.asarray(inst.truth.visible_points, np.float64), x / fs + fo)
            ok = np.isfinite(X).all(1)
            s, _ = _box_camera(prior, R, nearest, box)
            cam = P @ R.T  # object units of the lift
            z = inst.truth.camera.s * inst.truth.camera.depth(X[ok]) * fs / s  # true depth, the lift's units
            zt = z - np.median(z) + np.median(cam[ok, 2])
            cam[ok, 2] = (1 - w) * cam[ok, 2] + w * zt
            return cam @ R
        return lift

    def _keypoint_lift(self, lift0, proportions: bool = True):
        """``kp_lift``: ``lift_test_view`` with the camera and proportions fitted to ``self.test_keypoints``."""
        from vvn.network.depth_prior import fit_aspect, lift_points

        me = self

        def lift(prior, rotation, positions, nearest, box=None):
            kp = me.test_keypoints
            ok = None if kp is None else np.isfinite(kp).all(1) & np.isfinite(prior.shape).all(1)
            if ok is None or ok.sum() < 3:
                return lift0(prior, rotation, positions, nearest, box)
            R, a = np.asarray(rotation, np.float64), np.ones(3)
            for _ in range(3):  # scale and translation of the shape in proportions a, then a
                q = (prior.shape[ok] * a) @ R[:2].T
                qc, kc = q - q.mean(0), kp[ok] - kp[ok].mean(0)
                s = float((qc * kc).sum() / max((qc * qc).sum(), 1e-12))
                t = kp[ok].mean(0) - s * q.mean(0)
                if proportions:
                    a = fit_aspect(R, s, t, kp, prior.shape, prior.settings)
            P = lift_points(R, s, t, kp, prior.shape * a, np.asarray(positions, np.float64), where="test object",
                            hull=prior.hull, aspect=a, behind=prior.settings.surface == "hull_keypoints")
            return P / a  # in the mean shape's proportions, as lift_test_view's
        return lift

    def _soft(self, a, positions, descriptors, box, rotation, tau: float, k: int):
        """``soft``: the alignment ``a`` with every match the cost-weighted mean of its paths' end points."""
        from vvn.network.edges import MIN_COST

        al, net = self.al, self.al.network
        d = a.docking
        src, dst, cost = d.src, d.dst, d.cost
        if k > 1:  # the k cheapest candidates of every test point in every docking object
            x = np.asarray(positions, np.float64)
            D = np.asarray(descriptors, np.float64)
            alpha = net.alpha * al.dock_settings.weight
            P = None
            if al.dock_settings.prior == "depth":
                from vvn.network.depth_prior import lift_test_view

                P = lift_test_view(al.depth_prior, rotation, x, int(d.objects[0]), box=box)
            S, V, C = [src], [dst], [cost]
            for j in d.objects.tolist():
                lo, hi = int(net.offsets[j]), int(net.offsets[j + 1])
                xv = np.asarray(net.positions[lo:hi], np.float64)
                dv = np.asarray(net.descriptors[lo:hi], np.float64)
                if P is None:
                    from vvn.geometry.warps import box_affine

                    hx = box_affine(box, net.boxes[j])(x)
                else:
                    hx = al.depth_prior.project(j, P)
                E = np.sqrt(np.maximum((D * D).sum(1)[:, None] + (dv * dv).sum(1)[None] - 2 * D @ dv.T, 0)) \
                    + alpha * np.linalg.norm(hx[:, None] - xv[None], axis=2)
                top = np.argsort(E, axis=1, kind="stable")[:, :k]
                t = np.repeat(np.arange(len(x)), top.shape[1])
                S.append(t)
                V.append(lo + top.ravel())
                C.append(np.maximum(E[t, top.ravel()], MIN_COST))
            src, dst, cost = np.concatenate(S), np.concatenate(V), np.concatenate(C)
            _, first = np.unique(src * (net.num_nodes + 1) + dst, return_index=True)
            src, dst, cost = src[first], dst[first], cost[first]
        tab = al.table
        offsets = np.asarray(tab.offsets)
        N, T = a.index.shape
        obj = np.searchsorted(offsets, dst, side="right") - 1
        Dm, Pm = np.empty((len(dst), N)), np.empty((len(dst), N), np.int64)
        for i in np.unique(obj).tolist():
            Dr, Pr = tab.rows(i)
            sel = obj == i
            Dm[sel], Pm[sel] = np.asarray(Dr)[dst[sel] - offsets[i]], np.asarray(Pr)[dst[sel] - offsets[i]]
        total = cost[:, None] + Dm  # (E, N) geodesic cost of each path
        best = np.full((T, N), np.inf)
        np.minimum.at(best, src, total)
        with np.errstate(invalid="ignore"):
            w = np.where(np.isfinite(total), np.exp(-(total - best[src]) / tau), 0.0)
        xy = np.asarray(net.positions, np.float64)[offsets[None, :N] + np.maximum(Pm, 0)]  # (E, N, 2)
        W, XY = np.zeros((T, N)), np.zeros((T, N, 2))
        np.add.at(W, src, w)
        np.add.at(XY, src, w[..., None] * xy)
        loc = (XY / np.maximum(W, 1e-300)[..., None]).transpose(1, 0, 2)
        loc[~np.isfinite(a.location).all(2)] = np.nan
        return replace(a, location=loc)

    def _shape_docking(self, pool: int, objects0):
        """``docking_objects`` choosing the n of the ``pool`` nearest in pose whose grid, mapped box to
        box onto the test's, lies nearest to the test grid (symmetric mean nearest-point distance)."""
        from scipy.spatial import cKDTree

        from vvn.geometry.warps import box_affine

        me = self

        def docking_objects(net, rotation, n=10):
            cand = objects0(net, rotation, pool)
            if len(cand) <= n:
                return cand[:n]
            x, box = me.docking_view
            score = []
            for j in cand:
                xv = np.asarray(net.positions[int(net.offsets[j]):int(net.offsets[j + 1])], np.float64)
                hx = box_affine(box, net.boxes[j])(x)
                score.append(cKDTree(xv).query(hx)[0].mean() + cKDTree(hx).query(xv)[0].mean())
            return cand[np.sort(np.argsort(np.asarray(score), kind="stable")[:n])]  # in pose order
        return docking_objects

    def _detilt(self, rec, pitch_only):
        from vvn.network.depth_prior import lift_test_view

        positions, box, R, nearest = self.view
        q = lift_test_view(self.al.depth_prior, R, positions, nearest, box=box) @ R.T  # camera frame, object units
        t = rec.target & (rec.view == 0)
        p, idx = rec.points[t], rec.index[t]
        cr = np.linalg.lstsq(np.c_[p[:, :2], np.ones(len(p))], p[:, 2], rcond=None)[0]
        cq = np.linalg.lstsq(np.c_[q[idx, :2], np.ones(len(idx))], q[idx, 2], rcond=None)[0]
        da, db = (0.0 if pitch_only else cr[0] - cq[0]), cr[1] - cq[1]
        pts = rec.points.copy()
        pts[rec.target, 2] -= da * pts[rec.target, 0] + db * pts[rec.target, 1]
        return replace(rec, points=pts)

    def _blend(self, a, positions, box, rotation, w):
        from vvn.network.depth_prior import lift_test_view

        pr = self.al.depth_prior
        P = lift_test_view(pr, rotation, positions, int(a.docking.objects[0]), box=box)
        loc = a.location.copy()
        for j in range(len(loc)):
            ok = np.isfinite(loc[j]).all(1)
            loc[j, ok] = (1 - w) * loc[j, ok] + w * pr.project(j, P)[ok]
        return replace(a, location=loc)

    def _lift_factory(self, name, arg, lift0):
        from vvn.network.depth_prior import DepthPriorSettings, carve_hull

        base = self.al.depth_prior
        if name == "dock_vote":
            hull = carve_hull(self.objs, base.shape, base.aspects, DepthPriorSettings(hull_vote=float(arg)))

            def lift(prior, rotation, positions, nearest, box=None):
                return lift0(replace(prior, hull=hull), rotation, positions, nearest, box)
            return lift
        if name == "transfer":
            return _TwoPassTransfer(self, lift0)
        if name == "aspect_fit":
            corners = _inside(base.hull)  # the aligner's prior: the one every lift is given

            def lift(prior, rotation, positions, nearest, box=None):
                R, x = np.asarray(rotation, np.float64), np.asarray(positions, np.float64)
                cells, best = _cells(x), None
                grid = (0.8, 0.9, 1.0, 1.1, 1.25)
                for r1, r2 in itertools.product(grid, grid):
                    a = np.array([1.0, r1, r2])
                    a = a / np.prod(a) ** (1 / 3)
                    s, t = _box_camera(prior, R, nearest, box, aspect=a)
                    iou = _overlap(cells, s * (corners * a) @ R[:2].T + t)
                    if best is None or iou > best[0]:
                        best = (iou, a, s, t)
                _, a, s, t = best
                return _lift_with(prior, R, x, nearest, s, t, prior.hull, a)
            return lift
        if name == "model_hull":
            src = {i.id: i.source_id for i in self.prep.collection.instances}
            hulls = {}
            for m in sorted({src[o.instance_id] for o in self.objs}):
                idx = [k for k, o in enumerate(self.objs) if src[o.instance_id] == m]
                h = carve_hull([self.objs[k] for k in idx], base.shape, np.ones((len(idx), 3)), DepthPriorSettings())
                hulls[m] = (h, _inside(h), np.exp(np.log(base.aspects[idx]).mean(0)))

            def lift(prior, rotation, positions, nearest, box=None):
                R, x = np.asarray(rotation, np.float64), np.asarray(positions, np.float64)
                cells, best = _cells(x), None
                for h, corners, am in hulls.values():
                    s, t = _box_camera(prior, R, nearest, box, hull=h, calibrate=False)
                    iou = _overlap(cells, s * corners @ R[:2].T + t)
                    if best is None or iou > best[0]:
                        best = (iou, h, am, s, t)
                _, h, am, s, t = best
                return _lift_with(prior, R, x, nearest, s, t, h, np.ones(3)) / am
            return lift
        return self._learned_lift(lift0, name == "learned_desc")

    def _learned_lift(self, lift0, with_desc):
        from sklearn.ensemble import HistGradientBoostingRegressor

        from vvn.evaluate.reconstruction import _surface_at

        pca = None
        if with_desc:
            D = np.concatenate([o.descriptors for o in self.objs if not o.mirrored]).astype(np.float64)
            D -= D.mean(0)
            pca = np.linalg.svd(D[:: max(1, len(D) // 20000)], full_matrices=False)[2][:16].T

        def feats(x, box, R, desc):
            b = np.asarray(box, np.float64).reshape(4)
            diag = float(np.linalg.norm(b[2:] - b[:2]))
            F = np.c_[(x - 0.5 * (b[:2] + b[2:])) / diag, np.repeat(np.asarray(R).reshape(1, 9), len(x), 0)]
            return (np.c_[F, desc @ pca] if pca is not None else F), diag

        Xs, ys = [], []
        for o in self.objs:
            if o.mirrored:
                continue
            inst = self.by_id[o.instance_id]
            X = _surface_at(np.asarray(inst.truth.visible_points, np.float64),
                            np.asarray(o.positions) / o.feature_scale + o.feature_offset)
            ok = np.isfinite(X).all(1)
            z = (X[ok] @ inst.truth.camera.R[2]) * inst.truth.camera.s * o.feature_scale  # resized px
            F, diag = feats(np.asarray(o.positions)[ok], o.box, o.rotation, np.asarray(o.descriptors, np.float64)[ok])
            Xs.append(F)
            ys.append((z - np.median(z)) / diag)
        model = HistGradientBoostingRegressor(max_iter=300, learning_rate=0.1, random_state=0).fit(
            np.concatenate(Xs), np.concatenate(ys))
        me = self

        def lift(prior, rotation, positions, nearest, box=None):
            P = lift0(prior, rotation, positions, nearest, box)
            R, x = np.asarray(rotation, np.float64), np.asarray(positions, np.float64)
            F, diag = feats(x, box, R, me.descriptors)
            s, _ = _box_camera(prior, R, nearest, box)
            cam = P @ R.T  # object units: keep x, y and the hull lift's median depth
            z = model.predict(F) * diag / s
            cam[:, 2] = z - np.median(z) + np.median(cam[:, 2])
            return cam @ R
        return lift


def _object_dock(match):
    """A :func:`vvn.network.dock.dock` whose per-object matching is ``match(j, x, hx, G, d2, b2, xv,
    alpha, cost)`` -> ``(v (T,) candidate indices, cost (T,))``, ``hx`` (T, 2) being the prior's
    prediction in object j, ``G = d @ dv.T``, ``cost(v, h, alpha)`` the docking cost of candidates v
    around the prediction h; the rest (docking objects, the prior, the docking rule) as dock() does it."""
    dk = sys.modules["vvn.network.dock"]
    from vvn.geometry.warps import box_affine
    from vvn.network.edges import MIN_COST

    def dock(net, positions, descriptors, box, rotation, settings=dk.DockSettings(), prior=None):
        settings = dk.resolve_dock_settings(settings, net.settings)
        x, d = np.asarray(positions, np.float64), np.asarray(descriptors, np.float64)
        T = len(x)
        objs = dk.docking_objects(net, rotation, settings.objects)
        P = None
        if settings.prior == "depth":
            from vvn.network.depth_prior import lift_test_view, network_depth_prior

            prior = network_depth_prior(net) if prior is None else prior
            P = lift_test_view(prior, rotation, x, int(objs[0]), box=box)
        d2 = (d * d).sum(1)
        S, V, C = [], [], []
        for j in objs.tolist():
            lo, hi = int(net.offsets[j]), int(net.offsets[j + 1])
            xv = np.ascontiguousarray(net.positions[lo:hi], np.float64)
            dv = np.asarray(net.descriptors[lo:hi], np.float64)
            hx = np.ascontiguousarray(box_affine(box, net.boxes[j])(x) if P is None else prior.project(j, P))
            v, c = match(j, x, hx, d @ dv.T, d2, (dv * dv).sum(1), xv, net.alpha * settings.weight,
                         lambda v, h, alpha: np.linalg.norm(d - dv[v], axis=1) + alpha * np.linalg.norm(h - xv[v], axis=1))
            S.append(np.arange(T))
            V.append(lo + v)
            C.append(np.maximum(c, MIN_COST))
        src, dst, cost = np.concatenate(S), np.concatenate(V), np.concatenate(C)
        if settings.rule == "cheapest_incoming":
            src, dst, cost = dk.cheapest_incoming(src, dst, cost)
        return dk.Docking(objects=objs, src=src, dst=dst, cost=cost, num_points=T, rule=settings.rule)
    return dock


def _keypoint_dock(levers: Levers, dock0, w: float, blend: float):
    """``kp_dock``: :func:`vvn.network.dock.dock` whose prior is the thin-plate spline from the test's
    predicted keypoints (``levers.test_keypoints``) to each docking object's; ``dock0`` while none."""
    from vvn.geometry.warps import ThinPlateSplineWarp, usable_control_points

    def match(j, x, hx, G, d2, b2, xv, alpha, cost):
        kp, kj = levers.test_keypoints, np.asarray(levers.al.network.keypoints[j], np.float64)
        idx = usable_control_points(kp, kj)
        if idx is not None:
            g = ThinPlateSplineWarp(kp[idx], kj[idx])(x)
            hx, alpha = np.ascontiguousarray((1 - blend) * hx + blend * g), levers.al.network.alpha * w
        v = sys.modules["vvn.network.dock"]._row_argmin(G, d2, b2, hx, xv, float(alpha))
        return v, cost(v, hx, alpha)

    inner = _object_dock(match)

    def dock(net, positions, descriptors, box, rotation, settings=None, prior=None):
        settings = sys.modules["vvn.network.dock"].DockSettings() if settings is None else settings
        if levers.test_keypoints is None:  # the first alignment: the default docking
            return dock0(net, positions, descriptors, box, rotation, settings, prior=prior)
        return inner(net, positions, descriptors, box, rotation, settings, prior=prior)
    return dock


def _refined_dock(lam: float, a0: float):
    """``dock_refine``: :func:`vvn.network.dock.dock` with each docking object matched twice, the
    second time around the prior moved by a smooth fit of the first matches' offsets."""
    from scipy.interpolate import RBFInterpolator

    def match(j, x, hx, G, d2, b2, xv, alpha, cost):
        row_argmin = sys.modules["vvn.network.dock"]._row_argmin
        v0 = row_argmin(G, d2, b2, hx, xv, float(alpha * a0))
        c0 = cost(v0, hx, alpha * a0)
        keep = c0 <= np.median(c0)
        scale = float(np.ptp(x, 0).mean())
        field = RBFInterpolator(x[keep] / scale, (xv[v0] - hx)[keep], kernel="thin_plate_spline",
                                smoothing=lam * keep.sum())(x / scale)
        h = np.ascontiguousarray(hx + field)
        v = row_argmin(G, d2, b2, h, xv, float(alpha))
        return v, cost(v, h, alpha)

    return _object_dock(match)


class _TwoPassTransfer:
    """``transfer``: the aligner docks once with the hull lift; the test depth is then read from the
    docking objects' own lifts at those matches, and the test is docked again with it."""

    def __init__(self, levers: Levers, lift0):
        self.levers, self.lift0 = levers, lift0
        self.inner = False

    def __call__(self, prior, rotation, positions, nearest, box=None):
        P = self.lift0(prior, rotation, positions, nearest, box)
        if self.inner:
            return P
        from vvn.network.dock import dock

        al, R = self.levers.al, np.asarray(rotation, np.float64)
        self.inner = True
        try:
            d = dock(al.network, positions, self.levers.descriptors, box, R, al.dock_settings, prior=prior)
        finally:
            self.inner = False
        zs = []
        for j in d.objects.tolist():
            z = np.full(len(P), np.nan)
            sel = (d.dst >= al.network.offsets[j]) & (d.dst < al.network.offsets[j + 1])
            pts = np.asarray(al.network.positions)[d.dst[sel]]
            z[d.src[sel]] = (prior.lift(j, pts) / prior.aspects[j]) @ R[2]
            zs.append(z)
        with warnings.catch_warnings():  # test points no docking object matched: NaN, left to the hull lift
            warnings.simplefilter("ignore", RuntimeWarning)
            zt = np.nanmedian(np.stack(zs), axis=0)
        cam = P @ R.T
        good = np.isfinite(zt)
        cam[good, 2] = zt[good]
        return cam @ R


def main() -> None:
    from vvn.evaluate.reconstruction import evaluate_reconstruction

    ap = _diag.parser(__doc__)
    ap.add_argument("--levers", default="dock_vote=0.7,blend=0.5,transfer,aspect_fit,model_hull,learned,box_norm=0.5")
    a = ap.parse_args()
    prep, al = _diag.prepared(a)
    lv = Levers(prep, al)
    out = {"collection": a.collection, "levers": {}}
    for lever in ["default", *filter(None, a.levers.split(","))]:
        with lv.patched(lever):
            rep = evaluate_reconstruction(prep.collection, al, split=prep.split, methods=("full",),
                                          settings=_diag.settings(a), max_instances=a.max_instances,
                                          progress=False)
        m = rep["methods"]["full"]
        out["levers"][lever] = {k: m[k] for k in ("chamfer", "rotation_deg", "depth_scale", "depth_correlation",
                                                                 "tilt_x_deg")}
        if lv.kp_errors:  # kp_dock: how far the predicted test keypoints lie from the true ones
            out["levers"][lever]["keypoint_error_px"] = float(np.median(lv.kp_errors))
            lv.kp_errors = []
        print(f"{lever:16s} " + " ".join(f"{k} {v:.4f}" for k, v in out["levers"][lever].items()), file=sys.stderr,
              flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
