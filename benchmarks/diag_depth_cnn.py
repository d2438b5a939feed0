"""A small CNN that predicts a view's depth from its image and mask, trained on renders of the TRAINING models (session 10).

DIAGNOSTIC, for TUNING collections (docs/fidelity.md section 2j); needs PyTorch, which the package
does not depend on (``.venv/bin/pip install torch==2.13.0``, the CPU build). Depth transfer from the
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
        [--model FILE.pt] [--load] [--threads 2] [--png FIG --png-objects 4]

Prints one JSON object: {variant: mean scores}, the depth correlation of the reconstruction and of
the CNN with the truth, and the training curve. ``--png`` draws ``--png-objects`` test objects from
the side and from above: the truth, the default reconstruction and the CNN's depth alone (mirror
points as solved); blue = the image's points, red = the mirror's.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

import _diag

SIZE = 64


def box_crop(image: np.ndarray, mask: np.ndarray, depth: np.ndarray | None = None):
    """(SIZE, SIZE, 4) float32 RGB + mask sampled over the mask's box, the box (x0, y0, x1, y1), and
    with ``depth`` (H, W) the depth there over the box height, median removed (NaN off the surface)."""
    from vvn.reconstruct.depth_transfer import box_grid

    yi, xi, (x0, y0, x1, y1) = box_grid(mask, SIZE)
    m = mask[np.ix_(yi, xi)]
    x = np.concatenate([image[np.ix_(yi, xi)].astype(np.float32) / 255, m[..., None].astype(np.float32)], -1)
    if depth is None:
        return x, (x0, y0, x1, y1)
    d = depth[np.ix_(yi, xi)]
    d = np.where(m, (d - np.nanmedian(d[m])) / (y1 - y0), np.nan)
    return x, (x0, y0, x1, y1), d


def training_renders(collection, train_sources, views: int, seed: int):
    """Renders of the training models with truth: (X (n, S, S, 4), depth (n, S, S), valid (n, S, S))."""
    meta = collection.meta or {}
    src = meta.get("source")
    if src == "procedural":
        from vvn.sources.procedural import make_procedural_collection

        col = make_procedural_collection(meta["class"], int(meta["models"]) * views, seed=int(meta["seed"]),
                                         views_per_model=views, progress=False, **(meta.get("view_ranges") or {}))
        # the collection's seed: the same models (model k's seed derives from (seed, k)), other viewpoints
    elif src == "cad":
        from vvn.sources.cad import make_cad_collection

        col = make_cad_collection(meta["mesh_path"], collection.class_name, views, seed=seed, progress=False,
                                  azimuth=tuple(meta["azimuth"]), elevation=tuple(meta["elevation"]),
                                  theta_sd=meta["theta_sd"], theta_max=meta["theta_max"])
    else:
        raise SystemExit(f"{src!r} collections cannot be rendered again (procedural or cad only)")
    keep = set(train_sources)
    X, D, M = [], [], []
    for inst in col.instances:
        if inst.source_id not in keep:
            continue
        x, _, d = box_crop(inst.image, inst.mask, inst.truth.depth.astype(np.float64) * inst.truth.camera.s)
        X.append(x)
        M.append(np.isfinite(d))
        D.append(np.nan_to_num(d).astype(np.float32))
    if not X:
        raise SystemExit("no render of a training model")
    return np.array(X), np.array(D), np.array(M)


def make_net(c: int = 24):
    import torch.nn as nn

    def block(i, o):
        return nn.Sequential(nn.Conv2d(i, o, 3, padding=1), nn.BatchNorm2d(o), nn.ReLU(),
                             nn.Conv2d(o, o, 3, padding=1), nn.BatchNorm2d(o), nn.ReLU())

    class UNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.e1, self.e2, self.e3, self.e4 = block(4, c), block(c, 2 * c), block(2 * c, 4 * c), block(4 * c, 8 * c)
            self.u3, self.d3 = nn.ConvTranspose2d(8 * c, 4 * c, 2, 2), block(8 * c, 4 * c)
            self.u2, self.d2 = nn.ConvTranspose2d(4 * c, 2 * c, 2, 2), block(4 * c, 2 * c)
            self.u1, self.d1 = nn.ConvTranspose2d(2 * c, c, 2, 2), block(2 * c, c)
            self.out, self.pool = nn.Conv2d(c, 1, 1), nn.MaxPool2d(2)

        def forward(self, x):
            import torch

            e1 = self.e1(x)
            e2 = self.e2(self.pool(e1))
            e3 = self.e3(self.pool(e2))
            e4 = self.e4(self.pool(e3))
            d3 = self.d3(torch.cat([self.u3(e4), e3], 1))
            d2 = self.d2(torch.cat([self.u2(d3), e2], 1))
            return self.out(self.d1(torch.cat([self.u1(d2), e1], 1)))[:, 0]

    return UNet()


def _centred(p, m):
    w = m.float()
    return p - ((p * w).sum((1, 2)) / w.sum((1, 2)).clamp(min=1))[:, None, None]


def train(X, D, M, epochs: int, seed: int):
    import torch

    torch.manual_seed(seed)
    x = torch.tensor(X).permute(0, 3, 1, 2)
    d, m = torch.tensor(D), torch.tensor(M)
    x, d, m = torch.cat([x, x.flip(3)]), torch.cat([d, d.flip(2)]), torch.cat([m, m.flip(2)])  # mirrors
    net = make_net()
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    g = torch.Generator().manual_seed(seed)
    curve, t0 = [], time.perf_counter()
    for ep in range(epochs):
        net.train()
        perm, total = torch.randperm(len(x), generator=g), 0.0
        for i in range(0, len(x), 32):
            b = perm[i:i + 32]
            loss = ((_centred(net(x[b]), m[b]) - _centred(d[b], m[b])).abs() * m[b]).sum() / m[b].sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        curve.append(total / len(x))
        print(f"epoch {ep}: loss {curve[-1]:.4f} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    return net.eval(), curve


def predict(net, image, mask, positions: np.ndarray) -> np.ndarray:
    """(K,) the CNN's depth at pixels ``positions`` (K, 2) of the image, in its pixels (no origin)."""
    import torch

    x, (x0, y0, x1, y1) = box_crop(image, mask)
    with torch.no_grad():
        D = net(torch.tensor(x).permute(2, 0, 1)[None])[0].numpy()
    gx = np.clip(((positions[:, 0] - x0) / (x1 - x0) * SIZE).astype(int), 0, SIZE - 1)
    gy = np.clip(((positions[:, 1] - y0) / (y1 - y0) * SIZE).astype(int), 0, SIZE - 1)
    return D[gy, gx] * (y1 - y0)


