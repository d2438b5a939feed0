"""Procedural object classes: the embedded default source (no external files).

Every model is a triangle mesh assembled, without booleans, from closed parts (lofted sections,
boxes, convex hulls of a few points, tubes), each part closed and outward-oriented; overlapping
parts are simply concatenated, which is all a ray caster needs. Models are then put in the same
frame and units as the PASCAL3D+ CAD models of ``../shared/data/pascal3d_cad``:

* z up, the front of the object towards -y (cars, chairs, sofas and monitors face -y, aeroplanes
  point their nose to -y), the object's *right* side at +x;
* bilateral symmetry is exact: the vertex set is its own mirror image under x -> -x and each
  ``left*`` keypoint is the exact mirror image of its ``right*`` twin;
* the bounding box is centred at the origin and its diagonal is 1 (as for the CAD models).

Keypoints use the CAD class's names where the CAD class has them (``car``: wheels, lights,
windshield and rear window corners, trunk corners; ``chair``: seat, leg and back corners and
the armrest ends; ``aeroplane``: wing and elevator tips, nose, tail, rudder; ``sofa`` and
``tvmonitor``: the CAD corner names), so procedural and CAD collections of a class are
comparable. One difference is deliberate: in the PASCAL3D+ car models the *back* keypoints
(``*_back_trunk``, ``*_rearwindow``, ``*_back_light``) are named as seen from behind the car,
so ``right_back_trunk`` lies at -x there while ``right_front_wheel`` lies at +x; here every
``right*`` keypoint lies at +x. Keypoints lie on the surface or just inside it (at most about
2 % of the diagonal, within the renderer's 3 % visibility tolerance). Names a model lacks (a
chair without armrests) are absent from ``Model3D.keypoints`` and NaN in the collection.

Appearance varies per instance: every part gets its own albedo (``Model3D.face_colors``) from a
class-specific palette and the model gets a procedural texture (:class:`ProceduralTexture`:
stripes, checks and smooth noise evaluated on ``(|x|, y, z)``, so the texture is mirror
symmetric too, plus dark regions such as windows and screens), so local descriptors carry
information and mirroring gives a valid instance.

The parts are :mod:`vvn.sources.meshparts`, the class builders :mod:`vvn.sources.shapes`, the
appearance :mod:`vvn.sources.texture`; this module assembles, normalises and renders them.

Everything is deterministic by seed: ``make_model(cls, seed)`` draws every parameter from
``numpy.random.default_rng(SeedSequence([seed, class salt]))``.
"""

from __future__ import annotations

import zlib

import numpy as np
from scipy.spatial import cKDTree

from ..collection import Collection
from ..errors import VvnError
from ..progress import bar as progress_bar
from .meshparts import MIRROR_X
from .render import Model3D, Renderer, RenderSettings, mirror_name, mirror_pairs, sample_viewpoints
from .shapes import BUILDERS
from .texture import ProceduralTexture

__all__ = [
    "PROCEDURAL_CLASSES",
    "KEYPOINT_NAMES",
    "ProceduralTexture",
    "make_model",
    "make_procedural_collection",
]

# ----------------------------------------------------------------------------------------------
# keypoint names per class (fixed order = the collection's keypoint order)

KEYPOINT_NAMES: dict[str, tuple[str, ...]] = {
    "car": (
        "left_front_wheel", "right_front_wheel", "left_back_wheel", "right_back_wheel",
        "left_front_light", "right_front_light", "left_back_light", "right_back_light",
        "left_back_trunk", "right_back_trunk", "upper_left_windshield", "upper_right_windshield",
        "upper_left_rearwindow", "upper_right_rearwindow",
    ),
    "chair": (
        "seat_lower_left", "seat_lower_right", "seat_upper_left", "seat_upper_right",
        "leg_lower_left", "leg_lower_right", "leg_upper_left", "leg_upper_right",
        "back_upper_left", "back_upper_right", "left_handle_front", "right_handle_front",
        "left_handle_back", "right_handle_back",
    ),
    "aeroplane": (
        "noselanding", "tail", "rudder_upper", "rudder_lower",
        "left_wing", "right_wing", "left_elevator", "right_elevator",
    ),
    "sofa": (
        "front_bottom_left", "front_bottom_right", "left_bottom_back", "right_bottom_back",
        "seat_bottom_left", "seat_bottom_right", "seat_top_left", "seat_top_right",
        "top_left_corner", "top_right_corner",
    ),
    "tvmonitor": (
        "front_top_left", "front_top_right", "front_bottom_left", "front_bottom_right",
        "back_top_left", "back_top_right", "back_bottom_left", "back_bottom_right",
    ),
}

