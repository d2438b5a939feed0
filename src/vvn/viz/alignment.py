"""Alignment figures (paper figs. 1, 2 and 6 style): a test object and several network objects at
increasing viewpoint difference, with corresponding points in matching colours.

Each test grid point gets a colour from its position on the test object
(:func:`vvn.viz.matches.position_colors`: hue left to right, brightness top to bottom); its geodesic
match on every shown network object is drawn in the same colour, so a good alignment shows the same
colour layout on every object and drift shows as misplaced colours. Test points left without a
docking edge (the cheapest-incoming rule) are drawn as small grey rings on the test panel only.

Panels show each object in its features' resized frame (150 px tall, plus a margin), where the
network stores node positions; the test panel likewise. Network objects are chosen by the angle of
``R_test R_j^T`` (estimated network cameras) closest to each requested angle, and captioned with
it. With an :class:`~vvn.network.align.AlignmentResult` that has a mirror, a second row shows the
mirrored test image and its matches.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from .. import io as vio
from ..collection import load_collection, mirror_instance
from ..errors import VvnError
from ..geometry.rotations import rotation_angle_deg
from ..network.model import load_network
from .matches import position_colors

__all__ = ["pick_objects", "alignment_panels", "alignment_figure", "DEFAULT_ANGLES"]

#: Viewpoint differences (degrees) of the network objects shown by default.
DEFAULT_ANGLES = (15.0, 45.0, 90.0, 135.0, 175.0)


def pick_objects(rotation: np.ndarray, rotations: np.ndarray, angles: Sequence[float] = DEFAULT_ANGLES,
                 exclude: Sequence[int] = ()) -> list[tuple[int, float]]:
    """For each angle, the object whose viewpoint difference to ``rotation`` is closest to it.

    Parameters
    ----------
    rotation : (3, 3) test rotation; rotations : (N, 3, 3) network rotations.
    angles : wanted viewpoint differences in degrees.
    exclude : object indices never picked (e.g. the test object itself).

    Returns
    -------
    ``[(object index, angle in degrees), ...]`` sorted by angle, without repeats.
    """
    R = np.asarray(rotation, np.float64)
    diff = rotation_angle_deg(np.einsum("ab,ncb->nac", R, np.asarray(rotations, np.float64)))
    free = np.ones(len(diff), dtype=bool)
    free[list(exclude)] = False
    out = []
    for a in angles:
        if not free.any():
            break
        cand = np.flatnonzero(free)
        j = int(cand[np.argmin(np.abs(diff[cand] - a))])
        free[j] = False
        out.append((j, float(diff[j])))
    return sorted(out, key=lambda p: p[1])


def _resized_panel(image: np.ndarray, scale: float, offset: np.ndarray, size: Sequence[int], margin: int) -> np.ndarray:
    """The image warped into its resized frame ``(orig - offset) * scale`` plus ``margin`` px around."""
    s = float(scale)
    ox, oy = np.asarray(offset, np.float64)
    M = np.array([[s, 0.0, -s * ox + margin], [0.0, s, -s * oy + margin]])
    H, W = int(size[0]) + 2 * margin, int(size[1]) + 2 * margin
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return cv2.warpAffine(np.ascontiguousarray(img[:, :, :3]), M, (W, H), flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(255, 255, 255))


def _draw(panel: np.ndarray, points: np.ndarray, colors: np.ndarray, zoom: float, margin: int, radius: float,
          hollow: np.ndarray | None = None) -> np.ndarray:
    size = (int(round(panel.shape[1] * zoom)), int(round(panel.shape[0] * zoom)))
    out = cv2.resize(panel, size, interpolation=cv2.INTER_LINEAR)
    shift = 4
    r = int(round(radius * (1 << shift)))
    ok = np.isfinite(points).all(axis=1)
    q = np.rint(((points + margin + 0.5) * zoom - 0.5) * (1 << shift))
    for k in np.flatnonzero(ok):
        x, y = int(q[k, 0]), int(q[k, 1])
        if hollow is not None and hollow[k]:
            cv2.circle(out, (x, y), r, (150, 150, 150), 1, cv2.LINE_AA, shift)
            continue
        cv2.circle(out, (x, y), r + (1 << shift), (20, 20, 20), -1, cv2.LINE_AA, shift)
        cv2.circle(out, (x, y), r, tuple(int(v) for v in colors[k]), -1, cv2.LINE_AA, shift)
    return out


def _caption(panel: np.ndarray, text: str, top: int = 18) -> np.ndarray:
    out = np.full((panel.shape[0] + top, panel.shape[1], 3), 255, np.uint8)
    out[top:] = panel
    cv2.putText(out, text, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def _stack(images: list[np.ndarray], axis: int, gap: int) -> np.ndarray:
    """RGB images side by side (axis 1) or one above the other (axis 0), ``gap`` px of white between,
    aligned to the top-left corner."""
    size = [0, 0]
    size[axis] = sum(im.shape[axis] for im in images) + gap * (len(images) - 1)
    size[1 - axis] = max(im.shape[1 - axis] for im in images)
    out = np.full((size[0], size[1], 3), 255, np.uint8)
    at = 0
    for im in images:
        if axis == 1:
            out[: im.shape[0], at : at + im.shape[1]] = im
        else:
            out[at : at + im.shape[0], : im.shape[1]] = im
        at += im.shape[axis] + gap
    return out


def _hstack(panels: list[np.ndarray], gap: int = 10) -> np.ndarray:
    return _stack(panels, 1, gap)


def _vstack(rows: list[np.ndarray], gap: int = 14) -> np.ndarray:
    return _stack(rows, 0, gap)


def alignment_panels(
    alignment,
    test_image: np.ndarray,
    network,
    object_images: dict[str, np.ndarray],
    *,
    angles: Sequence[float] = DEFAULT_ANGLES,
    exclude: Sequence[str] = (),
    zoom: float = 2.0,
    radius: float = 2.6,
    margin: int = 6,
) -> np.ndarray:
    """One figure row: the test object and the picked network objects with matching colours.

    Parameters
    ----------
    alignment : :class:`vvn.network.align.ImageAlignment` (its test frame maps ``test_image``).
    test_image : (H, W, 3) uint8 the test image the alignment was computed on (the mirrored image
        for a mirror alignment).
    network : the :class:`vvn.network.model.Network`.
    object_images : ``{object id: (H, W, 3) uint8}`` images of the network objects (mirrored for
        ``"~m"`` objects); objects missing from it are not picked.
    exclude : object ids never shown (e.g. the test object itself when it is in the network).

    Returns
    -------
    (H_out, W_out, 3) uint8 RGB.
    """
    a = alignment
    T = a.num_points
    box = (a.positions[:, 0].min(), a.positions[:, 1].min(), a.positions[:, 0].max(), a.positions[:, 1].max())
    colors = position_colors(a.positions, box)
    un = a.unmatched()
    test_panel = _resized_panel(test_image, a.feature_scale, a.feature_offset, a.size, margin)
    panels = [_caption(_draw(test_panel, a.positions, colors, zoom, margin, radius, hollow=un),
                       f"test {a.test_id}  ({T - int(un.sum())}/{T} docked)")]
    ids = list(network.object_ids)
    excl = [ids.index(e) for e in exclude if e in ids] + [j for j, o in enumerate(ids) if o not in object_images]
    for j, ang in pick_objects(a.rotation, network.rotations, angles, excl):
        oid = ids[j]
        panel = _resized_panel(object_images[oid], network.feature_scales[j], network.feature_offsets[j],
                               network.sizes[j], margin)
        idx, loc, cost = a.for_object(j)
        n_ok = int((idx >= 0).sum())
        panels.append(_caption(_draw(panel, loc, colors, zoom, margin, radius),
                               f"{oid}  {ang:.0f} deg  ({n_ok} matched)"))
    return _hstack(panels)


def alignment_figure(
    result,
    out_path: str | os.PathLike,
    *,
    test_image: np.ndarray,
    network=None,
    collection=None,
    angles: Sequence[float] = DEFAULT_ANGLES,
    exclude: Sequence[str] = (),
    zoom: float = 1.5,
) -> Path:
    """Write the alignment figure of an :class:`~vvn.network.align.AlignmentResult` to a PNG.

    Parameters
    ----------
    result : the alignment (with or without mirror).
    out_path : PNG path (written to a temporary name, then renamed).
    test_image : (H, W, 3) uint8 the (unmirrored) test image.
    network : the network (default: loaded from ``result.network``).
    collection : the network's collection (default: loaded from the network settings' path).
    exclude : object ids never shown.

    Returns
    -------
    The PNG path.
    """
    net = network if network is not None else load_network(result.network, edges=False)
    if collection is None:
        cpath = net.settings.get("collection")
        if not cpath or not Path(cpath).exists():
            raise VvnError(f"network collection {cpath!r} not found: pass the collection to draw the figure")
        collection = load_collection(cpath, with_truth=False)
    images: dict[str, np.ndarray] = {}
    perm = collection.mirror_permutation()

    by_id = {i.id: i for i in collection.instances}
    for oid, iid, mir in zip(net.object_ids, net.instance_ids, net.mirrored):
        inst = by_id.get(iid)
        if inst is None:
            continue
        images[oid] = mirror_instance(inst, perm).image if (bool(mir) != bool(inst.mirrored)) else inst.image
    img = np.asarray(test_image)
    rows = [alignment_panels(result.original, img, net, images, angles=angles, exclude=exclude, zoom=zoom)]
    if result.mirror is not None:
        rows.append(alignment_panels(result.mirror, np.ascontiguousarray(img[:, ::-1]), net, images, angles=angles,
                                     exclude=exclude, zoom=zoom))
    fig = _vstack(rows)
    out = Path(out_path)
    with vio.os_errors(out):
        out.parent.mkdir(parents=True, exist_ok=True)
    return vio.write_png(out, fig, "RGB")
