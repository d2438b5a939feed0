"""Diagnostic (session 13): a learned-depth prior trained on procedural cars rendered as CAD meshes are.

The packaged prior (``src/vvn/data/depth_prior_car.npz``) correlates 0.98-0.99 with the true depth
of procedural cars and only 0.66-0.76 with that of the CAD cars' renders, so the automatic learned
depth stays off on every CAD network (docs/fidelity.md section 2m). CAD renders show one shaded
material per model (:func:`vvn.sources.cad.model_color`), procedural ones per-part albedos, stripes
and dark windows. This renders procedural cars (models of procedural seed ``1000 + --seed``, the
shapes of :func:`vvn.sources.procedural.make_model`) with the CAD collections' appearance, one
seeded albedo per model and no texture, trains the U-Net of :mod:`vvn.reconstruct.learned_depth`
on them, and stores an ordinary ``DepthNet`` (installable with ``vvn network learn-depth NET --from
FILE``). ``--mixed`` renders every other model with its procedural appearance instead. Truth of its
own procedural cars only.

Usage::

    .venv/bin/python benchmarks/diag_depth_cad_style.py --models 50 --views 20 --out out/s13/depth_cadstyle_car.npz

Prints one JSON object: the training's record.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np


def main() -> None:
    from vvn.reconstruct import learned_depth as ld
    from vvn.sources.cad import model_color
    from vvn.sources.procedural import KEYPOINT_NAMES, _derive, make_model
    from vvn.sources.render import Renderer, RenderSettings, sample_viewpoints

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=int, default=50)
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--mixed", action="store_true", help="every other model keeps its procedural appearance")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    pseed = 1000 + a.seed
    names = list(KEYPOINT_NAMES["car"])
    insts = []
    for k in range(a.models):
        model = make_model("car", _derive(pseed, 3, k), model_id=f"car{k:03d}")
        if not (a.mixed and k % 2):
            fc = np.tile(model_color(pseed, k), (len(model.faces), 1))
            model = replace(model, face_colors=fc, texture=None)
        r = Renderer(model, RenderSettings())
        for j, (az, el, th) in enumerate(sample_viewpoints(a.views, _derive(pseed, 4, k))):
            insts.append(r.render(float(az), float(el), float(th), instance_id=f"car{k:03d}_v{j:03d}", keypoint_names=names))
    maps = ld.depth_maps(insts)
    info = ld.prior_info("car", a.models, a.views, a.epochs, a.seed,
                         inputs="mixed procedural / CAD-style renders" if a.mixed else "CAD-style renders")
    dn = ld.train_depth_net(maps, epochs=a.epochs, seed=a.seed, progress=True, info=info)
    dn.save(a.out)
    print(json.dumps(dn.info, indent=1))


if __name__ == "__main__":
    main()
