"""Closed, outward-oriented triangle-mesh parts the procedural classes are assembled from.

Lofted rings and sections, boxes, prisms, tubes and convex hulls of a few points; each part is closed
and outward oriented (positive signed volume), so parts can be concatenated without booleans, which is
all a ray caster needs (:mod:`vvn.sources.procedural`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull

__all__ = [
    "MIRROR_X",
    "MeshParts",
    "orient_outward",
    "loft",
    "hull_mesh",
    "box_mesh",
    "prism_yz",
    "tube_mesh",
    "ring_x",
    "ring_y",
    "ring_z",
    "section_x",
    "section_y",
    "superellipse_z",
]

#: The mirror x -> -x as a vertex scale.
MIRROR_X = np.array([-1.0, 1.0, 1.0])


@dataclass
class MeshParts:
    """Accumulates closed mesh parts with per-part (or per-face) albedo."""

    vertices: list = field(default_factory=list)
    faces: list = field(default_factory=list)
    colors: list = field(default_factory=list)
    count: int = 0

    def add(self, part: tuple[np.ndarray, np.ndarray], color, mirrored: bool = False) -> None:
        """Add a part (V, F) with colour (3,) or per-face colours (F, 3); ``mirrored`` adds its x -> -x twin too."""
        V, F = part
        C = np.broadcast_to(np.asarray(color, dtype=np.float64), (len(F), 3))
        self._add(V, F, C)
        if mirrored:
            self._add(V * MIRROR_X, F[:, ::-1], C)

    def _add(self, V, F, C) -> None:
        self.vertices.append(np.asarray(V, dtype=np.float64))
        self.faces.append(np.asarray(F, dtype=np.int64) + self.count)
        self.colors.append(C)
        self.count += len(V)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.concatenate(self.vertices), np.concatenate(self.faces), np.concatenate(self.colors)


def orient_outward(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Faces of a closed part flipped, if needed, so that its signed volume is positive (outward normals)."""
    tri = V[F]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    return F if vol >= 0 else F[:, ::-1].copy()


