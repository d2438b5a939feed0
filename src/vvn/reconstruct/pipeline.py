"""Single-image reconstruction from a virtual view network (the stage behind ``vvn reconstruct``).

:func:`reconstruct` takes a network directory (built and precomputed), an image, its mask and its
viewpoint; it aligns the image and its mirror to every network object
(:class:`vvn.network.align.Aligner`) and hands the alignments to :func:`reconstruct_from_alignment`,
which builds the target views (:class:`vvn.reconstruct.observation.TargetView`), the resampling
weights, runs the network-centered factorization (:func:`vvn.reconstruct.recon.solve_views`) and
returns a :class:`Reconstruction` in the target image's original pixel frame.

Output frame (the *target camera frame*)
-----------------------------------------
``points[:, 0:2]`` are pixels of the ORIGINAL target image (x right, y down, origin at the top-left
pixel's centre) and ``points[:, 2]`` is depth in the same pixel units, larger is farther: for the
reconstructed object-frame points X and the target camera ``(R, s, t)``,
``points = (s R[:2] X + t, s (R X)_z)``. Depth has an arbitrary offset (the factorization centres the
shape). The factorization itself runs in the features' resized frames (150 px tall) so that the
target and the network images' rows have comparable residual scales; the result is mapped back with
``original = resized / feature_scale + feature_offset`` (depth divided by ``feature_scale``).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..collection import Camera
from ..errors import VvnError
from ..geometry.rotations import check_rotation, check_viewpoint, rotation_angle_deg, viewpoint_to_rotation
from ..network.align import Aligner
from .matches import cycle_filter, edge_csr, warp_debias
from .observation import TargetView
from .recon import ReconstructionSettings, _single_thread_blas, appearance_descriptor, resampling_weights, solve_views
from .target_camera import CameraRefit

__all__ = ["Reconstruction", "reconstruct", "reconstruct_from_alignment", "flat_reconstruction", "symmetric_hidden_side",
           "hold_in_silhouette", "treat_matches", "network_edge_csr"]


@dataclass(frozen=True)
class Reconstruction:
    """A reconstructed point cloud of the target object (see the module docstring for the frame).

    Attributes
    ----------
    points : (P, 3) float64 points in the target camera frame: x, y original target pixels, z depth.
    colours : (P, 3) uint8 RGB colour of each point, sampled from the image its grid point lies in
        (the mirror's points from the mirrored image, i.e. the target image at the mirrored pixel).
    view : (P,) int64 target view of each point: 0 = the target image, 1 = its mirror (with several
        images: image k's views follow image k-1's).
    mirror : (P,) bool, True for points of the mirrored image (the hidden side).
    index : (P,) int64 index of the point among its view's grid points.
    positions : (P, 2) float64 each point's grid position in its own view's ORIGINAL image frame
        (for mirror points: the mirrored image; ``x -> W - 1 - x`` gives the target pixel).
    camera : the target camera (object frame of ``object_points`` -> original target pixels).
    object_points : (P, 3) float64 points in the reconstruction's object frame (the collection's
        frame, up to the accuracy of the network's estimated cameras).
    image_index : (P,) int64 input image of each point (several images of one object; all 0 for one).
    view_names : names of the target views.
    neighbours : per target view, the network object ids given the neighbour weight.
    residual : RMS reprojection error of the factorization (pixels of the resized frames).
    iterations : factorization sweeps.
    snapped : whether xy-snapping was applied.
    method : a label ("full", "no_inliers", ..., "flat").
    settings : the settings used.
    class_name : the object class (decides the snapping default).
    held : points the silhouette hold moved into the target's mask (``settings.silhouette``).
    learned_depth_weight : the share of the way the target points moved to the learned depth
        (``settings.learned_depth``: the fixed share, or the automatic one; 0 when off).
    learned_depth_source : the net that gave it: "network" (NET/depth_net.npz), "prior" (the
        packaged class prior), or why the automatic learned depth was off ("" when not asked for).
    camera_refit : what :func:`vvn.reconstruct.target_camera.refine_target_camera` did to the target's
        keypoint camera (``settings.depth_camera``: the refitted camera, whether it docked), or None
        when it was not asked.
    """

    points: np.ndarray
    colours: np.ndarray
    view: np.ndarray
    mirror: np.ndarray
    index: np.ndarray
    positions: np.ndarray
    camera: Camera
    object_points: np.ndarray
    image_index: np.ndarray | None = None
    view_names: tuple[str, ...] = ()
    neighbours: tuple[tuple[str, ...], ...] = ()
    residual: float = float("nan")
    iterations: int = 0
    snapped: bool = False
    method: str = "full"
    settings: ReconstructionSettings = field(default_factory=ReconstructionSettings)
    class_name: str = ""
    held: int = 0
    learned_depth_weight: float = 0.0
    learned_depth_source: str = ""
    camera_refit: CameraRefit | None = None

    def __post_init__(self) -> None:
        if self.image_index is None:
            object.__setattr__(self, "image_index", np.zeros(len(self.points), np.int64))

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def held_share(self) -> float:
        """The share of the points the silhouette hold moved (0 for an empty reconstruction)."""
        return self.held / max(len(self), 1)

    @property
    def target(self) -> np.ndarray:
        """(P,) bool: points of the target image itself (view 0)."""
        return self.view == 0

    def summary(self) -> dict:
        """JSON-able summary (counts, camera, residual, settings)."""
        return {
            "points": len(self),
            "target_points": int(self.target.sum()),
            "mirror_points": int(self.mirror.sum()),
            "views": list(self.view_names),
            "neighbours": [list(n) for n in self.neighbours],
            "residual_px": self.residual,
            "iterations": self.iterations,
            "snapped": self.snapped,
            "silhouette_held_points": int(self.held),
            "learned_depth": {"weight": float(self.learned_depth_weight), "source": self.learned_depth_source},
            "depth_camera": None if self.camera_refit is None else self.camera_refit.to_json(),
            "method": self.method,
            "class": self.class_name,
            "camera": self.camera.to_json(),
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.settings).items()},
        }


def _sample_colours(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    H, W = image.shape[:2]
    x = np.clip(np.round(xy[:, 0]).astype(np.int64), 0, W - 1)
    y = np.clip(np.round(xy[:, 1]).astype(np.int64), 0, H - 1)
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img[y, x, :3], dtype=np.uint8)


def _network_appearance(net):
    desc = net.descriptors
    offs = np.asarray(net.offsets)

    def f(idx: np.ndarray) -> np.ndarray:
        return np.stack([appearance_descriptor(np.asarray(desc[offs[j]:offs[j + 1]])) for j in idx])

    return f


def reconstruct_from_alignment(
    net,
    alignment,
    image,
    settings: ReconstructionSettings = ReconstructionSettings(),
    *,
    descriptors=None,
    class_name: str | None = None,
    method: str = "full",
    mask=None,
    depth_bank=None,
    depth_net=None,
    camera_refit: CameraRefit | None = None,
) -> Reconstruction:
    """Reconstruct a target from its alignment(s) to the network.

    Parameters
    ----------
    net : the :class:`vvn.network.model.Network` the alignment was made on (rotations, keypoints,
        mirrored flags, descriptors are read).
    alignment : a :class:`vvn.network.align.AlignmentResult` (the image and, for the mirror view,
        its mirror; ``settings.mirror=False`` ignores the mirror), or a sequence of them for several
        images of the same object: each image (and its mirror) is its own block of the observation
        matrix, and the result is in the FIRST image's camera frame.
    image : (H, W, 3) uint8 the ORIGINAL target image (colours, and the width for mirroring), or a
        sequence of them, one per alignment.
    settings : reconstruction settings.
    descriptors : the views' grid descriptors used to pick the resampling neighbours by
        appearance: ``[(T, D) image, (T', D) mirror]``, or one such pair per alignment; None:
        neighbours by viewpoint only.
    class_name : the class (default: the network's ``settings["class"]``); decides snapping's default.
    method : a label stored in the result.
    mask : (H, W) bool mask of the (first) target image, or None: with ``settings.silhouette`` every
        point is then held inside it (:func:`hold_in_silhouette`); None leaves the points as solved.
        ``settings.depth_transfer`` and ``settings.learned_depth`` need it too (the automatic learned
        depth is off without it).
    depth_bank : the network's :class:`vvn.reconstruct.depth_transfer.DepthBank` for
        ``settings.depth_transfer``; None reads ``NET/depth_bank.npz`` of the stored network.
    depth_net : the network's :class:`vvn.reconstruct.learned_depth.DepthNet` for a fixed
        ``settings.learned_depth``; None reads ``NET/depth_net.npz`` of the stored network. The
        automatic one (``"auto"``) finds its own (:func:`vvn.reconstruct.learned_depth.auto_depth_net`).
    camera_refit : what :func:`vvn.reconstruct.target_camera.refine_target_camera` did to the camera
        the alignment was docked with (recorded; ``learned_depth_mirror="auto"`` reflects the mirror
        points when it refitted the camera).

    BLAS is limited to one thread meanwhile: every product here is small or thin, and BLAS threads
    only contend for the cores (see ``benchmarks/bench_reconstruct.py``).
    """
    with _single_thread_blas():
        return _reconstruct_from_alignment(net, alignment, image, settings, descriptors, class_name, method, mask,
                                           depth_bank, depth_net, camera_refit)


def hold_in_silhouette(points: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points moved into the target's silhouette: ``(points (P, 3), moved (P,) bool)``.

    Beyond the paper (``ReconstructionSettings.silhouette``). The mask is the image of the whole
    object, its hidden side included, so every point of it projects inside the mask. A point whose
    pixel ``(x, y)`` (rounded; ``points`` in the target camera frame: original pixels, depth) lies
    outside the mask or the image gets the coordinates of the nearest mask pixel (Euclidean
    distance transform); its depth is kept. Points inside are returned unchanged.

    >>> m = np.zeros((5, 5), bool); m[1:4, 1:4] = True
    >>> p, moved = hold_in_silhouette(np.array([[2.0, 2.0, 1.0], [4.2, 2.0, 7.0], [-3.0, 2.0, 0.5]]), m)
    >>> p.tolist(), moved.tolist()
    ([[2.0, 2.0, 1.0], [3.0, 2.0, 7.0], [1.0, 2.0, 0.5]], [False, True, True])
    """
    from scipy import ndimage

    m = np.asarray(mask, bool)
    if m.ndim != 2 or not m.any():
        raise VvnError(f"silhouette: the mask must be a non-empty (H, W) bool array, got shape {m.shape}")
    P = np.array(points, dtype=np.float64, copy=True)
    H, W = m.shape
    ok = np.isfinite(P[:, :2]).all(1)
    x = np.zeros(len(P), np.int64)
    y = np.zeros(len(P), np.int64)
    x[ok] = np.rint(P[ok, 0]).astype(np.int64)
    y[ok] = np.rint(P[ok, 1]).astype(np.int64)
    inside = ok & (x >= 0) & (x < W) & (y >= 0) & (y < H)
    inside[inside] = m[y[inside], x[inside]]
    moved = ok & ~inside
    if moved.any():
        _, (iy, ix) = ndimage.distance_transform_edt(~m, return_indices=True)
        # a pixel outside the image: the nearest mask pixel of the nearest image pixel
        cx, cy = np.clip(x[moved], 0, W - 1), np.clip(y[moved], 0, H - 1)
        P[moved, 0] = ix[cy, cx]
        P[moved, 1] = iy[cy, cx]
    return P, moved


def _reconstruct_from_alignment(net, alignment, image, settings, descriptors, class_name, method,
                                mask=None, depth_bank=None, depth_net=None, camera_refit=None) -> Reconstruction:
    cls = class_name if class_name is not None else str(net.settings.get("class", ""))
    alignments = list(alignment) if isinstance(alignment, (list, tuple)) else [alignment]
    images = list(image) if isinstance(image, (list, tuple)) else [image]
    if len(images) != len(alignments) or not alignments:
        raise VvnError(f"{len(alignments)} alignment(s) but {len(images)} image(s)")
    if descriptors is None:
        descs_in = [None] * len(alignments)
    elif len(alignments) == 1 and (len(descriptors) != 1 or not isinstance(descriptors[0], (list, tuple))):
        descs_in = [descriptors]
    else:
        descs_in = list(descriptors)
    N = net.num_objects
    views, rots, descs, scales, offsets, owner = [], [], [], [], [], []
    for k, (al, img) in enumerate(zip(alignments, images)):
        Wimg = int(np.asarray(img).shape[1])
        pair = descs_in[k] if k < len(descs_in) else None
        for part, a in enumerate((al.original, al.mirror if settings.mirror else None)):
            if a is None:
                continue
            if a.location.shape[0] != N:
                raise VvnError(f"alignment {a.test_id!r} has {a.location.shape[0]} network objects, the network {N}")
            src, of = None, None
            if part == 1:
                # where each mirror point was before mirroring, in its original image's resized frame
                of = len(views) - 1
                mo = a.positions / a.feature_scale + a.feature_offset
                src = (np.stack([Wimg - 1 - mo[:, 0], mo[:, 1]], axis=1) - offsets[of]) * scales[of]
            loc = a.location
            if settings.max_view_angle is not None:
                far = rotation_angle_deg(np.asarray(net.rotations) @ np.asarray(a.rotation, np.float64).T) \
                    > settings.max_view_angle
                loc = np.where(far[:, None, None], np.nan, loc)
            if settings.min_view_angle is not None:
                near = rotation_angle_deg(np.asarray(net.rotations) @ np.asarray(a.rotation, np.float64).T) \
                    < settings.min_view_angle
                loc = np.where(near[:, None, None], np.nan, loc)
            if settings.match_quantile is not None:
                c = np.asarray(a.cost, np.float64)
                fin = np.isfinite(c) & np.isfinite(loc).all(2)
                if fin.any():
                    thr = np.quantile(c[fin], settings.match_quantile)
                    loc = np.where((fin & (c <= thr))[:, :, None], loc, np.nan)
            loc = treat_matches(net, a, loc, settings)
            views.append(TargetView(a.positions, loc, mirror_of=of, sources=src, name=a.test_id))
            rots.append(np.asarray(a.rotation, np.float64))
            descs.append(None if pair is None or len(pair) <= part else pair[part])
            scales.append(float(a.feature_scale))
            offsets.append(np.asarray(a.feature_offset, np.float64))
            owner.append(k)
    n_train = int((~np.asarray(net.mirrored, bool)).sum())
    ta = None
    if all(d is not None for d in descs):
        ta = np.stack([appearance_descriptor(d) for d in descs])
    rs = resampling_weights(np.stack(rots), np.asarray(net.rotations), n_train, settings, ta,
                            _network_appearance(net) if ta is not None else None)
    vr = solve_views(views, np.asarray(net.keypoints), np.asarray(net.rotations), rs.weights, settings,
                     snapping=settings.snap(cls), target_rotations=np.stack(rots))
    if settings.symmetric_hidden:
        vr = replace(vr, object_points=symmetric_hidden_side(vr.object_points, vr.view, vr.index, views))
    cam = vr.cameras[0]
    cam_o = Camera(cam.R, cam.s / scales[0], cam.t / scales[0] + offsets[0])
    pts = cam_o.to_camera_frame(vr.object_points)
    object_points = vr.object_points
    P = len(vr.view)
    pos = np.empty((P, 2))
    for t, v in enumerate(views):
        sel = vr.view == t
        pos[sel] = v.positions[vr.index[sel]] / scales[t] + offsets[t]
    image0 = np.asarray(images[0])
    m = None
    learned = settings.learned_depth_auto or settings.learned_depth_share > 0
    if mask is not None and (settings.silhouette or settings.depth_transfer > 0 or learned):
        m = np.asarray(mask, bool)
        if m.shape != image0.shape[:2]:
            raise VvnError(f"mask shape {m.shape} differs from image shape {image0.shape[:2]}")
    if settings.depth_transfer > 0:
        pts, object_points = _transfer_depth(net, alignments[0], views, vr, pos, pts, object_points, cam_o,
                                             image0.shape[1], m, settings, depth_bank)
    ld_weight, ld_source = 0.0, ""
    if settings.learned_depth_auto and m is None:
        ld_source = "off: no target mask"
    elif learned:
        refitted = camera_refit is not None and not camera_refit.why_off
        pts, object_points, ld_weight, ld_source = _learned_depth(net, cls, vr, views, pos, pts, object_points, cam_o,
                                                                  image0, m, settings, depth_net, refitted,
                                                                  camera_refit.camera.R if refitted else None)
    held = 0
    if settings.silhouette and m is not None:
        pts, moved = hold_in_silhouette(pts, m)
        held = int(moved.sum())
        if moved.any():  # the object frame too
            object_points = object_points.copy()
            object_points[moved] = cam_o.from_camera_frame(pts[moved])
    colours = np.empty((P, 3), np.uint8)
    is_m = np.zeros(P, bool)
    img_of = np.zeros(P, np.int64)
    for t, v in enumerate(views):
        sel = vr.view == t
        img = np.asarray(images[owner[t]])
        xy = pos[sel].copy()
        if v.mirror_of is not None:
            is_m[sel] = True
            xy[:, 0] = img.shape[1] - 1 - xy[:, 0]  # the mirrored image at x is the image at W - 1 - x
        colours[sel] = _sample_colours(img, xy)
        img_of[sel] = owner[t]
    oids = tuple(net.object_ids)
    return Reconstruction(
        points=pts,
        colours=colours,
        view=vr.view,
        mirror=is_m,
        index=vr.index,
        positions=pos,
        camera=cam_o,
        object_points=object_points,
        image_index=img_of,
        view_names=tuple(v.name for v in views),
        neighbours=tuple(tuple(oids[j] for j in n) for n in rs.neighbours),
        residual=vr.residual,
        iterations=vr.iterations,
        snapped=vr.snapped,
        method=method,
        settings=settings,
        class_name=cls,
        held=held,
        learned_depth_weight=ld_weight,
        learned_depth_source=ld_source,
        camera_refit=camera_refit,
    )


def _transfer_depth(net, alignment, views, vr, pos, pts, object_points, cam, width, mask, settings, bank):
    """``settings.depth_transfer`` on the first image's target view and its mirror
    (:mod:`vvn.reconstruct.depth_transfer`; ``mask`` checked against the image): (points, object points)."""
    from .depth_transfer import fuse_depth, load_depth_bank, transfer_depth

    if mask is None:
        raise VvnError("depth transfer needs the target's mask")
    bank = load_depth_bank(net) if bank is None else bank
    z = transfer_depth(bank, net, alignment.original, mask, k=int(settings.depth_transfer_k),
                       max_pose=float(settings.depth_transfer_pose))
    target = vr.view == 0
    mirror = np.zeros(len(vr.view), bool)
    px = pos.copy()
    if len(views) > 1 and views[1].mirror_of == 0:
        mirror = vr.view == 1
        px[mirror, 0] = width - 1 - px[mirror, 0]  # the target pixel each was mirrored from
    pts, object_points, _ = fuse_depth(pts, object_points, cam, target, vr.index, z, float(settings.depth_transfer),
                                       px, mirror)
    return pts, object_points


def _learned_depth(net, cls, vr, views, pos, pts, object_points, cam, image, mask, settings, depth_net,
                   refitted=False, plane=None):
    """``settings.learned_depth`` on the first image's target view (:mod:`vvn.reconstruct.learned_depth`),
    its mirror points as ``settings.learned_depth_mirror`` says ("auto": reflected when the target
    camera was ``refitted`` with the learned depth, else as solved; reflected about the symmetry
    plane of the camera rotation ``plane`` (3, 3) when given, else of ``cam``'s): (points, object
    points, the share used, the net's source or why the automatic one was off)."""
    from .depth_transfer import box_grid, fuse_depth
    from .learned_depth import auto_depth_net, auto_weight, load_depth_net, predict_depth

    if mask is None:
        raise VvnError("the learned depth needs the target's mask")
    target = vr.view == 0
    if settings.learned_depth_auto:
        auto = auto_depth_net(net, cls)
        if auto.net is None:
            return pts, object_points, 0.0, f"off: {auto.why_off}"
        dn, source = auto.net, auto.source
    else:
        dn, source = (load_depth_net(net) if depth_net is None else depth_net), "network"
    if not target.any():
        return pts, object_points, 0.0, source
    z = np.full(int(vr.index[target].max()) + 1, np.nan)
    z[vr.index[target]] = predict_depth(dn, image, mask, pos[target])
    if settings.learned_depth_auto:
        _, _, (_, y0, _, y1) = box_grid(mask, dn.size)
        weight = auto_weight(z[vr.index[target]], pts[target, 2], y1 - y0, auto.mse)
    else:
        weight = settings.learned_depth_share
    mode = settings.learned_depth_mirror
    if mode == "auto":
        mode = "reflect" if refitted else "solved"
    has_mirror = len(views) > 1 and views[1].mirror_of == 0
    px, mirror = pos, None
    if mode == "follow" and has_mirror:
        mirror = vr.view == 1
        px = pos.copy()
        px[mirror, 0] = image.shape[1] - 1 - px[mirror, 0]  # the target pixel each was mirrored from
    if weight <= 0:
        return pts, object_points, 0.0, source
    pts, object_points, _ = fuse_depth(pts, object_points, cam, target, vr.index, z, float(weight), px, mirror)
    if mode == "reflect" and has_mirror:
        # about the symmetry plane of the refitted camera when there is one (the object frame turned
        # from the docking camera's to the refit's: the same camera-frame points)
        turn = None if plane is None else np.asarray(cam.R, np.float64).T @ np.asarray(plane, np.float64)
        X = object_points if turn is None else object_points @ turn
        X = symmetric_hidden_side(X, vr.view, vr.index, views[:2])
        object_points = X if turn is None else X @ turn.T
        pts = cam.to_camera_frame(object_points)
    return pts, object_points, float(weight), source


_EDGE_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def network_edge_csr(net) -> tuple[np.ndarray, np.ndarray]:
    """Both-direction CSR of the network's stored edges (:func:`vvn.reconstruct.matches.edge_csr`).

    A network loaded without its edge list (the aligner's) reads ``edges.npz`` from its directory
    once; the result is cached per directory and graph fingerprint.
    """
    src, dst = np.asarray(net.edge_src), np.asarray(net.edge_dst)
    if len(src) == 0 and net.path is not None:
        key = (str(net.path), str(net.settings.get("graph_sha256")))
        if key not in _EDGE_CACHE:
            from ..network.model import load_network

            full = load_network(net.path, mmap=True, edges=True)
            _EDGE_CACHE.clear()
            _EDGE_CACHE[key] = edge_csr(full.num_nodes, full.edge_src, full.edge_dst)
        return _EDGE_CACHE[key]
    return edge_csr(net.num_nodes, src, dst)


def treat_matches(net, a, loc: np.ndarray, settings: ReconstructionSettings) -> np.ndarray:
    """(N, T, 2) a view's matches ``loc`` after the cycle check and the warp de-biasing of ``settings``
    (:mod:`vvn.reconstruct.matches`; both off: ``loc`` itself). ``a`` is the view's
    :class:`vvn.network.align.ImageAlignment` (its ``index`` and nearest docking object)."""
    if settings.cycle_tol is not None:
        idx = np.where(np.isfinite(loc).all(2), np.asarray(a.index), -1)
        loc = cycle_filter(loc, idx, np.asarray(net.offsets), np.asarray(net.positions), network_edge_csr(net),
                           settings.cycle_tol, settings.cycle_min_share)
    if settings.warp_debias > 0:
        loc = warp_debias(loc, int(a.docking.objects[0]), np.asarray(net.keypoints), np.asarray(net.boxes),
                          np.asarray(net.rotations), settings.warp_debias)
    return loc


def symmetric_hidden_side(X: np.ndarray, view: np.ndarray, index: np.ndarray, views,
                          max_distance: float = 12.0) -> np.ndarray:
    """Mirror-view points as mirror images of the target points they came from (beyond the paper).

    A point of the mirrored image at ``(x', y')`` shows, for a bilaterally symmetric object, the
    mirror image of the point X visible at ``(W - 1 - x', y')`` of the target image. In the
    reconstruction's object frame (the network's class frame, whose symmetry plane is normal to x;
    see :mod:`vvn.cameras`) that is ``(2c - X_x, X_y, X_z)`` for the plane ``x = c``. The plane's
    offset c is not fixed by the factorization (the shape is centred) and is taken as the median of
    ``(Y_x + X_x) / 2`` over the mirror points Y and their sources X.

    Parameters
    ----------
    X : (P, 3) object points; view, index : (P,) their target view and grid index.
    views : the :class:`TargetView` list (mirror views carry ``mirror_of`` and ``sources``).
    max_distance : a mirror point whose source has no reconstructed target grid point within this
        distance (pixels of the target's resized frame; the grid stride is 8) keeps its own point.

    Returns
    -------
    (P, 3) object points, mirror-view points replaced where their source point was reconstructed.
    """
    X = np.array(X, dtype=np.float64, copy=True)
    view = np.asarray(view)
    index = np.asarray(index)
    for t, v in enumerate(views):
        if v.mirror_of is None or v.sources is None:
            continue
        mine = np.flatnonzero(view == t)
        src = np.flatnonzero(view == v.mirror_of)
        if len(mine) == 0 or len(src) < 3:
            continue
        from scipy.spatial import cKDTree

        spos = views[v.mirror_of].positions[index[src]]
        d, k = cKDTree(spos).query(v.sources[index[mine]])
        ok = d <= max_distance  # a source with no reconstructed target point near it keeps its own point
        if ok.sum() < 3:
            continue
        Xs = X[src[k[ok]]]
        c = float(np.median(0.5 * (X[mine[ok], 0] + Xs[:, 0])))
        X[mine[ok]] = np.stack([2.0 * c - Xs[:, 0], Xs[:, 1], Xs[:, 2]], axis=1)
    return X


def flat_reconstruction(rec: Reconstruction) -> Reconstruction:
    """The flat baseline: the target's own grid points at their image coordinates, all at one depth.

    The depth is the mean depth of ``rec``'s target points (any constant gives the same scores once
    a translation is fitted). Mirror points are dropped: a single plane has no hidden side.
    """
    sel = rec.target
    xy = rec.positions[sel]
    z = np.full(int(sel.sum()), float(rec.points[sel, 2].mean()))
    pts = np.concatenate([xy, z[:, None]], axis=1)
    X = rec.camera.from_camera_frame(pts)  # object points consistent with the camera
    return replace(rec, points=pts, colours=rec.colours[sel], view=rec.view[sel], mirror=rec.mirror[sel],
                   index=rec.index[sel], positions=xy, object_points=X, image_index=rec.image_index[sel],
                   method="flat", snapped=True, held=0)


def reconstruct(
    net_dir: str | os.PathLike,
    image: np.ndarray,
    mask: np.ndarray,
    *,
    viewpoint: tuple[float, float, float] | None = None,
    rotation: np.ndarray | None = None,
    settings: ReconstructionSettings = ReconstructionSettings(),
    class_name: str | None = None,
    aligner=None,
    test_id: str = "target",
) -> Reconstruction:
    """Reconstruct an object from one image (and its mirror) with a stored virtual view network.

    Parameters
    ----------
    net_dir : the NET directory (built and precomputed by ``vvn network build``).
    image : (H, W, 3) uint8 RGB; mask : (H, W) bool foreground.
    viewpoint : (azimuth, elevation, theta) degrees of the object in the image, or ``rotation``
        (3, 3) object -> camera; exactly one of them.
    settings : reconstruction settings (:class:`vvn.reconstruct.recon.ReconstructionSettings`).
    class_name : overrides the network's class for the snapping default.
    aligner : an open :class:`vvn.network.align.Aligner` to reuse (``net_dir`` is then ignored).
    test_id : name of the target (its mirror is ``test_id + "~m"``).
    """
    if (viewpoint is None) == (rotation is None):
        raise VvnError("give exactly one of viewpoint and rotation for the target")
    R = check_rotation(viewpoint_to_rotation(*check_viewpoint(*viewpoint)) if viewpoint is not None else rotation)
    image = np.asarray(image)
    mask = np.asarray(mask, dtype=bool)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise VvnError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    if mask.shape != image.shape[:2]:
        raise VvnError(f"mask shape {mask.shape} differs from image shape {image.shape[:2]}")
    if not mask.any():
        raise VvnError("mask is empty")
    al = aligner if aligner is not None else Aligner(net_dir)
    alignment, descs = al.align_views(image, mask, R, test_id=test_id, mirror=settings.mirror)
    return reconstruct_from_alignment(al.network, alignment, image, settings, descriptors=descs,
                                      class_name=class_name, mask=mask)
