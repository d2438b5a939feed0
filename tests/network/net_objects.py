"""Small synthetic network objects shared by the tests of vvn.network.edges, model and build."""

from __future__ import annotations

import numpy as np

from vvn.geometry.rotations import random_rotations
from vvn.network.model import NetworkObject


def synthetic_objects(n, m=40, dim=16, z=6, seed=0, missing=0.2):
    """Small synthetic network objects: random poses, jittered grids, keypoints from a 3D template seen
    by their cameras (scale 80, translation (50, 50)), full masks."""
    rng = np.random.default_rng(seed)
    R = random_rotations(n, seed + 1)
    template = rng.uniform(-0.5, 0.5, size=(z, 3))
    objs = []
    for i in range(n):
        mi = m + int(rng.integers(-5, 6))
        pos = rng.uniform(0, 100, size=(mi, 2)).round()
        d = rng.normal(size=(mi, dim)).astype(np.float32)
        kp = (template @ R[i][:2].T) * 80 + 50
        kp[rng.random(z) < missing] = np.nan
        objs.append(
            NetworkObject(f"o{i}", f"o{i}", False, pos, d, kp, np.array([0.0, 0.0, 99.0, 99.0]), R[i],
                          camera_scale=80.0, camera_t=np.array([50.0, 50.0]), size=np.array([100, 100]),
                          mask=np.ones((100, 100), bool))
        )
    return objs
