"""Point clouds: PLY files, turntable renders (like the paper's figure 1) and an offline HTML viewer.

Frame of the points: the target camera frame of :mod:`vvn.reconstruct.pipeline` (x right, y down,
z away from the viewer, all in pixels). Renders and the viewer show the object as seen in the image
at azimuth 0 and elevation 0; a view at azimuth ``a`` turns the object by ``a`` degrees about the
image's vertical axis through the cloud's centre (the camera moves to the object's right for
``a > 0``); elevation ``e > 0`` raises the camera by ``e`` degrees (at 90 the object is seen from
straight above, with the image's bottom edge towards the viewer's bottom).
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from .. import io as vio
from ..errors import VvnError

__all__ = [
    "write_ply",
    "read_ply",
    "view_rotation",
    "render_views",
    "write_html",
    "plotly_figure",
    "VIEWER_EYE",
    "save_reconstruction",
    "DEFAULT_AZIMUTHS",
    "DEFAULT_ELEVATIONS",
]

#: Azimuths (degrees) of the first row of :func:`render_views`.
DEFAULT_AZIMUTHS = (0.0, 45.0, 90.0, 135.0, 180.0)
#: Elevations (degrees) of the second row of :func:`render_views` (at azimuth 0).
DEFAULT_ELEVATIONS = (-30.0, 0.0, 30.0, 60.0, 90.0)


def _check_cloud(points: np.ndarray, colours: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise VvnError(f"points must have shape (P, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise VvnError("points have non-finite coordinates")
    if colours is None:
        c = np.full((len(p), 3), 200, np.uint8)
    else:
        c = np.asarray(colours)
        if c.shape != p.shape:
            raise VvnError(f"colours must have shape {p.shape}, got {c.shape}")
        c = np.clip(c, 0, 255).astype(np.uint8)
    return p, c


def write_ply(path: str | os.PathLike, points: np.ndarray, colours: np.ndarray | None = None, *,
              binary: bool = True, comments: Sequence[str] = ()) -> Path:
    """Write a coloured point cloud as PLY (binary little-endian or ASCII), atomically.

    Parameters
    ----------
    points : (P, 3) float coordinates, written as float32 ``x y z``.
    colours : (P, 3) uint8 RGB, written as ``red green blue`` uchar (default light grey).
    binary : binary_little_endian (default) or ascii.
    comments : header comment lines (no newlines).
    """
    p, c = _check_cloud(points, colours)
    fmt = "binary_little_endian" if binary else "ascii"
    head = ["ply", f"format {fmt} 1.0"]
    head += [f"comment {line}" for line in comments if "\n" not in line]
    head += [f"element vertex {len(p)}", "property float x", "property float y", "property float z",
             "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    header = ("\n".join(head) + "\n").encode("ascii")
    if binary:
        rec = np.empty(len(p), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
        rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
        rec["r"], rec["g"], rec["b"] = c[:, 0], c[:, 1], c[:, 2]
        body = rec.tobytes()
    else:
        buf = io.StringIO()
        for (x, y, z), (r, g, b) in zip(p.astype(np.float32).tolist(), c.tolist()):
            buf.write(f"{x!r} {y!r} {z!r} {r} {g} {b}\n")
        body = buf.getvalue().encode("ascii")
    path = Path(path)
    vio.write_bytes(path, header + body)
    return path


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY written by :func:`write_ply`: ``(points (P, 3) float32, colours (P, 3) uint8)``."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise VvnError(f"{path}: missing") from None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise VvnError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    body = data[end + len(b"end_header\n"):]
    n = None
    fmt = None
    for line in header:
        tok = line.split()
        if tok[:1] == ["format"]:
            fmt = tok[1]
        if tok[:2] == ["element", "vertex"]:
            n = int(tok[2])
    if n is None or fmt not in ("ascii", "binary_little_endian"):
        raise VvnError(f"{path}: unsupported PLY header")
    if fmt == "binary_little_endian":
        dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
        if len(body) < n * dt.itemsize:
            raise VvnError(f"{path}: truncated PLY body")
        rec = np.frombuffer(body[: n * dt.itemsize], dtype=dt)
        pts = np.stack([rec["x"], rec["y"], rec["z"]], 1)
        col = np.stack([rec["r"], rec["g"], rec["b"]], 1)
    else:
        rows = np.loadtxt(io.StringIO(body.decode("ascii")), ndmin=2) if n else np.zeros((0, 6))
        if rows.shape != (n, 6):
            raise VvnError(f"{path}: expected {n} vertex rows of 6 values, got {rows.shape}")
        pts, col = rows[:, :3], rows[:, 3:]
    return pts.astype(np.float32), col.astype(np.uint8)


def view_rotation(azimuth: float, elevation: float) -> np.ndarray:
    """Rotation (3, 3) applied to camera-frame points to see them from (azimuth, elevation) degrees.

    ``R = Rx(elevation) @ Ry(azimuth)`` in the camera frame (x right, y down, z away); see the module
    docstring for the meaning of the angles.
    """
    a, e = np.deg2rad([azimuth, elevation])
    # azimuth 90: the object's right (+x) comes nearest and its back (+z) shows on the right
    Ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    # elevation 90: the top (-y) comes nearest and the side that faced the camera (-z) shows at the bottom
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(e), -np.sin(e)], [0.0, np.sin(e), np.cos(e)]])
    return Rx @ Ry


def _thumbnail(image: np.ndarray, longest: int) -> np.ndarray:
    """The image shrunk (area average) so its longer side is at most ``longest`` px: matplotlib would
    otherwise resample a big photo in float RGBA (tens of bytes per pixel) for a 220-px tile."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    if max(h, w) <= longest:
        return img
    from PIL import Image

    f = longest / max(h, w)
    return np.asarray(Image.fromarray(np.ascontiguousarray(img)).resize((max(1, round(w * f)), max(1, round(h * f))),
                                                                          Image.BOX))


