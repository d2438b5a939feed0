"""A small CNN descriptor learned from the truth correspondences of TRAINING renders (issue 13, lever 2).

Section 2c learned a linear projection of SIFT; its matches did not change, because at the default
warp weight the prior picks a neighbourhood of a few grid points and any local descriptor ranks the
points inside it alike. This diagnostic asks whether a descriptor that sees the whole object (a small
encoder-decoder whose deepest layer covers the object and adds a pooled, object-wide code) tells
apart what SIFT cannot: a car's front wheel from its back wheel, the far end of a sofa from the near.

Training (PyTorch, CPU): pairs of renders of DIFFERENT models within ``--max-angle`` degrees of true
viewpoint, drawn from the training split of ``--train`` collections only (the split of
:func:`vvn.evaluate.protocol.split_by_source`, as every evaluation uses: test models are never
read; ``--all-models`` takes every model of a collection that no evaluation uses, e.g. a
procedural collection of an unused seed); their truth matches are those of ``vvn eval dense`` (the
3D keypoint fit and the nearest visible surface point); the loss is the cross-entropy of each
matched point of A over all the grid points of B (temperature ``--tau``; soft targets, a Gaussian of
``--sigma`` grid steps about the truth match, ``--sigma 0``: the nearest grid point alone).
Input: the preprocessed grey frame (150 px tall) and its mask; output: a ``--dim``-d unit
descriptor map at a quarter of the frame's resolution, sampled bilinearly at the grid points.

Writes ``OUT/cnn_descriptor.pt`` (the weights and the settings); ``bench_descriptor.py --quick
--cnn OUT/cnn_descriptor.pt`` then scores the edges it gives against SIFT's.

Usage::

    .venv/bin/python benchmarks/diag_cnn_descriptor.py --train out/s17/tune-car --out OUT [--epochs 8]

Prints one JSON object (the training record).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np


def _torch():
    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    return torch, nn, F


def build_model(dim: int = 32, c: int = 24):
    """The descriptor net: 4 stride-2 stages (1/16), a pooled object-wide code, decoder to 1/4."""
    torch, nn, F = _torch()

    def block(i, o, s):
        return nn.Sequential(nn.Conv2d(i, o, 3, s, 1), nn.GroupNorm(4, o), nn.ReLU(inplace=True),
                             nn.Conv2d(o, o, 3, 1, 1), nn.GroupNorm(4, o), nn.ReLU(inplace=True))

    class DescNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.e1, self.e2 = block(2, c, 2), block(c, 2 * c, 2)
            self.e3, self.e4 = block(2 * c, 4 * c, 2), block(4 * c, 4 * c, 2)
            self.glob = nn.Linear(4 * c, 4 * c)
            self.d3, self.d2 = block(8 * c, 4 * c, 1), block(6 * c, 2 * c, 1)
            self.head = nn.Conv2d(2 * c, dim, 1)

        def forward(self, x):
            m = x[:, 1:2]
            e1 = self.e1(x)
            e2 = self.e2(e1)
            e3 = self.e3(e2)
            e4 = self.e4(e3)
            m4 = F.adaptive_max_pool2d(m, e4.shape[-2:])
            g = (e4 * m4).sum((2, 3)) / m4.sum((2, 3)).clamp(min=1.0)
            e4 = e4 + self.glob(g)[:, :, None, None]
            d3 = self.d3(torch.cat([F.interpolate(e4, size=e3.shape[-2:], mode="bilinear", align_corners=False), e3], 1))
            d2 = self.d2(torch.cat([F.interpolate(d3, size=e2.shape[-2:], mode="bilinear", align_corners=False), e2], 1))
            return F.normalize(self.head(d2), dim=1)

    return DescNet()


def frame(inst):
    """(image (H, W) float32 in [0, 1], mask (H, W) bool, scale, offset) of the preprocessed frame."""
    from vvn.features.grid import preprocess

    p = preprocess(inst.image, inst.mask)
    return p.image.astype(np.float32) / 255.0, p.mask, p.scale, p.offset


def batch_tensor(frames):
    """Pad frames to one (B, 2, H16, W16) tensor (H, W rounded up to 16)."""
    torch, _, _ = _torch()
    H = max(f[0].shape[0] for f in frames)
    W = max(f[0].shape[1] for f in frames)
    H, W = 16 * math.ceil(H / 16), 16 * math.ceil(W / 16)
    x = np.zeros((len(frames), 2, H, W), np.float32)
    for k, f in enumerate(frames):
        h, w = f[0].shape
        x[k, 0, :h, :w] = f[0]
        x[k, 1, :h, :w] = f[1]
    return torch.from_numpy(x)


def sample(fmap, xy, size):
    """Descriptors (K, D) of one map (D, h, w) at frame positions xy (K, 2) of a padded frame ``size``."""
    torch, _, F = _torch()
    H, W = size
    g = torch.as_tensor(xy, dtype=torch.float32)
    g = torch.stack([(g[:, 0] + 0.5) / W * 2 - 1, (g[:, 1] + 0.5) / H * 2 - 1], 1)
    out = F.grid_sample(fmap[None], g[None, None], mode="bilinear", align_corners=False)[0, :, 0]
    return F.normalize(out.T, dim=1)


def describe(model, insts_frames, positions, chunk=1):
    """``[descriptors (M_i, D) float32]`` for each (frame, positions) pair, ``chunk`` frames per pass.

    One frame per pass by default: the group norms see the padding of a batch, so a frame's
    descriptors would otherwise depend on the frames it is padded with."""
    torch, _, _ = _torch()
    out = []
    model.eval()
    with torch.no_grad():
        for s in range(0, len(insts_frames), chunk):
            fr = insts_frames[s:s + chunk]
            x = batch_tensor(fr)
            f = model(x)
            for k in range(len(fr)):
                out.append(sample(f[k], positions[s + k], x.shape[-2:]).numpy())
    return out


def truth_pairs(objs, frames, rng, max_angle, pairs_per_object, points_per_pair, stride, visible_tol=0.03):
    """Training pairs: ``(ia, ib, u (K, 2) in A's frame, target (K,) index into B's grid)``."""
    from vvn.evaluate.correspondence import VisibleSurface, fit_keypoints_3d
    from vvn.evaluate.reconstruction import _surface_at
    from vvn.features.grid import grid_points
    from vvn.features.learned import _angle_deg as angle

    grids = [grid_points(f[1], stride) for f in frames]
    surf = {}
    pairs = []
    for ia, a in enumerate(objs):
        cand = [ib for ib, b in enumerate(objs) if b.source_id != a.source_id
                and angle(a.truth.camera.R, b.truth.camera.R) <= max_angle]
        if not cand:
            continue
        ga = grids[ia]
        orig = ga / frames[ia][2] + frames[ia][3]
        Xa = _surface_at(np.asarray(a.truth.visible_points, np.float64), orig)
        okA = np.flatnonzero(np.isfinite(Xa).all(1))
        for t in np.sort(rng.choice(len(cand), size=min(pairs_per_object, len(cand)), replace=False)):
            ib = cand[int(t)]
            if ib not in surf:
                surf[ib] = VisibleSurface(objs[ib])
            sb = surf[ib]
            fit = fit_keypoints_3d(a.truth.keypoints_3d, sb.keypoints_3d)
            if fit is None or len(okA) == 0:
                continue
            sel = okA[rng.choice(len(okA), size=min(points_per_pair, len(okA)), replace=False)]
            pix, dist = sb.nearest(fit(Xa[sel]))
            g = (pix - frames[ib][3]) * frames[ib][2]
            gb = grids[ib]
            d2 = ((g[:, None, :] - gb[None, :, :]) ** 2).sum(-1)
            near = np.argmin(d2, axis=1)
            good = (dist <= visible_tol * sb.diagonal) & (np.sqrt(d2[np.arange(len(g)), near]) <= 0.75 * stride)
            if good.sum() >= 4:
                pairs.append((ia, ib, ga[sel[good]], near[good]))
    return pairs, grids


def train(a) -> dict:
    torch, _, F = _torch()
    from vvn.collection import load_collection
    from vvn.evaluate.protocol import split_by_source

    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    objs = []
    used = []
    for path in a.train:
        col = load_collection(path)
        if a.all_models:
            keep = list(col.instances)
        else:
            split = split_by_source(col, 0.2, a.split_seed)
            ids = set(split.train)
            keep = [i for i in col.instances if i.id in ids]
        if any(i.truth is None for i in keep):
            raise SystemExit(f"{path}: instance {next(i.id for i in keep if i.truth is None)} has no ground truth "
                             "(the CNN descriptor trains on renders with truth: a procedural or CAD collection)")
        used.append({"collection": path, "models": sorted({i.source_id for i in keep}), "instances": len(keep)})
        for i in keep:
            objs.append(i)
            objs.append(col.mirrored(i))
    frames = [frame(o) for o in objs]
    pairs, grids = truth_pairs(objs, frames, rng, a.max_angle, a.pairs_per_object, a.points_per_pair, a.stride)
    print(f"{len(objs)} objects, {len(pairs)} pairs, {sum(len(p[3]) for p in pairs)} matches", file=sys.stderr, flush=True)
    model = build_model(a.dim, a.channels)
    opt = torch.optim.Adam(model.parameters(), lr=a.lr)
    steps = a.epochs * math.ceil(len(pairs) / a.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=steps, pct_start=0.1)
    log = []
    t0 = time.perf_counter()
    for ep in range(a.epochs):
        order = rng.permutation(len(pairs))
        tot, acc, n = 0.0, 0.0, 0
        model.train()
        for s in range(0, len(order), a.batch):
            chunk = [pairs[k] for k in order[s:s + a.batch]]
            idx = sorted({p[0] for p in chunk} | {p[1] for p in chunk})
            where = {o: k for k, o in enumerate(idx)}
            fr = []
            for o in idx:  # photometric jitter: gain and offset of the object's grey levels
                img, m, _, _ = frames[o]
                gain, off = rng.uniform(0.7, 1.3), rng.uniform(-0.15, 0.15)
                fr.append((np.where(m, np.clip(img * gain + off, 0.05, 1.0), 0.0).astype(np.float32), m))
            x = batch_tensor(fr)
            f = model(x)
            loss = 0.0
            for ia, ib, u, tgt in chunk:
                da = sample(f[where[ia]], u, x.shape[-2:])
                db = sample(f[where[ib]], grids[ib], x.shape[-2:])
                logits = da @ db.T / a.tau
                t = torch.as_tensor(tgt)
                if a.sigma > 0:  # soft targets: a Gaussian of sigma grid steps about the truth match
                    gb = torch.as_tensor(grids[ib], dtype=torch.float32)
                    d2 = ((gb[None, :, :] - gb[t][:, None, :]) ** 2).sum(-1) / (a.sigma * a.stride) ** 2
                    q = torch.softmax(-0.5 * d2, dim=1)
                    loss = loss - (q * torch.log_softmax(logits, 1)).sum(1).mean()
                else:
                    loss = loss + F.cross_entropy(logits, t)
                acc += float((logits.argmax(1) == t).float().mean())
            loss = loss / len(chunk)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tot += float(loss.detach()) * len(chunk)
            n += len(chunk)
        log.append({"epoch": ep + 1, "loss": round(tot / n, 4), "top1": round(acc / n, 4),
                    "seconds": round(time.perf_counter() - t0, 1)})
        print(json.dumps(log[-1]), file=sys.stderr, flush=True)
    rec = {"dim": a.dim, "channels": a.channels, "stride": a.stride, "max_angle": a.max_angle, "tau": a.tau, "sigma": a.sigma,
           "epochs": a.epochs, "seed": a.seed, "split_seed": a.split_seed, "train": used, "pairs": len(pairs),
           "matches": int(sum(len(p[3]) for p in pairs)), "log": log}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "cnn_descriptor.pt.tmp"
    torch.save({"state": model.state_dict(), "record": rec}, tmp)
    tmp.replace(out / "cnn_descriptor.pt")
    return rec


def load_model(path):
    torch, _, _ = _torch()
    z = torch.load(path, weights_only=False)
    r = z["record"]
    model = build_model(r["dim"], r["channels"])
    model.load_state_dict(z["state"])
    model.eval()
    return model, r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", nargs="+", required=True, help="collections with truth (their TRAINING split only)")
    ap.add_argument("--all-models", action="store_true", help="every model of --train (collections no evaluation uses)")
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--dim", type=int, default=32)
    ap.add_argument("--channels", type=int, default=24)
    ap.add_argument("--stride", type=int, default=6, help="grid step of the candidate points in B")
    ap.add_argument("--max-angle", type=float, default=90.0)
    ap.add_argument("--pairs-per-object", type=int, default=8)
    ap.add_argument("--points-per-pair", type=int, default=64)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--tau", type=float, default=0.07)
    ap.add_argument("--sigma", type=float, default=1.0, help="soft targets' spread in grid steps (0: the one nearest)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(json.dumps(train(a), indent=1))


if __name__ == "__main__":
    main()