#: The classes :func:`make_model` knows.
PROCEDURAL_CLASSES: tuple[str, ...] = tuple(KEYPOINT_NAMES)


# ----------------------------------------------------------------------------------------------
# assembly


def _symmetrize(V: np.ndarray, model_id: str) -> np.ndarray:
    """Snap a mirror-symmetric vertex set (up to rounding) onto an exactly symmetric one."""
    tree = cKDTree(V)
    dist, j = tree.query(V * MIRROR_X)
    if dist.max() > 1e-7:
        raise AssertionError(f"{model_id}: procedural mesh is not mirror symmetric (error {dist.max():.2e})")
    Vm = V[j] * MIRROR_X
    return 0.5 * (V + Vm)


def _class_salt(class_name: str) -> int:
    return zlib.crc32(class_name.encode())


def _seed_int(seed: int) -> int:
    try:
        s = int(seed)
    except (TypeError, ValueError):
        raise VvnError(f"seed must be an integer, got {seed!r}") from None
    return s % (1 << 64)


def make_model(class_name: str, seed: int, model_id: str | None = None) -> Model3D:
    """One procedural model of ``class_name``, deterministic by ``seed``.

    Parameters
    ----------
    class_name : one of :data:`PROCEDURAL_CLASSES`.
    seed : any integer; the same seed gives the same model, bit for bit.
    model_id : id of the model (default ``f"{class_name}-s{seed}"``).

    Returns
    -------
    Model3D with vertices (V, 3) float64 in the normalised object frame (bounding box centred at
    the origin with diagonal 1, z up, front towards -y, exact mirror symmetry under x -> -x),
    faces (F, 3), keypoints (a subset of ``KEYPOINT_NAMES[class_name]``), face_colors (F, 3) and a
    :class:`ProceduralTexture`.

    Raises
    ------
    VvnError for an unknown class (the message lists the known ones).
    """
    if class_name not in BUILDERS:
        raise VvnError(f"unknown procedural class {class_name!r} (known: {', '.join(PROCEDURAL_CLASSES)})")
    s = _seed_int(seed)
    rng = np.random.default_rng(np.random.SeedSequence([s, _class_salt(class_name)]))
    parts, kp_right, layers = BUILDERS[class_name](rng)
    V, F, C = parts.arrays()
    mid = model_id if model_id is not None else f"{class_name}-s{seed}"
    V = _symmetrize(V, mid)
    lo, hi = V.min(axis=0), V.max(axis=0)
    centre = 0.5 * (lo + hi)
    centre[0] = 0.0
    scale = 1.0 / float(np.linalg.norm(hi - lo))
    Vn = (V - centre) * scale
    Vn[:, 0] = V[:, 0] * scale  # exact: no shift along x keeps the mirror pairs exact
    keypoints: dict[str, np.ndarray] = {}
    for name, p in kp_right.items():
        q = (np.asarray(p, dtype=np.float64) - centre) * scale
        if mirror_name(name) != name:
            if abs(q[0]) < 1e-6:
                raise AssertionError(f"{mid}: side keypoint {name} on the symmetry plane")
            keypoints[name] = q
            keypoints[mirror_name(name)] = q * MIRROR_X
        else:
            q[0] = 0.0
            keypoints[name] = q
    names = KEYPOINT_NAMES[class_name]
    keypoints = {n: keypoints[n] for n in names if n in keypoints}
    texture = ProceduralTexture(centre=centre, scale=scale, layers=tuple(layers))
    colors = np.clip(C, 0.0, 1.0).astype(np.float32)
    return Model3D(mid, class_name, Vn, F, keypoints, colors, texture)


