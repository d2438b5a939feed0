"""How good the docking matches are, and whether anything in the docking cost could pick better ones.

DIAGNOSTIC, for TUNING collections only (docs/fidelity.md section 2g): every test object of DIR is
docked as the default aligner docks it (its estimated camera, the depth prior's lift, the 5 objects
nearest in pose), and each docking object's candidates are scored against the truth match of
``vvn eval dense`` (the true surface point carried into that model by the 3D keypoint fit, then the
nearest visible surface point; truth only scores here, except where said):

* ``recall``: how often the grid point nearest the truth match is among the K cheapest candidates
  of the docking cost ``||d_t - d_v|| + alpha_d ||x_v - h(x_t)||``;
* ``argmin``: the error of the cost's choice (the method's docking match, before the docking rule);
* ``smooth``: the choice with a truncated-L1 smoothness between the offsets (from the prior's
  prediction) of 4-neighbouring test grid points added, iterated conditional modes, per ``--betas``;
* ``learned``: the top ``--top`` candidates reranked by a gradient-boosted classifier of their cost
  terms (descriptor distance and its margin, prior distance, rank, offset, positions in the two
  boxes) trained to find the truth candidate on the TRAINING objects, each docked to the 5 objects
  nearest in pose of OTHER models (truth of training models only, as ``vvn.features.learned``);
* ``best_of_top``: the truth's own pick among the top candidates (the ceiling of any reranking);
* ``prior``: the depth prior's prediction itself (no descriptor);
* ``silhouette_<lam>`` / ``silhouette_prior_<lam>``: the argmin, and the prediction, with the
  prediction first corrected by the masks: the test mask's boundary, carried into the docking
  object by the same prior, is fitted onto that object's mask boundary by a smoothing thin-plate
  spline (smoothing ``lam`` x points; iterated closest points both ways, 10 rounds), and the map is
  applied to the grid's predictions (``--silhouette 0.01,1``).

With ``--extra mobilenet --weights W`` (or another backend with its settings: ``--extra
sift:size=24``) a second descriptor (the same grid, extracted from the same images: the test
view's and every network object's, mirrored ones from the mirrored image) adds
``with_extra_<w>``, the argmin of the cost with ``w`` x its descriptor distance added, for each of
``--extra-weights``, and its distance becomes one more feature of the reranker. With ``--raw`` the
reranker also sees the element-wise absolute differences of the two points' descriptors (a learned
metric, non-linear).

Usage::

    .venv/bin/python benchmarks/diag_dock_match.py DIR --out OUT [--top 10] [--betas 0.01,0.04]

Prints one JSON object: for each choice the median and mean error (px, 150-px frames) over the
visible, scored (test point, docking object) pairs, and the share within one grid step (8 px); the
recall; the median descriptor distance of the cost's choice and of the truth's grid point.
"""

from __future__ import annotations

import json
import sys
from types import SimpleNamespace

import numpy as np

import _diag

STEP = 8.0  # the grid stride (px of the resized frame)
FEATURES = ("descriptor_distance", "descriptor_margin", "prior_distance", "cost_margin", "rank", "offset_x",
            "offset_y", "test_x", "test_y", "candidate_x", "candidate_y", "second_best_gap")


class DockCandidates:
    """The docking candidates of one view in each of its docking objects (the aligner's docking cost)."""

    def __init__(self, aligner, inst, rotation, objects, top, extra=None, raw=False):
        from vvn.network.align import feature_box
        from vvn.network.depth_prior import lift_test_view

        net, self.top = aligner.network, top
        f = aligner.features(inst.image, inst.mask)
        self.features = f
        x, D = f.positions, np.asarray(f.descriptors, np.float64)
        box = feature_box(f, inst.mask)
        alpha = net.alpha * aligner.dock_settings.weight
        P = lift_test_view(aligner.depth_prior, rotation, x, int(objects[0]), box=box)
        self.per_object = []
        De = None if extra is None else extra.view(inst)
        for j in objects:
            lo, hi = int(net.offsets[j]), int(net.offsets[j + 1])
            xv = np.asarray(net.positions[lo:hi], np.float64)
            dv = np.asarray(net.descriptors[lo:hi], np.float64)
            hx = aligner.depth_prior.project(int(j), P)
            dd = _distances(D, dv)
            off = xv[None] - hx[:, None]  # (T, M, 2) offset of every candidate from the prior's prediction
            E = dd + alpha * np.linalg.norm(off, axis=2)
            de = None if De is None else _distances(De, extra.network(int(j)))
            top, F = self._features(x, box, xv, np.asarray(net.boxes[j]), dd, off, E, de)
            if raw:  # the descriptors' element-wise differences (and the second descriptor's)
                t, v = np.repeat(np.arange(len(x)), top.shape[1]), top.ravel()
                parts = [F, np.abs(D[t] - dv[v])]
                if De is not None:
                    parts.append(np.abs(De[t] - extra.network(int(j))[v]))
                F = np.concatenate(parts, axis=1).astype(np.float32)
            self.per_object.append((int(j), xv, E, off, dd, de, (top, F), hx))
        self.box, self.inst, self.alpha = box, inst, alpha

    def _features(self, x, box, xv, jbox, dd, off, E, de=None):
        T, K = len(x), self.top
        top = np.argsort(E, 1, kind="stable")[:, :K]
        t, v = np.repeat(np.arange(T), K), top.ravel()
        bw, jw = np.maximum(box[2:] - box[:2], 1), np.maximum(jbox[2:] - jbox[:2], 1)
        dsort = np.sort(dd, 1)
        F = np.c_[dd[t, v], dd[t, v] - dsort[t, 0], np.linalg.norm(off[t, v], axis=1), E[t, v] - E.min(1)[t],
                  np.tile(np.arange(K), T), off[t, v] / jw, (x[t] - box[:2]) / bw, (xv[v] - jbox[:2]) / jw,
                  dsort[t, 1] - dsort[t, 0]]
        if de is not None:
            F = np.c_[F, de[t, v], de[t, v] - de.min(1)[t]]
        return top, F


