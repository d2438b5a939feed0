"""The collection data model and its on-disk format.

A *collection* is a set of images of objects of one class, each with a foreground mask, a few
semantic keypoints and, for synthetic sources, the full ground truth. Every later stage reads a
collection and adds to it (cameras, features) or reads it to build other artifacts.

Conventions: see :mod:`vvn.geometry.rotations`. Image coordinates are pixels, x to the right, y down,
origin at the centre of the top-left pixel. Keypoints are (Z, 2) float arrays in the class's fixed
name order with NaN where missing or occluded.

On disk (``DIR/``)::

    manifest.json          format, version, class, keypoint names, mirror pairs, instances
    images/<id>.png        RGB uint8
    masks/<id>.png         L uint8, 255 = foreground
    truth/<id>.npz         visible_points (H, W, 3) float32, surface_samples (S, 3) float32
    features/...           written by ``vvn features`` (see vvn.features)

Instance entries hold ``id``, ``source_id``, ``keypoints`` (Z lists [x, y], null where NaN),
``camera`` ({R, s, t} or null), ``truth`` (camera, azimuth, elevation, theta, keypoints_3d, or null).
Floats are written with Python's shortest round-trip repr, so loading gives back the same bits.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
from PIL import Image

from . import io as vio
from .errors import VvnError
from .geometry.rotations import mirror_rotation, rotation_to_viewpoint

__all__ = [
    "Camera",
    "Truth",
    "Instance",
    "Collection",
    "mirror_instance",
    "mirror_permutation",
    "save_collection",
    "load_collection",
    "update_cameras",
    "read_image",
    "max_pixels",
    "MAX_PIXELS",
    "load_image_and_mask",
    "read_manifest",
    "check_keypoints",
    "FORMAT",
    "VERSION",
    "MIRROR_SUFFIX",
    "is_mirror_id",
    "base_id",
    "mirror_id",
    "RENDERED_SOURCES",
    "is_rendered",
]

FORMAT = "vvn-collection"
VERSION = 1
#: Collection sources whose images are renders of 3D models (``vvn collection make cad|procedural``):
#: their masks are the image of the whole object and their cameras come from exact keypoints.
RENDERED_SOURCES = ("cad", "procedural")


def is_rendered(meta: Any) -> bool:
    """Whether a collection with manifest ``meta`` is of renders (``meta["source"]`` in
    :data:`RENDERED_SOURCES`); photographs and collections of unknown origin are not."""
    return isinstance(meta, dict) and meta.get("source") in RENDERED_SOURCES
#: Suffix of a mirrored copy's id: the mirror of instance ``"<id>"`` is ``"<id>~m"``.
MIRROR_SUFFIX = "~m"


def is_mirror_id(object_id: str) -> bool:
    """True for the id of a mirrored copy (``"<id>~m"``)."""
    return object_id.endswith(MIRROR_SUFFIX)


def base_id(object_id: str) -> str:
    """The instance id of an object id: ``"<id>~m"`` -> ``"<id>"``; other ids unchanged.

    >>> base_id("car01_v003~m"), base_id("car01_v003")
    ('car01_v003', 'car01_v003')
    """
    return object_id[: -len(MIRROR_SUFFIX)] if is_mirror_id(object_id) else object_id


def mirror_id(object_id: str) -> str:
    """The id of the other side: ``"<id>"`` -> ``"<id>~m"`` and ``"<id>~m"`` -> ``"<id>"``.

    >>> mirror_id("a"), mirror_id("a~m")
    ('a~m', 'a')
    """
    return base_id(object_id) if is_mirror_id(object_id) else object_id + MIRROR_SUFFIX


@dataclass(frozen=True)
class Camera:
    """Scaled orthographic camera ``x = s * R[:2] @ X + t``.

    Attributes
    ----------
    R : (3, 3) float64, rotation object -> camera (det +1).
    s : float, scale > 0 (pixels per object unit).
    t : (2,) float64, image translation in pixels.
    """

    R: np.ndarray
    s: float
    t: np.ndarray

    def __post_init__(self) -> None:
        R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        t = np.asarray(self.t, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
            raise VvnError("camera has non-finite entries")
        if not (self.s > 0):
            raise VvnError(f"camera scale must be > 0, got {self.s}")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "s", float(self.s))

    def project(self, X: np.ndarray) -> np.ndarray:
        """Project object-frame points X (N, 3) to pixels (N, 2)."""
        X = np.asarray(X, dtype=np.float64)
        return self.s * X @ self.R[:2].T + self.t

    def depth(self, X: np.ndarray) -> np.ndarray:
        """Depth (N,) of object-frame points X (N, 3): ``(R @ X)[2]``, larger is farther."""
        return np.asarray(X, dtype=np.float64) @ self.R[2]

    def to_camera_frame(self, X: np.ndarray) -> np.ndarray:
        """Object-frame points X (N, 3) in this camera's frame: ``(s R[:2] X + t, s (R X)_z)`` (N, 3).

        x, y are image pixels; z is depth in the same pixel units, larger is farther.
        """
        X = np.asarray(X, dtype=np.float64)
        return np.concatenate([self.project(X), (self.s * self.depth(X))[:, None]], axis=1)

    def from_camera_frame(self, P: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`to_camera_frame`: object-frame points (N, 3) of camera-frame points
        ``P`` (N, 3; x, y pixels, z depth in pixel units): ``R^T ((x, y) - t, z) / s``."""
        P = np.asarray(P, dtype=np.float64)
        return np.concatenate([P[:, :2] - self.t, P[:, 2:3]], axis=1) / self.s @ self.R

    def mirrored(self, width: int) -> "Camera":
        """Camera of the mirrored image (``width`` px wide) of the mirrored object.

        The mirrored image shows the mirrored object X' = M X (M = diag(-1, 1, 1)) and has
        x' = W - 1 - x. With F = diag(-1, 1, 1): R' = F R M (det +1), s' = s,
        t' = (W - 1 - t_x, t_y). Depth is unchanged: (R' X')_z = (R X)_z. Mirroring twice gives
        back the camera.
        """
        return Camera(R=mirror_rotation(self.R), s=self.s, t=np.array([width - 1 - self.t[0], self.t[1]]))

    def to_json(self) -> dict[str, Any]:
        return {"R": self.R.tolist(), "s": self.s, "t": self.t.tolist()}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Camera":
        return cls(R=np.array(d["R"], dtype=np.float64), s=float(d["s"]), t=np.array(d["t"], dtype=np.float64))


