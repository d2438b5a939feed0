"""Viewpoint classifier: 24 pose bins learned from a training split (paper section 5.1).

The paper discretises rotations into 24 equally spaced bins and trains a classifier on the pose
annotations. Here the bins are 24 equal azimuth sectors of 15 degrees (azimuth dominates the
viewpoint variation of PASCAL objects: elevation and in-plane rotation vary little) in the frame of the
rotations the classifier is trained on, and each bin is represented by the chordal mean of the training
rotations that fall into it (projected onto SO(3)), so that a predicted bin can dock a test object into
a network built on the same rotations. Mirrored copies of the training images are added with their
mirrored rotations (bilateral symmetry doubles the data).

The image descriptor is the grid features pooled over a fixed 3 x 4 grid of cells of the object's
bounding box (mean descriptor per cell and its foreground occupancy) plus the box aspect ratio; a
multinomial logistic regression (scikit-learn) on standardised descriptors is the classifier.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .errors import VvnError
from .geometry.rotations import project_to_so3, rotation_to_viewpoint

__all__ = [
    "N_BINS",
    "POSE_FILE",
    "azimuth_bin",
    "pose_descriptor",
    "PoseClassifier",
    "topk_accuracy",
    "fit_network_pose",
    "train_network_pose",
    "load_network_pose",
]

#: The classifier's file in a network folder (written by ``vvn network build``).
POSE_FILE = "pose.npz"

N_BINS = 24
_CELLS = (3, 4)  # rows, columns of the pooling grid


def azimuth_bin(R: np.ndarray) -> int:
    """Bin index in [0, 24) of rotation R (3, 3): 15-degree azimuth sectors centred on 0, 15, ..."""
    az = rotation_to_viewpoint(R)[0]
    return int(np.floor(((az + 7.5) % 360.0) / (360.0 / N_BINS))) % N_BINS


def pose_descriptor(positions: np.ndarray, descriptors: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Fixed-length image descriptor from grid features.

    Parameters
    ----------
    positions : (M, 2) grid points (x, y) in the features' resized frame.
    descriptors : (M, D) their descriptors.
    size : (H', W') of the resized frame.

    Returns
    -------
    (3 * 4 * (D + 1) + 1,) float64: per cell the mean descriptor and the share of grid points in it,
    then log(aspect ratio) of the points' bounding box.
    """
    pos = np.asarray(positions, float)
    desc = np.asarray(descriptors, float)
    if len(pos) == 0:
        raise VvnError("pose descriptor of an instance with no grid points")
    lo, hi = pos.min(0), pos.max(0)
    span = np.maximum(hi - lo, 1.0)
    rows, cols = _CELLS
    cx = np.minimum(((pos[:, 0] - lo[0]) / span[0] * cols).astype(int), cols - 1)
    cy = np.minimum(((pos[:, 1] - lo[1]) / span[1] * rows).astype(int), rows - 1)
    cell = cy * cols + cx
    D = desc.shape[1]
    out = np.zeros((rows * cols, D + 1))
    for c in range(rows * cols):
        sel = cell == c
        if sel.any():
            out[c, :D] = desc[sel].mean(0)
            out[c, D] = sel.mean()
    return np.concatenate([out.ravel(), [np.log(span[0] / span[1])]])


@dataclass
class PoseClassifier:
    """24-bin viewpoint classifier.

    Attributes
    ----------
    model : the fitted scikit-learn pipeline.
    bin_rotations : (24, 3, 3) representative rotation of each bin (NaN for bins without training data).
    classes : (K,) the bins seen in training, in the order of the model's probabilities.
    """

    model: object
    bin_rotations: np.ndarray
    classes: np.ndarray

    @classmethod
    def fit(
        cls,
        X: np.ndarray,
        rotations: np.ndarray,
        groups: np.ndarray | None = None,
        Cs: tuple[float, ...] = (0.1, 1.0, 10.0, 100.0, 1000.0),
        seed: int = 0,
    ) -> "PoseClassifier":
        """Fit on descriptors X (n, d) with training rotations (n, 3, 3).

        The inverse regularisation C is chosen among ``Cs`` by 3-fold cross-validation on the
        training data alone (folds grouped by ``groups``, e.g. the source model, when given).
        """
        X = np.asarray(X, float)
        rotations = np.asarray(rotations, float)
        if len(X) != len(rotations) or len(X) < 2:
            raise VvnError(f"pose classifier needs >= 2 training instances with rotations, got {len(X)}")
        y = np.array([azimuth_bin(R) for R in rotations])
        bins = np.full((N_BINS, 3, 3), np.nan)
        for b in np.unique(y):
            bins[b] = project_to_so3(rotations[y == b].mean(0))
        if len(np.unique(y)) < 2:
            raise VvnError("pose classifier: all training rotations fall into one bin")
        with warnings.catch_warnings():
            # 24 azimuth bins over a few dozen training images: sklearn suspects a regression target
            warnings.filterwarnings("ignore", message="The number of unique classes is greater than 50%",
                                    category=UserWarning)
            model = cls._fit_model(X, y, groups, Cs, seed)
        return cls(model, bins, np.asarray(model.classes_))

    @staticmethod
    def _fit_model(X, y, groups, Cs, seed):
        """The scaled logistic regression, its C chosen by cross-validation (see :meth:`fit`)."""
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        C = Cs[0]
        if len(Cs) > 1 and len(X) >= 30:
            from sklearn.model_selection import GroupKFold, KFold, cross_val_score

            n_groups = len(np.unique(groups)) if groups is not None else 0
            if n_groups >= 3:
                cv, cv_groups = GroupKFold(n_splits=3), groups
            else:
                cv, cv_groups = KFold(n_splits=3, shuffle=True, random_state=seed), None
            scores = [
                cross_val_score(
                    make_pipeline(StandardScaler(), LogisticRegression(C=c, max_iter=2000)),
                    X, y, cv=cv, groups=cv_groups,
                ).mean()
                for c in Cs
            ]
            C = Cs[int(np.argmax(scores))]
        model = make_pipeline(StandardScaler(), LogisticRegression(C=C, max_iter=2000, random_state=seed))
        model.fit(X, y)
        return model

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n, 24) bin probabilities (zero for bins never seen in training)."""
        X = np.atleast_2d(np.asarray(X, float))
        if isinstance(self.model, _LinearSoftmax):
            p = self.model.predict_proba(X)
        else:
            p = self.model.predict_proba(X)
        out = np.zeros((p.shape[0], N_BINS))
        out[:, self.classes] = p
        return out

    def predict_topk(self, X: np.ndarray, k: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Top-k bins (n, k) by probability and their representative rotations (n, k, 3, 3)."""
        p = self.predict_proba(X)
        top = np.argsort(-p, axis=1, kind="stable")[:, :k]
        return top, self.bin_rotations[top]


    def save(self, path) -> None:
        """Store the fitted classifier as arrays (``.npz``, atomically): the standardisation, the
        logistic regression's coefficients and intercepts, the classes and the bin rotations."""
        from .io import write_npz

        m = _LinearSoftmax.from_model(self.model)
        write_npz(path, mean=m.mean, scale=m.scale, coef=m.coef, intercept=m.intercept,
                  classes=np.asarray(self.classes), bin_rotations=self.bin_rotations)

    @classmethod
    def load(cls, path) -> "PoseClassifier":
        """Read a classifier written by :meth:`save`; VvnError naming the file when missing or corrupt."""
        from . import io as vio

        def parse(z) -> "PoseClassifier":
            m = _LinearSoftmax(z["mean"], z["scale"], z["coef"], z["intercept"])
            return cls(m, np.array(z["bin_rotations"]), np.array(z["classes"]))

        return vio.read_npz(path, "pose classifier", parse,
                            missing="the network has no pose classifier: rebuild it with `vvn network build`")


