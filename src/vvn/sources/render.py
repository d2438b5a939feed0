"""Ray-cast rendering of a triangle mesh with named 3D keypoints into a :class:`vvn.collection.Instance`.

Every synthetic source (CAD models, procedural models) goes through :class:`Renderer`. Rendering is
orthographic ray casting with Embree (``trimesh.ray.ray_pyembree.RayMeshIntersector``, built once per
model), one ray through each pixel centre; there is no hand-written rasterizer.

Conventions (see :mod:`vvn.geometry.rotations`)
-----------------------------------------------
* Object frame: z up, the class's left/right keypoints mirror images across x = 0.
* Camera: ``x = s * R[:2] @ X + t``, ``depth = (R @ X)[2]`` (larger is farther),
  ``R = viewpoint_to_rotation(azimuth, elevation, theta)``. Camera x is image right, y image down.
* Image coordinates: pixels, x right, y down, origin at the centre of the top-left pixel; pixel
  ``(row v, column u)`` is the ray through image point ``(u, v)``.

Framing
-------
The projected bounding box of the mesh's vertices spans exactly rows ``margin .. height - 1 - margin``
(scale ``s = (height - 1 - 2 margin) / (y_max - y_min)``), and the width follows the object:
``W = ceil(s (x_max - x_min)) + 1 + 2 margin``, object centred. Very wide views are capped: when that
``W`` exceeds ``max_width`` the object is shrunk so that it spans ``max_width - 1 - 2 margin`` columns,
``W = max_width``, and it is centred vertically (it then spans fewer rows than ``height - 2 margin``).
The default cap, 600 px (4 x 150), is reached by about 1 % of PASCAL-like views of the shared
PASCAL3D+ models (long sofas and aeroplanes seen from the side or the front).

Shading
-------
Lambertian with flat (per-face) normals, two-sided (each normal is turned to face the viewer, since CAD
meshes have inconsistent winding): ``intensity = ambient + diffuse * max(0, n_cam . l)`` with the
directional light ``l`` fixed in the *camera* frame (default: from the upper left, towards the viewer),
times the albedo (``Model3D.face_colors`` or ``RenderSettings.default_albedo``) times
``Model3D.texture(points)`` when given, clipped to [0, 1] and scaled to uint8. Background is 0.

Keypoint visibility
-------------------
A keypoint ``K`` (depth ``d_K``) is visible iff the first surface hit along its viewing ray (the ray
through its exact projection) is not in front of it by more than a tolerance, i.e. there is no hit
or ``d_hit >= d_K - tol``, with ``tol = keypoint_tolerance * diagonal`` (default 3 % of the diagonal
of the model's bounding box). PASCAL3D+ keypoints lie on or slightly inside the surface: measured on
the 39 shared CAD models, every keypoint is within 0.3 % of the diagonal of the surface except wheel
centres of car06 (1.2 %) and the foot centre of chair02 (2 %); 3 % keeps those visible from the
front while any keypoint behind a real layer of the object (a car's far side is ~30 % away) is
hidden. A keypoint whose projection falls outside the image (``x`` or ``y`` outside
``[-0.5, W - 0.5]``, ``[-0.5, H - 0.5]``) is also missing. Visible keypoints are exactly
``truth.camera.project(truth.keypoints_3d)``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import cached_property
from typing import Callable, Iterable, Sequence

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError
from trimesh.ray.ray_pyembree import RayMeshIntersector

from ..collection import Camera, Instance, Truth
from ..errors import VvnError
from ..geometry.rotations import viewpoint_to_rotation

__all__ = [
    "Model3D",
    "RenderSettings",
    "Renderer",
    "sample_surface",
    "sample_viewpoints",
    "class_keypoint_names",
    "mirror_pairs",
    "mirror_name",
]


@dataclass(frozen=True, eq=False)
class Model3D:
    """A triangle mesh with named 3D keypoints, in the object frame.

    Attributes
    ----------
    model_id : e.g. "car01"; becomes ``Instance.source_id``.
    class_name : e.g. "car".
    vertices : (V, 3) float64, object frame: z up, left/right mirror images across x = 0.
    faces : (F, 3) int64 vertex indices (0-based).
    keypoints : name -> (3,) float64 object-frame position; names the model lacks are absent.
    face_colors : (F, 3) float32 albedo in [0, 1], or None for ``RenderSettings.default_albedo``.
    texture : optional callable mapping object-frame points (N, 3) to a (N,) multiplicative factor in
        [0, 1] applied to the albedo (simple procedural textures); an (N, 3) per-channel factor is
        accepted too.
    """

    model_id: str
    class_name: str
    vertices: np.ndarray
    faces: np.ndarray
    keypoints: dict[str, np.ndarray]
    face_colors: np.ndarray | None = None
    texture: Callable[[np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        where = f"model {self.model_id!r}"
        try:
            V = np.asarray(self.vertices, dtype=np.float64)
            F = np.asarray(self.faces)
        except (TypeError, ValueError) as exc:
            raise VvnError(f"{where}: vertices/faces are not numeric arrays ({exc})") from None
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3:
            raise VvnError(f"{where}: vertices must be (V >= 3, 3), got {V.shape}")
        if not np.all(np.isfinite(V)):
            raise VvnError(f"{where}: non-finite vertex coordinates")
        if F.ndim != 2 or F.shape[1] != 3 or len(F) < 1:
            raise VvnError(f"{where}: faces must be (F >= 1, 3), got {F.shape}")
        if not np.issubdtype(F.dtype, np.integer):
            if not np.all(np.isfinite(F)) or not np.all(F == np.round(F)):
                raise VvnError(f"{where}: face indices must be integers")
        F = F.astype(np.int64)
        if F.min() < 0 or F.max() >= len(V):
            raise VvnError(f"{where}: face index out of range [0, {len(V)})")
        kps: dict[str, np.ndarray] = {}
        for name, p in dict(self.keypoints).items():
            p = np.asarray(p, dtype=np.float64).reshape(-1)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise VvnError(f"{where}: keypoint {name!r} must be 3 finite numbers")
            kps[str(name)] = p
        fc = self.face_colors
        if fc is not None:
            fc = np.asarray(fc, dtype=np.float32)
            if fc.shape != (len(F), 3) or not np.all((fc >= 0) & (fc <= 1)):
                raise VvnError(f"{where}: face_colors must be (F, 3) in [0, 1], got {fc.shape}")
        object.__setattr__(self, "vertices", V)
        object.__setattr__(self, "faces", F)
        object.__setattr__(self, "keypoints", kps)
        object.__setattr__(self, "face_colors", fc)

    @cached_property
    def used_vertices(self) -> np.ndarray:
        """(U, 3) float64 the vertices referenced by some face (unreferenced ones are not drawn)."""
        return self.vertices[np.unique(self.faces)]

    @cached_property
    def diagonal(self) -> float:
        """Length of the diagonal of the bounding box of the drawn vertices."""
        u = self.used_vertices
        return float(np.linalg.norm(u.max(axis=0) - u.min(axis=0)))

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(F,) float64 triangle areas."""
        return 0.5 * np.linalg.norm(_face_cross(self.vertices, self.faces), axis=1)


