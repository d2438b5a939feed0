"""Synthetic inlier extrapolation (paper section 4.1).

Under (scaled) orthographic projection a point on the 3D segment between two keypoints,
``p(alpha) = alpha * p_a + (1 - alpha) * p_b``, projects to the same combination of the projected
keypoints, ``M p(alpha) = alpha * m_a + (1 - alpha) * m_b``. So every pair of keypoints visible in a
training image gives correct correspondences across all training images for free: they "swamp" the
outliers of the virtual views in the factorization.

Layout of the synthetic columns
-------------------------------
Each pair of keypoints adds ``per_pair`` NEW points (10 in the paper: "10 synthetic inliers per
keypoint pair"), strictly between its two keypoints: pair ``(a, b)`` gets
``alpha = k / (per_pair + 1)``, ``k = 1 .. per_pair``, equally spaced along the segment. The keypoints
themselves are columns too, each kept once as its own column ``(a, a, 1.0)`` (a keypoint is an end
point of every pair it belongs to). With Z keypoints that is ``Z + Z (Z - 1) / 2 * per_pair`` columns. A column is the same semantic point
(same pair, same fraction) in every training image; it is present in an image exactly when both of its
keypoints are visible there, and it is never present in a target image (no keypoints at test time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import VvnError

__all__ = ["InlierLayout", "inlier_layout", "synthetic_inliers"]


@dataclass(frozen=True)
class InlierLayout:
    """Which synthetic point each inlier column is.

    Attributes
    ----------
    a, b : (Q,) int64 keypoint indices of the column's pair (``a == b`` for a keypoint's own column).
    alpha : (Q,) float64 the point is ``alpha * m_a + (1 - alpha) * m_b``.
    """

    a: np.ndarray
    b: np.ndarray
    alpha: np.ndarray

    def __len__(self) -> int:
        return int(self.a.shape[0])


def inlier_layout(n_keypoints: int, per_pair: int = 10) -> InlierLayout:
    """The synthetic inlier columns for ``n_keypoints`` keypoints (see the module docstring).

    >>> lay = inlier_layout(3, per_pair=10)
    >>> len(lay)  # 3 keypoints + 3 pairs * 10 new points
    33
    """
    if n_keypoints < 0:
        raise VvnError(f"n_keypoints must be >= 0, got {n_keypoints}")
    if per_pair < 1:
        raise VvnError(f"inliers per pair (new points between two keypoints) must be >= 1, got {per_pair}")
    Z = int(n_keypoints)
    a = list(range(Z))
    b = list(range(Z))
    alpha = [1.0] * Z
    interior = np.arange(1, per_pair + 1) / (per_pair + 1)
    for i in range(Z):
        for j in range(i + 1, Z):
            a.extend([i] * len(interior))
            b.extend([j] * len(interior))
            alpha.extend(interior.tolist())
    return InlierLayout(np.asarray(a, np.int64), np.asarray(b, np.int64), np.asarray(alpha, np.float64))


def synthetic_inliers(keypoints: np.ndarray, per_pair: int = 10, layout: InlierLayout | None = None) -> np.ndarray:
    """Synthetic inlier image positions for a stack of images.

    Parameters
    ----------
    keypoints : (F, Z, 2) float keypoints of F images (NaN = missing), each in its image's frame.
    per_pair : new points per keypoint pair (the keypoints not counted), 10 in the paper.
    layout : the column layout; default :func:`inlier_layout` ``(Z, per_pair)``.

    Returns
    -------
    (F, Q, 2) float64 positions, NaN where either keypoint of the column's pair is missing.

    >>> kp = np.array([[[0.0, 0.0], [11.0, 22.0]]])
    >>> synthetic_inliers(kp)[0, 2:4].tolist()  # first two new points of pair (0, 1)
    [[10.0, 20.0], [9.0, 18.0]]
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[2] != 2:
        raise VvnError(f"keypoints must have shape (F, Z, 2), got {kp.shape}")
    lay = layout if layout is not None else inlier_layout(kp.shape[1], per_pair)
    if len(lay) and max(int(lay.a.max()), int(lay.b.max())) >= kp.shape[1]:
        raise VvnError(f"inlier layout refers to keypoint {max(lay.a.max(), lay.b.max())} of {kp.shape[1]}")
    al = lay.alpha[None, :, None]
    # NaN in either keypoint propagates, so a column is missing unless both keypoints are visible
    return al * kp[:, lay.a] + (1.0 - al) * kp[:, lay.b]