def _derive(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([_seed_int(seed), *keys]).generate_state(1, dtype=np.uint64)[0])


def make_procedural_collection(
    class_name: str,
    instances: int,
    seed: int = 0,
    views_per_model: int = 1,
    settings: RenderSettings | None = None,
    progress: bool = True,
    **view_ranges,
) -> Collection:
    """A collection of renders of procedural models of one class, with full truth.

    ``M = ceil(instances / views_per_model)`` models ``f"{class_name}{k:03d}"`` are built (model k
    from a seed derived from ``(seed, k)``) and rendered from ``instances`` viewpoints drawn by
    :func:`vvn.sources.render.sample_viewpoints` (azimuth stratified over the full circle,
    PASCAL-like elevation and in-plane rotation; ``view_ranges`` are passed on: ``azimuth``,
    ``elevation``, ``theta_sd``, ``theta_max``). Viewpoints are dealt out so that each model's
    views are spread around the circle and the model index is unrelated to viewpoint: sorted by
    azimuth, view i goes to model ``perm[i % M]`` for a seeded permutation ``perm``. Instance ids
    are ``f"{model_id}_v{j:03d}"``, ordered by model then view.

    Parameters
    ----------
    class_name : one of :data:`PROCEDURAL_CLASSES`.
    instances : number of images (>= 1).
    seed : any integer; same seed -> same collection, byte for byte.
    views_per_model : images per model (>= 1).
    settings : :class:`RenderSettings` (default: 150 px tall crops).
    progress : report progress on stderr (vvn.progress).

    Raises
    ------
    VvnError for an unknown class, a bad count or a bad view range.
    """
    if class_name not in BUILDERS:
        raise VvnError(f"unknown procedural class {class_name!r} (known: {', '.join(PROCEDURAL_CLASSES)})")
    if int(instances) != instances or instances < 1:
        raise VvnError(f"instances must be a positive integer, got {instances!r}")
    if int(views_per_model) != views_per_model or views_per_model < 1:
        raise VvnError(f"views_per_model must be a positive integer, got {views_per_model!r}")
    allowed = {"azimuth", "elevation", "theta_sd", "theta_max"}
    unknown = set(view_ranges) - allowed
    if unknown:
        raise VvnError(f"unknown view setting(s) {sorted(unknown)} (known: {sorted(allowed)})")
    instances, views_per_model = int(instances), int(views_per_model)
    settings = settings if settings is not None else RenderSettings()
    n_models = -(-instances // views_per_model)
    vps = sample_viewpoints(instances, _derive(seed, 1), **view_ranges)
    order = np.argsort(vps[:, 0], kind="stable")
    perm = np.random.default_rng(_derive(seed, 2)).permutation(n_models)
    assigned: list[list[np.ndarray]] = [[] for _ in range(n_models)]
    for i, v in enumerate(order):
        assigned[int(perm[i % n_models])].append(vps[v])
    names = list(KEYPOINT_NAMES[class_name])
    insts = []

    bar = progress_bar(range(n_models), desc=f"procedural {class_name}", unit="model", progress=progress)
    for k in bar:
        mid = f"{class_name}{k:03d}"
        model = make_model(class_name, _derive(seed, 3, k), model_id=mid)
        renderer = Renderer(model, settings)
        for j, (az, el, th) in enumerate(assigned[k]):
            insts.append(renderer.render(float(az), float(el), float(th), instance_id=f"{mid}_v{j:03d}", keypoint_names=names))
    meta = {
        "source": "procedural",
        "class": class_name,
        "seed": int(seed),
        "instances": instances,
        "views_per_model": views_per_model,
        "models": n_models,
        "view_ranges": {k: (list(v) if isinstance(v, tuple) else v) for k, v in view_ranges.items()},
        "render": {"height": settings.height, "margin": settings.margin,
                   "keypoint_tolerance": settings.keypoint_tolerance},
    }
    return Collection(class_name, names, mirror_pairs(names), insts, meta)
