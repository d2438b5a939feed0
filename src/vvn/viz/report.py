"""One self-contained, offline ``report.html`` per run (``vvn demo``, ``vvn eval align``, ``vvn eval recon``).

A :class:`Report` is a list of blocks (headings, paragraphs, images, tables, plots, interactive 3D
viewers) rendered into one HTML file that needs nothing else: images are embedded as base64 PNG,
plotly.js is embedded once (inline, no CDN), and no block fetches anything over the network. The
output is deterministic for the same content (fixed element ids, no timestamps), so reruns with the
same inputs give the same bytes.

The builders at the end assemble the three reports from what the runs write:
:func:`demo_report`, :func:`alignment_report`, :func:`reconstruction_report`. Every block is
optional input-wise (a missing picture file is reported in the page, not an error), so a report can
always be written.
"""

from __future__ import annotations

import base64
import html
import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from PIL import Image

from ..errors import VvnError
from .matches import match_colour_key
from .pointcloud import plotly_figure, read_ply

__all__ = [
    "Report",
    "error_by_viewpoint_plot",
    "demo_report",
    "alignment_report",
    "reconstruction_report",
    "REPORT_NAME",
]

#: File name of the report in a run's output folder.
REPORT_NAME = "report.html"

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 24px auto; max-width: 1180px;
       color: #222; line-height: 1.45; padding: 0 16px; }