def _boundary(mask: np.ndarray) -> np.ndarray:
    """(K, 2) (x, y) of a mask's boundary pixels (4-neighbourhood), every second one."""
    inner = mask & np.roll(mask, 1, 0) & np.roll(mask, -1, 0) & np.roll(mask, 1, 1) & np.roll(mask, -1, 1)
    y, x = np.nonzero(mask & ~inner)
    return np.c_[x, y].astype(np.float64)[::2]


def silhouette_map(c: np.ndarray, B: np.ndarray, lam: float, rounds: int = 10):
    """A smooth map f (a function of (K, 2) points) with f(c) on the boundary B: a thin-plate spline
    with smoothing ``lam`` x points, refitted ``rounds`` times to the closest points both ways."""
    from scipy.interpolate import RBFInterpolator
    from scipy.spatial import cKDTree

    tb, cur, sc = cKDTree(B), c.copy(), float(np.ptp(c, 0).mean()) or 1.0
    for _ in range(rounds):
        i1 = tb.query(cur)[1]
        i2 = cKDTree(cur).query(B)[1]
        src, dst = np.r_[c, c[i2]], np.r_[B[i1], B]
        f = RBFInterpolator(src / sc, dst, kernel="thin_plate_spline", smoothing=lam * len(src))
        cur = f(c / sc)
    return lambda p: f(p / sc)


