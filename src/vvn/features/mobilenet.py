"""Deep grid features from the ImageNet MobileNetV2 (quantized TFLite, run with ai-edge-litert).

The analogue of the paper's AlexNet conv4 + conv5 (sec. 4.1), as issue 4 asks: the concatenation of
a stride-8 and a stride-16 block, preset ``"s8+s16"`` (default): ``MobilenetV2/expanded_conv_5/add``
(28 x 28 x 32) and ``expanded_conv_12/add`` (14 x 14 x 96), D = 128. Preset ``"s16+s16"`` uses
``expanded_conv_9/add`` (14 x 14 x 64) in place of the stride-8 block, D = 160; AlexNet's conv4 and
conv5 are both at stride 16, so this preset is arguably the closer analogue. A development
measurement with nearest-neighbour keypoint transfer (paper eq. 5, 150-px frames, pairs of different
models less than 30 degrees apart, renders of the shared PASCAL3D+ CAD models; mean error in px, lower
is better) favoured it::

                   car   chair  aeroplane
    s8+s16         72.3  40.2   88.9
    s16+s16        54.1  28.7   54.5

Because those are the renders the evaluation reports on, the default was NOT switched on that
evidence (that would be tuning on the test data); select ``layers="s16+s16"`` explicitly to use it.
The stride-8 block is too local to match across instances; the two stride-16 blocks carry more of
the part's identity. The blocks are the outputs of residual additions (no ReLU), dequantized to float,
sampled at the grid points, and each block is L2-normalised on its own before concatenation (row norm
sqrt(number of blocks)): this keeps the wider block from outweighing the other and makes the
descriptor independent of the blocks' different activation scales, so a matching cost's alpha can be
scaled once per backend.

Input and placement. The network wants one 224 x 224 x 3 uint8 image (quantization 1/128, zero point
128); it cannot be resized (the XNNPACK graph fails to reshape). The preprocessed frame (grey,
background 0, see :mod:`vvn.features.grid`) is copied into all three channels and placed on a black (0)
canvas, so the background the network sees is the paper's black. The frame stays at least ``margin``
px away from the canvas edge where it fits (the convolutions pad with the zero point, i.e. mid grey,
beyond the canvas). Frames wider (or taller) than the canvas are covered by several overlapping tiles
along that axis, spaced so that every grid point is read from the tile where it is most central, with
at least ``context`` px of canvas around it on either side (except where the frame itself ends).
Features near a tile edge therefore see a little less context than they would on one large canvas:
the price of the fixed input size.

Geometry. All stride-2 layers are 3 x 3 convolutions with TensorFlow "SAME" padding on even sizes,
which pads only at the bottom/right (checked in the tests), so cell ``i`` of a stride-``s`` map is
centred on canvas pixel ``s * i + s - 1``; a grid point at canvas coordinate ``c`` is read at map
coordinate ``(c - s + 1) / s``.

Sampling (setting ``sampling``):

* ``"interpolate"`` (default): one pass per tile, and every map is sampled by bilinear interpolation
  between its four nearest cells. The canvas placement puts the grid symmetrically between the cell
  centres of the coarsest map (a stride-8 grid on a stride-16 map: every point a quarter cell from its
  nearest centre, so all points get the same blur, instead of alternating exact and interpolated
  reads, which would make neighbouring descriptors differ in kind). One pass instead of 4 is what keeps
  the benchmark target (<= 60 ms per object); the stride-16 maps are smooth at that scale (their
  receptive fields cover a large part of the object), and across instances interpolated reads matched
  as well as exact ones (CAD car: 56.0 px interpolated, 59.8 px with offsets).
* ``"offsets"``: the paper's method. The frame is passed several times, shifted by the phases needed so
  that every grid point falls exactly on a cell centre of the coarsest selected map in one of the
  passes (then also on a centre of every finer one), and each point is read, without interpolation,
  from its pass. For a stride-8 grid that is 2 x 2 = 4 passes per tile, for a stride-2 grid 8 x 8 = 64.

The interpreter is built once per (weights file, threads) in each process and reused.
"""

from __future__ import annotations

import hashlib
import math
import os
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import VvnError
from .grid import Preprocessed

__all__ = [
    "MobileNetSettings",
    "MobileNetExtractor",
    "resolve_weights",
    "weights_digest",
    "get_extractor",
    "WEIGHTS_ENV",
    "WEIGHTS_FILE",
    "DEFAULT_LAYERS",
    "LAYER_PRESETS",
]

