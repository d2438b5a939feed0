"""A descriptor learned from the truth correspondences of TRAINING renders (issue 13; beyond the paper).

The paper matches raw SIFT (or CNN) descriptors. Collections rendered from meshes know, for every
grid point of a training image, which point of another training image of a DIFFERENT model is the
same part (the definition of :mod:`vvn.evaluate.correspondence`: a per-axis scale and translation
fitted on the shared 3D keypoints, then the nearest visible surface point). This module learns a
linear projection of the base descriptor that makes those matching pairs close and nearby
non-matching pairs far: the linear discriminant projection of Brown, Hua and Winder
("Discriminant learning of local image descriptors", PAMI 2011), i.e. the generalized eigenproblem

    S_neg w = lambda (S_pos + r I) w,

with ``S_pos`` the second moment of the descriptor differences of matching pairs, ``S_neg`` that of
non-matching pairs, and a ridge ``r = reg * trace(S_pos) / D``. The ``dim`` eigenvectors with the
largest ratios are the projection; a projected descriptor is ``W^T (d - mean)`` scaled to unit L2
norm (so the network's alpha, which scales with the median descriptor distance, stays comparable).

Training pairs (:func:`training_pairs`, all seeded): each object (instance or mirrored copy) of the
collection is paired with up to ``pairs_per_object`` objects of OTHER models whose TRUE viewpoints
differ by at most ``max_angle`` degrees; in each pair up to ``points_per_pair`` grid points with a
visible truth match are drawn. The positive is the grid point of the other object nearest to the
truth match (kept if within ``0.75 * stride``); the negatives are ``negatives`` grid points among
those between ``neg_min`` and ``neg_max`` strides from it (the near competitors that the matching
cost's 2D-warp prior does not rule out): drawn at random (``mining="random"``, default) or the ones
nearest to the point in base-descriptor space (``mining="hard"``, the competitors that win today).

Truth is used ONLY on the training collection (the network's own objects, or another training
collection for a projection carried across classes); at test time the projection is a fixed matrix
applied to the test image's descriptors. Nothing here needs more than numpy and scipy.

Stored as ``NET/descriptor.npz`` (:data:`LEARNED_FILE`): ``mean`` (D,), ``matrix`` (D, d),
``eigenvalues`` (d,), and JSON strings ``base`` (the base feature record), ``settings`` and ``info``.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import VvnError

__all__ = [
    "LEARNED_FILE",
    "LearnedSettings",
    "LearnedProjection",
    "PairSample",
    "fit_projection",
    "training_pairs",
    "learn_projection",
    "load_projection",
]

#: File name of the learned projection inside a network directory.
LEARNED_FILE = "descriptor.npz"
#: Negative mining modes (``LearnedSettings.mining``).
MINING = ("random", "hard")
_FORMAT = 1


@dataclass(frozen=True)
class LearnedSettings:
    """How the projection is trained (all choices seeded by ``seed``).

    Attributes
    ----------
    dim : output dimension d (<= the base dimension D).
    reg : ridge on the matching-pair moment, as a share of its mean eigenvalue.
    max_angle : largest TRUE viewpoint difference (degrees) of a training pair.
    pairs_per_object : partners drawn per object.
    points_per_pair : grid points drawn per pair.
    negatives : non-matching partners per positive.
    neg_min, neg_max : the negatives' distance from the truth match, in grid strides.
    mining : "random" or "hard" negatives (module docstring).
    seed : random seed.
    """

    dim: int = 64
    reg: float = 0.05
    max_angle: float = 60.0
    pairs_per_object: int = 6
    points_per_pair: int = 48
    negatives: int = 4
    neg_min: float = 1.5
    neg_max: float = 6.0
    mining: str = "random"
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("dim", "pairs_per_object", "points_per_pair", "negatives", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < (0 if name == "seed" else 1):
                raise VvnError(f"learned descriptor {name} setting must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("reg", "max_angle", "neg_min", "neg_max"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v >= 0):
                raise VvnError(f"learned descriptor {name} setting must be >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if not 0 < self.max_angle <= 180:
            raise VvnError(f"learned descriptor max_angle setting must be in (0, 180], got {self.max_angle}")
        if self.mining not in MINING:
            raise VvnError(f"learned descriptor mining setting must be one of {MINING}, got {self.mining!r}")
        if self.neg_max <= self.neg_min:
            raise VvnError(f"learned descriptor neg_max ({self.neg_max}) must exceed neg_min ({self.neg_min})")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, eq=False)
class LearnedProjection:
    """A trained linear projection of a base descriptor.

    Attributes
    ----------
    mean : (D,) float64 mean of the training descriptors.
    matrix : (D, d) float64 projection, columns by decreasing discriminant ratio.
    eigenvalues : (d,) float64 their ratios (non-matching over matching spread).
    base : the base feature record (:meth:`vvn.features.FeatureConfig.record`) it applies to.
    settings : the :class:`LearnedSettings` it was trained with (JSON).
    info : what it was trained on (collection, class, models, pair counts; JSON).
    """

    mean: np.ndarray
    matrix: np.ndarray
    eigenvalues: np.ndarray
    base: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean, np.float64).reshape(-1)
        W = np.asarray(self.matrix, np.float64)
        if W.ndim != 2 or W.shape[0] != len(mean) or not 1 <= W.shape[1] <= W.shape[0]:
            raise VvnError(f"learned projection: matrix {W.shape} does not fit mean {mean.shape}")
        if not (np.isfinite(W).all() and np.isfinite(mean).all()):
            raise VvnError("learned projection has non-finite values")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "matrix", W)
        object.__setattr__(self, "eigenvalues", np.asarray(self.eigenvalues, np.float64).reshape(-1))

    @property
    def dim(self) -> int:
        """Output dimension d."""
        return int(self.matrix.shape[1])

    @property
    def input_dim(self) -> int:
        """Base descriptor dimension D."""
        return int(self.matrix.shape[0])

    @property
    def digest(self) -> str:
        """SHA-256 of the projection's numbers and base record (what the feature record names)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.mean, np.float64).tobytes())
        h.update(np.ascontiguousarray(self.matrix, np.float64).tobytes())
        h.update(json.dumps(self.base, sort_keys=True).encode())
        return h.hexdigest()

    def apply(self, descriptors: np.ndarray) -> np.ndarray:
        """Projected descriptors.

        Parameters
        ----------
        descriptors : (M, D) base descriptors.

        Returns
        -------
        (M, d) float32, ``W^T (x - mean)`` scaled to unit L2 norm (an all-zero row stays zero).
        """
        x = np.asarray(descriptors, np.float64)
        if x.ndim != 2 or x.shape[1] != self.input_dim:
            raise VvnError(f"learned projection takes (M, {self.input_dim}) descriptors, got {x.shape}")
        y = (x - self.mean) @ self.matrix
        n = np.linalg.norm(y, axis=1, keepdims=True)
        return (y / np.maximum(n, 1e-12)).astype(np.float32)

    def save(self, path: str | os.PathLike) -> Path:
        """Write it as ``.npz`` (atomically)."""
        from .. import io as vio

        return vio.write_npz(
            Path(path), format=np.int64(_FORMAT), mean=self.mean, matrix=self.matrix, eigenvalues=self.eigenvalues,
            base=np.array(json.dumps(self.base, sort_keys=True)), settings=np.array(json.dumps(self.settings)),
            info=np.array(json.dumps(self.info)),
        )