@dataclass(frozen=True)
class Truth:
    """Ground truth for a synthetic instance.

    Attributes
    ----------
    camera : the true :class:`Camera`.
    azimuth, elevation, theta : true viewpoint in degrees (see vvn.geometry.rotations).
    keypoints_3d : (Z, 3) float64 object-frame keypoints, NaN where the model lacks one.
    visible_points : (H, W, 3) float32 object-frame surface point seen at each pixel, NaN on background.
    surface_samples : (S, 3) float32 points sampled uniformly on the whole shape's surface.
    """

    camera: Camera
    azimuth: float
    elevation: float
    theta: float
    keypoints_3d: np.ndarray
    visible_points: np.ndarray
    surface_samples: np.ndarray

    @property
    def depth(self) -> np.ndarray:
        """(H, W) float32 depth ``(R @ X)[2]`` of the visible surface, NaN on background."""
        return (self.visible_points.astype(np.float64) @ self.camera.R[2]).astype(np.float32)


@dataclass(frozen=True)
class Instance:
    """One image of one object.

    Attributes
    ----------
    id : unique name within the collection (also the file stem on disk).
    image : (H, W, 3) uint8 RGB.
    mask : (H, W) bool foreground.
    keypoints : (Z, 2) float64 pixels, NaN where missing or occluded.
    source_id : the model / physical object the image shows (train/test splits are by source_id).
    camera : estimated camera (set by ``vvn cameras``), or None.
    truth : ground truth, or None for real images.
    mirrored : True when this is the horizontally flipped copy of another instance.
    """

    id: str
    image: np.ndarray
    mask: np.ndarray
    keypoints: np.ndarray
    source_id: str
    camera: Camera | None = None
    truth: Truth | None = None
    mirrored: bool = False

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    def visible(self) -> np.ndarray:
        """(Z,) bool: keypoints that are present (not NaN)."""
        return ~np.isnan(self.keypoints).any(axis=1)


