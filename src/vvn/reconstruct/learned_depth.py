"""A learned monocular depth: a small U-Net trained on renders of the network's TRAINING models
(beyond the paper; issue 13).

Depth transfer (:mod:`.depth_transfer`) showed that a second estimate of the target's visible
depth pays, and its ORACLE (the test object's true depth) that the ceiling is large
(docs/fidelity.md section 2j). This stage learns that estimate from the network's own training
models:

1. **Data** (:func:`training_views`, :func:`depth_maps`): every model of the network's collection
   rendered again from ``views`` new viewpoints by the collection's own generator (procedural
   classes or CAD meshes; another seed than the collection's), each render's image and mask
   resampled into the mask's bounding box on a ``size`` x ``size`` grid (:func:`box_input`, RGB / 255
   and the mask), and its TRUE depth there (``s (R X)_z`` in pixels, over the box height, median
   removed; NaN off the object). Truth of the TRAINING models only: the network's collection holds
   no test model.
2. **Model** (:func:`train_depth_net`, needs PyTorch: ``pip install 'vvn[learned-depth]'``): a
   4-level U-Net (``channels``, 2, 4, 8 times as many per level; two 3 x 3 convolutions with batch
   norm and ReLU per level, 2 x 2 max-pooling down, 2 x 2 transposed convolutions up, skip
   connections), input RGB + mask, output the depth map. Loss: the L1 error over the mask after
   removing each map's mean (depth has no origin). Every map and its horizontal mirror; Adam, batch
   32, seeded. The trained weights, batch norm folded into the convolutions, are stored as plain
   arrays (:class:`DepthNet`, ``NET/depth_net.npz``).
3. **Inference** (:func:`forward`, :func:`predict_depth`): NumPy only (no PyTorch at test time):
   the map of the target's image and mask, read at its grid points, times its box height.
4. **Fusion**: ``ReconstructionSettings.learned_depth`` = W moves every target point W of the way
   to it along the camera axis (:func:`vvn.reconstruct.depth_transfer.fuse_depth`, the gaps' median
   removed); the mirror points stay as solved by default (``learned_depth_mirror``: on the tuning
   car as good as following or reflecting the target points: docs/fidelity.md sections 2j, 2l).
   ``learned_depth = "auto"`` (the default since session 13) weighs the two estimates by their
   errors, per target: W = 1 - n / var(gap) in [0, 1] (:func:`auto_weight`), with n the net's mean
   squared depth error on a seeded sample of the NETWORK's images (renders of its training models,
   their true depth: :func:`network_depth_error`, cached in ``NET/depth_net_error.json``) and
   var(gap) the variance of the gap between the net's depth and the reconstruction's on the target
   itself (their errors' variances add when independent). The net is the network's
   ``depth_net.npz`` when it was trained on none of the network's models (its error there is then
   measured out of sample), else the class prior (:func:`auto_depth_net`); without either, without
   truth in the network's collection (photographs), or when the net's depth correlates less than
   ``AUTO_MIN_CORRELATION`` (0.9) with the truth on the network's images (out of its domain: there
   its errors follow the reconstruction's and the shares hurt on average, as on the CAD cars), it is off.
5. **Class prior** (:func:`learn_procedural_depth`, :func:`install_depth_net`): a net trained on
   procedural models only (another seed than the network's collection) serves any network of its
   class; the package ships one for the car (:func:`packaged_prior`), which the automatic weight uses. A
   net serves a network when it was trained on the network's class, on none but its models and on
   no procedural model of its collection's seed (:func:`depth_net_refusal`): the network's
   collection holds no test model.

Chosen on the procedural tuning car (docs/fidelity.md section 2j, session 10's diagnostic
``benchmarks/diag_depth_cnn.py``): 40 views per model, 12 epochs, W = 1. It helps where the class has
many training models (procedural cars: acceptance Chamfer -29%, depth scale 0.99) and not where it
has a few meshes (CAD sets) or thin parts (chairs), and a net trained on one class is useless on
another. The automatic weight (the default since session 13; docs/fidelity.md section 2m, chosen on
the two procedural tuning cars and a CAD tuning car) keeps most of the gain where the net is good,
and its gate keeps it off where the net is out of its domain.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import VvnError

__all__ = ["NET_FILE", "ERROR_FILE", "AUTO_MIN_CORRELATION", "SIZE", "AutoDepth", "network_depth_error",
           "auto_depth_net", "auto_weight", "DepthMaps", "DepthNet", "box_input", "depth_maps", "training_views",
           "procedural_views", "train_depth_net", "forward", "predict_depth", "network_models", "learn_network_depth",
           "ensure_depth_net", "load_depth_net", "learn_procedural_depth", "prior_info", "packaged_prior", "install_depth_net", "depth_net_refusal",
           "check_unseen", "collection_depth_error", "maps_depth_error", "prior_serves_collection"]

#: the trained net's file in a network directory
NET_FILE = "depth_net.npz"
#: the cache of :func:`network_depth_error` in a network directory
ERROR_FILE = "depth_net_error.json"
#: network images the automatic weight measures the net's error on
ERROR_SAMPLE = 64
#: the automatic weight is used only for a net whose depth correlates at least this much with the
#: truth on the network's images (mean per image); chosen on the three tuning sets (docs/fidelity.md
#: section 2m: the procedural tuning cars 0.98 and 0.99 on, the CAD tuning car 0.76 off; any value
#: in (0.77, 0.98) chooses the same)
AUTO_MIN_CORRELATION = 0.9
#: side of the box-resampled input and output maps (a multiple of 8)
SIZE = 64
_LEVELS = ("e1", "e2", "e3", "e4")
_UP = (("u3", "d3"), ("u2", "d2"), ("u1", "d1"))


@dataclass(frozen=True)
class DepthMaps:
    """Training maps in box coordinates.

    Attributes
    ----------
    x : (n, S, S, 4) float32 RGB / 255 and the mask.
    depth : (n, S, S) float32 true depth over the box height, median removed; 0 where not valid.
    valid : (n, S, S) bool the object's pixels with a finite depth.
    """

    x: np.ndarray
    depth: np.ndarray
    valid: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.x)
        if self.x.ndim != 4 or self.x.shape[3] != 4 or self.depth.shape != self.x.shape[:3] \
                or self.valid.shape != self.x.shape[:3]:
            raise VvnError(f"depth maps: x {self.x.shape}, depth {self.depth.shape}, valid {self.valid.shape} "
                           "do not agree (want (n, S, S, 4), (n, S, S), (n, S, S))")
        if n == 0:
            raise VvnError("depth maps: no training map")


@dataclass(frozen=True)
class DepthNet:
    """A trained U-Net as plain arrays (batch norm folded in).

    Attributes
    ----------
    params : ``"<block>.<k>.w"`` (O, C, 3, 3) / ``.b`` (O,) for the two convolutions ``k`` = 0, 1 of
        each block ``e1``-``e4``, ``d3``-``d1``; ``"<u>.w"`` (C, O, 2, 2) / ``.b`` (O,) for the transposed
        convolutions ``u3``-``u1``; ``"out.w"`` (1, C, 1, 1) / ``out.b`` (1,).
    size : input side S.
    info : how it was trained (views, epochs, seed, maps, models, the loss per epoch).
    """

    params: dict
    size: int = SIZE
    info: dict = field(default_factory=dict)

    def save(self, path: str | os.PathLike) -> None:
        """Write to ``path`` (.npz) through a temporary name."""
        import json

        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, __size=np.int64(self.size), __info=np.array(json.dumps(self.info)),
                            **{k: np.asarray(v, np.float32) for k, v in self.params.items()})
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "DepthNet":
        import json

        try:
            with np.load(path) as z:
                params = {k: z[k] for k in z.files if not k.startswith("__")}
                size, info = int(z["__size"]), json.loads(str(z["__info"]))
        except (OSError, KeyError, ValueError) as e:
            raise VvnError(f"{path}: not a depth net ({e})") from None
        need = {f"{b}.{k}.{p}" for b in _LEVELS + tuple(d for _, d in _UP) for k in (0, 1) for p in "wb"} \
            | {f"{u}.{p}" for u, _ in _UP for p in "wb"} | {"out.w", "out.b"}
        if not need <= set(params) or size % 8:
            raise VvnError(f"{path}: not a depth net (missing {sorted(need - set(params))[:3]}, size {size})")
        return cls(params, size, info)


def box_input(image: np.ndarray, mask: np.ndarray, size: int = SIZE):
    """``(x (size, size, 4) float32, box (x0, y0, x1, y1))``: ``image`` (H, W, 3) uint8 / 255 and
    ``mask`` (H, W) sampled at the centres of a size x size grid over the mask's bounding box
    (:func:`vvn.reconstruct.depth_transfer.box_grid`)."""
    from .depth_transfer import box_grid

    yi, xi, box = box_grid(mask, size)
    m = np.asarray(mask, bool)[np.ix_(yi, xi)]
    img = np.asarray(image)[np.ix_(yi, xi)].astype(np.float32) / 255
    return np.concatenate([img, m[..., None].astype(np.float32)], -1), box


def depth_maps(instances, size: int = SIZE) -> DepthMaps:
    """The training maps of ``instances`` (each with truth): :func:`box_input` and the true depth
    there over the box height, median removed."""
    from .depth_transfer import box_grid

    X, D, M = [], [], []
    for inst in instances:
        if inst.truth is None:
            raise VvnError(f"instance {inst.id}: no truth (the learned depth trains on renders)")
        x, _ = box_input(inst.image, inst.mask, size)
        yi, xi, (x0, y0, x1, y1) = box_grid(inst.mask, size)
        d = (inst.truth.depth.astype(np.float64) * float(inst.truth.camera.s))[np.ix_(yi, xi)]
        ok = np.asarray(inst.mask, bool)[np.ix_(yi, xi)] & np.isfinite(d)
        if ok.sum() < 3:
            continue
        d = np.where(ok, (d - np.median(d[ok])) / (y1 - y0), 0.0)
        X.append(x)
        D.append(d.astype(np.float32))
        M.append(ok)
    if not X:
        raise VvnError("depth maps: no instance with a visible surface")
    return DepthMaps(np.array(X), np.array(D), np.array(M))


def training_views(collection, views: int = 40, seed: int = 11, progress: bool = False) -> list:
    """Renders of every model of ``collection`` (its source ids) from ``views`` new viewpoints.

    The collection's own generator is run again (its ``meta``): procedural classes by
    :func:`vvn.sources.procedural.make_procedural_collection` with the collection's seed (model k's
    shape derives from (seed, k), so the same models; ``views`` viewpoints per model, as the
    generator deals them), CAD by :func:`vvn.sources.cad.make_cad_collection` with ``seed`` and the
    collection's viewpoint ranges. Only the collection's models are kept (the generators make every
    model of the parent collection, a split's test models too; those renders are dropped unread,
    their truth never reaches the training). Other collections
    (photographs, imported ones) cannot be rendered again: an error says so.
    """
    meta = collection.meta or {}
    src = meta.get("source")
    keep = {inst.source_id for inst in collection.instances}
    if src == "procedural":
        from ..sources.procedural import make_procedural_collection

        col = make_procedural_collection(meta["class"], int(meta["models"]) * views, seed=int(meta["seed"]),
                                         views_per_model=views, progress=progress, **(meta.get("view_ranges") or {}))
    elif src == "cad":
        from ..sources.cad import make_cad_collection

        mesh = Path(meta["mesh_path"])
        if not mesh.exists():
            raise VvnError(f"{mesh}: the CAD collection's meshes are missing (the learned depth renders them again)")
        col = make_cad_collection(mesh, collection.class_name, views, seed=seed, progress=progress,
                                  azimuth=tuple(meta["azimuth"]), elevation=tuple(meta["elevation"]),
                                  theta_sd=meta["theta_sd"], theta_max=meta["theta_max"])
    else:
        raise VvnError(f"the learned depth trains on renders of the network's models; a {src or 'imported'!r} "
                       "collection cannot be rendered again (procedural or CAD collections only)")
    out = [inst for inst in col.instances if inst.source_id in keep]
    if not out:
        raise VvnError("the learned depth: no render of the network's models")
    return out


def procedural_views(class_name: str, models: int, views: int = 40, seed: int = 1011, progress: bool = False) -> list:
    """Renders of ``models`` procedural models of ``class_name`` (:mod:`vvn.sources.procedural`, seed
    ``seed``: other models than any collection made with another seed), ``views`` each: more shapes to
    learn from than a few CAD meshes give."""
    from ..sources.procedural import PROCEDURAL_CLASSES, make_procedural_collection

    if class_name not in PROCEDURAL_CLASSES:
        raise VvnError(f"no procedural {class_name!r} models to learn the depth from (classes: "
                       f"{', '.join(PROCEDURAL_CLASSES)})")
    return make_procedural_collection(class_name, models * views, seed=seed, views_per_model=views,
                                      progress=progress).instances


# ---------------------------------------------------------------- inference (NumPy)

def _conv3(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(O, H, W) 3 x 3 cross-correlation of ``x`` (C, H, W), zero padding 1."""
    C, H, W = x.shape
    p = np.pad(x, ((0, 0), (1, 1), (1, 1)))
    cols = np.lib.stride_tricks.sliding_window_view(p, (3, 3), axis=(1, 2))  # (C, H, W, 3, 3)
    cols = cols.transpose(1, 2, 0, 3, 4).reshape(H * W, C * 9)
    return (cols @ w.reshape(len(w), -1).T + b).T.reshape(len(w), H, W)