def load_projection(path: str | os.PathLike) -> LearnedProjection:
    """Read a projection written by :meth:`LearnedProjection.save` (a file, or a network directory
    holding :data:`LEARNED_FILE`); VvnError naming the file when it is missing or malformed."""
    p = Path(path)
    if p.is_dir():
        p = p / LEARNED_FILE

    def parse(z) -> LearnedProjection:
        if int(z["format"]) != _FORMAT:
            raise VvnError(f"{p}: learned descriptor format {int(z['format'])}, expected {_FORMAT}")
        return LearnedProjection(z["mean"], z["matrix"], z["eigenvalues"], json.loads(str(z["base"])),
                                 json.loads(str(z["settings"])), json.loads(str(z["info"])))

    from .. import io as vio

    return vio.read_npz(p, "learned descriptor", parse,
                        missing="no learned descriptor there: build the network with --learned")


# ----------------------------------------------------------------------------------------------
# training


def fit_projection(pos_a: np.ndarray, pos_b: np.ndarray, neg_a: np.ndarray, neg_b: np.ndarray, dim: int,
                   reg: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The discriminant projection of matching pairs ``(pos_a[k], pos_b[k])`` against non-matching
    ``(neg_a[k], neg_b[k])`` (module docstring).

    Parameters
    ----------
    pos_a, pos_b : (P, D) descriptors of matching pairs; neg_a, neg_b : (Q, D) of non-matching pairs.
    dim : output dimension d <= D.
    reg : ridge as a share of the mean eigenvalue of the matching moment.

    Returns
    -------
    matrix : (D, d) float64, columns by decreasing ratio, each with its largest entry positive
        (a deterministic sign); eigenvalues : (d,) float64 ratios, decreasing.
    """
    from scipy.linalg import eigh

    da = np.asarray(pos_a, np.float64) - np.asarray(pos_b, np.float64)
    dn = np.asarray(neg_a, np.float64) - np.asarray(neg_b, np.float64)
    if da.ndim != 2 or dn.ndim != 2 or da.shape[1] != dn.shape[1] or len(da) < 2 or len(dn) < 2:
        raise VvnError(f"learned descriptor: need >= 2 matching and non-matching pairs of one dimension, got "
                       f"{da.shape} and {dn.shape}")
    D = da.shape[1]
    if not 1 <= int(dim) <= D:
        raise VvnError(f"learned descriptor dim setting must be in [1, {D}] (the base dimension), got {dim}")
    S_pos = da.T @ da / len(da)
    S_neg = dn.T @ dn / len(dn)
    r = max(float(reg) * float(np.trace(S_pos)) / D, 1e-12)
    w, V = eigh(S_neg, S_pos + r * np.eye(D))
    order = np.argsort(-w, kind="stable")[: int(dim)]
    W, w = V[:, order], w[order]
    big = np.argmax(np.abs(W), axis=0)
    W = W * np.sign(W[big, np.arange(W.shape[1])])
    return W, w


@dataclass(frozen=True)
class PairSample:
    """Training pairs drawn from a collection (:func:`training_pairs`).

    Attributes
    ----------
    pos_a, pos_b : (P, D) float32 base descriptors of matching grid points.
    neg_a, neg_b : (Q, D) float32 of non-matching ones.
    info : counts (objects, pairs, models) and the class, JSON.
    """

    pos_a: np.ndarray
    pos_b: np.ndarray
    neg_a: np.ndarray
    neg_b: np.ndarray
    info: dict


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def training_pairs(collection, features: Mapping[str, Any], settings: LearnedSettings = LearnedSettings(), *,
                   mirrors: bool = True, visible_tol: float = 0.03) -> PairSample:
    """Matching and non-matching grid-point pairs between objects of different models (module docstring).

    Parameters
    ----------
    collection : a :class:`vvn.collection.Collection` loaded WITH truth (a training collection).
    features : ``{object id: GridFeatures}`` base features of every instance (and ``"<id>~m"``
        mirror when ``mirrors``).
    settings : the sampling settings.
    visible_tol : share of the other model's diagonal beyond which a truth match is hidden (skipped).
    """
    from ..evaluate.correspondence import VisibleSurface, fit_keypoints_3d
    from ..evaluate.reconstruction import _surface_at

    insts = list(collection.instances)
    if any(i.truth is None for i in insts):
        bad = next(i.id for i in insts if i.truth is None)
        raise VvnError(f"instance {bad}: no ground truth; the learned descriptor trains on renders with truth "
                       "(a procedural or CAD collection)")
    objs = []
    ids = {i.id for i in insts}
    for inst in insts:
        objs.append(inst)
        if mirrors:
            m = collection.mirrored(inst)
            if m.id not in ids:
                objs.append(m)
    for o in objs:
        if o.id not in features:
            raise VvnError(f"learned descriptor: no base features for object {o.id!r}")
    rng = np.random.default_rng(settings.seed)  # pairs and points
    rng_neg = np.random.default_rng([settings.seed, 1])  # negatives (the same points whatever the mining)
    surf: dict[int, Any] = {}
    pa, pb, na, nb = [], [], [], []
    n_pairs = 0
    for ia, a in enumerate(objs):
        fa = features[a.id]
        cand = [ib for ib, b in enumerate(objs) if b.source_id != a.source_id
                and _angle_deg(a.truth.camera.R, b.truth.camera.R) <= settings.max_angle]
        if not cand:
            continue
        take = rng.choice(len(cand), size=min(settings.pairs_per_object, len(cand)), replace=False)
        orig = fa.to_original(fa.positions)
        Xa = _surface_at(np.asarray(a.truth.visible_points, np.float64), orig)
        okA = np.flatnonzero(np.isfinite(Xa).all(1))
        for t in np.sort(take):
            ib = cand[int(t)]
            b = objs[ib]
            fb = features[b.id]
            if ib not in surf:
                surf[ib] = VisibleSurface(b)
            sb = surf[ib]
            fit = fit_keypoints_3d(a.truth.keypoints_3d, sb.keypoints_3d)
            if fit is None or len(okA) == 0:
                continue
            sel = okA[rng.choice(len(okA), size=min(settings.points_per_pair, len(okA)), replace=False)]
            pix, dist = sb.nearest(fit(Xa[sel]))
            g = fb.to_resized(pix)
            vis = dist <= visible_tol * sb.diagonal
            xb = fb.positions
            d2 = ((g[:, None, :] - xb[None, :, :]) ** 2).sum(-1)  # (k, M_b)
            near = np.argmin(d2, axis=1)
            stride = float(fb.stride)
            good = vis & (np.sqrt(d2[np.arange(len(g)), near]) <= 0.75 * stride)
            n_pairs += 1
            for k in np.flatnonzero(good):
                ring = np.flatnonzero((d2[k] >= (settings.neg_min * stride) ** 2) & (d2[k] <= (settings.neg_max * stride) ** 2))
                if len(ring) == 0:
                    continue
                da = fa.descriptors[sel[k]]
                if settings.mining == "hard":
                    dr = np.linalg.norm(fb.descriptors[ring] - da, axis=1)
                    negs = ring[np.argsort(dr, kind="stable")[: settings.negatives]]
                else:
                    negs = ring[rng_neg.choice(len(ring), size=min(settings.negatives, len(ring)), replace=False)]
                pa.append(da)
                pb.append(fb.descriptors[near[k]])
                na.append(np.repeat(da[None], len(negs), 0))
                nb.append(fb.descriptors[negs])
    if len(pa) < 2:
        raise VvnError(f"learned descriptor: too few truth correspondences in {collection.path or collection.class_name} "
                       f"({len(pa)}; needs several models seen within {settings.max_angle:g} degrees)")
    info = {"class": collection.class_name, "collection": None if collection.path is None else str(collection.path),
            "objects": len(objs), "models": len({o.source_id for o in objs}), "pairs": n_pairs,
            "positives": len(pa), "negatives": int(sum(len(x) for x in nb))}
    return PairSample(np.stack(pa), np.stack(pb), np.concatenate(na), np.concatenate(nb), info)


def learn_projection(collection, features: Mapping[str, Any], base_record: dict,
                     settings: LearnedSettings = LearnedSettings(), *, mirrors: bool = True) -> LearnedProjection:
    """Draw :func:`training_pairs` from a TRAINING collection with truth and fit the projection.

    Parameters
    ----------
    collection : the training collection, loaded with truth.
    features : its base grid features by object id (instances and mirrors).
    base_record : the base feature record the features were made with (stored with the projection).
    settings : training settings.
    """
    s = training_pairs(collection, features, settings, mirrors=mirrors)
    allx = np.concatenate([s.pos_a, s.pos_b]).astype(np.float64)
    W, ev = fit_projection(s.pos_a, s.pos_b, s.neg_a, s.neg_b, settings.dim, settings.reg)
    return LearnedProjection(allx.mean(0), W, ev, dict(base_record), settings.to_json(), s.info)
