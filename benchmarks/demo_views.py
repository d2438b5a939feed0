"""The demo's reconstructions seen from new angles: the paper's priors, the depth priors, today (issue 13).

Runs ``vvn demo``'s pipeline (:func:`vvn.demo.run_demo`, its default collection: procedural car,
120 objects, seed 0) three times: with the paper's priors (the 2D keypoint TPS on the edges, the box
map at docking; the default before issue 13's depth priors), with the depth priors (sessions 4-15's
default) and with today's defaults (session 16: on procedural cars TPS edges docked with the keypoint
depth lift, ``BuildSettings.prior = "auto"``; the last column).
Each of the demo's test objects is then reconstructed again (deterministic) in five ways: the paper's
priors and the depth priors with session 4-5's reconstruction settings (robust scale 10 px, every
match), session 6-8's (robust scale 2 px, the cheapest 75% of the matches, no silhouette), today's
(session 9: the points held in the mask), today's docked and anchored with the TRUE test camera
instead of the keypoint-estimated one (ORACLE, ``--true-camera``), and today's with depth transfer
from the training exemplars (``--depth-transfer W``, session 10: the TRAINING objects' true depth,
stored with the network; opt-in), and today's with the learned depth at a fixed share (``--learned-depth W``,
sessions 11-12: the U-Net of :mod:`vvn.reconstruct.learned_depth`, the packaged class prior installed
in the demo's network when it has no net). For each it renders the truth
(the same grid points at their true surface points, after the scale and translation fit of the
evaluation), then each reconstruction (the columns up to session 12 without the learned depth; the
column "session 13-15" the automatic learned depth of the packaged prior with the keypoint camera,
the last, "today", the defaults since session 16: the same docked with the test camera refitted to
its keypoints and the learned depth at them, the mirror points reflected about its symmetry plane),
from the side (azimuth 90) and from above (elevation 90);
blue are the image's points, red the mirror's.

Usage::

    .venv/bin/python benchmarks/demo_views.py --out out/demo-views --png docs/img/demo_top.png [--reuse] [--true-camera] \
        [--depth-transfer 0.5] [--learned-depth 1 [--learned-depth-mirror solved,reflect]]

Prints one JSON object: the scores of each reconstruction.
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
    from vvn.evaluate.reconstruction import fit_scale_translation, score_reconstruction, true_points
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fidelity_figure import write_figure
    from vvn.network.build import BuildSettings
    from vvn.network.dock import DockSettings
    from vvn.network.align import Aligner
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
    from vvn.reconstruct.target_camera import refine_target_camera
    from vvn.viz.pointcloud import render_views

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--png", required=True)
    ap.add_argument("--reuse", action="store_true", help="reuse the runs already in --out (same settings)")
    ap.add_argument("--true-camera", action="store_true",
                    help="add today's reconstruction docked with the TRUE test camera (ORACLE)")
    ap.add_argument("--depth-transfer", type=float, default=None, metavar="W",
                    help="add today's reconstruction with depth transfer W from the training exemplars")
    ap.add_argument("--learned-depth", type=float, default=None, metavar="W",
                    help="add today's reconstruction with the learned depth W (trained first when the network has none)")
    ap.add_argument("--learned-depth-mirror", default="solved", metavar="MODES",
                    help="with --learned-depth: one column per mirror mode (comma-separated: solved, follow, reflect)")
    a = ap.parse_args()
    off = {"learned_depth": 0.0}  # the columns before session 13: no learned depth
    loose = ReconstructionSettings(robust_scale=10.0, match_quantile=None, silhouette=False, **off)  # before session 6
    runs = {"paper": DemoSettings(build=BuildSettings(prior="tps"), dock=DockSettings(prior="box"), reconstruction=loose),
            "depth": DemoSettings(build=BuildSettings(prior="depth")),  # the depth priors (sessions 4-15's default)
            "auto": DemoSettings()}  # today's: TPS edges docked with the keypoint lift (session 16)
    dirs = {}
    for n, (name, st) in enumerate(runs.items()):
        d = Path(a.out) / f"run{n}"
        if not (a.reuse and (d / "summary.json").exists()):
            run_demo(d, st, overwrite=True, log=lambda s: None, progress=False)
        dirs[name] = d
    # (label, network run, reconstruction settings, the camera: "keypoints", "truth" (docking), or
    # "refit" (the keypoint camera refitted with the learned depth, passed as settings.depth_camera
    # says: the docking camera, unless "plane", and the hidden side's symmetry plane))
    columns = [("paper's priors", "paper", loose, "keypoints"), ("depth priors", "depth", loose, "keypoints"),
               ("session 6-8", "depth", ReconstructionSettings(silhouette=False, **off), "keypoints"),
               ("session 9-12", "depth", ReconstructionSettings(**off), "keypoints")]
    if a.true_camera:
        columns.append(("session 9-12, true camera", "depth", ReconstructionSettings(**off), "truth"))
    if a.depth_transfer is not None:
        from vvn.network.model import read_network_settings
        from vvn.reconstruct.depth_transfer import BANK_FILE, write_depth_bank

        net_dir = dirs["depth"] / "network"
        if not (net_dir / BANK_FILE).exists():  # a run from before session 10: its training truth's bank
            write_depth_bank(net_dir, read_network_settings(net_dir)["collection"])
        columns.append((f"depth transfer {a.depth_transfer:g}", "depth",
                        ReconstructionSettings(depth_transfer=a.depth_transfer, **off), "keypoints"))
    if a.learned_depth is not None:
        from vvn.reconstruct.learned_depth import NET_FILE, install_depth_net, packaged_prior

        net_dir = dirs["depth"] / "network"
        if not (net_dir / NET_FILE).exists():  # the packaged prior, as `vvn demo --learned-depth W` installs it
            install_depth_net(net_dir, packaged_prior(runs["depth"].class_name))
        for mode in [m.strip() for m in a.learned_depth_mirror.split(",") if m.strip()]:
            label = f"learned depth {a.learned_depth:g}" + ("" if mode == "solved" else f", mirror {mode}")
            columns.append((label, "depth", ReconstructionSettings(learned_depth=a.learned_depth, depth_camera="off",
                                                                   learned_depth_mirror=mode), "keypoints"))
    columns.append(("sessions 13-15 (auto)", "depth",
                    ReconstructionSettings(depth_camera="off", learned_depth_mirror="solved"), "keypoints"))
    columns.append(("session 16: camera refitted", "depth", ReconstructionSettings(), "refit"))
    columns.append(("today: TPS edges (auto)", "auto", ReconstructionSettings(), "refit"))
    col = load_collection(dirs["depth"] / "collection")
    summary = json.loads((dirs["depth"] / "summary.json").read_text())
    aligners = {name: Aligner(d / "network", runs[name].dock) for name, d in dirs.items()}
    out = {c[0]: {} for c in columns}
    rows = []
    for r in summary["reconstructions"]:
        iid = r["instance"]
        inst = col[iid]
        tiles = []
        for n, (label, run, st, camera) in enumerate(columns):
            aligner = aligners[run]
            refit = None
            if camera == "refit":
                refit = refine_target_camera(aligner.network, inst.image, inst.mask, inst.keypoints, inst.camera,
                                             mode=st.depth_camera, class_name=col.class_name,
                                             depth_prior=lambda: aligner.depth_prior)
            R = inst.truth.camera.R if camera == "truth" else (
                inst.camera.R if refit is None else refit.docking_rotation(inst.camera))
            al, descs = aligner.align_views(inst.image, inst.mask, R, test_id=iid)
            rec = reconstruct_from_alignment(aligner.network, al, inst.image, st, descriptors=descs,
                                             class_name=col.class_name, mask=inst.mask, camera_refit=refit)
            sc = score_reconstruction(rec, inst.truth)
            out[label][iid] = {"chamfer": sc.chamfer, "rotation_deg": sc.rotation_deg, "depth_scale": sc.depth_scale,
                               "learned_depth_weight": rec.learned_depth_weight}
            pts, mirror, target = rec.points, rec.mirror, rec.target
            tru = true_points(rec.positions, mirror, inst.truth)
            ok = np.isfinite(tru).all(1) & np.isfinite(pts).all(1)
            sg, tau = fit_scale_translation(pts[ok & target], tru[ok & target])
            colour = np.where(mirror[ok, None], [[214, 39, 40]], [[31, 119, 180]]).astype(np.uint8)
            if n == 0:
                tiles.append(render_views(tru[ok], colour, azimuths=(90.0,), elevations=(90.0,), image=inst.image,
                                          title=f"{iid}: truth", tile_px=220))
            tiles.append(render_views(sg * pts[ok] + tau, colour, azimuths=(90.0,), elevations=(90.0,),
                                      title=f"{label}\nChamfer {sc.chamfer:.3f}, depth scale {sc.depth_scale:.2f}",
                                      tile_px=220))
        rows.append(tiles)
    write_figure(a.png, rows)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
