"""Appearance of procedural models: per-part albedo palettes and the mirror-symmetric procedural
texture (:class:`ProceduralTexture`: stripes, checks and smooth noise on ``(|x|, y, z)``, plus dark
regions such as windows and screens)."""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

__all__ = ["ProceduralTexture", "hsv_color", "random_color", "vary_color", "pattern_layers"]


@dataclass(frozen=True, eq=False)
class ProceduralTexture:
    """Mirror-symmetric multiplicative texture, a callable ``points (N, 3) -> (N,)`` in [0, 1].

    Points are given in the normalised object frame; they are mapped back to the frame the model
    was built in (``q = points / scale + centre``) and then folded, ``q_x -> |q_x|``, so the
    texture is exactly symmetric under x -> -x. The factor is the product over ``layers`` of
    ``1 - amplitude * pattern(q) * inside(q)``, with ``pattern`` in [0, 1] and ``inside`` the
    indicator of an axis-aligned box region (``None`` = everywhere).

    Attributes
    ----------
    centre : (3,) float64 build-frame centre of the normalised frame.
    scale : float, normalised units per build unit.
    layers : tuple of ``(kind, params, amplitude, region)`` with ``kind`` one of
        ``"stripes"`` (params: direction (3,), frequency in cycles per build unit, phase in
        cycles, duty in (0, 1)), ``"checks"`` (params: frequency, phase (3,)), ``"noise"``
        (params: (K, 4) rows of wave vector (3,) in cycles per unit and phase in cycles; the
        normalised sum of cosines), ``"solid"`` (no params); ``region`` None or (lo (3,), hi (3,))
        in folded build coordinates.
    """

    centre: np.ndarray
    scale: float
    layers: tuple = ()

    def __call__(self, points: np.ndarray) -> np.ndarray:
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        q = P / self.scale + self.centre
        q[:, 0] = np.abs(q[:, 0])
        out = np.ones(len(q))
        for kind, params, amp, region in self.layers:
            if region is not None:
                lo, hi = region
                idx = np.flatnonzero(np.all((q >= lo) & (q <= hi), axis=1))
                if len(idx) == 0:
                    continue
                qq = q[idx]
            else:
                idx, qq = slice(None), q
            if kind == "stripes":
                d, f, ph, duty = params
                pat = (np.mod(qq @ (d * f) + ph, 1.0) < duty).astype(np.float64)
            elif kind == "checks":
                f, ph = params
                pat = np.mod(np.floor(qq * f + ph).sum(axis=1), 2.0)
            elif kind == "noise":
                waves = params
                s = np.cos(2 * np.pi * (qq @ waves[:, :3].T + waves[:, 3])).sum(axis=1)
                pat = 0.5 + 0.5 * s / len(waves)
            elif kind == "solid":
                pat = 1.0
            else:  # pragma: no cover - layers are built in this module only
                raise ValueError(kind)
            out[idx] *= 1.0 - amp * pat
        return np.clip(out, 0.0, 1.0)


def hsv_color(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0)))


def random_color(rng: np.random.Generator, s=(0.35, 0.9), v=(0.45, 0.95)) -> np.ndarray:
    return hsv_color(rng.random(), rng.uniform(*s), rng.uniform(*v))


def vary_color(rng: np.random.Generator, rgb, amount: float = 0.08) -> np.ndarray:
    return np.clip(np.asarray(rgb, dtype=np.float64) + rng.uniform(-amount, amount, 3), 0.0, 1.0)


def pattern_layers(rng: np.random.Generator, size: float, n: int | None = None, region=None,
                    amp=(0.25, 0.55)) -> list:
    """n random pattern layers (stripes / checks / noise) at scales relative to ``size``."""
    layers = []
    n = int(rng.integers(1, 3)) if n is None else n
    for _ in range(n):
        kind = ("stripes", "checks", "noise")[int(rng.integers(0, 3))]
        a = float(rng.uniform(*amp))
        if kind == "stripes":
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            f = rng.uniform(4.0, 12.0) / size
            params = (d, float(f), float(rng.random()), float(rng.uniform(0.3, 0.6)))
        elif kind == "checks":
            f = rng.uniform(3.0, 8.0) / size
            params = (float(f), rng.random(3))
        else:
            k = 6
            dirs = rng.normal(size=(k, 3))
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            freqs = rng.uniform(1.5, 6.0, k) / size
            params = np.column_stack([dirs * freqs[:, None], rng.random(k)])
            a = float(rng.uniform(0.35, 0.7))
        layers.append((kind, params, a, region))
    return layers
