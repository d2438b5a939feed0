"""Class builders: one per procedural class, right-side keypoints named as the class's keypoints."""

from __future__ import annotations

import numpy as np

from vvn.sources.procedural import KEYPOINT_NAMES, PROCEDURAL_CLASSES
from vvn.sources.render import mirror_name
from vvn.sources.shapes import BUILDERS


def test_builders_cover_the_classes_and_name_their_keypoints():
    assert tuple(BUILDERS) == PROCEDURAL_CLASSES
    for cls, build in BUILDERS.items():
        parts, kp, layers = build(np.random.default_rng(0))
        V, F, C = parts.arrays()
        assert len(V) and len(F) == len(C) and layers
        names = set(KEYPOINT_NAMES[cls])
        for name, p in kp.items():
            assert name in names and mirror_name(name) in names, (cls, name)
            assert np.shape(p) == (3,) and (mirror_name(name) == name or p[0] > 0), (cls, name)