def _up2(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(O, 2H, 2W) 2 x 2 stride-2 transposed convolution of ``x`` (C, H, W) with ``w`` (C, O, 2, 2)."""
    C, H, W = x.shape
    y = np.einsum("chw,coab->ohawb", x, w)  # (O, H, 2, W, 2)
    return y.reshape(w.shape[1], 2 * H, 2 * W) + b[:, None, None]


def _block(p: dict, name: str, x: np.ndarray) -> np.ndarray:
    for k in (0, 1):
        x = np.maximum(_conv3(x, p[f"{name}.{k}.w"], p[f"{name}.{k}.b"]), 0)
    return x


def _pool(x: np.ndarray) -> np.ndarray:
    C, H, W = x.shape
    return x.reshape(C, H // 2, 2, W // 2, 2).max((2, 4))


def forward(net: DepthNet, x: np.ndarray) -> np.ndarray:
    """(S, S) the depth map of ``x`` (S, S, 4) (:func:`box_input`), in box heights, origin arbitrary."""
    p = net.params
    h = np.asarray(x, np.float32).transpose(2, 0, 1)
    if h.shape != (4, net.size, net.size):
        raise VvnError(f"depth net input must be ({net.size}, {net.size}, 4), got {np.shape(x)}")
    skips = []
    for i, name in enumerate(_LEVELS):
        h = _block(p, name, h if i == 0 else _pool(h))
        skips.append(h)
    for (u, d), skip in zip(_UP, skips[-2::-1]):
        h = _block(p, d, np.concatenate([_up2(h, p[f"{u}.w"], p[f"{u}.b"]), skip]))
    return (np.tensordot(p["out.w"][:, :, 0, 0], h, 1) + p["out.b"][:, None, None])[0]


def predict_depth(net: DepthNet, image: np.ndarray, mask: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(K,) the learned depth at pixels ``positions`` (K, 2) of ``image`` (original pixels, x then
    y), in pixels; its origin is arbitrary (depth up to an offset)."""
    x, (x0, y0, x1, y1) = box_input(image, mask, net.size)
    D = forward(net, x)
    pos = np.asarray(positions, np.float64)
    S = net.size
    gx = np.clip(((pos[:, 0] - x0) / (x1 - x0) * S).astype(np.int64), 0, S - 1)
    gy = np.clip(((pos[:, 1] - y0) / (y1 - y0) * S).astype(np.int64), 0, S - 1)
    return D[gy, gx].astype(np.float64) * (y1 - y0)


# ---------------------------------------------------------------- training (PyTorch)

def _torch():
    try:
        import torch
    except ImportError:
        raise VvnError("training the learned depth needs PyTorch: pip install 'vvn[learned-depth]' "
                       "(or pip install torch)") from None
    return torch


def _torch_unet(channels: int):
    torch = _torch()
    nn = torch.nn

    def block(i, o):
        return nn.Sequential(nn.Conv2d(i, o, 3, padding=1), nn.BatchNorm2d(o), nn.ReLU(),
                             nn.Conv2d(o, o, 3, padding=1), nn.BatchNorm2d(o), nn.ReLU())

    c = channels

    class UNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.e1, self.e2, self.e3, self.e4 = block(4, c), block(c, 2 * c), block(2 * c, 4 * c), block(4 * c, 8 * c)
            self.u3, self.d3 = nn.ConvTranspose2d(8 * c, 4 * c, 2, 2), block(8 * c, 4 * c)
            self.u2, self.d2 = nn.ConvTranspose2d(4 * c, 2 * c, 2, 2), block(4 * c, 2 * c)
            self.u1, self.d1 = nn.ConvTranspose2d(2 * c, c, 2, 2), block(2 * c, c)
            self.out, self.pool = nn.Conv2d(c, 1, 1), nn.MaxPool2d(2)

        def forward(self, x):
            e1 = self.e1(x)
            e2 = self.e2(self.pool(e1))
            e3 = self.e3(self.pool(e2))
            e4 = self.e4(self.pool(e3))
            d3 = self.d3(torch.cat([self.u3(e4), e3], 1))
            d2 = self.d2(torch.cat([self.u2(d3), e2], 1))
            return self.out(self.d1(torch.cat([self.u1(d2), e1], 1)))[:, 0]

    return UNet()


def _fold(module) -> dict:
    """The arrays of a trained (eval-mode) :func:`_torch_unet`, batch norm folded into the convolutions."""
    out = {}
    for name in _LEVELS + tuple(d for _, d in _UP):
        seq = getattr(module, name)
        for k, (conv, bn) in enumerate(((seq[0], seq[1]), (seq[3], seq[4]))):
            g = (bn.weight / (bn.running_var + bn.eps).sqrt()).detach().numpy()
            out[f"{name}.{k}.w"] = conv.weight.detach().numpy() * g[:, None, None, None]
            out[f"{name}.{k}.b"] = (conv.bias.detach().numpy() - bn.running_mean.numpy()) * g + bn.bias.detach().numpy()
    for u, _ in _UP:
        out[f"{u}.w"] = getattr(module, u).weight.detach().numpy().copy()
        out[f"{u}.b"] = getattr(module, u).bias.detach().numpy().copy()
    out["out.w"] = module.out.weight.detach().numpy().copy()
    out["out.b"] = module.out.bias.detach().numpy().copy()
    return {k: v.astype(np.float32) for k, v in out.items()}


def train_depth_net(maps: DepthMaps, epochs: int = 12, seed: int = 11, channels: int = 24, batch: int = 32,
                    lr: float = 1e-3, threads: int | None = None, progress: bool = False,
                    info: dict | None = None) -> DepthNet:
    """Train the U-Net on ``maps`` and their horizontal mirrors (needs PyTorch; CPU).

    Loss: mean over the valid pixels of ``|(p - mean p) - (d - mean d)|`` per map (means over its
    valid pixels); Adam with learning rate ``lr``, ``batch`` maps per step, ``epochs`` passes in a
    seeded order; weights seeded by ``seed``. ``threads`` sets PyTorch's CPU threads (None: its
    default). Returns the :class:`DepthNet` (``info`` recorded with the loss per epoch).
    """
    torch = _torch()
    if epochs < 1 or channels < 1 or batch < 1:
        raise VvnError(f"learned depth: epochs, channels and batch must be >= 1, got {epochs}, {channels}, {batch}")
    if maps.x.shape[1] % 8:
        raise VvnError(f"learned depth: the map side must be a multiple of 8, got {maps.x.shape[1]}")
    old = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        torch.manual_seed(seed)
        x = torch.tensor(maps.x).permute(0, 3, 1, 2)
        d, m = torch.tensor(maps.depth), torch.tensor(maps.valid)
        x, d, m = torch.cat([x, x.flip(3)]), torch.cat([d, d.flip(2)]), torch.cat([m, m.flip(2)])
        net = _torch_unet(channels)
        opt = torch.optim.Adam(net.parameters(), lr)
        g = torch.Generator().manual_seed(seed)

        def centred(p, w):
            w = w.float()
            return p - ((p * w).sum((1, 2)) / w.sum((1, 2)).clamp(min=1))[:, None, None]

        curve, t0 = [], time.perf_counter()
        for ep in range(epochs):
            net.train()
            perm, total = torch.randperm(len(x), generator=g), 0.0
            for i in range(0, len(x), batch):
                b = perm[i:i + batch]
                if len(b) < 2:
                    continue  # batch norm needs two maps
                loss = ((centred(net(x[b]), m[b]) - centred(d[b], m[b])).abs() * m[b]).sum() / m[b].sum().clamp(min=1)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(b)
            curve.append(total / len(x))
            if progress:
                print(f"learned depth: epoch {ep + 1}/{epochs}, loss {curve[-1]:.4f} "
                      f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
        net.eval()
        params = _fold(net)
    finally:
        torch.set_num_threads(old)
    meta = dict(info or {}, epochs=epochs, seed=seed, channels=channels, batch=batch, lr=lr, maps=len(maps.x),
                loss=[round(v, 6) for v in curve], seconds=round(time.perf_counter() - t0, 1))
    return DepthNet(params, int(maps.x.shape[1]), meta)


# ---------------------------------------------------------------- the network's net

def network_models(net_dir: str | os.PathLike) -> tuple[str, list[str]]:
    """``(class, sorted model ids)`` of a stored network's collection: what its learned depth must
    have been trained on (the net depends on the models, not on the graph or its features)."""
    cls, models, _ = _network_collection(net_dir)
    return cls, models


def _network_collection(net_dir) -> tuple[str, list[str], dict]:
    """``(class, sorted model ids, the collection's meta)`` of a stored network, read once."""
    from ..collection import read_manifest
    from ..network.model import read_network_settings

    st = read_network_settings(net_dir)
    cdir = st.get("collection")
    if not cdir or not Path(cdir).is_dir():
        raise VvnError(f"{net_dir}: the network's collection {cdir!r} is missing (the learned depth trains on "
                       "renders of its models)")
    man = read_manifest(cdir)
    models = sorted({str(e.get("source_id", e["id"])) for e in man["instances"]})
    return str(st.get("class", "")), models, man.get("meta") or {}


def learn_network_depth(net_dir: str | os.PathLike, views: int = 40, epochs: int = 12, seed: int = 11,
                        channels: int = 24, procedural: int = 0, threads: int | None = None, overwrite: bool = False,
                        progress: bool = True) -> Path:
    """Train the learned depth of a stored network on renders of its models; write ``NET/depth_net.npz``.

    The network's collection (``Network.settings["collection"]``) must be procedural or CAD renders
    (:func:`training_views`). ``procedural`` > 0 adds that many procedural models of the network's
    class (:func:`procedural_views` with seed ``1000 + seed``, ``views`` each; refused when the
    network's own collection is procedural with that seed: its models, a split's test models
    among them, would come back). An existing file made with the same settings is kept, one made
    with others is refused, unless ``overwrite``. Returns the file's path.
    """
    from ..collection import load_collection
    from ..network.model import read_network_settings

    cls, models = network_models(net_dir)
    out = Path(net_dir) / NET_FILE
    want = {"views": views, "epochs": epochs, "seed": seed, "channels": channels, "procedural": procedural,
            "class": cls, "models": models}
    if out.is_file() and not overwrite:
        old = DepthNet.load(out).info
        if all(old.get(k) == v for k, v in want.items()):
            return out
        raise VvnError(f"{out}: a learned depth trained with other settings or on other models (use --overwrite "
                       "to replace it)")
    col = load_collection(read_network_settings(net_dir)["collection"], with_truth=False)
    if progress:
        print(f"learned depth: rendering {views} views of each of the network's "
              f"{len({i.source_id for i in col.instances})} models", file=sys.stderr, flush=True)
    meta = col.meta or {}
    if procedural > 0 and meta.get("source") == "procedural" and int(meta.get("seed", -1)) == 1000 + seed:
        raise VvnError(f"{net_dir}: the network's collection is procedural with seed {1000 + seed}, the seed of the "
                       "extra procedural models: choose another --seed")
    insts = training_views(col, views, seed, progress=progress)
    if procedural > 0:
        insts = insts + procedural_views(col.class_name, procedural, views, seed=1000 + seed, progress=progress)
    maps = depth_maps(insts)
    dnet = train_depth_net(maps, epochs=epochs, seed=seed, channels=channels, threads=threads, progress=progress,
                           info=want)
    dnet.save(out)
    return out


def ensure_depth_net(net_dir: str | os.PathLike, progress: bool = True) -> Path:
    """``NET/depth_net.npz`` as it is when it may serve this network (:func:`depth_net_refusal`;
    whatever its training settings: ``vvn network learn-depth`` chose them, or a net of another
    network on the same models, or a class prior, was installed), else trained with the defaults."""
    f = Path(net_dir) / NET_FILE
    if f.is_file() and depth_net_refusal(DepthNet.load(f), net_dir) is None:
        return f
    return learn_network_depth(net_dir, overwrite=True, progress=progress)


def depth_net_refusal(dn: DepthNet, net_dir) -> str | None:
    """Why ``dn`` may not serve the network in ``net_dir`` (None: it may). The network's collection
    holds no test model (a split's test models are left out of it), so a net trained on its models
    or a part of them, and on procedural models of another seed, has seen no test model."""
    cls, models, meta = _network_collection(net_dir)
    if dn.info.get("class", cls) != cls:
        return f"trained on another class ({dn.info.get('class')!r}, the network's {cls!r})"
    if not set(dn.info.get("models", [])) <= set(models):
        return "trained on other models than this network's"
    pseed = _seen_procedural_seed(dn, meta)
    if pseed is not None:
        return f"trained on procedural models of seed {pseed}, the network's own collection's"
    return None


def _seen_procedural_seed(dn: DepthNet, meta: dict) -> int | None:
    """The seed of the procedural models ``dn`` was trained on (``--procedural``: 1000 + its seed)
    when it is the seed of the procedural collection of the same class that ``meta`` describes."""
    pseed = int(dn.info.get("procedural_seed", 1000 + int(dn.info.get("seed", 11))))
    same = meta.get("source") == "procedural" and int(meta.get("seed", -1)) == pseed \
        and meta.get("class", dn.info.get("class")) == dn.info.get("class")
    return pseed if int(dn.info.get("procedural", 0)) > 0 and same else None


def check_unseen(dn: DepthNet, collection, name: str) -> None:
    """Raise when the net was trained on models of a TEST collection (``vvn eval recon --test``:
    its models are not the network's): the same procedural seed and class, or a model it named."""
    meta = collection.meta or {}
    pseed = _seen_procedural_seed(dn, meta)
    if pseed is not None:
        raise VvnError(f"{name}: the learned depth was trained on procedural models of seed {pseed}, this test "
                       "collection's own: reconstruct it with another net or without --learned-depth")
    seen = set(dn.info.get("models", [])) & {i.source_id for i in collection.instances}
    if seen and meta.get("source") == "cad":  # CAD model ids are the meshes' names: the same models
        raise VvnError(f"{name}: the learned depth was trained on this test collection's models {sorted(seen)[:3]}")


def learn_procedural_depth(class_name: str, models: int = 100, views: int = 40, epochs: int = 12, seed: int = 11,
                           channels: int = 24, threads: int | None = None, progress: bool = True) -> DepthNet:
    """A class prior: the U-Net trained on renders of ``models`` procedural models of ``class_name``
    only (:func:`procedural_views`, seed ``1000 + seed``; ``views`` each), no network's models.

    It serves any network of the class whose collection is not procedural with that seed
    (:func:`install_depth_net`); the package carries one for the car (:func:`packaged_prior`,
    ``benchmarks/make_depth_prior.py``)."""
    insts = procedural_views(class_name, models, views, seed=1000 + seed, progress=progress)
    maps = depth_maps(insts)
    return train_depth_net(maps, epochs=epochs, seed=seed, channels=channels, threads=threads, progress=progress,
                           info=prior_info(class_name, models, views, epochs, seed, channels))


def prior_info(class_name: str, models: int, views: int, epochs: int, seed: int, channels: int = 24, **extra) -> dict:
    """The training record of a class prior (procedural models of seed ``1000 + seed`` only, no
    network's model): what :func:`depth_net_refusal` and :func:`check_unseen` read; ``extra`` adds
    fields (a diagnostic's inputs)."""
    return {"views": views, "epochs": epochs, "seed": seed, "channels": channels, "procedural": models,
            "procedural_seed": 1000 + seed, "class": class_name, "models": [], **extra}


def packaged_prior(class_name: str) -> Path | None:
    """The class prior shipped with the package (``vvn/data/depth_prior_<class>.npz``), or None."""
    f = Path(__file__).resolve().parent.parent / "data" / f"depth_prior_{class_name}.npz"
    return f if f.is_file() else None


def install_depth_net(net_dir: str | os.PathLike, source: str | os.PathLike, overwrite: bool = False) -> Path:
    """Copy a trained depth net (another network's ``depth_net.npz`` or a class prior) into the
    network as ``NET/depth_net.npz``, after checking that it may serve it (:func:`depth_net_refusal`).
    An existing file is replaced only with ``overwrite`` (kept when it is the same net)."""
    dn = DepthNet.load(source)
    why = depth_net_refusal(dn, net_dir)
    if why is not None:
        raise VvnError(f"{source}: cannot serve the network {net_dir}: {why}")
    out = Path(net_dir) / NET_FILE
    if out.is_file() and (out.resolve() == Path(source).resolve() or not overwrite):
        if DepthNet.load(out).info == dn.info:
            return out
        raise VvnError(f"{out}: the network has another learned depth (use --overwrite to replace it)")
    import shutil

    tmp = out.with_name(out.name + ".tmp.npz")
    shutil.copyfile(source, tmp)  # the file as it is (no new compression), swapped in whole
    os.replace(tmp, out)
    return out


_NETS: dict[str, DepthNet] = {}  # read once per file version


def load_depth_net(net) -> DepthNet:
    """The learned depth of a stored network (``NET/depth_net.npz``), read once per file version."""
    path = getattr(net, "path", None)
    if path is None:
        raise VvnError("the learned depth needs a stored network (its NET/depth_net.npz)")
    f = Path(path) / NET_FILE
    if not f.is_file():
        raise VvnError(f"{path}: no learned depth ({NET_FILE}); train it with `vvn network learn-depth {path}` "
                       "(networks of rendered collections; needs PyTorch), or install the class prior shipped for "
                       f"cars with `vvn network learn-depth {path} --from packaged`")
    key = f"{f.resolve()}:{f.stat().st_mtime_ns}"
    if key not in _NETS:
        dn = DepthNet.load(f)
        why = depth_net_refusal(dn, path)
        if why is not None:
            raise VvnError(f"{f}: this learned depth cannot serve the network: {why} (run "
                           f"`vvn network learn-depth {path} --overwrite`)")
        _NETS.clear()
        _NETS[key] = dn
    return _NETS[key]


# ---------------------------------------------------------------- the automatic weight

@dataclass(frozen=True)
class AutoDepth:
    """What ``learned_depth = "auto"`` uses on a network (:func:`auto_depth_net`).

    Attributes
    ----------
    net : the depth net, or None (off).
    mse : its mean squared depth error on the network's images, in box heights squared (None: off).
    source : where the net came from: ``"network"`` (NET/depth_net.npz), ``"prior"`` (the packaged
        class prior) or ``""``.
    why_off : why there is none ("" when there is).
    error : :func:`network_depth_error` of the net considered (also when its correlation kept it off),
        or None.
    """

    net: DepthNet | None
    mse: float | None
    source: str = ""
    why_off: str = ""
    error: dict | None = None


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def network_depth_error(net_file: str | os.PathLike, net_dir: str | os.PathLike, sample: int = ERROR_SAMPLE,
                        seed: int = 0, net: DepthNet | None = None) -> dict:
    """The depth error of the net in ``net_file`` on ``sample`` images of the network in ``net_dir``
    (drawn with ``seed`` among its collection's instances with truth: renders of the TRAINING models).

    For every image: the net's map (:func:`forward`) against the true depth map (:func:`depth_maps`),
    over the valid pixels, the error's median removed (depth has no origin). Returns ``{"mse": mean
    squared error in box heights squared, "rms", "correlation": mean per-image correlation, "images",
    "net_sha256"}``, cached in ``NET/depth_net_error.json`` by the net file's hash (written through a
    temporary name; a read-only network is measured again each time). ``net``: the file's net when
    the caller has read it already. Raises when the network's collection is missing or holds no
    truth (photographs).
    """
    import json

    from ..network.model import read_network_settings

    net_dir = Path(net_dir)
    sha = _sha256(Path(net_file))
    cache = net_dir / ERROR_FILE
    key = f"{sha}:{sample}:{seed}"
    old = {}
    if cache.is_file():
        try:
            old = json.loads(cache.read_text())
        except (OSError, ValueError):
            old = {}
        if isinstance(old, dict) and isinstance(old.get(key), dict):
            return old[key]
    cdir = read_network_settings(net_dir).get("collection")
    if not cdir or not Path(cdir).is_dir():
        raise VvnError(f"{net_dir}: the network's collection {cdir!r} is missing (the learned depth's error is "
                       "measured on its images)")
    res = dict(collection_depth_error(DepthNet.load(net_file) if net is None else net, cdir, sample, seed),
               net_sha256=sha)
    try:
        tmp = cache.with_name(cache.name + f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({**(old if isinstance(old, dict) else {}), key: res}, indent=1))
        os.replace(tmp, cache)
    except OSError:
        pass
    return res


def collection_depth_error(dn: DepthNet, collection: str | os.PathLike, sample: int = ERROR_SAMPLE,
                           seed: int = 0) -> dict:
    """:func:`network_depth_error` on a collection directory (its instances with truth; a network's
    collection holds its training models only): ``{"mse", "rms", "correlation", "images"}``."""
    from ..collection import load_collection, read_manifest

    man = read_manifest(collection)
    ids = [e["id"] for e in man["instances"] if isinstance(e, dict) and e.get("truth")]
    if not ids:
        raise VvnError(f"{collection}: no truth (the learned depth's error is measured on renders of the training "
                       "models)")
    rng = np.random.default_rng(seed)
    pick = {ids[i] for i in rng.choice(len(ids), min(sample, len(ids)), replace=False)}
    return maps_depth_error(dn, depth_maps(load_collection(collection, with_truth=True, ids=pick).instances, dn.size))


def maps_depth_error(dn: DepthNet, maps: DepthMaps) -> dict:
    """The net's error on true depth ``maps``: per map, its depth against the truth over the valid
    pixels, the error's median removed; ``{"mse", "rms", "correlation": mean per-map, "images"}``."""
    sq, cor = [], []
    for x, d, v in zip(maps.x, maps.depth, maps.valid):
        p = forward(dn, x)
        e = (p - d)[v]
        sq.append(float(np.mean((e - np.median(e)) ** 2)))
        cor.append(float(np.corrcoef(p[v], d[v])[0, 1]) if v.sum() > 2 and np.std(d[v]) > 0 else float("nan"))
    return {"mse": float(np.mean(sq)), "rms": float(np.sqrt(np.mean(sq))), "correlation": float(np.nanmean(cor)),
            "images": len(sq)}


def prior_serves_collection(collection: str | os.PathLike, class_name: str) -> tuple[bool, str]:
    """Whether the packaged class prior would be the automatic learned depth of a network built on
    ``collection`` (its training split): a prior for the class that saw none of its models (not of
    its procedural seed), truth to measure its error on, and a depth correlation of at least
    :data:`AUTO_MIN_CORRELATION` there (:func:`auto_depth_net`'s gate, on the same sample of images).
    ``(serves, why)``."""
    from ..collection import read_manifest

    prior = packaged_prior(class_name)
    if prior is None:
        return False, f"no learned depth is packaged for {class_name!r}"
    dn = DepthNet.load(prior)
    meta = read_manifest(collection).get("meta") or {}
    if dn.info.get("models"):
        return False, "the packaged prior names CAD models"
    pseed = _seen_procedural_seed(dn, meta)
    if pseed is not None:
        return False, f"the {class_name} prior was trained on procedural models of seed {pseed}, this collection's"
    try:
        err = collection_depth_error(dn, collection)
    except VvnError as e:  # photographs: no truth
        return False, str(e)
    ok = err["correlation"] >= AUTO_MIN_CORRELATION
    return ok, (f"the {class_name} prior correlates {err['correlation']:.2f} with the true depth of the collection's "
                f"images ({'>=' if ok else '<'} {AUTO_MIN_CORRELATION:g})")


_AUTO: dict[str, AutoDepth] = {}


def auto_depth_net(net, class_name: str | None = None) -> AutoDepth:
    """The net and its error for ``learned_depth = "auto"`` on a stored network (read once per file
    versions): ``NET/depth_net.npz`` when it may serve the network (:func:`depth_net_refusal`) and was
    trained on none of its models, else the packaged prior of the network's class when it may serve;
    its error on the network's images by :func:`network_depth_error`. Off (``net`` None, ``why_off``
    says why) without a stored network, a net, or truth in the network's collection, and when the
    net's depth correlates less than :data:`AUTO_MIN_CORRELATION` with the truth there. ``class_name``:
    default the network's ``settings["class"]``."""
    path = getattr(net, "path", None)
    if path is None:
        return AutoDepth(None, None, "", "not a stored network")
    own = Path(path) / NET_FILE
    stamp = lambda f: f"{f}:{f.stat().st_mtime_ns}" if f.is_file() else f"{f}:-"  # noqa: E731
    cls = class_name if class_name is not None else str(net.settings.get("class", ""))
    prior = packaged_prior(cls) if cls else None
    key = f"{Path(path).resolve()}|{stamp(Path(path) / 'settings.json')}|{stamp(own)}|{stamp(prior) if prior else '-'}"
    if key in _AUTO:
        return _AUTO[key]
    try:
        out = _resolve_auto(path, own, prior, cls)
    except VvnError as e:  # a missing collection, an unreadable net: the reconstruction goes on without it
        out = AutoDepth(None, None, "", str(e))
    _AUTO.clear()
    _AUTO[key] = out
    return out


def _resolve_auto(path, own: Path, prior: Path | None, cls: str) -> AutoDepth:
    """:func:`auto_depth_net`'s choice, uncached (VvnError from reading the nets or the collection)."""
    chosen, source, why = None, "", "no learned depth for this network's class"
    if own.is_file():
        dn = DepthNet.load(own)
        refusal = depth_net_refusal(dn, path)
        if refusal is None and not dn.info.get("models"):
            chosen, source = (own, dn), "network"
        else:
            why = (f"{own}: {refusal}" if refusal else f"{own} was trained on the network's own models (its "
                   "error there cannot be measured out of sample; use --learned-depth W)")
    if chosen is None and prior is not None:
        dn = DepthNet.load(prior)
        refusal = depth_net_refusal(dn, path)
        if refusal is None:
            chosen, source = (prior, dn), "prior"
        else:
            why = f"the {cls} prior {refusal}"
    if chosen is None:
        return AutoDepth(None, None, "", why)
    err = network_depth_error(chosen[0], path, net=chosen[1])
    if err["correlation"] >= AUTO_MIN_CORRELATION:
        return AutoDepth(chosen[1], float(err["mse"]), source, "", err)
    what = "the network's net" if source == "network" else f"the {cls} prior"
    return AutoDepth(None, None, "", f"{what} correlates {err['correlation']:.2f} with the true depth of the "
                     f"network's images (< {AUTO_MIN_CORRELATION:g}: outside its domain)", err)


def auto_weight(predicted: np.ndarray, solved: np.ndarray, box_height: float, mse: float) -> float:
    """The share of the way to the learned depth for one target: ``1 - mse / var(gap)`` clipped to
    [0, 1], where gap (K,) = (``predicted`` - ``solved``) / ``box_height`` (pixels: the net's depth and
    the reconstruction's at the target's points; NaN ignored) with its median removed, and ``mse``
    the net's error on the network's images (:func:`network_depth_error`, box heights squared).

    With independent errors of variances n (net) and r (reconstruction) var(gap) = n + r and the
    best share is r / (n + r) = 1 - n / var(gap). 0 when fewer than 3 points or no gap."""
    g = (np.asarray(predicted, np.float64) - np.asarray(solved, np.float64)) / float(box_height)
    g = g[np.isfinite(g)]
    if len(g) < 3:
        return 0.0
    var = float(np.mean((g - np.median(g)) ** 2))
    return float(np.clip(1.0 - float(mse) / var, 0.0, 1.0)) if var > 0 else 0.0
