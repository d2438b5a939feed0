"""Diagnostic (session 17): a learned depth trained on the CAD meshes of OTHER classes.

The CAD sets have four to eight training meshes of their class, too few to learn a depth from
(session 11: memorised), and a prior trained on procedural models of the class is in another
domain of shapes (correlation 0.57 on the CAD cars, 0.75 with the CAD look:
``diag_depth_shaded.py``). The other classes' CAD meshes are rendered exactly as the class's own
(same renderer, materials, viewpoints): this trains the U-Net of
:mod:`vvn.reconstruct.learned_depth` on them (every mesh of every class in ``--mesh-dir`` but
``--class``; their truth only, no model of the class) and measures it on ``--eval`` collections
(:func:`vvn.reconstruct.learned_depth.collection_depth_error`: what the automatic gate reads).

Usage::

    .venv/bin/python benchmarks/diag_depth_crossclass.py --class car --views 30 \\
        --out out/s17/depth_xclass_car.npz --eval out/s17/acc-car.sift/train

Prints one JSON object: the training's record and the error on every ``--eval`` collection.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    from vvn.reconstruct import learned_depth as ld
    from vvn.sources.cad import make_cad_collection

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--class", dest="class_name", required=True, help="the class left out")
    ap.add_argument("--mesh-dir", default=str(Path(__file__).resolve().parents[1].parent / "shared/data/pascal3d_cad"))
    ap.add_argument("--views", type=int, default=30)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--eval", nargs="*", default=[])
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    insts, used = [], []
    classes = sorted({p.stem.rstrip('0123456789') for p in Path(a.mesh_dir).glob('*.json')})
    for cls in classes:
        if cls == a.class_name:
            continue
        try:
            col = make_cad_collection(a.mesh_dir, cls, a.views, seed=1000 + a.seed, progress=True)
        except Exception as e:  # a class without meshes there
            print(f"skip {cls}: {e}")
            continue
        insts += col.instances
        used.append(cls)
    maps = ld.depth_maps(insts)
    info = {"classes": used, "views": a.views, "epochs": a.epochs, "seed": a.seed, "left_out": a.class_name}
    dn = ld.train_depth_net(maps, epochs=a.epochs, seed=a.seed, progress=True, info=info)
    dn.save(a.out)
    print(json.dumps({"info": dn.info, "eval": {c: ld.collection_depth_error(dn, c) for c in a.eval}}, indent=1))


if __name__ == "__main__":
    main()