@dataclass
class Collection:
    """Images of one object class.

    Attributes
    ----------
    class_name : e.g. "car".
    keypoint_names : the Z names, in the order of every instance's keypoint rows.
    mirror_pairs : (left, right) name pairs swapped by mirroring.
    instances : the instances.
    meta : free-form provenance (source, settings, seed).
    """

    class_name: str
    keypoint_names: list[str]
    mirror_pairs: list[tuple[str, str]]
    instances: list[Instance]
    meta: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.instances)

    def __getitem__(self, key: int | str) -> Instance:
        if isinstance(key, str):
            for inst in self.instances:
                if inst.id == key:
                    return inst
            raise VvnError(f"no instance named {key!r} in collection {self.class_name!r}")
        return self.instances[key]

    @property
    def source_ids(self) -> list[str]:
        return sorted({i.source_id for i in self.instances})

    @property
    def has_truth(self) -> bool:
        return bool(self.instances) and all(i.truth is not None for i in self.instances)

    def mirror_permutation(self) -> np.ndarray:
        return mirror_permutation(self.keypoint_names, self.mirror_pairs)

    def subset(self, instances: Iterable[Instance], **meta: Any) -> "Collection":
        """A collection of the same class with these instances (in this order) and ``meta`` added.

        >>> toy = Collection("car", ["a"], [], [])
        >>> toy.subset([], split="train").meta
        {'split': 'train'}
        """
        return Collection(self.class_name, self.keypoint_names, self.mirror_pairs, list(instances),
                          dict(self.meta, **meta))

    def of_sources(self, sources: Iterable[str]) -> "Collection":
        """The instances whose source (model or physical object) is one of ``sources``."""
        keep = set(sources)
        return self.subset(i for i in self.instances if i.source_id in keep)

    def mirrored(self, inst: Instance) -> Instance:
        return mirror_instance(inst, self.mirror_permutation())


def mirror_permutation(names: Sequence[str], pairs: Iterable[tuple[str, str]]) -> np.ndarray:
    """(Z,) int index array p such that mirrored_keypoints = keypoints[p] (names swapped)."""
    index = {n: k for k, n in enumerate(names)}
    perm = np.arange(len(names))
    for a, b in pairs:
        if a in index and b in index:
            perm[index[a]], perm[index[b]] = index[b], index[a]
    return perm


def mirror_instance(inst: Instance, perm: np.ndarray) -> Instance:
    """Horizontally flipped copy of an instance, a valid instance of the same (symmetric) class.

    Points map x -> W - 1 - x; keypoint rows are permuted by ``perm`` (left/right names swapped);
    the estimated camera and the truth are mirrored consistently (object frame mirrored by x -> -x).
    Mirroring twice gives back the original.
    """
    W = inst.width
    kp = inst.keypoints[perm].copy()
    kp[:, 0] = W - 1 - kp[:, 0]
    cam = inst.camera.mirrored(W) if inst.camera is not None else None
    truth = None
    if inst.truth is not None:
        tr = inst.truth
        tcam = tr.camera.mirrored(W)
        az, el, th = rotation_to_viewpoint(tcam.R)
        vp = tr.visible_points[:, ::-1].copy()
        vp[..., 0] *= -1.0
        ss = tr.surface_samples.copy()
        ss[:, 0] *= -1.0
        k3 = tr.keypoints_3d[perm].copy()
        k3[:, 0] *= -1.0
        truth = Truth(tcam, az, el, th, k3, vp, ss)
    mid = base_id(inst.id) if inst.mirrored and is_mirror_id(inst.id) else mirror_id(inst.id)
    return Instance(
        id=mid,
        image=np.ascontiguousarray(inst.image[:, ::-1]),
        mask=np.ascontiguousarray(inst.mask[:, ::-1]),
        keypoints=kp,
        source_id=inst.source_id,
        camera=cam,
        truth=truth,
        mirrored=not inst.mirrored,
    )


# ----------------------------------------------------------------------------------------------
# on-disk format


def _kp_to_json(kp: np.ndarray) -> list[list[float] | None]:
    return [None if np.isnan(row).any() else [float(row[0]), float(row[1])] for row in kp]


def _kp_from_json(rows: list, Z: int, where: str) -> np.ndarray:
    if len(rows) != Z:
        raise VvnError(f"{where}: {len(rows)} keypoints, expected {Z}")
    out = np.full((Z, 2), np.nan)
    for k, row in enumerate(rows):
        if row is not None:
            try:
                x, y = (float(v) for v in row)
            except (TypeError, ValueError):
                raise VvnError(f"{where}: keypoint #{k} must be [x, y] or null, got {row!r}") from None
            if not (np.isfinite(x) and np.isfinite(y)):
                raise VvnError(f"{where}: keypoint #{k} is not finite ({row!r}); use null for a missing keypoint")
            out[k] = (x, y)
    return out


def _k3_to_json(k3: np.ndarray) -> list[list[float] | None]:
    return [None if np.isnan(r).any() else [float(v) for v in r] for r in k3]