def _hull_vertices(points: np.ndarray) -> np.ndarray:
    """(H, 3) the convex-hull vertices of points (N, 3) (all of them if the hull is degenerate).

    Projected bounding boxes are attained at hull vertices, so framing a view needs only these.
    """
    try:
        return points[ConvexHull(points).vertices]
    except (QhullError, ValueError):
        return points


def _face_cross(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    tri = V[F]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


@dataclass(frozen=True)
class RenderSettings:
    """Rendering settings.

    Attributes
    ----------
    height : image height in pixels (the paper's objects are 150 px tall).
    margin : background pixels between the object's projected bounding box and the image border.
    max_width : widest image; wider views shrink the object to fit (see the module docstring).
    light_direction : direction towards the light in the camera frame (x right, y down, z away from
        the viewer); normalised. Default: upper left, towards the viewer.
    ambient, diffuse : Lambertian terms, ``intensity = ambient + diffuse * max(0, n . l)``.
    default_albedo : RGB albedo in [0, 1] for models without ``face_colors``.
    keypoint_tolerance : depth tolerance of keypoint visibility, as a fraction of the model's
        bounding-box diagonal (see the module docstring).
    surface_samples : number of ``Truth.surface_samples`` drawn by :func:`sample_surface` when the
        caller gives none (once per Renderer, shared by all its views).
    surface_seed : seed of those samples.
    """

    height: int = 150
    margin: int = 4
    max_width: int = 600
    light_direction: tuple[float, float, float] = (-0.35, -0.6, -0.72)
    ambient: float = 0.3
    diffuse: float = 0.7
    default_albedo: tuple[float, float, float] = (0.7, 0.7, 0.7)
    keypoint_tolerance: float = 0.03
    surface_samples: int = 2000
    surface_seed: int = 0

    def __post_init__(self) -> None:
        if int(self.height) != self.height or int(self.margin) != self.margin or self.margin < 0:
            raise VvnError(f"render settings: height and margin must be integers >= 0 ({self.height}, {self.margin})")
        if self.height - 2 * self.margin < 8:
            raise VvnError(f"render settings: height {self.height} leaves < 8 rows inside margin {self.margin}")
        if self.max_width < 2 * self.margin + 8:
            raise VvnError(f"render settings: max_width {self.max_width} too small for margin {self.margin}")
        l = np.asarray(self.light_direction, dtype=float)
        if l.shape != (3,) or not np.all(np.isfinite(l)) or np.linalg.norm(l) == 0:
            raise VvnError(f"render settings: bad light_direction {self.light_direction}")
        if self.ambient < 0 or self.diffuse < 0:
            raise VvnError("render settings: ambient and diffuse must be >= 0")
        a = np.asarray(self.default_albedo, dtype=float)
        if a.shape != (3,) or np.any(a < 0) or np.any(a > 1):
            raise VvnError(f"render settings: default_albedo must be 3 values in [0, 1], got {self.default_albedo}")
        if not (0 <= self.keypoint_tolerance < 1):
            raise VvnError(f"render settings: keypoint_tolerance must be in [0, 1), got {self.keypoint_tolerance}")
        if self.surface_samples < 1:
            raise VvnError(f"render settings: surface_samples must be >= 1, got {self.surface_samples}")


class Renderer:
    """Renders one :class:`Model3D` from any viewpoint.

    The Embree BVH is built once, in the constructor; each :meth:`render` casts one orthographic
    ray per pixel centre plus one per keypoint.

    Parameters
    ----------
    model : the mesh to draw.
    settings : :class:`RenderSettings`.
    """

    def __init__(self, model: Model3D, settings: RenderSettings = RenderSettings()):
        self.model = model
        self.settings = settings
        V, F = model.vertices, model.faces
        cross = _face_cross(V, F)
        norm = np.linalg.norm(cross, axis=1, keepdims=True)
        # degenerate faces get a zero normal (ambient only); Embree does not report hits on them anyway
        self._normals = np.divide(cross, norm, out=np.zeros_like(cross), where=norm > 0)
        self._v0 = V[F[:, 0]]
        self._hull = _hull_vertices(model.used_vertices)
        self._diag = model.diagonal
        if not self._diag > 0:
            raise VvnError(f"model {model.model_id!r}: all vertices coincide")
        mesh = trimesh.Trimesh(vertices=V, faces=F, process=False, validate=False)
        self._intersector = RayMeshIntersector(mesh)
        # build the BVH now (trimesh builds it lazily on the first query)
        self._intersector.intersects_first(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
        l = np.asarray(settings.light_direction, dtype=np.float64)
        self._light = l / np.linalg.norm(l)
        self._albedo = model.face_colors
        self._default_albedo = np.asarray(settings.default_albedo, dtype=np.float32)
        self._tol = settings.keypoint_tolerance * self._diag

    @cached_property
    def surface_samples(self) -> np.ndarray:
        """(S, 3) float32 default surface samples (``settings.surface_samples``, ``settings.surface_seed``)."""
        return sample_surface(self.model, self.settings.surface_samples, self.settings.surface_seed)

    # ------------------------------------------------------------------------------------------
    def frame(self, R: np.ndarray) -> tuple[float, np.ndarray, int, int, float]:
        """Framing of a view with rotation R: (s, t (2,), H, W, z0) with z0 the depth of the ray origins."""
        s, t, H, W, z0, _ = self._frame(R)
        return s, t, H, W, z0

    def _frame(self, R: np.ndarray) -> tuple[float, np.ndarray, int, int, float, tuple[int, int, int, int]]:
        """:meth:`frame` plus the pixel rectangle (u0, u1, v0, v1), inclusive, that the object can cover."""
        st = self.settings
        P = self._hull @ R.T
        lo, hi = P.min(axis=0), P.max(axis=0)
        ext = hi - lo
        H, m = int(st.height), int(st.margin)
        if ext[1] <= 1e-9 * self._diag:
            raise VvnError(f"model {self.model.model_id!r}: zero projected height in this view")
        s = (H - 1 - 2 * m) / ext[1]
        W = int(math.ceil(s * ext[0] - 1e-9)) + 1 + 2 * m
        if W > st.max_width:
            W = int(st.max_width)
            s = (W - 1 - 2 * m) / ext[0]
        W = max(W, 1 + 2 * m)
        centre = 0.5 * (lo[:2] + hi[:2])
        t = np.array([(W - 1) / 2.0, (H - 1) / 2.0]) - s * centre
        z0 = float(lo[2] - 0.05 * self._diag - 1e-3)
        # pixel centres inside the projected bounding box (a little slack for rounding)
        u0, v0 = np.maximum(np.ceil(s * lo[:2] + t - 1e-6), 0).astype(int)
        u1, v1 = np.minimum(np.floor(s * hi[:2] + t + 1e-6), [W - 1, H - 1]).astype(int)
        return float(s), t, H, W, z0, (int(u0), int(u1), int(v0), int(v1))

    def _cast(self, origins: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hits of rays origins (N, 3) + t D: (face index (N,) int, -1 = miss; t (N,) float64, NaN = miss).

        t is recomputed in float64 as the intersection with the hit face's plane, so hit points lie
        exactly on their rays (Embree works in float32).
        """
        dirs = np.broadcast_to(D, origins.shape)
        tri = self._intersector.intersects_first(origins, dirs).astype(np.int64)
        hit = tri >= 0
        t = np.full(len(origins), np.nan)
        if hit.any():
            f = tri[hit]
            n = self._normals[f]
            o = origins[hit]
            dn = n @ D
            num = np.einsum("ij,ij->i", self._v0[f] - o, n)
            ok = np.abs(dn) > 1e-9
            th = np.where(ok, num / np.where(ok, dn, 1.0), (self._v0[f] - o) @ D)
            t[hit] = th
        return tri, t

    def render(
        self,
        azimuth: float,
        elevation: float,
        theta: float,
        *,
        instance_id: str,
        keypoint_names: Sequence[str],
        surface_samples: np.ndarray | None = None,
    ) -> Instance:
        """Render one view.

        Parameters
        ----------
        azimuth, elevation, theta : viewpoint in degrees (:func:`vvn.geometry.rotations.viewpoint_to_rotation`).
        instance_id : id of the returned instance.
        keypoint_names : the class's Z keypoint names, in row order; names the model lacks are NaN.
        surface_samples : (S, 3) truth surface samples; default :attr:`surface_samples`.

        Returns
        -------
        Instance with image (H, W, 3) uint8, mask (H, W) bool (ray hits), keypoints (Z, 2) float64
        (NaN where absent, hidden or outside the image), ``source_id = model.model_id``, no estimated
        camera, and ``truth`` (camera, viewpoint, keypoints_3d (Z, 3), visible_points (H, W, 3)
        float32 object-frame hit points NaN on background, surface_samples).

        Raises
        ------
        VvnError if the view shows nothing (empty mask).
        """
        model = self.model
        R = viewpoint_to_rotation(azimuth, elevation, theta)
        s, t, H, W, z0, (u0, u1, v0, v1) = self._frame(R)
        D = R[2].copy()  # viewing direction in the object frame

        # one ray per pixel centre (u, v) of the object's bounding box (no other pixel can be hit):
        # camera-frame ((u - tx)/s, (v - ty)/s, z0) -> object frame via R^T
        a = (np.arange(u0, u1 + 1, dtype=np.float64) - t[0]) / s
        b = (np.arange(v0, v1 + 1, dtype=np.float64) - t[1]) / s
        origins = (b[:, None, None] * R[1] + z0 * R[2]) + a[None, :, None] * R[0]
        origins = origins.reshape(-1, 3)
        tri, tt = self._cast(origins, D)
        sub = tri >= 0
        hit = np.zeros((H, W), dtype=bool)
        hit[v0 : v1 + 1, u0 : u1 + 1] = sub.reshape(v1 - v0 + 1, u1 - u0 + 1)
        hit = hit.reshape(-1)
        tri, tt, origins = tri[sub], tt[sub], origins[sub]
        if not hit.any():
            raise VvnError(
                f"instance {instance_id}: empty mask (model {model.model_id} at azimuth {azimuth:g}, "
                f"elevation {elevation:g}, theta {theta:g})"
            )
        f = tri
        X = origins + tt[:, None] * D  # hit points, in the row-major order of the mask's True pixels

        # shading: two-sided flat Lambertian, light fixed in the camera frame
        n = self._normals[f]
        facing = n @ D
        n = n * np.where(facing > 0, -1.0, 1.0)[:, None]
        lam = np.maximum((n @ R.T) @ self._light, 0.0)
        intensity = (self.settings.ambient + self.settings.diffuse * lam).astype(np.float32)
        albedo = self._albedo[f] if self._albedo is not None else self._default_albedo[None, :]
        rgb = albedo * intensity[:, None]
        if model.texture is not None:
            factor = np.asarray(model.texture(X), dtype=np.float32)
            if factor.shape == (len(X),):
                factor = factor[:, None]
            elif factor.shape != (len(X), 3):
                raise VvnError(f"model {model.model_id!r}: texture returned shape {factor.shape}, expected ({len(X)},) or ({len(X)}, 3)")
            rgb = rgb * np.clip(factor, 0.0, 1.0)
        image = np.zeros((H * W, 3), dtype=np.uint8)
        image[hit] = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
        image = image.reshape(H, W, 3)
        mask = hit.reshape(H, W)
        visible = np.full((H * W, 3), np.nan, dtype=np.float32)
        visible[hit] = X.astype(np.float32)
        visible = visible.reshape(H, W, 3)

        camera = Camera(R, s, t)
        k3 = np.full((len(keypoint_names), 3), np.nan)
        for z, name in enumerate(keypoint_names):
            p = model.keypoints.get(name)
            if p is not None:
                k3[z] = p
        kp = self._keypoints_2d(camera, k3, H, W, z0)

        samples = self.surface_samples if surface_samples is None else np.asarray(surface_samples, dtype=np.float32)
        truth = Truth(
            camera=camera,
            azimuth=float(azimuth) % 360.0,
            elevation=float(elevation),
            theta=float(theta),
            keypoints_3d=k3,
            visible_points=visible,
            surface_samples=samples,
        )
        return Instance(
            id=instance_id,
            image=image,
            mask=mask,
            keypoints=kp,
            source_id=model.model_id,
            camera=None,
            truth=truth,
        )

    def _keypoints_2d(self, camera: Camera, k3: np.ndarray, H: int, W: int, z0: float) -> np.ndarray:
        """(Z, 2) projections of k3 (Z, 3), NaN where absent, occluded or outside the image."""
        kp = camera.project(k3)  # NaN rows stay NaN
        present = ~np.isnan(k3).any(axis=1)
        if present.any():
            K = k3[present]
            D = camera.R[2]
            dK = K @ D
            origins = K + (z0 - dK)[:, None] * D
            tri, tt = self._cast(origins, D)
            d_hit = z0 + tt
            occluded = (tri >= 0) & (d_hit < dK - self._tol)
            xy = kp[present]
            outside = (xy[:, 0] < -0.5) | (xy[:, 0] > W - 0.5) | (xy[:, 1] < -0.5) | (xy[:, 1] > H - 0.5)
            xy[occluded | outside] = np.nan
            kp[present] = xy
        return kp


# ----------------------------------------------------------------------------------------------
# sampling


def sample_surface(model: Model3D, n: int, seed: int) -> np.ndarray:
    """n points (n, 3) float32 uniformly distributed on the model's surface (area-weighted).

    Faces are drawn with probability proportional to area, points uniformly inside them
    (reflected barycentric coordinates). Deterministic by seed.
    """
    if n < 1:
        raise VvnError(f"surface samples: n must be >= 1, got {n}")
    area = model.face_areas
    total = float(area.sum())
    if not total > 0:
        raise VvnError(f"model {model.model_id!r}: zero surface area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area) / total
    f = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(area) - 1)
    r = rng.random((n, 2))
    flip = r.sum(axis=1) > 1.0
    r[flip] = 1.0 - r[flip]
    tri = model.vertices[model.faces[f]]
    pts = tri[:, 0] + r[:, :1] * (tri[:, 1] - tri[:, 0]) + r[:, 1:] * (tri[:, 2] - tri[:, 0])
    return pts.astype(np.float32)


def sample_viewpoints(
    n: int,
    seed: int,
    azimuth: tuple[float, float] = (0.0, 360.0),
    elevation: tuple[float, float] = (-5.0, 30.0),
    theta_sd: float = 4.0,
    theta_max: float = 12.0,
) -> np.ndarray:
    """n viewpoints (n, 3): columns azimuth, elevation, theta in degrees, deterministic by seed.

    Azimuth is stratified over ``azimuth`` (view k uniform in the k-th of n equal sub-intervals, so
    it is uniform over the range and covers it evenly); elevation is uniform in ``elevation``
    (PASCAL-like default -5..30); the in-plane rotation theta is normal with standard deviation
    ``theta_sd``, truncated (by resampling) to ``[-theta_max, theta_max]`` (PASCAL3D+ in-plane
    rotations are mostly within a few degrees).
    """
    if int(n) != n or n < 1:
        raise VvnError(f"views: must be a positive integer, got {n}")
    a0, a1 = (float(v) for v in azimuth)
    e0, e1 = (float(v) for v in elevation)
    if not a0 <= a1:
        raise VvnError(f"azimuth range: low > high ({a0}, {a1})")
    if not (-90.0 <= e0 <= e1 <= 90.0):
        raise VvnError(f"elevation range must satisfy -90 <= low <= high <= 90, got ({e0}, {e1})")
    if theta_sd < 0 or theta_max < 0:
        raise VvnError(f"theta_sd and theta_max must be >= 0, got {theta_sd}, {theta_max}")
    n = int(n)
    rng = np.random.default_rng(seed)
    az = a0 + (a1 - a0) * (np.arange(n) + rng.random(n)) / n
    el = rng.uniform(e0, e1, n)
    th = rng.normal(0.0, 1.0, n) * theta_sd
    if theta_sd > 0:
        bad = np.abs(th) > theta_max
        while bad.any():
            th[bad] = rng.normal(0.0, 1.0, int(bad.sum())) * theta_sd
            bad = np.abs(th) > theta_max
    return np.stack([az, el, th], axis=1)


# ----------------------------------------------------------------------------------------------
# keypoint names


def class_keypoint_names(models: Iterable[Model3D]) -> list[str]:
    """The class's keypoint list: sorted union of the models' keypoint names."""
    names: set[str] = set()
    for m in models:
        names.update(m.keypoints)
    return sorted(names)


_TOKEN = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+|[^A-Za-z\d]+")
_SIDE = {"left": "right", "right": "left", "l": "r", "r": "l"}


def _swap_token(tok: str) -> str:
    other = _SIDE.get(tok.lower())
    if other is None:
        return tok
    if tok.isupper():
        return other.upper()
    if tok[0].isupper():
        return other.capitalize()
    return other


def mirror_name(name: str) -> str:
    """The name of the mirror-image keypoint: side words swapped, case kept.

    Side words are whole tokens (split at non-letters and camel-case boundaries) ``left``/``right``
    and the single letters ``l``/``r``, in any case: ``left_back_trunk`` -> ``right_back_trunk``,
    ``seat_top_left`` -> ``seat_top_right``, ``L_F_WheelCenter`` -> ``R_F_WheelCenter``,
    ``Left_Wing_Base`` -> ``Right_Wing_Base``, ``frontLeft`` -> ``frontRight``.

    >>> mirror_name("lower_left_windshield")
    'lower_right_windshield'
    """
    return "".join(_swap_token(t) for t in _TOKEN.findall(name))


def _is_left(name: str) -> bool:
    for tok in _TOKEN.findall(name):
        side = tok.lower()
        if side in _SIDE:
            return side in ("left", "l")
    return False


def mirror_pairs(names: Sequence[str]) -> list[tuple[str, str]]:
    """(left, right) name pairs among ``names`` swapped by mirroring, sorted.

    ``right = mirror_name(left)``; the left member is the one whose first side word is left/l.
    Names without a side word, or whose mirror is not in ``names``, are their own mirror.

    >>> mirror_pairs(["seat_top_left", "seat_top_right", "nose", "left_wing"])
    [('seat_top_left', 'seat_top_right')]
    """
    present = set(names)
    pairs = set()
    for a in names:
        b = mirror_name(a)
        if b != a and b in present:
            pairs.add((a, b) if _is_left(a) else (b, a))
    return sorted(pairs)
