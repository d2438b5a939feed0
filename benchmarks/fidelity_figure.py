"""Before/after picture of reconstructions seen from new angles, beside the truth (docs/fidelity.md).

For the first ``--objects`` test objects of a prepared evaluation (``vvn eval recon`` / bench_levers
folder), reconstruct each with every named variant of ``bench_levers.VARIANTS`` and render, for the
truth (the same grid points at their true surface points, after the evaluation's scale and
translation fit) and for each variant, the views from azimuth 90 (side) and elevation 90 (above).

Usage::

    .venv/bin/python benchmarks/fidelity_figure.py DIR --out OUT --png docs/img/fidelity_top.png
        [--variants paper] [--objects 2] [--features sift]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _diag  # noqa: E402
from bench_levers import VARIANTS  # noqa: E402


def main() -> None:
    from vvn.evaluate.setup import prepare_network
    from vvn.features import make_config
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings
    from vvn.reconstruct import reconstruct_from_alignment

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--png", required=True)
    ap.add_argument("--variants", default="paper")
    ap.add_argument("--objects", type=int, default=2)
    ap.add_argument("--features", default="sift")
    ap.add_argument("--weights", default=None)
    a = _diag.add_loss_arguments(ap).parse_args()
    prep = prepare_network(a.collection, a.out, BuildSettings(features=make_config(a.features, weights=a.weights)),
                           progress=False)
    from vvn.network.dock import DockSettings

    rows = []
    for iid in prep.split.test[: a.objects]:
        inst = prep.collection[iid]
        tiles = []
        for n, v in enumerate(a.variants.split(",")):
            dock = {k[1:]: x for k, x in VARIANTS[v].items() if k.startswith("_")}
            aligner = Aligner(prep.net_dir, DockSettings(**dock))
            al, descs = aligner.align_views(inst.image, inst.mask, inst.camera.R, test_id=iid)
            st = _diag.settings(a, **{k: x for k, x in VARIANTS[v].items() if not k.startswith("_")})
            rec = reconstruct_from_alignment(aligner.network, al, inst.image, st, descriptors=descs,
                                             class_name=prep.collection.class_name, method=v, mask=inst.mask)
            tiles += side_and_top_tiles(rec, inst, f"{v}", f"{iid}: truth" if n == 0 else None, tile_px=200)
        rows.append(tiles)
    write_figure(a.png, rows)
    print(a.png)


def side_and_top_tiles(rec, inst, title: str, truth_title: str | None = None, tile_px: int = 220) -> list:
    """The tiles of one reconstruction ``rec`` of ``inst`` seen from the side (azimuth 90) and from
    above (elevation 90), after the evaluation's scale and translation fit to the truth (blue: the
    visible side, red: its mirror); with ``truth_title`` first the truth's (the same grid points at
    their true surface points, beside the image)."""
    from vvn.evaluate.reconstruction import fit_scale_translation, true_points
    from vvn.viz.pointcloud import render_views

    tru = true_points(rec.positions, rec.mirror, inst.truth)
    ok = np.isfinite(tru).all(1) & np.isfinite(rec.points).all(1)
    sg, tau = fit_scale_translation(rec.points[ok & rec.target], tru[ok & rec.target])
    col = np.where(rec.mirror[ok, None], [[214, 39, 40]], [[31, 119, 180]]).astype(np.uint8)
    tiles = []
    if truth_title is not None:
        tiles.append(render_views(tru[ok], col, azimuths=(90.0,), elevations=(90.0,), image=inst.image,
                                  title=truth_title, tile_px=tile_px))
    tiles.append(render_views(sg * rec.points[ok] + tau, col, azimuths=(90.0,), elevations=(90.0,), title=title,
                              tile_px=tile_px))
    return tiles


def write_figure(path, rows) -> None:
    """Write rows of RGB tiles (lists of (H, W, 3) uint8) as one PNG, padded white to a grid."""
    from vvn.io import write_png

    joined = []
    for tiles in rows:
        h = max(t.shape[0] for t in tiles)
        joined.append(np.concatenate([np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0)), constant_values=255)
                                      for t in tiles], axis=1))
    w = max(r.shape[1] for r in joined)
    fig = np.concatenate([np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in joined])
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_png(path, fig)


if __name__ == "__main__":
    main()