def _k3_from_json(rows: list) -> np.ndarray:
    out = np.full((len(rows), 3), np.nan)
    for k, r in enumerate(rows):
        if r is not None:
            out[k] = r
    return out


def _instance_entry(inst: Instance) -> dict[str, Any]:
    e: dict[str, Any] = {
        "id": inst.id,
        "source_id": inst.source_id,
        "height": inst.height,
        "width": inst.width,
        "image": f"images/{inst.id}.png",
        "mask": f"masks/{inst.id}.png",
        "keypoints": _kp_to_json(inst.keypoints),
        "camera": inst.camera.to_json() if inst.camera is not None else None,
        "truth": None,
    }
    if inst.mirrored:
        e["mirrored"] = True
    if inst.truth is not None:
        t = inst.truth
        e["truth"] = {
            "camera": t.camera.to_json(),
            "azimuth": float(t.azimuth),
            "elevation": float(t.elevation),
            "theta": float(t.theta),
            "keypoints_3d": _k3_to_json(t.keypoints_3d),
            "arrays": f"truth/{inst.id}.npz",
        }
    return e


def _manifest(col: Collection) -> dict[str, Any]:
    return vio.versioned(FORMAT, VERSION, {
        "class": col.class_name,
        "keypoint_names": list(col.keypoint_names),
        "mirror_pairs": [list(p) for p in col.mirror_pairs],
        "meta": col.meta,
        "instances": [_instance_entry(i) for i in col.instances],
    })


def _check_ids(col: Collection) -> None:
    seen = set()
    for inst in col.instances:
        if not inst.id or "/" in inst.id or inst.id in seen:
            raise VvnError(f"bad or duplicate instance id {inst.id!r}")
        seen.add(inst.id)
        if not inst.mask.any():
            raise VvnError(f"instance {inst.id}: empty mask")
        if inst.keypoints.shape != (len(col.keypoint_names), 2):
            raise VvnError(f"instance {inst.id}: keypoints shape {inst.keypoints.shape}")


def _write_instance_files(root: Path, inst: Instance) -> None:
    vio.write_png(root / f"images/{inst.id}.png", np.ascontiguousarray(inst.image, dtype=np.uint8), "RGB")
    vio.write_png(root / f"masks/{inst.id}.png", inst.mask.astype(np.uint8) * 255, "L")
    if inst.truth is not None:
        vio.write_npz(
            root / f"truth/{inst.id}.npz",
            compressed=True,
            visible_points=inst.truth.visible_points.astype(np.float32),
            surface_samples=inst.truth.surface_samples.astype(np.float32),
        )


