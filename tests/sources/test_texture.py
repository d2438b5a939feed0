"""The procedural texture is mirror symmetric and in [0, 1]."""

from __future__ import annotations

import numpy as np

from vvn.sources.procedural import make_model
from vvn.sources.texture import ProceduralTexture


def test_texture_is_mirror_symmetric_and_bounded():
    for cls in ("car", "tvmonitor"):
        tex = make_model(cls, 3).texture
        assert isinstance(tex, ProceduralTexture) and tex.layers
        P = np.random.default_rng(1).uniform(-0.5, 0.5, size=(500, 3))
        a, b = tex(P), tex(P * [-1.0, 1.0, 1.0])
        np.testing.assert_array_equal(a, b)
        assert a.min() >= 0.0 and a.max() <= 1.0 and a.std() > 0.01


def test_solid_layer_in_a_region():
    tex = ProceduralTexture(np.zeros(3), 1.0, (("solid", None, 0.5, (np.array([0.0, 0, 0]), np.array([1.0, 1, 1]))),))
    out = tex(np.array([[0.5, 0.5, 0.5], [-0.5, 0.5, 0.5], [0.5, 2.0, 0.5]]))
    np.testing.assert_allclose(out, [0.5, 0.5, 1.0])
