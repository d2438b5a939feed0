"""The demo's reconstructions seen from new angles: the paper's priors, the depth priors, today (issue 13).

Runs ``vvn demo``'s pipeline (:func:`vvn.demo.run_demo`, its default collection: procedural car,
120 objects, seed 0) three times: with the paper's priors (the 2D keypoint TPS on the edges, the box
map at docking; the default before issue 13's depth priors), with the depth priors and session 4-5's
reconstruction settings (robust scale 10 px, every match), and with today's defaults (session 6). For each of the
demo's reconstructions it renders the truth (the same grid points at their true surface points, after
the scale and translation fit of the evaluation), then each run's reconstruction, from the side
(azimuth 90) and from above (elevation 90); blue are the image's points, red the mirror's.

Usage::

    .venv/bin/python benchmarks/demo_views.py --out out/demo-views --png docs/img/demo_top.png [--reuse]

Prints one JSON object: each run's scores of each reconstruction.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main() -> None:
    from vvn.collection import load_collection
    from vvn.demo import DemoSettings, run_demo
    from vvn.evaluate.reconstruction import fit_scale_translation, true_points
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fidelity_figure import write_figure
    from vvn.network.build import BuildSettings
    from vvn.network.dock import DockSettings
    from vvn.network.align import Aligner
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
    from vvn.viz.pointcloud import render_views

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--png", required=True)
    ap.add_argument("--reuse", action="store_true", help="reuse the runs already in --out (same settings)")
    a = ap.parse_args()
    loose = ReconstructionSettings(robust_scale=10.0, match_quantile=None)  # the reconstruction before session 6
    runs = {"paper's priors": DemoSettings(build=BuildSettings(prior="tps"), dock=DockSettings(prior="box"),
                                           reconstruction=loose),
            "depth priors": DemoSettings(reconstruction=loose),
            "today": DemoSettings()}
    out = {}
    recs = {}
    for n, (name, st) in enumerate(runs.items()):
        d = Path(a.out) / f"run{n}"
        if a.reuse and (d / "summary.json").exists():
            summary = json.loads((d / "summary.json").read_text())
        else:
            summary = run_demo(d, st, overwrite=True, log=lambda s: None, progress=False)
        out[name] = {r["instance"]: {k: r["full"][k] for k in ("chamfer", "rotation_deg", "depth_scale")}
                     for r in summary["reconstructions"]}
        recs[name] = (d, summary)
    rows = []
    first = next(iter(recs.values()))
    col = load_collection(first[0] / "collection")
    for r in first[1]["reconstructions"]:
        iid = r["instance"]
        inst = col[iid]
        tiles = []
        for n, (name, (d, summary)) in enumerate(recs.items()):
            # the demo's reconstruction again (deterministic), to have its points' grid positions
            aligner = Aligner(d / "network", runs[name].dock)
            al, descs = aligner.align_views(inst.image, inst.mask, inst.camera.R, test_id=iid)
            rec = reconstruct_from_alignment(aligner.network, al, inst.image, runs[name].reconstruction,
                                             descriptors=descs, class_name=col.class_name)
            pts, mirror, target = rec.points, rec.mirror, rec.target
            tru = true_points(rec.positions, mirror, inst.truth)
            ok = np.isfinite(tru).all(1) & np.isfinite(pts).all(1)
            sg, tau = fit_scale_translation(pts[ok & target], tru[ok & target])
            colour = np.where(mirror[ok, None], [[214, 39, 40]], [[31, 119, 180]]).astype(np.uint8)
            if n == 0:
                tiles.append(render_views(tru[ok], colour, azimuths=(90.0,), elevations=(90.0,), image=inst.image,
                                          title=f"{iid}: truth", tile_px=220))
            s = out[name][iid]
            tiles.append(render_views(sg * pts[ok] + tau, colour, azimuths=(90.0,), elevations=(90.0,),
                                      title=f"{name}: depth scale {s['depth_scale']:.2f}", tile_px=220))
        rows.append(tiles)
    write_figure(a.png, rows)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
