"""Diagnostic (session 17): a learned-depth class prior trained on procedural models rendered the way
the CAD meshes are (one albedo per model, no part colours or stripes).

The packaged prior (``src/vvn/data/depth_prior_car.npz``) is trained on procedural renders with
per-part colours (dark windows, stripes): its depth correlates 0.98 with the truth on procedural
cars and 0.57 on the CAD cars, under the automatic learned depth's 0.9 gate, so the CAD sets never
get it. A mask-only net (session 12, ``diag_depth_mask_only.py``) reached 0.76. CAD renders show one
shaded material (:func:`vvn.sources.cad.model_color`), so the cue left to them is the shading of
the surface; a net trained on procedural shapes that show the same cue may carry over. ``--look``:

- ``uniform``: every procedural model gets one seeded albedo (as ``make_cad_collection`` gives its
  meshes), its texture dropped;
- ``mixed``: half the models so, half as the generator colours them;
- ``parts``: as the generator colours them (the control: the packaged prior's data, fewer of it).

Views are drawn as the CAD collections' (``--azimuth``, ``--elevation``: the CAD defaults).
Truth of its own procedural models only (seed 1000 + ``--seed``: no collection uses it). Prints one
JSON object: the training's record and, for every ``--eval`` collection, the net's depth error and
correlation (:func:`vvn.reconstruct.learned_depth.collection_depth_error`, the numbers the
automatic gate reads; pass a network's collection, which holds its training models only).

Usage::

    .venv/bin/python benchmarks/diag_depth_shaded.py --models 50 --views 20 --look uniform \\
        --out out/s17/depth_uniform_car.npz --eval out/s17/acc-car.sift/train
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np


def renders(class_name: str, models: int, views: int, seed: int, look: str, azimuth, elevation) -> list:
    from vvn.progress import bar as progress_bar
    from vvn.sources.cad import model_color
    from vvn.sources.procedural import KEYPOINT_NAMES, _derive, make_model
    from vvn.sources.render import Renderer, RenderSettings, sample_viewpoints

    names = list(KEYPOINT_NAMES[class_name])
    out = []
    for k in progress_bar(range(models), desc=f"render {look} {class_name}", unit="model", progress=True):
        model = make_model(class_name, _derive(seed, 3, k), model_id=f"{class_name}{k:03d}")
        if look == "uniform" or (look == "mixed" and k % 2 == 0):
            c = model_color(seed, k)
            model = replace(model, face_colors=np.tile(c, (len(model.faces), 1)), texture=None)
        r = Renderer(model, RenderSettings())
        for j, (a, e, th) in enumerate(sample_viewpoints(views, _derive(seed, 4, k), tuple(azimuth),
                                                          tuple(elevation), 4.0, 12.0)):
            out.append(r.render(float(a), float(e), float(th), instance_id=f"{model.model_id}_v{j:03d}",
                                keypoint_names=names))
    return out


def main() -> None:
    from vvn.reconstruct import learned_depth as ld

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--class", dest="class_name", default="car")
    ap.add_argument("--models", type=int, default=50)
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--look", choices=("uniform", "mixed", "parts"), default="uniform")
    ap.add_argument("--azimuth", type=float, nargs=2, default=(0.0, 360.0))
    ap.add_argument("--elevation", type=float, nargs=2, default=(-5.0, 30.0))
    ap.add_argument("--eval", nargs="*", default=[], help="collections to measure the net's depth error on")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    maps = ld.depth_maps(renders(a.class_name, a.models, a.views, 1000 + a.seed, a.look, a.azimuth, a.elevation))
    info = ld.prior_info(a.class_name, a.models, a.views, a.epochs, a.seed, look=a.look)
    dn = ld.train_depth_net(maps, epochs=a.epochs, seed=a.seed, progress=True, info=info)
    dn.save(a.out)
    res = {"info": dn.info, "eval": {c: ld.collection_depth_error(dn, c) for c in a.eval}}
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
