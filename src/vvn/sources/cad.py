"""Ground-truth collections rendered from real category CAD models (PASCAL3D+).

Two inputs are read by :func:`load_models`:

* a directory of ``<class>NN.json`` files (the layout of ``shared/data/pascal3d_cad``): ``vertices``
  a flat list ``[x0, y0, z0, ...]``, ``faces`` a flat list of triangles written ``3, i, j, k``
  (0-based), ``keypoints`` ``{name: {"x", "y", "z"}}``;
* the official PASCAL3D+ ``CAD/<class>.mat`` (or a directory holding it): a MATLAB struct array
  variable named after the class, one element per model, with fields ``vertices`` (V, 3),
  ``faces`` (F, 3) 1-based, and one field per keypoint name holding a 1x3 array, or an empty array
  where the model lacks that keypoint. Models are named ``<class>01``, ``<class>02``, ... in order.

Both are in the PASCAL3D+ object frame (z up, left/right mirror images across x = 0).

:func:`make_cad_collection` renders every model from ``views`` viewpoints drawn by
:func:`vvn.sources.render.sample_viewpoints` (azimuth stratified over the full circle, elevation
uniform in a PASCAL-like range, small in-plane rotation) with :class:`vvn.sources.render.Renderer`,
giving each model a seeded random albedo colour (per-model appearance variation). The class's
keypoint list is the sorted union of the models' names; mirror pairs come from the left/right words
in the names (:func:`vvn.sources.render.mirror_pairs`). Instance ids are ``f"{model_id}_v{k:03d}"``.

Naming quirk of the PASCAL3D+ car keypoints: the rear ones (``*_back_trunk``, ``*_rearwindow``,
``*_back_light``) name the side as seen by a viewer facing the rear, so ``left_back_trunk`` lies at
x > 0 while ``left_front_wheel`` lies at x < 0. Mirroring is unaffected: every left/right pair is a
mirror pair across x = 0 (checked in the tests on all shared models).
"""

from __future__ import annotations

import colorsys
import json
import re
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from ..collection import Collection
from ..errors import VvnError
from ..progress import bar as progress_bar
from .render import (
    Model3D,
    Renderer,
    RenderSettings,
    class_keypoint_names,
    mirror_pairs,
    sample_surface,
    sample_viewpoints,
)

__all__ = ["load_models", "load_json_model", "load_mat_models", "make_cad_collection", "model_color"]

_CLASS_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def _check_class(class_name: str) -> None:
    if not isinstance(class_name, str) or not _CLASS_RE.match(class_name):
        raise VvnError(f"bad class name {class_name!r} (letters, digits and _ only)")


def load_json_model(path: str | Path, class_name: str, model_id: str | None = None) -> Model3D:
    """Read one ``<class>NN.json`` model (format in the module docstring).

    Raises VvnError naming the file if it is missing, not JSON, or malformed.
    """
    path = Path(path)
    model_id = model_id or path.stem
    try:
        with open(path, "rb") as f:
            d = json.loads(f.read())
    except FileNotFoundError:
        raise VvnError(f"{path}: mesh file missing") from None
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise VvnError(f"{path}: corrupt mesh file ({type(exc).__name__}: {exc})") from None
    try:
        if not isinstance(d, dict):
            raise ValueError("top level is not an object")
        for key in ("vertices", "faces", "keypoints"):
            if key not in d:
                raise ValueError(f"missing field {key!r}")
        V = np.asarray(d["vertices"], dtype=np.float64)
        if V.ndim != 1 or len(V) % 3:
            raise ValueError(f"'vertices' must be a flat list of 3k numbers, got shape {V.shape}")
        Fr = np.asarray(d["faces"], dtype=np.float64)
        if Fr.ndim != 1 or len(Fr) % 4:
            raise ValueError(f"'faces' must be a flat list of '3, i, j, k' groups, got shape {Fr.shape}")
        Fr = Fr.reshape(-1, 4)
        if not np.all(Fr[:, 0] == 3):
            raise ValueError("'faces' holds a polygon that is not a triangle (count != 3)")
        kd = d["keypoints"]
        if not isinstance(kd, dict):
            raise ValueError("'keypoints' is not an object")
        kps = {str(n): np.array([float(p["x"]), float(p["y"]), float(p["z"])]) for n, p in kd.items()}
        return Model3D(model_id, class_name, V.reshape(-1, 3), Fr[:, 1:], kps)
    except VvnError as exc:
        raise VvnError(f"{path}: corrupt mesh file ({exc})") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise VvnError(f"{path}: corrupt mesh file ({type(exc).__name__}: {exc})") from None


