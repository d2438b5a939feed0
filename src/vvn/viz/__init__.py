"""Pictures: contact sheets (:mod:`.sheets`), correspondence figures (:mod:`.matches`), alignment
figures (:mod:`.alignment`), point clouds as PLY, renders and an interactive viewer
(:mod:`.pointcloud`)."""

from __future__ import annotations

from .alignment import alignment_figure, alignment_panels
from .matches import draw_correspondences, feature_match_figure, position_colors
from .pointcloud import read_ply, render_views, save_reconstruction, write_html, write_ply
from .sheets import contact_sheet, draw_instance, save_png

__all__ = [
    "alignment_figure",
    "alignment_panels",
    "contact_sheet",
    "draw_correspondences",
    "draw_instance",
    "feature_match_figure",
    "position_colors",
    "read_ply",
    "render_views",
    "save_png",
    "save_reconstruction",
    "write_html",
    "write_ply",
]
