"""Mesh parts of the procedural classes: every part is closed and outward oriented."""

from __future__ import annotations

import numpy as np
import pytest

from vvn.sources.meshparts import (
    MeshParts,
    box_mesh,
    hull_mesh,
    loft,
    prism_yz,
    ring_x,
    section_y,
    tube_mesh,
)


def _volume(V, F):
    tri = V[F]
    return np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0


def _closed(F) -> bool:
    """Every directed edge appears once and its reverse once: a closed, consistently oriented surface."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    fwd = {tuple(x) for x in e.tolist()}
    return len(fwd) == len(e) and all((b, a) in fwd for a, b in fwd)


PARTS = {
    "box": lambda: box_mesh([0, 0, 0], [1, 2, 3]),
    "hull": lambda: hull_mesh(np.random.default_rng(0).normal(size=(12, 3))),
    "prism": lambda: prism_yz(-0.5, 0.5, [(0, 0), (1, 0), (1, 1), (0, 2)]),
    "tube": lambda: tube_mesh([0, 0, 0], [0.3, 0.2, 1.0], 0.1),
    "square tube": lambda: tube_mesh([0, 0, 0], [0, 0, 1.0], 0.1, square=True),
    "loft x": lambda: loft(np.stack([ring_x(x, 0.0, 0.0, 0.2 + 0.1 * x) for x in (0.0, 0.5, 1.0)])),
    "loft y": lambda: loft(np.stack([section_y(y, 0.3, 0.4, 0.2, p=3.0) for y in (-1.0, 0.0, 1.0)])),
}


@pytest.mark.parametrize("name", PARTS)
def test_parts_are_closed_and_outward(name):
    V, F = PARTS[name]()
    assert V.shape[1] == 3 and F.shape[1] == 3
    assert _closed(F), name
    assert _volume(V, F) > 0, name


def test_box_volume_and_mirrored_parts():
    V, F = box_mesh([0, 0, 0], [1, 2, 3])
    assert _volume(V, F) == pytest.approx(6.0)
    P = MeshParts()
    P.add(box_mesh([0.1, 0, 0], [0.5, 1, 1]), [0.2, 0.4, 0.6], mirrored=True)
    V2, F2, C2 = P.arrays()
    assert len(F2) == 2 * len(F) and C2.shape == (len(F2), 3)
    assert _closed(F2) and _volume(V2, F2) == pytest.approx(2 * 0.4)
    np.testing.assert_allclose(np.sort(V2[:, 0]), np.sort(-V2[:, 0]))  # the twin is the x -> -x mirror