def loft(rings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed tube through rings (K, n, 3) (same n, consistent order), capped by fans at both ends."""
    rings = np.asarray(rings, dtype=np.float64)
    K, n, _ = rings.shape
    V = np.concatenate([rings.reshape(-1, 3), rings[0].mean(0, keepdims=True), rings[-1].mean(0, keepdims=True)])
    k = np.arange(K - 1)[:, None] * n
    i = np.arange(n)[None, :]
    j = (i + 1) % n
    a, b, c, d = (np.broadcast_to(q, (K - 1, n)).reshape(-1) for q in (k + i, k + j, k + n + i, k + n + j))
    # split each quad along the diagonal through its vertex with the smallest (|x|, y, z): a rule
    # that commutes with x -> -x, so mirror-image quads get mirror-image triangles
    flat = rings.reshape(-1, 3)
    key = np.round(np.column_stack([np.abs(flat[:, 0]), flat[:, 1:]]), 9)
    quad = np.stack([a, b, c, d], axis=1)
    first = _lex_argmin(key[quad])  # (Q,) in 0..3 = a, b, c, d
    ad = (first == 0) | (first == 3)
    t1 = np.where(ad[:, None], np.stack([a, b, d], -1), np.stack([a, b, c], -1))
    t2 = np.where(ad[:, None], np.stack([a, d, c], -1), np.stack([b, d, c], -1))
    side = np.concatenate([t1, t2])
    c0, c1 = K * n, K * n + 1
    cap0 = np.stack([np.full(n, c0), (i + 1)[0] % n, i[0]], -1)
    cap1 = np.stack([np.full(n, c1), (K - 1) * n + i[0], (K - 1) * n + (i[0] + 1) % n], -1)
    F = np.concatenate([side, cap0, cap1])
    return V, orient_outward(V, F)


def _lex_argmin(keys: np.ndarray) -> np.ndarray:
    """Index (Q,) of the lexicographically smallest of the rows of keys (Q, m, 3) along axis 1."""
    best = np.zeros(len(keys), dtype=np.int64)
    for c in range(1, keys.shape[1]):
        u, v = keys[np.arange(len(keys)), best], keys[:, c]
        less = (v[:, 0] < u[:, 0]) | ((v[:, 0] == u[:, 0]) & ((v[:, 1] < u[:, 1]) | ((v[:, 1] == u[:, 1]) & (v[:, 2] < u[:, 2]))))
        best = np.where(less, c, best)
    return best


def hull_mesh(points) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of points (N, 3) as an outward-oriented closed mesh."""
    P = np.asarray(points, dtype=np.float64)
    h = ConvexHull(P)
    used = np.unique(h.simplices)
    remap = np.full(len(P), -1)
    remap[used] = np.arange(len(used))
    V = P[used]
    F = remap[h.simplices]
    tri = V[F]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", nrm, h.equations[:, :3]) < 0
    F[flip] = F[flip][:, ::-1]
    return V, F


def box_mesh(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    V = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, orient_outward(V, F)


def prism_yz(x0: float, x1: float, polygon_yz) -> tuple[np.ndarray, np.ndarray]:
    """Convex polygon (P, 2) in the (y, z) plane extruded along x from x0 to x1."""
    p = np.asarray(polygon_yz, dtype=np.float64)
    pts = np.concatenate([np.column_stack([np.full(len(p), x0), p]), np.column_stack([np.full(len(p), x1), p])])
    return hull_mesh(pts)


def tube_mesh(p0, p1, radius: float, n: int = 10, square: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder (n-gon, or square of side ``2 * radius``) from p0 to p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    a = p1 - p0
    a /= np.linalg.norm(a)
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    u = np.cross(a, e)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    if square:
        n, r, phi0 = 4, radius * math.sqrt(2.0), math.pi / 4
    else:
        r, phi0 = radius, 0.0
    phi = phi0 + 2 * np.pi * np.arange(n) / n
    ring = r * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    return loft(np.stack([p0 + ring, p1 + ring]))


def ring_x(x: float, yc: float, zc: float, r: float, n: int = 20) -> np.ndarray:
    """Circle (n, 3) of radius r in the plane x = const around (yc, zc)."""
    phi = 2 * np.pi * np.arange(n) / n
    return np.column_stack([np.full(n, x), yc + r * np.cos(phi), zc + r * np.sin(phi)])


def section_y(y: float, zc: float, w: float, h: float, p: float = 2.0, n: int = 20) -> np.ndarray:
    """Superellipse (n, 3) in the plane y = const: half-width w, half-height h, exponent p (2 = ellipse).

    n must be a multiple of 4 so that the ring has vertices on x = 0 (top and bottom) and is its own
    mirror image under x -> -x.
    """
    phi = 2 * np.pi * np.arange(n) / n
    c, s = np.cos(phi), np.sin(phi)
    e = 2.0 / p
    x = w * np.sign(c) * np.abs(c) ** e
    z = h * np.sign(s) * np.abs(s) ** e
    x[np.abs(c) < 1e-12] = 0.0
    z[np.abs(s) < 1e-12] = 0.0
    return np.column_stack([x, np.full(n, y), zc + z])


def superellipse_z(x: float, w: float, h: float, p: float) -> float:
    """Height above the centre of a superellipse of half-width w, half-height h at abscissa x."""
    return h * max(0.0, 1.0 - abs(x / w) ** p) ** (1.0 / p)


def ring_y(xc: float, y: float, zc: float, r: float, n: int = 12) -> np.ndarray:
    """Circle (n, 3) of radius r in the plane y = const around (xc, zc)."""
    phi = 2 * np.pi * np.arange(n) / n
    return np.column_stack([xc + r * np.cos(phi), np.full(n, y), zc + r * np.sin(phi)])


def section_x(x: float, yc: float, zc: float, hy: float, hz: float, p: float = 2.0, n: int = 16,
               angle: float = 0.0) -> np.ndarray:
    """Superellipse (n, 3) in the plane x = const around (yc, zc), half-axes hy, hz, turned by ``angle``
    (radians, the z axis towards +y)."""
    phi = 2 * np.pi * np.arange(n) / n
    c, s = np.cos(phi), np.sin(phi)
    e = 2.0 / p
    u = hy * np.sign(c) * np.abs(c) ** e
    w = hz * np.sign(s) * np.abs(s) ** e
    ca, sa = math.cos(angle), math.sin(angle)
    return np.column_stack([np.full(n, x), yc + ca * u + sa * w, zc - sa * u + ca * w])


def ring_z(xc: float, yc: float, z: float, r: float, n: int = 16) -> np.ndarray:
    phi = 2 * np.pi * np.arange(n) / n
    return np.column_stack([xc + r * np.cos(phi), yc + r * np.sin(phi), np.full(n, z)])