def render_views(
    points: np.ndarray,
    colours: np.ndarray | None = None,
    *,
    azimuths: Sequence[float] = DEFAULT_AZIMUTHS,
    elevations: Sequence[float] = DEFAULT_ELEVATIONS,
    image: np.ndarray | None = None,
    title: str | None = None,
    tile_px: int = 220,
    point_size: float | None = None,
) -> np.ndarray:
    """Render a point cloud from several azimuths (first row) and elevations (second row).

    Orthographic, painter's order (far points drawn first), one common scale for every tile so that
    sizes compare across views. With ``image`` the input image is shown in an extra first column.

    Returns
    -------
    (H, W, 3) uint8 RGB picture.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    p, c = _check_cloud(points, colours)
    if len(p) == 0:
        raise VvnError("cannot render an empty point cloud")
    centre = 0.5 * (p.min(0) + p.max(0))
    q = p - centre
    radius = float(np.linalg.norm(q, axis=1).max()) or 1.0
    rows = [[(a, 0.0) for a in azimuths], [(0.0, e) for e in elevations]]
    ncol = max(len(rows[0]), len(rows[1])) + (1 if image is not None else 0)
    dpi = 100
    fig, axes = plt.subplots(2, ncol, figsize=(ncol * tile_px / dpi, 2 * tile_px / dpi), dpi=dpi, squeeze=False)
    fig.patch.set_facecolor("white")
    size = point_size if point_size is not None else max(2.0, min(40.0, 6000.0 / max(len(p), 1)))
    off = 1 if image is not None else 0
    for r, views in enumerate(rows):
        for k in range(ncol):
            ax = axes[r, k]
            ax.set_xticks([])
            ax.set_yticks([])
            for s in ax.spines.values():
                s.set_visible(False)
            if image is not None and k == 0:
                if r == 0:
                    ax.imshow(_thumbnail(image, 2 * tile_px))
                    ax.set_title("image", fontsize=8)
                continue
            if k - off >= len(views):
                continue
            a, e = views[k - off]
            v = q @ view_rotation(a, e).T
            order = np.argsort(-v[:, 2], kind="stable")  # far first
            ax.scatter(v[order, 0], v[order, 1], c=c[order] / 255.0, s=size, marker="o", linewidths=0)
            ax.set_xlim(-radius, radius)
            ax.set_ylim(radius, -radius)  # y down, as in the image
            ax.set_aspect("equal")
            ax.set_title(f"azimuth {a:g}" if r == 0 else f"elevation {e:g}", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    out = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return out


#: Initial eye of the interactive viewer (plotly scene units, display axes ``(x, depth, -y)``): in front
#: of the object as the image sees it, turned to its right and raised, so that all three axes show.
VIEWER_EYE = (1.25, -1.6, 0.75)


def plotly_figure(points: np.ndarray, colours: np.ndarray | None = None, *, title: str = "vvn reconstruction",
                  groups: np.ndarray | None = None, group_names: Sequence[str] = (), height: int | None = None):
    """The interactive 3D figure (a ``plotly.graph_objects.Figure``) of a camera-frame point cloud.

    Display axes are ``(x, z, -y)`` of the camera frame so that the image's up is the viewer's up; the
    initial camera (:data:`VIEWER_EYE`) looks at the object from the image's side, turned and raised so
    that the three axes show. ``groups`` (P,) int splits the points into traces (e.g. target and mirror
    points) that can be toggled in the legend.
    """
    import plotly.graph_objects as go

    p, c = _check_cloud(points, colours)
    g = np.zeros(len(p), np.int64) if groups is None else np.asarray(groups, np.int64)
    if g.shape != (len(p),):
        raise VvnError(f"groups must have shape ({len(p)},), got {g.shape}")
    traces = []
    for k in np.unique(g):
        sel = g == k
        name = group_names[k] if k < len(group_names) else f"points {k}"
        traces.append(go.Scatter3d(
            x=p[sel, 0], y=p[sel, 2], z=-p[sel, 1], mode="markers", name=name,
            marker=dict(size=3, color=[f"rgb({r},{gg},{b})" for r, gg, b in c[sel].tolist()]),
        ))
    fig = go.Figure(traces)
    ex, ey, ez = VIEWER_EYE
    fig.update_layout(
        title=title,
        scene=dict(aspectmode="data", xaxis_title="x (px)", yaxis_title="depth (px)", zaxis_title="-y (px)",
                   camera=dict(eye=dict(x=ex, y=ey, z=ez), up=dict(x=0, y=0, z=1))),
        margin=dict(l=0, r=0, t=30, b=0),
        height=height,
    )
    return fig


def write_html(path: str | os.PathLike, points: np.ndarray, colours: np.ndarray | None = None, *,
               title: str = "vvn reconstruction", groups: np.ndarray | None = None,
               group_names: Sequence[str] = ()) -> Path:
    """Interactive 3D viewer (:func:`plotly_figure`) that works offline (plotly.js embedded), written
    atomically."""
    fig = plotly_figure(points, colours, title=title, groups=groups, group_names=group_names)
    path = Path(path)
    # plotly names its <div> with a random uuid: a fixed id keeps the same input giving the same bytes
    html = fig.to_html(include_plotlyjs=True, full_html=True, div_id="vvn-viewer", config={"displaylogo": False})
    vio.write_bytes(path, html.encode("utf-8"))
    return path


def save_reconstruction(rec, out_dir: str | os.PathLike, *, image: np.ndarray | None = None,
                        name: str = "reconstruction", binary_ply: bool = True, overwrite: bool = False) -> dict[str, Path]:
    """Write a :class:`vvn.reconstruct.Reconstruction`'s outputs as the folder ``out_dir``, atomically.

    Files: ``<name>.ply`` (coloured points), ``<name>.png`` (renders coloured from the image),
    ``<name>_views.png`` (the same renders with target points blue and mirror points red, as in the
    paper's figure 4), ``<name>.html`` (offline viewer), ``<name>.json`` (summary). The folder is
    built beside ``out_dir`` and swapped in when complete (:func:`vvn.io.build_dir`): an existing
    ``out_dir`` is refused unless ``overwrite``, and a failure leaves nothing of the new output.
    Same input, same bytes.

    Returns
    -------
    {kind: path} of the files written (under ``out_dir``).
    """
    out = Path(out_dir)
    with vio.build_dir(out, overwrite=overwrite) as tmp:
        paths = _write_reconstruction_files(rec, tmp, image, name, binary_ply)
    return {k: out / p.name for k, p in paths.items()}


def _write_reconstruction_files(rec, out: Path, image, name: str, binary_ply: bool) -> dict[str, Path]:
    paths = {
        "ply": write_ply(out / f"{name}.ply", rec.points, rec.colours, binary=binary_ply,
                         comments=["vvn reconstruction, target camera frame: x y pixels, z depth (pixels)"]),
    }
    ttl = f"{rec.class_name or 'object'}: {len(rec)} points ({int(rec.mirror.sum())} from the mirror), {rec.method}"
    img = render_views(rec.points, rec.colours, image=image, title=ttl)
    vio.write_png(out / f"{name}.png", img)
    paths["png"] = out / f"{name}.png"
    vc = np.where(rec.mirror[:, None], np.array([[214, 39, 40]]), np.array([[31, 119, 180]])).astype(np.uint8)
    img = render_views(rec.points, vc, image=image, title=ttl + " (blue: image, red: mirror)")
    vio.write_png(out / f"{name}_views.png", img)
    paths["views_png"] = out / f"{name}_views.png"
    paths["html"] = write_html(out / f"{name}.html", rec.points, rec.colours, title=ttl,
                               groups=rec.mirror.astype(np.int64), group_names=["image points", "mirror points"])
    vio.write_json(out / f"{name}.json", rec.summary(), nonfinite_as_null=True)
    paths["json"] = out / f"{name}.json"
    return paths