@dataclass(frozen=True)
class _LinearSoftmax:
    """The standardised multinomial logistic regression as arrays (what :meth:`PoseClassifier.save`
    stores): ``p = softmax(((X - mean) / scale) @ coef.T + intercept)`` (a sigmoid for 2 classes)."""

    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: np.ndarray

    @classmethod
    def from_model(cls, model) -> "_LinearSoftmax":
        if isinstance(model, cls):
            return model
        sc, lr = model.steps[0][1], model.steps[-1][1]
        return cls(np.asarray(sc.mean_, float), np.asarray(sc.scale_, float), np.asarray(lr.coef_, float),
                   np.asarray(lr.intercept_, float))

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        z = ((X - self.mean) / self.scale) @ self.coef.T + self.intercept
        if z.shape[1] == 1:  # binary: sklearn's sigmoid of the single decision function
            p1 = 1.0 / (1.0 + np.exp(-z[:, 0]))
            return np.stack([1.0 - p1, p1], axis=1)
        z = z - z.max(1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(1, keepdims=True)


def fit_network_pose(net, groups=None, seed: int = 0) -> PoseClassifier:
    """The pose classifier of a network: trained on every network object (mirrors included) with
    the network's (estimated) rotations as labels, descriptors pooled from its grid features.

    ``groups`` (one per object, e.g. the source model) group the cross-validation folds.
    """
    X, Rs = [], []
    for j in range(net.num_objects):
        a, b = int(net.offsets[j]), int(net.offsets[j + 1])
        X.append(pose_descriptor(net.positions[a:b], net.descriptors[a:b], tuple(net.sizes[j])))
        Rs.append(net.rotations[j])
    return PoseClassifier.fit(np.array(X), np.array(Rs), groups=None if groups is None else np.asarray(groups), seed=seed)


def train_network_pose(net_dir, seed: int = 0) -> PoseClassifier:
    """Fit :func:`fit_network_pose` on the network stored in ``net_dir`` and store it as
    ``NET/pose.npz``; the cross-validation folds are grouped by the instances' source models (read
    from the collection the network was built from, when it is still there)."""
    from pathlib import Path

    from .collection import read_manifest
    from .network.model import load_network

    net_dir = Path(net_dir)
    net = load_network(net_dir, mmap=True, edges=False)
    groups = list(net.instance_ids)
    if net.settings.get("collection"):
        try:
            src = {e["id"]: e["source_id"] for e in read_manifest(net.settings["collection"])["instances"]}
            groups = [src.get(i, i) for i in net.instance_ids]
        except (VvnError, KeyError):
            pass
    clf = fit_network_pose(net, groups, seed=seed)
    clf.save(net_dir / POSE_FILE)
    return clf


def load_network_pose(net_dir) -> PoseClassifier:
    """The pose classifier stored in a network folder."""
    from pathlib import Path

    return PoseClassifier.load(Path(net_dir) / POSE_FILE)


def topk_accuracy(top: np.ndarray, true_bins: np.ndarray, ks=(1, 2, 4)) -> dict[str, float]:
    """Share of rows whose true bin is among the first k predicted bins, for each k."""
    top = np.asarray(top)
    true_bins = np.asarray(true_bins)
    return {f"top{k}": float(np.mean([t in row[:k] for row, t in zip(top, true_bins)])) for k in ks}
