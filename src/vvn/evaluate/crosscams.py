"""Cameras of a separate test collection in the training collection's class frame.

With ``vvn eval align TRAIN --test TEST`` the test objects are docked with cameras estimated from
their own keypoints, never from truth, in the frame of the network's cameras:

1. The training collection's class mean shape is fitted by :func:`vvn.cameras.fit_class_cameras`
   with the training collection's stored cameras as ``reference``, so the shape lies in exactly the
   frame of those cameras (the network's rotations).
2. The test keypoints are re-indexed to the training collection's keypoint names (names only one
   side has are dropped: a CAD-render network and real photos share lights and wheels).
3. Each test instance with at least ``min_visible`` shared keypoints is resected against the mean
   shape (:func:`vvn.geometry.factorization.resect`) from ``starts`` azimuths around the object;
   of the fits within ``tie`` (relative) of the lowest RMS reprojection error, the one whose missing
   keypoints lie farthest behind its visible ones is kept (the visibility cue of
   :mod:`vvn.cameras`: it decides the depth-reversed twins of near-planar views).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ..collection import Camera, Collection
from ..errors import VvnError
from ..geometry.rotations import viewpoint_to_rotation

__all__ = ["remap_keypoints", "rename_keypoints", "parse_rename", "training_shape", "cameras_in_frame"]


def remap_keypoints(test: Collection, names: list[str]) -> Collection:
    """Copy of ``test`` with every instance's keypoints in the order ``names`` (NaN where the test
    collection lacks the name); the mirror pairs become those of ``names``."""
    idx = {n: k for k, n in enumerate(test.keypoint_names)}
    take = [idx.get(n) for n in names]
    insts = []
    for inst in test.instances:
        kp = np.full((len(names), 2), np.nan)
        for k, j in enumerate(take):
            if j is not None:
                kp[k] = inst.keypoints[j]
        insts.append(replace(inst, keypoints=kp, camera=None))
    from ..sources.render import mirror_pairs

    return Collection(test.class_name, list(names), mirror_pairs(names), insts, dict(test.meta), test.path)


def parse_rename(text: str | None) -> tuple[tuple[str, str], ...] | None:
    """``"a=b,b=a"`` -> ``(("a", "b"), ("b", "a"))`` (None stays None); VvnError naming ``--rename``."""
    if text is None:
        return None
    pairs = []
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        old, sep, new = (x.strip() for x in part.partition("="))
        if not sep or not old or not new:
            raise VvnError(f"--rename: expected OLD=NEW pairs separated by commas, got {part!r}")
        pairs.append((old, new))
    olds = [o for o, _ in pairs]
    if len(set(olds)) != len(olds):
        raise VvnError(f"--rename: a name is renamed twice ({text!r})")
    return tuple(pairs)


def rename_keypoints(col: Collection, rename: tuple[tuple[str, str], ...] | None) -> Collection:
    """Copy of ``col`` whose keypoint names are renamed by the ``(old, new)`` pairs (applied at once,
    so ``a=b,b=a`` swaps two names); the mirror pairs follow. VvnError when an old name is not in
    ``col`` or two keypoints end with one name."""
    if not rename:
        return col
    m = dict(rename)
    unknown = [o for o in m if o not in col.keypoint_names]
    if unknown:
        raise VvnError(f"--rename: {unknown} not among the test collection's keypoints ({', '.join(col.keypoint_names)})")
    names = [m.get(n, n) for n in col.keypoint_names]
    if len(set(names)) != len(names):
        raise VvnError(f"--rename: two keypoints would both be named {sorted({n for n in names if names.count(n) > 1})}")
    from ..sources.render import mirror_pairs

    return Collection(col.class_name, names, mirror_pairs(names), list(col.instances), dict(col.meta), col.path)


def training_shape(train: Collection, seed: int = 0) -> np.ndarray:
    """(Z, 3) class mean shape of ``train`` in the frame of its stored cameras (NaN where unseen)."""
    from ..cameras import fit_class_cameras

    ref = {i.id: i.camera for i in train.instances if i.camera is not None}
    if not ref:
        raise VvnError(f"training collection {train.class_name!r} has no cameras (run `vvn cameras` on it)")
    return fit_class_cameras(train, seed=seed, reference=ref).shape


def cameras_in_frame(test: Collection, shape: np.ndarray, *, min_visible: int = 3, starts: int = 8,
                     tie: float = 0.1) -> dict[str, Any]:
    """Cameras of ``test`` (keypoints already in the shape's name order) against ``shape`` (Z, 3).

    Returns ``{"cameras": {id: Camera or None}, "rms": {id: RMS / mask box diagonal}}``.
    """
    from ..geometry.factorization import resect

    known = np.isfinite(shape).all(1)
    cams: dict[str, Camera | None] = {}
    rms_out: dict[str, float] = {}
    S = np.where(known[:, None], shape, 0.0).T  # (3, Z)
    init = np.stack([viewpoint_to_rotation(a, 10.0, 0.0) for a in np.arange(starts) * 360.0 / starts])
    for inst in test.instances:
        vis = inst.visible() & known
        if vis.sum() < min_visible:
            cams[inst.id] = None
            rms_out[inst.id] = float("nan")
            continue
        ys, xs = np.nonzero(inst.mask)
        diag = float(np.hypot(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1))
        pts = np.where(vis[:, None], inst.keypoints, np.nan)
        F = len(init) + 1
        P = np.repeat(pts[None], F, axis=0)
        R0 = np.concatenate([np.full((1, 3, 3), np.nan), init])
        Rs, ss, ts, rms = resect(P, S, init_rotations=R0, point_weights=np.repeat(vis[None].astype(float), F, axis=0))
        ok = np.isfinite(rms)
        if not ok.any():
            cams[inst.id] = None
            rms_out[inst.id] = float("nan")
            continue
        best = float(rms[ok].min())
        cand = np.flatnonzero(ok & (rms <= best * (1.0 + tie) + 1e-9))
        miss = ~inst.visible() & known
        if miss.any() and len(cand) > 1:
            score = [float((S.T[miss] @ Rs[c][2]).mean() - (S.T[vis] @ Rs[c][2]).mean()) for c in cand]
            c = int(cand[int(np.argmax(score))])
        else:
            c = int(cand[int(np.argmin(rms[cand]))])
        cams[inst.id] = Camera(Rs[c], float(ss[c]), ts[c])
        rms_out[inst.id] = float(rms[c]) / diag
    return {"cameras": cams, "rms": rms_out}