def _mat_array(x: Any) -> np.ndarray:
    """A MATLAB numeric value as a float64 array (object wrappers unwrapped)."""
    a = np.asarray(x)
    while a.dtype == object and a.size == 1:
        a = np.asarray(a.reshape(-1)[0])
    return a


def load_mat_models(path: str | Path, class_name: str) -> list[Model3D]:
    """Read the official PASCAL3D+ ``CAD/<class>.mat`` (layout in the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise VvnError(f"{path}: mesh file missing")
    try:
        data = scipy.io.loadmat(str(path), squeeze_me=False, struct_as_record=True)
    except Exception as exc:  # scipy raises ValueError, TypeError, MatReadError, ... on bad files
        raise VvnError(f"{path}: corrupt .mat file ({type(exc).__name__}: {exc})") from None
    if class_name not in data:
        found = sorted(k for k in data if not k.startswith("__"))
        raise VvnError(f"{path}: no variable {class_name!r} (unknown class; the file holds {found})")
    arr = data[class_name]
    if arr.dtype.names is None or "vertices" not in arr.dtype.names or "faces" not in arr.dtype.names:
        raise VvnError(f"{path}: variable {class_name!r} is not a struct array with vertices and faces")
    models = []
    for k, rec in enumerate(arr.reshape(-1)):
        model_id = f"{class_name}{k + 1:02d}"
        where = f"{path}: {class_name}({k + 1})"
        try:
            V = _mat_array(rec["vertices"]).astype(np.float64)
            F = _mat_array(rec["faces"]).astype(np.float64)
            if V.ndim != 2 or V.shape[1] != 3:
                raise ValueError(f"vertices shape {V.shape}, expected (V, 3)")
            if F.ndim != 2 or F.shape[1] != 3:
                raise ValueError(f"faces shape {F.shape}, expected (F, 3)")
            if F.size and F.min() < 1:
                raise ValueError("faces must be 1-based (MATLAB) indices")
            kps = {}
            for name in arr.dtype.names:
                if name in ("vertices", "faces"):
                    continue
                val = _mat_array(rec[name])
                if val.dtype.kind not in "biuf":
                    continue  # non-numeric fields (names, labels) are not keypoints
                if val.size == 0:
                    continue  # the model lacks this keypoint
                if val.size != 3:
                    raise ValueError(f"keypoint field {name!r} has {val.size} values, expected 3 or none")
                kps[name] = val.reshape(3).astype(np.float64)
            models.append(Model3D(model_id, class_name, V, F - 1, kps))
        except VvnError as exc:
            raise VvnError(f"{where}: corrupt model ({exc})") from None
        except (TypeError, ValueError) as exc:
            raise VvnError(f"{where}: corrupt model ({exc})") from None
    if not models:
        raise VvnError(f"{path}: variable {class_name!r} holds no models (unknown class)")
    return models


def load_models(path: str | Path, class_name: str) -> list[Model3D]:
    """All CAD models of one class.

    Parameters
    ----------
    path : a directory of ``<class>NN.json`` files, a directory holding ``<class>.mat`` (or
        ``CAD/<class>.mat``), or the ``.mat`` / single ``.json`` file itself.
    class_name : e.g. "car".

    Returns
    -------
    The models, sorted by file name (JSON) or in struct order (.mat).

    Raises
    ------
    VvnError naming the path if it is missing, holds no model of the class (unknown class), or a
    model file is corrupt.
    """
    _check_class(class_name)
    path = Path(path)
    if not path.exists():
        raise VvnError(f"{path}: no such mesh file or directory")
    if path.is_file():
        if path.suffix.lower() == ".mat":
            return load_mat_models(path, class_name)
        if path.suffix.lower() == ".json":
            return [load_json_model(path, class_name)]
        raise VvnError(f"{path}: not a .json or .mat mesh file")
    pattern = re.compile(rf"^{re.escape(class_name)}(\d+)\.json$")
    files = sorted(p for p in path.iterdir() if pattern.match(p.name))
    if files:
        return [load_json_model(p, class_name) for p in files]
    for mat in (path / f"{class_name}.mat", path / "CAD" / f"{class_name}.mat"):
        if mat.is_file():
            return load_mat_models(mat, class_name)
    raise VvnError(
        f"{path}: no models of class {class_name!r} (unknown class: expected {class_name}NN.json or {class_name}.mat)"
    )


def _derived_seed(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([int(seed), *keys]).generate_state(1)[0])


def model_color(seed: int, index: int) -> np.ndarray:
    """(3,) float32 seeded albedo of model ``index``: random hue, saturation 0.25-0.75, value 0.6-0.95."""
    rng = np.random.default_rng(_derived_seed(seed, 1, index))
    h, s, v = rng.random(), rng.uniform(0.25, 0.75), rng.uniform(0.6, 0.95)
    return np.array(colorsys.hsv_to_rgb(h, s, v), dtype=np.float32)


def make_cad_collection(
    path: str | Path,
    class_name: str,
    views: int,
    seed: int = 0,
    *,
    azimuth: tuple[float, float] = (0.0, 360.0),
    elevation: tuple[float, float] = (-5.0, 30.0),
    theta_sd: float = 4.0,
    theta_max: float = 12.0,
    settings: RenderSettings | None = None,
    surface_samples: int = 2000,
    progress: bool = True,
) -> Collection:
    """Render every CAD model of a class from ``views`` viewpoints into a :class:`Collection` with truth.

    Parameters
    ----------
    path, class_name : as in :func:`load_models`.
    views : viewpoints per model (the collection has ``views * n_models`` instances).
    seed : seeds the viewpoints, model colours and surface samples (same seed, same bytes).
    azimuth, elevation, theta_sd, theta_max : viewpoint ranges (:func:`sample_viewpoints`), degrees.
    settings : :class:`RenderSettings` (default: 150 px tall, see vvn.sources.render).
    surface_samples : points of ``Truth.surface_samples`` per model (shared by its views).
    progress : report progress on stderr (vvn.progress).

    Raises
    ------
    VvnError for a missing/corrupt mesh file, an unknown class, bad view settings, or a view whose
    mask is empty (the message names the instance).
    """
    if int(views) != views or views < 1:
        raise VvnError(f"--views must be a positive integer, got {views}")
    views = int(views)
    settings = settings if settings is not None else RenderSettings()
    models = load_models(path, class_name)
    names = class_keypoint_names(models)
    if not names:
        raise VvnError(f"{path}: the {class_name} models have no keypoints")
    pairs = mirror_pairs(names)
    # validate the view settings before any rendering
    sample_viewpoints(1, seed, azimuth, elevation, theta_sd, theta_max)

    instances = []
    colors = {}
    bar = progress_bar(total=views * len(models), desc=f"render {class_name}", unit="view", progress=progress)
    with bar:
        for i, model in enumerate(models):
            color = model_color(seed, i)
            colors[model.model_id] = [round(float(c), 6) for c in color]
            model = replace(model, face_colors=np.tile(color, (len(model.faces), 1)))
            renderer = Renderer(model, settings)
            samples = sample_surface(model, surface_samples, _derived_seed(seed, 2, i))
            vps = sample_viewpoints(views, _derived_seed(seed, 3, i), azimuth, elevation, theta_sd, theta_max)
            for k, (a, e, th) in enumerate(vps):
                instances.append(
                    renderer.render(
                        float(a),
                        float(e),
                        float(th),
                        instance_id=f"{model.model_id}_v{k:03d}",
                        keypoint_names=names,
                        surface_samples=samples,
                    )
                )
                bar.update(1)
    meta = {
        "source": "cad",
        "mesh_path": str(path),
        "models": [m.model_id for m in models],
        "views": views,
        "seed": int(seed),
        "azimuth": [float(v) for v in azimuth],
        "elevation": [float(v) for v in elevation],
        "theta_sd": float(theta_sd),
        "theta_max": float(theta_max),
        "surface_samples": int(surface_samples),
        "model_colors": colors,
        "render": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(settings).items()},
    }
    return Collection(class_name=class_name, keypoint_names=names, mirror_pairs=pairs, instances=instances, meta=meta)
