"""What can be checked of keypoint cameras without ground truth (real photos).

:func:`camera_checks` reports, for the cameras of :func:`vvn.cameras.fit_class_cameras`:

- **Reprojection error**: each instance's RMS distance between its keypoints and the projection of
  the class mean shape (with its fitted proportions) by its camera, as a share of the diagonal of
  the instance's mask box and in pixels of the 150-px-tall frame the features use (median, 90th
  percentile).
- **Left/right flip rate between mirror pairs**: for every instance and every mirror pair
  (``left_x``, ``right_x``) with both keypoints visible and at least ``min_dx`` (share of the box
  diagonal) apart in x, whether the camera puts them in the observed left-right image order. A
  camera on the wrong side of the object (front for back, the typical failure of affine cameras)
  swaps that order, so the share of swapped pairs measures such flips from keypoints alone.
  Instances with at least one swapped pair are counted too.
- **Visibility inversions**: an instance whose missing keypoints lie, on average, *in front of* its
  visible ones under its camera (depth ``(R X)_z`` of the mean shape) is probably seen from the
  wrong side; the share of such instances (among those with both visible and missing keypoints).
- **Azimuth spread**: the estimated azimuths in eight 45-degree sectors (a collection of real
  photos of cars from all around should fill them).

:func:`azimuth_order` gives the instances sorted by estimated azimuth, for the contact sheet of
``vvn cameras --sheet`` (look at it: the views should turn smoothly).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..collection import Collection
from ..geometry.rotations import rotation_to_viewpoint

__all__ = ["camera_checks", "azimuth_order"]


def camera_checks(collection: Collection, fit, *, min_dx: float = 0.02) -> dict[str, Any]:
    """Truth-free checks of ``fit`` (a :class:`vvn.cameras.ClassCameras`) on ``collection``.

    Returns a dict with ``reprojection`` (``median_share``, ``p90_share``, ``median_px150``,
    ``p90_px150``), ``mirror_pairs`` (``pairs_checked``, ``flip_rate``, ``instances_with_flip``,
    ``instances_checked``), ``visibility`` (``instances_checked``, ``inverted_share``) and ``azimuth_sectors`` (8 counts, sector k covering
    [45k - 22.5, 45k + 22.5) degrees).
    """
    names = collection.keypoint_names
    idx = {n: k for k, n in enumerate(names)}
    pairs = [(idx[a], idx[b]) for a, b in collection.mirror_pairs if a in idx and b in idx]
    share, px, checked, flipped, inst_checked, inst_flip = [], [], 0, 0, 0, 0
    vis_checked = vis_inverted = 0
    sectors = np.zeros(8, int)
    for inst in collection.instances:
        cam = fit.cameras.get(inst.id)
        if cam is None:
            continue
        ys, xs = np.nonzero(inst.mask)
        diag = float(np.hypot(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1))
        to150 = 150.0 / float(ys.max() - ys.min() + 1)
        S = fit.instance_shape(inst.id)
        proj = cam.project(np.nan_to_num(S))
        vis = inst.visible() & np.isfinite(S).all(1)
        if vis.any():
            r = float(np.sqrt(np.mean(np.sum((proj[vis] - inst.keypoints[vis]) ** 2, axis=1))))
            share.append(r / diag)
            px.append(r * to150)
        miss = ~inst.visible() & np.isfinite(S).all(1)
        if vis.any() and miss.any():
            depth = S @ cam.R[2]
            vis_checked += 1
            vis_inverted += int(depth[miss].mean() < depth[vis].mean())
        n_here = f_here = 0
        for a, b in pairs:
            if not (vis[a] and vis[b]):
                continue
            dx_obs = inst.keypoints[a, 0] - inst.keypoints[b, 0]
            if abs(dx_obs) < min_dx * diag:
                continue
            n_here += 1
            f_here += int(np.sign(proj[a, 0] - proj[b, 0]) != np.sign(dx_obs))
        checked += n_here
        flipped += f_here
        inst_checked += int(n_here > 0)
        inst_flip += int(f_here > 0)
        az = rotation_to_viewpoint(cam.R)[0]
        sectors[int(np.floor(((az + 22.5) % 360.0) / 45.0)) % 8] += 1
    q = lambda v, p: float(np.percentile(v, p)) if v else None  # noqa: E731
    return {
        "reprojection": {"median_share": q(share, 50), "p90_share": q(share, 90),
                         "median_px150": q(px, 50), "p90_px150": q(px, 90)},
        "mirror_pairs": {"pairs_checked": int(checked), "flip_rate": flipped / checked if checked else None,
                         "instances_checked": int(inst_checked), "instances_with_flip": int(inst_flip)},
        "visibility": {"instances_checked": int(vis_checked),
                       "inverted_share": vis_inverted / vis_checked if vis_checked else None},
        "azimuth_sectors": sectors.tolist(),
    }


def azimuth_order(collection: Collection) -> list[tuple[str, float]]:
    """(instance id, estimated azimuth in degrees) of the instances with a camera, sorted by azimuth
    in [0, 360)."""
    out = [(i.id, float(rotation_to_viewpoint(i.camera.R)[0]) % 360.0) for i in collection.instances if i.camera is not None]
    return sorted(out, key=lambda t: (t[1], t[0]))