#: Environment variable naming the weights file when no path is given.
WEIGHTS_ENV = "VVN_MOBILENET_WEIGHTS"
#: The expected file name.
WEIGHTS_FILE = "mobilenet_v2_1.0_224_quant.tflite"
_WEIGHTS_HELP = (
    f"pass --weights PATH (Python: weights=PATH) or set {WEIGHTS_ENV}; the file is {WEIGHTS_FILE} "
    "from the public repository github.com/google-coral/test_data (Apache-2.0), nothing is downloaded"
)
#: Named layer sets (the ``layers`` setting takes a name or a tuple of tensor names).
LAYER_PRESETS = {
    # two stride-16 blocks, as AlexNet's conv4 and conv5 both are: the default (see the module docstring)
    "s16+s16": ("MobilenetV2/expanded_conv_9/add", "MobilenetV2/expanded_conv_12/add"),
    # a stride-8 and a stride-16 block
    "s8+s16": ("MobilenetV2/expanded_conv_5/add", "MobilenetV2/expanded_conv_12/add"),
}
DEFAULT_LAYERS = "s8+s16"
#: Grid sampling modes (``sampling`` setting).
SAMPLINGS = ("interpolate", "offsets")
_SAMPLINGS = SAMPLINGS
_CANVAS = 224


@dataclass(frozen=True)
class MobileNetSettings:
    """Settings of the ``mobilenet`` backend.

    Attributes
    ----------
    layers : a preset name ("s8+s16", default; "s16+s16") or the tensor names of the blocks to
        concatenate, in order (stride = 224 / map height); stored resolved to tensor names.
    sampling : "interpolate" (one pass per tile, bilinear on coarse blocks) or "offsets" (shifted
        passes, exact reads; the paper's way).
    margin : min. black border (px) between the frame and the canvas edge where the frame fits.
    context : min. frame context (px) kept on each side of a grid point when tiling wide frames.
    threads : interpreter threads (use worker processes for collections instead).
    """

    layers: str | tuple[str, ...] = DEFAULT_LAYERS
    sampling: str = "interpolate"
    margin: int = 8
    context: int = 16
    threads: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.layers, str):
            layers = LAYER_PRESETS.get(self.layers, (self.layers,))
        else:
            layers = tuple(str(n) for n in self.layers)
        if not layers:
            raise VvnError("mobilenet layers setting is empty")
        object.__setattr__(self, "layers", layers)
        if self.sampling not in _SAMPLINGS:
            raise VvnError(f"mobilenet sampling setting must be one of {_SAMPLINGS}, got {self.sampling!r}")
        for name, lo, hi in (("margin", 0, 64), ("context", 0, 96), ("threads", 1, 256)):
            v = getattr(self, name)
            if int(v) != v or not lo <= v <= hi:
                raise VvnError(f"mobilenet {name} setting must be an integer in [{lo}, {hi}], got {v!r}")
            object.__setattr__(self, name, int(v))

    def to_json(self) -> dict:
        d = asdict(self)
        d["layers"] = list(self.layers)
        del d["threads"]  # does not change the result
        return d


def resolve_weights(weights: str | os.PathLike | None) -> Path:
    """The weights file: ``weights`` if given, else ``$VVN_MOBILENET_WEIGHTS``; VvnError if neither works."""
    if weights is None or str(weights) == "":
        env = os.environ.get(WEIGHTS_ENV, "")
        if not env:
            raise VvnError(f"mobilenet backend needs its weights file: {_WEIGHTS_HELP}")
        weights, origin = env, f"{WEIGHTS_ENV}={env}"
    else:
        origin = str(weights)
    path = Path(weights).expanduser()
    if not path.is_file():
        raise VvnError(f"mobilenet weights {origin}: no such file; {_WEIGHTS_HELP}")
    return path.resolve()


_DIGESTS: dict[tuple[str, int, int], str] = {}


def weights_digest(path: Path) -> str:
    """SHA-256 of the weights file (memoised by path, size and mtime)."""
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _DIGESTS:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        _DIGESTS[key] = h.hexdigest()
    return _DIGESTS[key]