def _distances(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(T, M) Euclidean distances between the rows of A (T, D) and B (M, D)."""
    return np.sqrt(np.maximum((A * A).sum(1)[:, None] + (B * B).sum(1)[None] - 2 * A @ B.T, 0))


def _number(v: str):
    try:
        return float(v)
    except ValueError:
        return v


class ExtraDescriptors:
    """A second descriptor on the same grid, for test views and (cached) network objects."""

    def __init__(self, backend: str, weights: str | None, net, views):
        from vvn.features import make_config

        backend, _, opts = backend.partition(":")  # e.g. "sift:size=24" (settings as numbers or words)
        pairs = [o.split("=", 1) for o in opts.split(",") if o]
        if any(len(kv) != 2 for kv in pairs):
            raise SystemExit(f"--extra {backend}:{opts}: settings must be name=value, comma-separated")
        settings = {k: _number(v) for k, v in pairs}
        self.config = make_config(backend, weights=weights, **settings)
        self.net, self.views, self.cache = net, views, {}

    def view(self, inst) -> np.ndarray:
        return np.asarray(self.config.extract(inst.image, inst.mask).descriptors, np.float64)

    def network(self, j: int) -> np.ndarray:
        if j not in self.cache:
            f = self.config.extract(self.views[j].image, self.views[j].mask)
            lo, hi = int(self.net.offsets[j]), int(self.net.offsets[j + 1])
            if not np.allclose(f.positions, np.asarray(self.net.positions[lo:hi])):
                raise SystemExit(f"network object {j}: the {self.config.backend} grid differs from the network's")
            self.cache[j] = np.asarray(f.descriptors, np.float64)
        return self.cache[j]


def truth(inst, f, net, surfaces):
    """(N, T, 2) truth matches and (N, T) hidden flags of one view (``diag_oracle.truth_matches``)."""
    from diag_oracle import truth_matches

    a = SimpleNamespace(location=np.zeros((net.num_objects, len(f.positions), 2)), feature_offset=f.offset,
                        feature_scale=f.scale, positions=f.positions, test_original=lambda: f.positions / f.scale + f.offset)
    G, H, _ = truth_matches(inst, a, net, surfaces)
    return G, H


def smooth_choice(x, E, off, beta, tau=2 * STEP, sweeps=8):
    """(T,) candidates minimising the cost plus ``beta`` x the truncated-L1 offset differences of
    4-neighbouring grid points (iterated conditional modes from the cost's argmin)."""
    from scipy.spatial import cKDTree

    v = np.argmin(E, 1)
    if beta <= 0:
        return v
    pairs = cKDTree(x).query_pairs(1.05 * STEP, output_type="ndarray")
    for _ in range(sweeps):
        cur = off[np.arange(len(x)), v]
        S = np.zeros_like(E)
        for p, q in ((pairs[:, 0], pairs[:, 1]), (pairs[:, 1], pairs[:, 0])):
            np.add.at(S, p, np.minimum(np.abs(off[p] - cur[q][:, None]).sum(2), tau))
        nv = np.argmin(E + beta * S, 1)
        if np.array_equal(nv, v):
            break
        v = nv
    return v


def error_summary(errors: dict) -> dict:
    """{choice: {median_px, mean_px, within_step}} of lists of match errors (px)."""
    return {k: {"median_px": float(np.median(e)), "mean_px": float(np.mean(e)),
                "within_step": float(np.mean(np.asarray(e) < STEP))} for k, e in errors.items()}


def report(out: dict) -> None:
    """The errors one line each on stderr, then ``out`` as JSON on stdout."""
    for k, e in out["errors"].items():
        print(f"{k:14s} median {e['median_px']:.2f} px  mean {e['mean_px']:.2f}  within a step {e['within_step']:.2f}",
              file=sys.stderr)
    print(json.dumps(out, indent=1))


def network_views(prep, net):
    """``(by_id, views, surfaces, model_of)``: the collection's instances by id; each network object's
    view (its instance, mirrored for a mirrored object) and its :class:`VisibleSurface`; (N,) the
    model (source) of each network object."""
    from vvn.evaluate.correspondence import VisibleSurface

    col = prep.collection
    by = {i.id: i for i in col.instances}
    views = {j: col.mirrored(by[iid]) if net.mirrored[j] else by[iid] for j, iid in enumerate(net.instance_ids)}
    surfaces = {j: VisibleSurface(v) for j, v in views.items()}
    return by, views, surfaces, np.array([by[iid].source_id for iid in net.instance_ids])


def main() -> None:
    from sklearn.ensemble import HistGradientBoostingClassifier

    from vvn.geometry.rotations import pairwise_pose_distance
    from vvn.network.dock import docking_objects

    ap = _diag.parser(__doc__)
    ap.add_argument("--top", type=int, default=10, help="candidates per test point and docking object")
    ap.add_argument("--betas", default="0.01,0.04", help="smoothness weights of the 'smooth' choice")
    ap.add_argument("--train-max", type=int, default=64, help="training objects the reranker learns from")
    ap.add_argument("--extra", default=None, help="a second descriptor backend and its settings (mobilenet, sift:size=24)")
    ap.add_argument("--weights", default=None, help="the second backend's weights")
    ap.add_argument("--extra-weights", default="0.5,1,2", help="weights of the second descriptor's distance")
    ap.add_argument("--raw", action="store_true", help="the reranker also sees the descriptors' element-wise differences")
    ap.add_argument("--silhouette", default="", help="smoothing of the silhouette-corrected prior (e.g. 0.01,1)")
    a = ap.parse_args()
    prep, al = _diag.prepared(a)
    net = al.network
    by, views, surfaces, model_of = network_views(prep, net)
    extra = None if a.extra is None else ExtraDescriptors(a.extra, a.weights, net, views)
    ew = [float(w) for w in a.extra_weights.split(",") if w] if extra is not None else []
    n_dock = al.dock_settings.objects

    def labelled(inst, objects):
        """[(candidates' features (T*K, F), truth label (T*K,), errors (T, K), visible & scored (T,),
        the cost (T, M), offsets, positions)] per docking object."""
        c = DockCandidates(al, inst, inst.camera.R, objects, a.top, extra, a.raw)
        G, H = truth(inst, c.features, net, surfaces)
        out = []
        for j, xv, E, off, dd, de, (top, F), hx in c.per_object:
            ok = np.isfinite(G[j]).all(1) & ~H[j]
            nearest = np.argmin(np.linalg.norm(G[j][:, None] - xv[None], axis=2), 1)
            T = np.arange(len(ok))
            dists = np.c_[dd[T, np.argmin(E, 1)], dd[T, nearest]]  # descriptor distance of the choice, of the truth
            out.append((F, (top == nearest[:, None]).ravel(), np.linalg.norm(xv[top] - G[j][:, None], axis=2), ok,
                        E, off, c.features.positions, xv, G[j], dists, de, (c, j, hx, dd)))
        return out

    def silhouette_errors(c, j, hx, dd, xv, Gj, ok):
        """{name: errors} of the silhouette-corrected prior and its argmin, for each smoothing."""
        from vvn.network.depth_prior import lift_test_view, resized_mask

        f = c.features
        cb = _boundary(resized_mask(c.inst.mask, f.scale, f.offset, f.size))
        hc = al.depth_prior.project(j, lift_test_view(al.depth_prior, c.inst.camera.R, cb, int(c.per_object[0][0]),
                                                      box=c.box))
        B = _boundary(resized_mask(views[j].mask, float(net.feature_scales[j]), np.asarray(net.feature_offsets[j]),
                                   net.sizes[j]))
        out = {}
        for lam in lams:
            h = silhouette_map(hc, B, lam)(hx)
            v = np.argmin(dd + c.alpha * np.linalg.norm(h[:, None] - xv[None], axis=2), 1)
            out[f"silhouette_prior_{lam:g}"] = np.linalg.norm(h - Gj, axis=1)[ok]
            out[f"silhouette_{lam:g}"] = np.linalg.norm(xv[v] - Gj, axis=1)[ok]
        return out

    # the reranker: TRAINING objects docked to other models' objects, labelled with their truth
    Xs, ys = [], []
    for iid in [i for i in prep.split.train][: a.train_max]:
        inst = by[iid]
        d = pairwise_pose_distance(inst.camera.R[None], np.asarray(net.rotations))[0]
        objs = [int(j) for j in np.argsort(d, kind="stable") if model_of[j] != inst.source_id][:n_dock]
        for F, lab, _, ok, *_ in labelled(inst, objs):
            keep = np.repeat(ok, a.top)
            Xs.append(F[keep])
            ys.append(lab[keep])
    clf = HistGradientBoostingClassifier(max_iter=300, learning_rate=0.1, random_state=0).fit(
        np.concatenate(Xs), np.concatenate(ys))
    betas = [float(b) for b in a.betas.split(",") if b]
    lams = [float(x) for x in a.silhouette.split(",") if x]
    errors = {k: [] for k in ("argmin", *[f"smooth_{b:g}" for b in betas], *[f"with_extra_{w:g}" for w in ew],
                              "learned", "best_of_top", "prior", *[f"silhouette_prior_{x:g}" for x in lams],
                              *[f"silhouette_{x:g}" for x in lams])}
    ranks, dists = [], []
    for iid in prep.split.test[: a.max_instances]:
        inst = by[iid]
        for F, lab, err, ok, E, off, x, xv, Gj, dd, de, (c, j, hx, dmat) in labelled(
                inst, docking_objects(net, inst.camera.R, n_dock)):
            T = len(ok)
            dists.append(dd[ok])
            errors["prior"].extend(np.linalg.norm(hx - Gj, axis=1)[ok].tolist())
            for k, e in (silhouette_errors(c, j, hx, dmat, xv, Gj, ok) if lams else {}).items():
                errors[k].extend(e.tolist())
            for w in ew:
                v = np.argmin(E + w * de, 1)
                errors[f"with_extra_{w:g}"].extend(np.linalg.norm(xv[v] - Gj, axis=1)[ok].tolist())
            ranks.extend(np.where(lab.reshape(T, -1).any(1), lab.reshape(T, -1).argmax(1), a.top)[ok].tolist())
            errors["argmin"].extend(err[ok, 0].tolist())
            for b in betas:
                v = smooth_choice(x, E, off, b)
                errors[f"smooth_{b:g}"].extend(np.linalg.norm(xv[v] - Gj, axis=1)[ok].tolist())
            p = clf.predict_proba(F)[:, 1].reshape(T, -1)
            errors["learned"].extend(err[np.arange(T), np.argmax(p, 1)][ok].tolist())
            errors["best_of_top"].extend(err[ok].min(1).tolist())
    ranks = np.asarray(ranks)
    out = {"collection": a.collection, "pairs": int(len(ranks)), "top": a.top, "train_candidates": int(sum(map(len, ys))),
           "features": FEATURES + (("extra_distance", "extra_margin") if extra is not None else ()),
           "extra": a.extra,
           "recall": {f"top{k}": float(np.mean(ranks < k)) for k in (1, 3, 5, a.top) if k <= a.top},
           "descriptor_distance": dict(zip(("argmin", "truth"), np.median(np.concatenate(dists), 0).tolist())),
           "errors": error_summary(errors)}
    report(out)


if __name__ == "__main__":
    main()