def save_collection(col: Collection, out: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write a collection to directory ``out`` atomically.

    Everything is written into a temporary sibling directory that is swapped in for ``out`` only
    when complete (:func:`vvn.io.build_dir`), so an interrupted or failed write never leaves a
    partial collection under ``out``; leftovers of a killed earlier write are removed. An existing
    ``out`` is refused unless ``overwrite``.
    """
    out = Path(out)
    _check_ids(col)
    with vio.build_dir(out, overwrite=overwrite) as tmp:
        for sub in ("images", "masks", "truth"):
            (tmp / sub).mkdir()
        for inst in col.instances:
            _write_instance_files(tmp, inst)
        vio.write_json(tmp / "manifest.json", _manifest(col))
    col.path = out
    return out


#: Largest image vvn reads, in pixels (set ``VVN_MAX_PIXELS`` to change it). Objects are resized
#: to 150 px tall, so a bigger photo only costs memory: measured peak of ``vvn reconstruct``, about
#: 0.4 GB plus 11 bytes per pixel (0.43 GB at 14 megapixels, 1.0 GB at 57), so under 1 GB below it.
MAX_PIXELS = 40_000_000


def max_pixels() -> int:
    """The pixel-count limit: ``VVN_MAX_PIXELS`` if set (a positive integer), else :data:`MAX_PIXELS`."""
    v = os.environ.get("VVN_MAX_PIXELS")
    if v is None:
        return MAX_PIXELS
    try:
        n = int(float(v))
    except ValueError:
        n = 0
    if n <= 0:
        raise VvnError(f"VVN_MAX_PIXELS must be a positive number of pixels, got {v!r}")
    return n


def _to_8bit(im: "Image.Image", path: Path) -> "Image.Image":
    """An image of any bit depth as 8 bits per channel (16-bit scaled by 255/65535), or VvnError."""
    if im.mode.startswith("I;16") or im.mode == "I":
        a = np.asarray(im)
        if a.size and (a.min() < 0 or a.max() > 65535):
            raise VvnError(f"{path}: {im.mode} image with values outside 0..65535; convert it to 8 or 16 bits per channel")
        a = ((a.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
        return Image.fromarray(a, "L")
    if im.mode == "F":
        raise VvnError(f"{path}: floating-point image; convert it to 8 or 16 bits per channel")
    if im.mode == "P":
        return im.convert("RGBA")  # palette (with or without transparency) -> colours, then alpha dropped
    return im


def read_image(path: str | os.PathLike, mode: str = "RGB") -> np.ndarray:
    """Read an image file (any format and bit depth PIL reads) converted to 8-bit ``mode``.

    16-bit grey is scaled to 8 bits (not clipped), palettes are expanded, alpha is dropped; a
    floating-point image, or one over :func:`max_pixels` pixels, is refused (its size is read from
    the header, so a huge file costs no memory). VvnError naming the file on any problem.
    """
    path = Path(path)
    limit = max_pixels()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                w, h = im.size
                if w * h > limit:
                    raise VvnError(f"{path}: {w}x{h} image ({w * h / 1e6:.0f} megapixels) is over the limit of "
                                   f"{limit / 1e6:g} megapixels (set VVN_MAX_PIXELS to raise it)")
                return np.asarray(_to_8bit(im, path).convert(mode))
    except VvnError:
        raise
    except FileNotFoundError:
        raise VvnError(f"{path}: missing") from None
    except Image.DecompressionBombError:
        raise VvnError(f"{path}: image is over the limit of {limit / 1e6:g} megapixels (set VVN_MAX_PIXELS to raise it)") from None
    except (PermissionError, IsADirectoryError) as exc:
        raise vio.user_error(exc, path) from None
    except Exception as exc:  # PIL raises many types for corrupt files
        raise VvnError(f"{path}: unreadable image ({exc})") from None


def load_image_and_mask(image_path: str | os.PathLike, mask_path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read an RGB image and its mask (grey > 127 = object).

    Returns ``(image (H, W, 3) uint8, mask (H, W) bool)``; VvnError naming the file when one is
    missing or unreadable, when their sizes differ, or when the mask is empty.
    """
    image = read_image(image_path, "RGB")
    mask = read_image(mask_path, "L") > 127
    if mask.shape != image.shape[:2]:
        raise VvnError(f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]}, the image {image.shape[1]}x{image.shape[0]}")
    if not mask.any():
        raise VvnError(f"{mask_path}: mask is empty (no pixel > 127)")
    return np.ascontiguousarray(image), mask