class MobileNetExtractor:
    """A built MobileNetV2 interpreter that samples block activations at grid points.

    Parameters
    ----------
    weights : path of the ``.tflite`` file.
    threads : interpreter threads.
    """

    def __init__(self, weights: Path, threads: int = 1):
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError as exc:  # pragma: no cover - a declared dependency
            raise VvnError(f"the mobilenet backend needs the ai-edge-litert package ({exc})") from None
        self.weights = Path(weights)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "preserve_all_tensors is for debugging" - we need it
                self._it = Interpreter(
                    model_path=str(self.weights), experimental_preserve_all_tensors=True, num_threads=int(threads)
                )
            self._it.allocate_tensors()
        except (ValueError, RuntimeError) as exc:
            raise VvnError(f"mobilenet weights {self.weights}: not a usable TFLite model ({exc})") from None
        inp = self._it.get_input_details()
        if len(inp) != 1 or tuple(inp[0]["shape"]) != (1, _CANVAS, _CANVAS, 3) or inp[0]["dtype"] != np.uint8:
            raise VvnError(f"mobilenet weights {self.weights}: expected one 1x224x224x3 uint8 input")
        self._input = int(inp[0]["index"])
        self._tensors = {d["name"]: d for d in self._it.get_tensor_details()}

    def _layer(self, name: str) -> tuple[int, int, int, float, int]:
        d = self._tensors.get(name)
        if d is None:
            raise VvnError(f"mobilenet weights {self.weights}: no tensor named {name!r} (layers setting)")
        shape = tuple(int(v) for v in d["shape"])
        if len(shape) != 4 or shape[1] != shape[2] or _CANVAS % shape[1]:
            raise VvnError(f"mobilenet layer {name!r} has shape {shape}, not a square feature map")
        scale, zero = d["quantization"]
        return int(d["index"]), _CANVAS // shape[1], shape[3], float(scale or 1.0), int(zero)

    def run(self, canvas: np.ndarray, layers: tuple[str, ...]) -> list[np.ndarray]:
        """Run one pass on a (224, 224) uint8 grey canvas; dequantized maps (h, w, C) float32 per layer."""
        x = np.repeat(np.ascontiguousarray(canvas, dtype=np.uint8)[None, :, :, None], 3, axis=3)
        self._it.set_tensor(self._input, x)
        self._it.invoke()
        out = []
        for name in layers:
            idx, _, _, scale, zero = self._layer(name)
            q = self._it.get_tensor(idx)[0]
            out.append((q.astype(np.float32) - zero) * scale)
        return out

    def __call__(self, pre: Preprocessed, positions: np.ndarray, settings: MobileNetSettings) -> np.ndarray:
        """Descriptors (M, D) float32 at ``positions`` (M, 2) (x, y) in the frame of ``pre``."""
        info = [self._layer(n) for n in settings.layers]
        dims = [c for _, _, c, _, _ in info]
        strides = [s for _, s, _, _, _ in info]
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        M = positions.shape[0]
        out = np.zeros((M, sum(dims)), np.float32)
        if M == 0:
            return out
        H, W = pre.size
        ref, grid = max(strides), _grid_step(positions)
        xs_place, xs_assign = _axis_plan(W, positions[:, 0], settings, ref, grid)
        ys_place, ys_assign = _axis_plan(H, positions[:, 1], settings, ref, grid)
        keys = ys_assign * len(xs_place) + xs_assign
        for key in np.unique(keys):
            sel = np.flatnonzero(keys == key)
            py, px = int(ys_place[key // len(xs_place)]), int(xs_place[key % len(xs_place)])
            maps = self.run(_place(pre.image, px, py), settings.layers)
            c = positions[sel] + (px, py)
            col = 0
            for fmap, s, d in zip(maps, strides, dims):
                out[sel, col:col + d] = _bilinear(fmap, (c - (s - 1)) / s)
                col += d
        col = 0
        for d in dims:  # each block to unit L2 norm
            block = out[:, col:col + d]
            n = np.linalg.norm(block, axis=1, keepdims=True)
            out[:, col:col + d] = block / np.maximum(n, 1e-12)
            col += d
        return out


def _grid_step(positions: np.ndarray) -> int:
    """The step of a regular grid of points (M, 2) (the smallest gap between distinct coordinates)."""
    gaps = [np.diff(np.unique(positions[:, k])) for k in (0, 1)]
    gaps = np.concatenate([g[g > 0] for g in gaps])
    return max(int(round(gaps.min())), 1) if len(gaps) else 1


def _place(frame: np.ndarray, px: int, py: int) -> np.ndarray:
    """(224, 224) uint8 black canvas with ``frame`` pasted so frame pixel (0, 0) is at canvas (px, py)."""
    canvas = np.zeros((_CANVAS, _CANVAS), np.uint8)
    H, W = frame.shape
    y0, y1 = max(py, 0), min(py + H, _CANVAS)
    x0, x1 = max(px, 0), min(px + W, _CANVAS)
    if y0 < y1 and x0 < x1:
        canvas[y0:y1, x0:x1] = frame[y0 - py:y1 - py, x0 - px:x1 - px]
    return canvas


def _axis_plan(
    length: int, coords: np.ndarray, settings: MobileNetSettings, ref: int, grid: int
) -> tuple[np.ndarray, np.ndarray]:
    """Canvas placements along one axis and, for each coordinate, the index of the one it is read from.

    A placement ``p`` puts frame coordinate ``x`` at canvas coordinate ``x + p``. There is one
    placement per tile (several when the frame does not fit the canvas) and per phase: a coordinate
    ``x`` is read exactly when ``x + p`` is a cell centre ``ref * i + ref - 1`` of the ``ref``-strided
    map. In "offsets" mode every coordinate gets a placement of its own phase. In "interpolate" mode
    each tile has one placement, whose phase puts the grid (step ``grid``) symmetrically between the
    cell centres: the smallest coordinate sits ``(ref - grid) // 2`` px past a centre, so for a
    stride-8 grid on a stride-16 map every point is a quarter cell from its nearest centre.
    """
    half = ref // 2
    free = _CANVAS - length  # the frame fits in the canvas iff free >= 0
    resid = np.mod(np.rint((ref - 1) - coords).astype(int), ref)  # p (mod ref) for an exact read
    if settings.sampling == "interpolate" and len(coords):
        shift = (ref - grid) // 2 if grid < ref else 0
        resid = np.full_like(resid, (resid[int(np.argmin(coords))] + shift) % ref)

    def snap(base, r):  # the placement = r (mod ref) nearest to base
        base = np.rint(base).astype(int)
        return base + np.mod(r - base + half, ref) - half

    # one tile, if every needed phase keeps the margin on both sides
    single = snap(np.full(len(np.unique(resid)), free / 2.0), np.unique(resid))
    if len(coords) == 0 or (single.min() >= settings.margin and single.max() <= free - settings.margin):
        tile = np.zeros(len(coords), int)
        bases = np.array([free / 2.0])
    else:
        first, last = settings.margin + half, free - settings.margin - half  # frame start ... frame end at the edges
        step = max(_CANVAS - 2 * settings.context - 2 * half, 1)
        n = 1 + max(math.ceil((first - last) / step), 1)
        bases = np.linspace(first, last, n)
        # the tile where each coordinate is most central
        cb = coords[:, None] + bases[None, :]
        tile = np.argmax(np.minimum(cb, _CANVAS - 1 - cb), axis=1)
    pairs = tile * ref + resid
    uniq, inv = np.unique(pairs, return_inverse=True)
    place = snap(bases[uniq // ref], uniq % ref)
    return place.astype(int), inv.astype(int)


def _bilinear(fmap: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples (K, C) of ``fmap`` (h, w, C) at map coordinates ``uv`` (K, 2) = (u=x, v=y).

    Coordinates are clamped to the map (points outside read the border cells).
    """
    h, w, _ = fmap.shape
    u = np.clip(uv[:, 0], 0.0, w - 1.0)
    v = np.clip(uv[:, 1], 0.0, h - 1.0)
    u0 = np.minimum(np.floor(u).astype(int), w - 2) if w > 1 else np.zeros(len(u), int)
    v0 = np.minimum(np.floor(v).astype(int), h - 2) if h > 1 else np.zeros(len(v), int)
    au = (u - u0)[:, None].astype(np.float32)
    av = (v - v0)[:, None].astype(np.float32)
    u1 = np.minimum(u0 + 1, w - 1)
    v1 = np.minimum(v0 + 1, h - 1)
    top = fmap[v0, u0] * (1 - au) + fmap[v0, u1] * au
    bot = fmap[v1, u0] * (1 - au) + fmap[v1, u1] * au
    return top * (1 - av) + bot * av


_EXTRACTORS: dict[tuple[str, str, int], MobileNetExtractor] = {}


def get_extractor(weights: str | os.PathLike | None, threads: int = 1) -> MobileNetExtractor:
    """The process's extractor for these weights (built on first use, then reused)."""
    path = resolve_weights(weights)
    key = (str(path), weights_digest(path), int(threads))
    ext = _EXTRACTORS.get(key)
    if ext is None:
        ext = _EXTRACTORS[key] = MobileNetExtractor(path, threads)
    return ext
