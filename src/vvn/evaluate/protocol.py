"""The alignment protocol of the paper (eq. 5) and the train/test split.

Keypoint transfer error of one test/train pair: for every keypoint visible in both images, take the test
grid point nearest to the test keypoint, follow its match into the training object, and measure the
distance to that object's keypoint, in pixels of the training object's 150-px-tall feature frame. The
pair's error is the mean over those keypoints. Pairs are binned by the viewpoint difference (the angle
of ``R_test R_train^T`` of the TRUE cameras, degrees) into 30-degree bins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..collection import Collection
from ..errors import VvnError
from ..geometry.rotations import rotation_angle_deg

__all__ = ["BINS_DEG", "DEFAULT_TEST_FRACTION", "DEFAULT_SPLIT_SEED", "Split", "split_by_source", "nearest_grid_points", "transfer_error", "bin_index", "bin_means"]

#: Viewpoint-difference bins in degrees.
BINS_DEG: tuple[tuple[int, int], ...] = ((0, 30), (30, 60), (60, 90), (90, 120), (120, 150), (150, 180))

#: Share of source models held out for testing (the evaluations' standard split).
DEFAULT_TEST_FRACTION = 0.2
#: Seed of the standard split (and of the evaluations' sampling).
DEFAULT_SPLIT_SEED = 0


@dataclass(frozen=True)
class Split:
    """Train/test split by source (model or physical object): no source is in both.

    Attributes
    ----------
    train, test : instance ids.
    train_sources, test_sources : the source ids of each side.
    """

    train: list[str]
    test: list[str]
    train_sources: list[str]
    test_sources: list[str]


def split_by_source(col: Collection, test_fraction: float = DEFAULT_TEST_FRACTION, seed: int = DEFAULT_SPLIT_SEED) -> Split:
    """Random split of the collection's sources (seeded); at least one source on each side."""
    sources = col.source_ids
    if len(sources) < 2:
        raise VvnError(f"collection {col.class_name!r} has {len(sources)} source model(s): a split by model needs >= 2")
    if not 0 < test_fraction < 1:
        raise VvnError(f"test fraction must be in (0, 1), got {test_fraction}")
    rng = np.random.default_rng(seed)
    order = [sources[i] for i in rng.permutation(len(sources))]
    n_test = min(max(1, int(round(test_fraction * len(sources)))), len(sources) - 1)
    test_s = sorted(order[:n_test])
    train_s = sorted(order[n_test:])
    ts = set(test_s)
    test = [i.id for i in col.instances if i.source_id in ts]
    train = [i.id for i in col.instances if i.source_id not in ts]
    return Split(train, test, train_s, test_s)


def nearest_grid_points(positions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Index (K,) of the grid point (M, 2) nearest to each of ``points`` (K, 2)."""
    d = np.linalg.norm(np.asarray(points, float)[:, None, :] - np.asarray(positions, float)[None], axis=-1)
    return np.argmin(d, axis=1)


def transfer_error(
    test_positions: np.ndarray,
    test_keypoints: np.ndarray,
    matches: np.ndarray,
    train_keypoints: np.ndarray,
) -> float:
    """Mean keypoint-transfer error (paper eq. 5) of one pair, NaN when no keypoint is shared.

    Parameters
    ----------
    test_positions : (M, 2) test grid points (test feature frame).
    test_keypoints : (Z, 2) test keypoints in the same frame, NaN where missing.
    matches : (M, 2) location in the training object's feature frame matched to each test grid point,
        NaN where a point has no match (such keypoints count as missing for this pair).
    train_keypoints : (Z, 2) training keypoints in the training feature frame, NaN where missing.
    """
    tk = np.asarray(test_keypoints, float)
    rk = np.asarray(train_keypoints, float)
    both = ~np.isnan(tk).any(1) & ~np.isnan(rk).any(1)
    if not both.any():
        return float("nan")
    g = nearest_grid_points(test_positions, tk[both])
    pred = np.asarray(matches, float)[g]
    err = np.linalg.norm(pred - rk[both], axis=1)
    err = err[~np.isnan(err)]
    return float(err.mean()) if len(err) else float("nan")


def bin_index(R_test: np.ndarray, R_train: np.ndarray) -> int:
    """Viewpoint-difference bin of a pair from their true rotations (3, 3)."""
    ang = float(rotation_angle_deg(np.asarray(R_test) @ np.asarray(R_train).T))
    return min(int(ang // 30), len(BINS_DEG) - 1)


def bin_means(errors: np.ndarray, bins: np.ndarray) -> list[float | None]:
    """Mean of the finite ``errors`` (n,) per bin index ``bins`` (n,); None for an empty bin."""
    errors = np.asarray(errors, float)
    bins = np.asarray(bins)
    out: list[float | None] = []
    for b in range(len(BINS_DEG)):
        sel = (bins == b) & np.isfinite(errors)
        out.append(float(errors[sel].mean()) if sel.any() else None)
    return out
