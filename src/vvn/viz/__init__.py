"""Pictures: contact sheets (:mod:`.sheets`), correspondence figures (:mod:`.matches`), alignment
figures (:mod:`.alignment`), point clouds as PLY, renders and an interactive viewer
(:mod:`.pointcloud`), and the offline ``report.html`` of a run (:mod:`.report`)."""

from __future__ import annotations

from .alignment import alignment_figure, alignment_panels
from .matches import draw_correspondences, feature_match_figure, match_colour_key, position_colors
from .pointcloud import plotly_figure, read_ply, render_views, save_reconstruction, write_html, write_ply
from .report import Report, alignment_report, demo_report, error_by_viewpoint_plot, reconstruction_report
from .sheets import contact_sheet, draw_instance, save_png

__all__ = [
    "Report",
    "alignment_report",
    "alignment_figure",
    "alignment_panels",
    "contact_sheet",
    "demo_report",
    "draw_correspondences",
    "draw_instance",
    "error_by_viewpoint_plot",
    "feature_match_figure",
    "match_colour_key",
    "plotly_figure",
    "position_colors",
    "read_ply",
    "reconstruction_report",
    "render_views",
    "save_png",
    "save_reconstruction",
    "write_html",
    "write_ply",
]
