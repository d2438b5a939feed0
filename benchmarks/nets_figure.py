"""Reconstructions of the same test objects by two or more prepared networks, beside the truth,
from the side (azimuth 90) and from above (elevation 90) (docs/fidelity.md section 2r).

Each ``--run LABEL=DIR`` is a ``vvn eval recon`` / ``bench_levers.py`` folder of the same collection
(its ``DIR/net``); every object is reconstructed with the default
:class:`vvn.reconstruct.ReconstructionSettings`, docked as ``vvn eval recon`` docks it (the keypoint
camera; the automatic docking prior of each network), and scored. Truth: the same grid points at
their true surface points, after the evaluation's scale and translation fit (scores and pictures
only).

Usage::

    .venv/bin/python benchmarks/nets_figure.py out/s17/acc-sofa --run "depth prior=out/s17/acc-sofa.depth" \\
        --run "held-out check (TPS)=out/s17/acc-sofa.auto" --ids sofa04_v016,sofa04_v009 --png docs/img/sofa_prior_check.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> None:
    from fidelity_figure import side_and_top_tiles, write_figure
    from vvn.collection import load_collection
    from vvn.evaluate.reconstruction import score_reconstruction
    from vvn.network.align import Aligner
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--run", action="append", required=True, metavar="LABEL=DIR")
    ap.add_argument("--ids", required=True, help="comma-separated test instance ids")
    ap.add_argument("--png", required=True)
    a = ap.parse_args()
    col = load_collection(a.collection, with_truth=True)
    runs = [r.split("=", 1) for r in a.run]
    aligners = [(label, Aligner(Path(d) / "net")) for label, d in runs]
    st = ReconstructionSettings()
    rows, out = [], {}
    for iid in [i for i in a.ids.split(",") if i]:
        inst = col[iid]
        tiles = []
        for n, (label, aligner) in enumerate(aligners):
            al, descs = aligner.align_views(inst.image, inst.mask, inst.camera.R, test_id=iid)
            rec = reconstruct_from_alignment(aligner.network, al, inst.image, st, descriptors=descs,
                                             class_name=col.class_name, mask=inst.mask)
            sc = score_reconstruction(rec, inst.truth)
            out.setdefault(iid, {})[label] = {"chamfer": sc.chamfer, "rotation_deg": sc.rotation_deg,
                                              "depth_scale": sc.depth_scale}
            tiles += side_and_top_tiles(rec, inst, f"{label}\nChamfer {sc.chamfer:.3f}, depth scale {sc.depth_scale:.2f}",
                                        f"{iid}: truth" if n == 0 else None)
        rows.append(tiles)
    write_figure(a.png, rows)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
