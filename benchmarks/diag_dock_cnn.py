"""A small CNN patch descriptor learned for docking from the TRAINING objects' truth (session 7).

DIAGNOSTIC, for TUNING collections only (docs/fidelity.md section 2g); needs PyTorch, which the
package does not depend on (``.venv/bin/pip install torch==2.13.0``, the CPU build). It asks whether
a descriptor trained for the docking decision itself can pick the truth among the docking
candidates, where SIFT, MobileNet and rerankers over them could not (``diag_dock_match.py``):

* every TRAINING object (with ``--mirrors`` also its mirrored view) is docked, as a test view, to the
  5 objects nearest in pose of OTHER models;
  each (grid point, docking object) whose truth grid point (``vvn eval dense``'s truth match, nearest
  grid point) is among the cost's ``--top`` cheapest candidates is one training group;
* the descriptor: grey patches of ``--patch`` px of the 150-px-tall feature frame around each grid
  point (``--zoom Z``: of that frame downscaled by Z, so a patch covers Z times as much), three 3x3/5x5 convolution + max-pool layers and a linear layer to 64 unit-norm dimensions;
  trained (Adam, seeded) with the cross-entropy of the group's candidates under the score
  ``-beta ||e_t - e_v||^2 - gamma E_cost`` (beta, gamma learned);
* on the TEST objects (their docking as the aligner docks them), the docking match is scored
  against the truth: the cost's argmin; the cost plus ``w ||e_t - e_v||^2`` over every candidate
  (``--weights-w``); the learned score over the top candidates.

With ``--recon W`` the test objects are also reconstructed with the default docking and with the
docking cost plus ``W`` x the learned distance (the network's edges unchanged), and scored.

Usage::

    .venv/bin/python benchmarks/diag_dock_cnn.py DIR --out OUT [--epochs 3] [--patch 40] [--zoom 2] [--recon 0.5]
        [--mirrors] [--jitter 0.2]

Prints one JSON object (errors as ``diag_dock_match.py``'s, and the training curve).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

import _diag
from diag_dock_match import DockCandidates, error_summary, network_views, report, truth


def main() -> None:
    try:
        import torch
    except ImportError:
        raise SystemExit("diag_dock_cnn.py needs PyTorch: .venv/bin/pip install torch==2.13.0") from None
    from vvn.features.grid import preprocess
    from vvn.geometry.rotations import pairwise_pose_distance
    from vvn.network.dock import docking_objects

    ap = _diag.parser(__doc__)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--patch", type=int, default=40, help="patch side (px), a multiple of 8")
    ap.add_argument("--zoom", type=float, default=1.0,
                    help="the patch covers zoom x patch px of the 150-px frame (the image downscaled by it)")
    ap.add_argument("--top", type=int, default=10, help="candidates per training group")
    ap.add_argument("--weights-w", default="0.5,1,2,4", help="weights of the learned distance added to the cost")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mirrors", action="store_true",
                    help="train on the training objects' mirrored views too (twice the groups)")
    ap.add_argument("--jitter", type=float, default=0.0,
                    help="training augmentation: each patch's contrast and brightness scaled/shifted by up to this")
    ap.add_argument("--recon", type=float, default=None,
                    help="also reconstruct the test objects docked with the cost plus this weight x the learned distance")
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    prep, al = _diag.prepared(a)
    net = al.network
    by, views, surfaces, model_of = network_views(prep, net)
    P, half = a.patch, a.patch // 2

    def patches(inst, pos):
        """(K, P, P) float32 grey patches of the feature frame (downscaled by ``--zoom``) around the
        grid points ``pos`` (K, 2)."""
        img = preprocess(inst.image, inst.mask, 150).image.astype(np.float32) / 255.0
        if a.zoom != 1:
            import cv2

            img = cv2.resize(img, None, fx=1 / a.zoom, fy=1 / a.zoom, interpolation=cv2.INTER_AREA)
        img = np.pad(img, half)
        xy = np.rint(np.asarray(pos) / a.zoom).astype(int) + half
        return np.stack([img[y - half:y + half, x - half:x + half] for x, y in xy])

    cache: dict[int, np.ndarray] = {}

    def object_patches(j):
        if j not in cache:
            cache[j] = patches(views[j], np.asarray(net.positions[int(net.offsets[j]):int(net.offsets[j + 1])]))
        return cache[j]

    def groups(inst, objects):
        c = DockCandidates(al, inst, inst.camera.R, objects, a.top)
        G, H = truth(inst, c.features, net, surfaces)
        tp = patches(inst, c.features.positions)
        for j, xv, E, _, _, _, (top, _), _ in c.per_object:
            ok = np.isfinite(G[j]).all(1) & ~H[j]
            nearest = np.argmin(np.linalg.norm(G[j][:, None] - xv[None], axis=2), 1)
            yield j, tp, top, ok, nearest, E, xv, G[j]

    t0 = time.perf_counter()
    train = []  # (test patch, object, candidates (top,), truth's place among them, their costs)
    train_views = [by[i] for i in prep.split.train]
    if a.mirrors:
        train_views += [prep.collection.mirrored(by[i]) for i in prep.split.train]
    for inst in train_views:
        d = pairwise_pose_distance(inst.camera.R[None], np.asarray(net.rotations))[0]
        objs = [int(j) for j in np.argsort(d, kind="stable") if model_of[j] != inst.source_id][: al.dock_settings.objects]
        for j, tp, top, ok, nearest, E, _, _ in groups(inst, objs):
            lab = top == nearest[:, None]
            for t in np.flatnonzero(ok & lab.any(1)):
                train.append((tp[t], j, top[t], int(lab[t].argmax()), E[t, top[t]].astype(np.float32)))

    class Descriptor(torch.nn.Module):
        def __init__(self):
            super().__init__()
            c = torch.nn
            self.f = c.Sequential(c.Conv2d(1, 16, 5, padding=2), c.ReLU(), c.MaxPool2d(2),
                                  c.Conv2d(16, 32, 3, padding=1), c.ReLU(), c.MaxPool2d(2),
                                  c.Conv2d(32, 64, 3, padding=1), c.ReLU(), c.MaxPool2d(2),
                                  c.Flatten(), c.Linear(64 * (P // 8) ** 2, 64))
            self.beta = c.Parameter(torch.tensor(5.0))
            self.gamma = c.Parameter(torch.tensor(5.0))

        def forward(self, x):
            return torch.nn.functional.normalize(self.f(x[:, None]), dim=1)

    def jitter(x):
        """Patches (K, P, P), each with a random contrast gain in [1 - J, 1 + J] and shift in [-J/2, J/2]
        (J = ``--jitter``), clipped to [0, 1]."""
        k = len(x)
        g = rng.uniform(1 - a.jitter, 1 + a.jitter, k).astype(np.float32)[:, None, None]
        b = rng.uniform(-a.jitter / 2, a.jitter / 2, k).astype(np.float32)[:, None, None]
        return np.clip(x * g + b, 0, 1).astype(np.float32)

    model = Descriptor()
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    curve, order, B = [], np.arange(len(train)), 128
    cost_top1 = float(np.mean([g[3] == 0 for g in train]))
    for epoch in range(a.epochs):
        rng.shuffle(order)
        loss_sum = hits = 0.0
        for s in range(0, len(order), B):
            bt = [train[i] for i in order[s:s + B]]
            xa = np.stack([b[0] for b in bt])
            xc = np.stack([object_patches(b[1])[b[2]] for b in bt]).reshape(-1, P, P)
            if a.jitter > 0:
                xa, xc = jitter(xa), jitter(xc)
            ea = model(torch.from_numpy(xa))
            ec = model(torch.from_numpy(xc))
            d2 = ((ea[:, None] - ec.reshape(len(bt), -1, ea.shape[1])) ** 2).sum(2)
            logits = -model.beta * d2 - model.gamma * torch.from_numpy(np.stack([b[4] for b in bt]))
            lab = torch.tensor([b[3] for b in bt])
            loss = torch.nn.functional.cross_entropy(logits, lab)
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += loss.item() * len(bt)
            hits += (logits.argmax(1) == lab).sum().item()
        curve.append({"epoch": epoch, "loss": loss_sum / len(train), "train_top1": hits / len(train),
                      "seconds": round(time.perf_counter() - t0, 1)})
        print(json.dumps(curve[-1]), file=sys.stderr, flush=True)

    model.eval()
    ws = [float(w) for w in a.weights_w.split(",") if w]
    errors = {k: [] for k in ("argmin", *[f"with_cnn_{w:g}" for w in ws], "learned_score")}
    emb: dict[int, np.ndarray] = {}
    with torch.no_grad():
        for iid in prep.split.test[: a.max_instances]:
            inst = by[iid]
            for j, tp, top, ok, _, E, xv, Gj in groups(inst, docking_objects(net, inst.camera.R, al.dock_settings.objects)):
                if j not in emb:
                    emb[j] = model(torch.from_numpy(object_patches(j))).numpy()
                et = model(torch.from_numpy(tp)).numpy()
                D2 = ((et[:, None] - emb[j][None]) ** 2).sum(2)
                err = lambda v: np.linalg.norm(xv[v] - Gj, axis=1)[ok].tolist()  # noqa: E731
                errors["argmin"].extend(err(np.argmin(E, 1)))
                for w in ws:
                    errors[f"with_cnn_{w:g}"].extend(err(np.argmin(E + w * D2, 1)))
                T = np.arange(len(ok))[:, None]
                score = -model.beta.item() * D2[T, top] - model.gamma.item() * E[T, top]
                errors["learned_score"].extend(err(top[T[:, 0], score.argmax(1)]))
    recon = None
    if a.recon is not None:
        recon = reconstruct_with(al, prep, model, patches, object_patches, a, torch)
    out = {"collection": a.collection, "groups": len(train), "cost_train_top1": cost_top1, "curve": curve,
           "recon": recon,
           "patch": P, "zoom": a.zoom, "epochs": a.epochs, "mirrors": a.mirrors, "jitter": a.jitter,
           "errors": error_summary(errors)}
    report(out)


def reconstruct_with(al, prep, model, patches, object_patches, a, torch) -> dict:
    """{"default": metrics, "cnn": metrics}: the test objects reconstructed with the default docking and
    with the docking cost plus ``a.recon`` x the learned distance (the network's edges unchanged)."""
    from diag_docking import _object_dock

    from vvn.evaluate.reconstruction import evaluate_reconstruction
    from vvn.network.align import Aligner

    va = sys.modules["vvn.network.align"]
    state = {}

    def match(j, x, hx, G, d2, b2, xv, alpha, cost):
        with torch.no_grad():
            if j not in state:
                state[j] = model(torch.from_numpy(object_patches(j))).numpy()
            et = state["view"]
        D2 = ((et[:, None] - state[j][None]) ** 2).sum(2)
        E = np.sqrt(np.maximum(d2[:, None] + b2[None] - 2 * G, 0)) + alpha * np.linalg.norm(hx[:, None] - xv[None], axis=2)
        v = np.argmin(E + a.recon * D2, 1)
        return v, cost(v, hx, alpha) + a.recon * D2[np.arange(len(v)), v]

    align_one0, dock0 = Aligner._align_one, va.dock

    def align_one(self, image, mask, rotation, test_id, mirrored):
        f = self.features(image, np.asarray(mask, bool))
        view = type("View", (), {"image": image, "mask": np.asarray(mask, bool)})
        with torch.no_grad():
            state["view"] = model(torch.from_numpy(patches(view, f.positions))).numpy()
        return align_one0(self, image, mask, rotation, test_id, mirrored)

    out = {}
    for name in ("default", "cnn"):
        if name == "cnn":
            Aligner._align_one, va.dock = align_one, _object_dock(match)
        try:
            rep = evaluate_reconstruction(prep.collection, al, split=prep.split, methods=("full",),
                                          settings=_diag.settings(a), max_instances=a.max_instances, progress=False)
        finally:
            Aligner._align_one, va.dock = align_one0, dock0
        m = rep["methods"]["full"]
        out[name] = {k: m[k] for k in ("chamfer", "rotation_deg", "depth_scale", "depth_correlation")}
        print(name, json.dumps(out[name]), file=sys.stderr, flush=True)
    return out


if __name__ == "__main__":
    main()