h1 { font-size: 26px; margin-bottom: 4px; } h2 { font-size: 20px; margin-top: 34px; border-bottom: 1px solid #ddd; }
h3 { font-size: 16px; margin-top: 22px; }
p.sub { color: #666; margin-top: 0; }
figure { margin: 12px 0 18px 0; } figcaption { color: #555; font-size: 13px; margin-top: 4px; }
img { max-width: 100%; height: auto; border: 1px solid #eee; }
table { border-collapse: collapse; margin: 8px 0 16px 0; font-size: 13px; }
th, td { border: 1px solid #ddd; padding: 3px 8px; text-align: right; }
caption { text-align: left; color: #555; padding-bottom: 2px; white-space: nowrap; }
th { background: #f4f4f4; } td:first-child, th:first-child { text-align: left; }
.viewer { border: 1px solid #ddd; margin: 8px 0; }
.legend { display: flex; gap: 16px; align-items: center; font-size: 13px; color: #444; }
.missing { color: #a33; font-style: italic; }
nav a { margin-right: 12px; font-size: 14px; }
"""


def _png_bytes(image: np.ndarray | str | os.PathLike) -> bytes | None:
    """PNG bytes of an (H, W[, 3|4]) uint8 array or of a PNG file (None when the file is missing)."""
    if isinstance(image, (str, os.PathLike)):
        p = Path(image)
        try:
            return p.read_bytes()
        except FileNotFoundError:
            return None
    arr = np.ascontiguousarray(np.asarray(image))
    if arr.dtype != np.uint8 or arr.ndim not in (2, 3):
        raise VvnError(f"report images must be (H, W) or (H, W, C) uint8, got {arr.dtype} {arr.shape}")
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG")
    return buf.getvalue()


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return "-"
        a = abs(float(v))
        return f"{v:.4f}" if a < 1 else f"{v:.2f}" if a < 100 else f"{v:.1f}"
    return str(v)


@dataclass
class Report:
    """A report being built; :meth:`write` renders it to one offline HTML file.

    Parameters
    ----------
    title : the page title; subtitle : one line under it (what was run, on what).
    """

    title: str
    subtitle: str = ""
    _blocks: list[str] = field(default_factory=list, repr=False)
    _sections: list[tuple[str, str]] = field(default_factory=list, repr=False)
    _viewers: int = field(default=0, repr=False)

    # -------------------------------------------------------------------- blocks
    def section(self, title: str) -> None:
        """A top-level heading (listed in the page's navigation)."""
        anchor = f"s{len(self._sections) + 1}"
        self._sections.append((anchor, title))
        self._blocks.append(f'<h2 id="{anchor}">{html.escape(title)}</h2>')

    def heading(self, title: str) -> None:
        """A sub-heading."""
        self._blocks.append(f"<h3>{html.escape(title)}</h3>")

    def text(self, text: str) -> None:
        """A paragraph (plain text, escaped)."""
        self._blocks.append(f"<p>{html.escape(text)}</p>")

    def image(self, image: np.ndarray | str | os.PathLike, caption: str = "", *, width: int | None = None) -> None:
        """An image, embedded as base64 PNG: an (H, W[, 3]) uint8 array or a PNG file.

        A missing file gives a visible note instead of an error.
        """
        data = _png_bytes(image)
        if data is None:
            p = Path(image)
            self._blocks.append(f'<p class="missing">missing picture: {html.escape(p.parent.name + "/" + p.name)}</p>')
            return
        src = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        style = f' style="width:{int(width)}px"' if width else ""
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self._blocks.append(f'<figure><img src="{src}" alt="{html.escape(caption)}"{style}>{cap}</figure>')

    def table(self, header: Sequence[str], rows: Iterable[Sequence[Any]], caption: str = "") -> None:
        """A table; numbers are formatted to 4 significant-ish digits, None/NaN as "-"."""
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in row) + "</tr>" for row in rows)
        cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
        self._blocks.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")

    def mapping_table(self, values: Mapping[str, Any], caption: str = "", header: tuple[str, str] = ("", "value")) -> None:
        """A two-column table of a flat mapping."""
        self.table(header, [(k, v) for k, v in values.items()], caption)

    def plot(self, fig, caption: str = "") -> None:
        """A matplotlib figure, rendered to PNG and embedded (the figure is closed)."""
        import matplotlib.pyplot as plt

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
        plt.close(fig)
        self.image(np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB")), caption)

    def viewer(self, points: np.ndarray, colours: np.ndarray | None = None, *, title: str = "",
               groups: np.ndarray | None = None, group_names: Sequence[str] = (), caption: str = "",
               height: int = 520) -> None:
        """An interactive 3D viewer of a camera-frame point cloud (:func:`vvn.viz.pointcloud.plotly_figure`).

        Drag to rotate, scroll to zoom, click a legend entry to hide its points; the initial camera
        shows the three axes.
        """
        self._viewers += 1
        fig = plotly_figure(points, colours, title=title, groups=groups, group_names=group_names, height=height)
        div = fig.to_html(full_html=False, include_plotlyjs=False, div_id=f"vvn-viewer-{self._viewers}",
                          config={"displaylogo": False, "responsive": True})
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self._blocks.append(f'<figure><div class="viewer">{div}</div>{cap}</figure>')

    def match_legend(self) -> None:
        """The key of the match colours of the alignment figures (:func:`vvn.viz.matches.position_colors`)."""
        key = match_colour_key(160, 100)
        src = "data:image/png;base64," + base64.b64encode(_png_bytes(key)).decode("ascii")
        self._blocks.append(
            '<div class="legend"><img src="' + src + '" alt="match colour key" style="width:160px">'
            "<span>Match colours: each test grid point is coloured by its place on the test object "
            "(hue from red on the left through green to violet on the right, darker towards the bottom); "
            "its match on every network object is drawn in the same colour, so a good alignment repeats "
            "the colour layout and drift shows as misplaced colours. Grey rings on the test panel: points "
            "left without a docking edge (cheapest-incoming rule). The second row is the mirrored test "
            "image.</span></div>"
        )

    # -------------------------------------------------------------------- output
    def html(self) -> str:
        """The whole page."""
        js = ""
        if self._viewers:
            from plotly.offline import get_plotlyjs

            js = f'<script type="text/javascript">{get_plotlyjs()}</script>'
        nav = "".join(f'<a href="#{a}">{html.escape(t)}</a>' for a, t in self._sections)
        sub = f'<p class="sub">{html.escape(self.subtitle)}</p>' if self.subtitle else ""
        return (
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(self.title)}</title><style>{_CSS}</style>{js}</head><body>"
            f"<h1>{html.escape(self.title)}</h1>{sub}<nav>{nav}</nav>\n"
            + "\n".join(self._blocks)
            + "\n</body></html>\n"
        )

    def write(self, path: str | os.PathLike) -> Path:
        """Write the page to ``path`` atomically (``vvn.io``)."""
        from ..io import write_text

        return write_text(path, self.html())


# ------------------------------------------------------------------------------------------------
# plots


def error_by_viewpoint_plot(x_deg: Mapping[str, np.ndarray] | np.ndarray, errors: Mapping[str, np.ndarray], *,
                            xlabel: str, ylabel: str, title: str = "", bins: Sequence[tuple[float, float]] = ()):
    """A matplotlib figure of errors against a viewpoint angle: one scatter and bin-mean line per series.

    Parameters
    ----------
    x_deg : (n,) angles (degrees), or one array per series (same keys as ``errors``).
    errors : {series name: (n,) errors}; NaN entries are left out.
    bins : optional ``(lo, hi)`` degree bins for the mean lines (default: 30-degree bins over the data).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 3.6), dpi=100)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    all_x = np.concatenate([np.asarray(x_deg[k] if isinstance(x_deg, Mapping) else x_deg, float) for k in errors]) \
        if errors else np.zeros(0)
    if not bins and all_x.size:
        hi = 30.0 * np.ceil(max(np.nanmax(all_x), 1e-9) / 30.0)
        bins = [(a, a + 30.0) for a in np.arange(0.0, hi, 30.0)]
    for n, (name, err) in enumerate(errors.items()):
        x = np.asarray(x_deg[name] if isinstance(x_deg, Mapping) else x_deg, float)
        y = np.asarray(err, float)
        ok = np.isfinite(x) & np.isfinite(y)
        c = colours[n % len(colours)]
        ax.scatter(x[ok], y[ok], s=8, alpha=0.35, color=c, linewidths=0)
        mids, means = [], []
        for lo, hi in bins:
            sel = ok & (x >= lo) & (x < hi if hi < bins[-1][1] else x <= hi)
            if sel.any():
                mids.append(0.5 * (lo + hi))
                means.append(float(np.mean(y[sel])))
        ax.plot(mids, means, "-o", color=c, label=f"{name} (bin mean)", markersize=4)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if errors:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------------------
# the three reports


#: A reconstruction's cloud for a viewer: points (P, 3), colours (P, 3) uint8, mirror flags (P,) bool.
Cloud = tuple[np.ndarray, np.ndarray, np.ndarray]


def _reconstruction_blocks(rep: Report, recon_dir: Path, caption: str, cloud: Cloud | None) -> None:
    """Viewer, renders and the mirror-coloured renders of one saved reconstruction (``save_reconstruction``).

    The viewer shows ``cloud`` (image and mirror points as two legend entries), else the folder's PLY.
    """
    if cloud is None and (recon_dir / "reconstruction.ply").exists():
        pts, col = read_ply(recon_dir / "reconstruction.ply")
        cloud = (pts, col, np.zeros(len(pts), bool))
    if cloud is not None:
        pts, col, mirror = cloud
        rep.viewer(pts, col, title=caption, groups=np.asarray(mirror, bool).astype(np.int64),
                   group_names=["image points", "mirror points"],
                   caption="Interactive: drag to rotate, scroll to zoom, click a legend entry to hide its points; "
                           "camera frame of the image (x right, depth away from the viewer, -y up), pixels.")
    else:
        rep.text(f"no point cloud in {recon_dir}")
    rep.image(recon_dir / "reconstruction.png", "Renders from several azimuths and elevations, coloured from the image.")
    rep.image(recon_dir / "reconstruction_views.png", "The same renders, image points blue, mirror points red.")


def demo_report(out: str | os.PathLike, summary: Mapping[str, Any], *, camera_errors: Mapping[str, Any] | None = None,
                alignment_errors: Mapping[str, Any] | None = None, clouds: Mapping[str, Cloud] | None = None) -> Path:
    """``out/report.html`` of ``vvn demo`` from its output folder and summary.

    Parameters
    ----------
    out : the demo folder (``collection.png``, ``alignment_<id>.png``, ``recon_<id>/``).
    summary : the demo summary (``summary.json``).
    camera_errors : ``{"azimuth_deg": (n,), "error_deg": (n,)}`` true azimuth and rotation error of
        each instance's estimated camera (the cameras plot).
    alignment_errors : ``{test id: {"viewpoint_deg": (m,), "error_px": (m,)}}`` keypoint-transfer
        error of each aligned test object against every training object.
    clouds : {test id: (points, colours, mirror flags)} of the reconstructions (default: read the PLYs).
    """
    out = Path(out)
    rep = Report("vvn demo", f"{summary.get('class')} collection of {summary.get('instances')} procedural "
                             f"instances, seed {summary.get('seed')}; run time {summary.get('seconds')} s")
    rep.section("Collection")
    rep.text("The procedural collection: each image with its mask outline and keypoints (colours by keypoint name).")
    rep.image(out / "collection.png", "Contact sheet (first 32 instances).")
    if "split" in summary:
        sp = summary["split"]
        rep.mapping_table({"training instances": sp.get("train_instances"),
                           "held-out models": ", ".join(map(str, sp.get("test_models", [])))}, "Split by model.")

    rep.section("Cameras")
    rep.text("Cameras are estimated from the keypoints alone (factorization with missing data); truth only scores them.")
    if summary.get("cameras"):
        rep.mapping_table(summary["cameras"], "Estimated cameras against the true ones.")
    if camera_errors and len(camera_errors.get("error_deg", [])):
        fig = error_by_viewpoint_plot(np.asarray(camera_errors["azimuth_deg"]) % 360.0,
                                      {"rotation error": np.asarray(camera_errors["error_deg"])},
                                      xlabel="true azimuth (deg)", ylabel="rotation error (deg)",
                                      title="camera error against viewpoint")
        rep.plot(fig, "Rotation error of each estimated camera against the instance's true azimuth.")

    rep.section("Network")
    if summary.get("network"):
        rep.mapping_table(summary["network"], "The virtual view network on the training images and their mirrors.")

    rep.section("Alignment")
    rep.match_legend()
    for rec in summary.get("reconstructions", []):
        iid = rec["instance"]
        rep.heading(iid)
        rep.image(out / f"alignment_{iid}.png", f"{iid} aligned to network objects at increasing viewpoint difference.")
    if alignment_errors:
        fig = error_by_viewpoint_plot({k: v["viewpoint_deg"] for k, v in alignment_errors.items()},
                                      {k: v["error_px"] for k, v in alignment_errors.items()},
                                      xlabel="true viewpoint difference (deg)", ylabel="keypoint transfer error (px)",
                                      title="alignment error against viewpoint difference")
        rep.plot(fig, "Keypoint-transfer error (paper eq. 5, pixels of the 150-px frame) of each held-out object "
                      "against every training object, by their true viewpoint difference.")

    rep.section("Reconstructions")
    if summary.get("learned_depth"):
        rep.mapping_table(summary["learned_depth"], "The learned depth (beyond the paper): each target point moved "
                                                    "a share of the way to the depth of the packaged class prior, a "
                                                    "U-Net trained on renders of procedural models of another seed "
                                                    "(none of this collection's): 'auto' = per object, 1 - n / var(gap), "
                                                    "n the prior's error on the network's images (network_error_rms, "
                                                    "box heights), gap its depth minus the reconstruction's on the "
                                                    "object (the share used: the table below).")
    rows = []
    for rec in summary.get("reconstructions", []):
        f, fl = rec.get("full", {}), rec.get("flat", {})
        rows.append((rec["instance"], rec.get("points"), f.get("chamfer"), fl.get("chamfer"), f.get("depth_error"),
                     fl.get("depth_error"), rec.get("learned_depth_weight")))
    if rows:
        rep.table(("instance", "points", "chamfer", "chamfer (flat)", "depth error", "depth error (flat)",
                   "learned depth share"), rows,
                  "Shape error against the true visible surface, over the bounding-box diagonal (lower is better); "
                  "'flat' puts every point at the mean depth.")
    for rec in summary.get("reconstructions", []):
        rep.heading(rec["instance"])
        _reconstruction_blocks(rep, out / f"recon_{rec['instance']}", f"{rec['instance']}: reconstruction",
                               (clouds or {}).get(rec["instance"]))
    return rep.write(out / REPORT_NAME)


def alignment_report(out: str | os.PathLike, report: Mapping[str, Any], examples: Sequence[str] = ()) -> Path:
    """``out/report.html`` of ``vvn eval align`` from its ``report.json`` dictionary and figure files."""
    out = Path(out)
    rep = Report("vvn eval align", f"{report.get('class')} ({report.get('backend')} features, stride "
                                   f"{report.get('stride')}): {report.get('pairs')} test-training pairs; "
                                   f"collection {report.get('collection')}")
    rep.section("Error against viewpoint")
    bins = [f"{a}-{b}" for a, b in report.get("bins_deg", [])]
    rows = [(m, *vals) for m, vals in report.get("methods", {}).items()]
    rep.table(("method", *bins), rows, "Mean keypoint-transfer error (px) by true viewpoint difference (deg).")
    rep.table(("", *bins), [("pairs", *report.get("pairs_per_bin", []))])
    rep.image(out / "alignment_error.png", "Mean keypoint-transfer error against viewpoint difference, per method.")
    if report.get("pose_accuracy"):
        rep.mapping_table(report["pose_accuracy"], "Pose classifier accuracy (24 azimuth bins).")
    rep.section("Alignment examples")
    rep.match_legend()
    for iid in examples:
        rep.heading(iid)
        rep.image(out / f"alignment_{iid}.png", f"{iid} and its mirror aligned to network objects.")
    rep.section("Set-up")
    sp = report.get("split", {})
    rep.mapping_table({"train models": len(sp.get("train_models", [])), "test models": len(sp.get("test_models", [])),
                       "train instances": sp.get("train_instances"), "test instances": sp.get("test_instances"),
                       **{f"network {k}": v for k, v in report.get("network", {}).items()},
                       **{f"time {k} (s)": v for k, v in report.get("timings_s", {}).items()}})
    return rep.write(out / REPORT_NAME)


def reconstruction_report(out: str | os.PathLike, report: Mapping[str, Any], *,
                          viewpoints: Mapping[str, float] | None = None, examples: Sequence[str] = (),
                          clouds: Mapping[str, Cloud] | None = None) -> Path:
    """``out/report.html`` of ``vvn eval recon`` from its ``report.json`` dictionary.

    Parameters
    ----------
    viewpoints : {test id: true azimuth (deg)} for the error-against-viewpoint plot.
    examples : test ids whose reconstructions were saved in ``out/examples/<id>/``.
    clouds : {test id: (points, colours, mirror flags)} of those reconstructions (default: their PLYs).
    """
    out = Path(out)
    rep = Report("vvn eval recon", f"{report.get('class')}: {report.get('instances')} test objects "
                                   f"({report.get('backend')} features, docked with the {report.get('pose')} camera)")
    rep.section("Metrics")
    metrics = list(report.get("metrics", []))
    rows = [(m, *[s.get(k) for k in metrics]) for m, s in report.get("methods", {}).items()]
    rep.table(("method", *metrics), rows, "Means over the test objects (lengths over the bounding-box diagonal).")
    if report.get("failures"):
        rep.table(("instance", "not reconstructed"), sorted(report["failures"].items()))
    per = report.get("per_instance", {})
    if viewpoints and per:
        ids = [i for i in per if i in viewpoints]
        series = {m: np.array([per[i].get(m, {}).get("chamfer", np.nan) for i in ids], float)
                  for m in report.get("methods", {}) if m in ("full", "flat", "no_mirror")}
        if ids and series:
            rep.section("Error against viewpoint")
            fig = error_by_viewpoint_plot(np.array([viewpoints[i] % 360.0 for i in ids]), series,
                                          xlabel="true azimuth of the test image (deg)", ylabel="chamfer / diagonal",
                                          title="reconstruction error against viewpoint")
            rep.plot(fig, "Chamfer distance of each test object's reconstruction against its true azimuth.")
    if examples:
        rep.section("Reconstructions")
        for iid in examples:
            rep.heading(iid)
            s = per.get(iid, {}).get("full", {})
            if s:
                rep.mapping_table(s, "Scores of the full method.")
            _reconstruction_blocks(rep, out / "examples" / iid, f"{iid}: reconstruction", (clouds or {}).get(iid))
    return rep.write(out / REPORT_NAME)