def main() -> None:
    import torch

    import vvn.evaluate.reconstruction as er
    from diag_transfer import apply

    ap = _diag.parser(__doc__)
    ap.add_argument("--views", type=int, default=40, help="renders per training model")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=11, help="the renders' viewpoints (CAD) and the training")
    ap.add_argument("--model", default=None, help="save the trained weights here (.pt)")
    ap.add_argument("--load", action="store_true", help="load --model instead of training")
    ap.add_argument("--threads", type=int, default=2, help="PyTorch threads")
    ap.add_argument("--png", default=None, help="figure: truth, default and the CNN's depth, side and top")
    ap.add_argument("--png-objects", type=int, default=4)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    prep, al = _diag.prepared(a)
    curve = []
    if a.load:
        net = make_net()
        net.load_state_dict(torch.load(a.model))
        net.eval()
    else:
        X, D, M = training_renders(prep.collection, prep.split.train_sources, a.views, a.seed)
        print(f"{len(X)} renders of {len(prep.split.train_sources)} training models", file=sys.stderr, flush=True)
        net, curve = train(X, D, M, a.epochs, a.seed)
        if a.model:
            torch.save(net.state_dict(), a.model)
    kept = []
    er.evaluate_reconstruction(prep.collection, al, split=prep.split, methods=("full",), settings=_diag.settings(a),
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