def read_manifest(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate ``DIR/manifest.json``; raises VvnError naming the file on any problem."""
    root = Path(path)
    mpath = root / "manifest.json"
    if not root.is_dir():
        raise VvnError(f"{root}: not a collection directory")
    m = vio.read_versioned_json(mpath, FORMAT, VERSION, what="manifest", missing="not a vvn collection")
    for key in ("class", "keypoint_names", "mirror_pairs", "instances"):
        if key not in m:
            raise VvnError(f"{mpath}: missing field {key!r}")
    return m


def check_keypoints(kp: np.ndarray, shape: tuple[int, int], where: str, names: Sequence[str] = ()) -> np.ndarray:
    """Keypoints (Z, 2) must be finite (NaN marks a missing one) and near the image (within one
    image size of it); VvnError naming ``where`` and the keypoint otherwise."""
    kp = np.asarray(kp, dtype=np.float64)
    H, W = shape
    for k, (x, y) in enumerate(kp):
        if np.isnan(x) and np.isnan(y):
            continue
        name = names[k] if k < len(names) else f"#{k}"
        if not (np.isfinite(x) and np.isfinite(y)):
            raise VvnError(f"{where}: keypoint {name} is not finite ({x}, {y}); use null for a missing keypoint")
        if not (-W <= x <= 2 * W and -H <= y <= 2 * H):
            raise VvnError(f"{where}: keypoint {name} at ({x:g}, {y:g}) is far outside the {W}x{H} image")
    return kp


def _camera_from_json(d: Any, where: str) -> Camera:
    """A camera record checked at the boundary: R a rotation, s finite and > 0, t finite (2,)."""
    try:
        R = np.array(d["R"], dtype=np.float64)
        s = float(d["s"])
        t = np.array(d["t"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise VvnError(f"{where}: bad camera record ({type(exc).__name__}: {exc})") from None
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R @ R.T, np.eye(3), atol=1e-4) \
            or np.linalg.det(R) < 0:
        raise VvnError(f"{where}: R is not a rotation matrix")
    if not (np.isfinite(s) and s > 0):
        raise VvnError(f"{where}: scale s = {s} must be finite and > 0")
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise VvnError(f"{where}: translation t must be 2 finite numbers")
    return Camera(R=R, s=s, t=t)


def load_collection(path: str | os.PathLike, with_truth: bool = True, ids: Iterable[str] | None = None) -> Collection:
    """Read a collection directory written by :func:`save_collection` (exact round trip); with ``ids``,
    only those instances (in the manifest's order; every entry's id is still checked)."""
    root = Path(path)
    m = read_manifest(root)
    ids = None if ids is None else set(ids)
    names = list(m["keypoint_names"])
    Z = len(names)
    instances = []
    mpath = root / "manifest.json"
    seen: set[str] = set()
    for n, e in enumerate(m["instances"]):
        if not isinstance(e, dict):
            raise VvnError(f"{mpath}: instance #{n} is not a JSON object")
        iid = e.get("id")
        if not isinstance(iid, str) or not iid or "/" in iid or iid in seen:
            raise VvnError(f"{mpath}: instance #{n}: missing, bad or duplicate 'id' ({iid!r})")
        seen.add(iid)
        if ids is not None and iid not in ids:
            continue
        where = f"{mpath}: instance {iid}"
        missing = [k for k in ("source_id", "height", "width", "image", "mask", "keypoints") if k not in e]
        if missing:
            raise VvnError(f"{where}: missing {', '.join(repr(k) for k in missing)}")
        try:
            image = read_image(root / e["image"], "RGB")
            mask = read_image(root / e["mask"], "L") > 127
            if image.shape[:2] != mask.shape:
                raise VvnError(f"{where}: image {image.shape[:2]} and mask {mask.shape} differ in size")
            if (e["height"], e["width"]) != image.shape[:2]:
                raise VvnError(f"{where}: height x width {e['height']}x{e['width']} in the manifest, "
                               f"the image is {image.shape[0]}x{image.shape[1]}")
            kp = _kp_from_json(e["keypoints"], Z, where)
            check_keypoints(kp, image.shape[:2], where, names)
            source_id = str(e["source_id"])
            cam = _camera_from_json(e["camera"], f"{where}: camera") if e.get("camera") else None
            truth = None
            if with_truth and e.get("truth"):
                t = e["truth"]
                apath = root / t["arrays"]
                try:
                    with np.load(apath) as z:
                        vp, ss = z["visible_points"], z["surface_samples"]
                except FileNotFoundError:
                    raise VvnError(f"{apath}: missing") from None
                except Exception as exc:
                    raise VvnError(f"{apath}: unreadable truth arrays ({exc})") from None
                truth = Truth(
                    _camera_from_json(t["camera"], f"{where}: true camera"),
                    float(t["azimuth"]),
                    float(t["elevation"]),
                    float(t["theta"]),
                    _k3_from_json(t["keypoints_3d"]),
                    vp,
                    ss,
                )
        except VvnError:
            raise
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise VvnError(f"{where}: bad entry ({type(exc).__name__}: {exc})") from None
        instances.append(Instance(iid, image, mask, kp, source_id, cam, truth, bool(e.get("mirrored", False))))
    return Collection(
        class_name=m["class"],
        keypoint_names=names,
        mirror_pairs=[tuple(p) for p in m["mirror_pairs"]],
        instances=instances,
        meta=m.get("meta", {}),
        path=root,
    )


def update_cameras(path: str | os.PathLike, cameras: dict[str, Camera | None]) -> None:
    """Store estimated cameras (by instance id) in a collection's manifest, atomically."""
    root = Path(path)
    m = read_manifest(root)
    ids = {e["id"] for e in m["instances"]}
    unknown = set(cameras) - ids
    if unknown:
        raise VvnError(f"{root}: unknown instance(s) {sorted(unknown)[:3]}")
    for e in m["instances"]:
        if e["id"] in cameras:
            c = cameras[e["id"]]
            e["camera"] = c.to_json() if c is not None else None
    vio.write_json(root / "manifest.json", m)


def with_camera(inst: Instance, camera: Camera | None) -> Instance:
    """Copy of ``inst`` with its estimated camera replaced."""
    return replace(inst, camera=camera)
