"""Diagnostic (session 12): a learned-depth class prior that sees only the mask (no colours).

The packaged prior (``src/vvn/data/depth_prior_car.npz``) is trained on procedural renders, whose
flat part colours (dark windows, stripes) are not what CAD renders show (one shaded material): its
depth correlates 0.98 with the truth on procedural cars and 0.57 on the CAD cars. A net that reads
the silhouette only sees the same kind of input in both domains. This trains the U-Net of
:mod:`vvn.reconstruct.learned_depth` on the same kind of data with the RGB channels zeroed, then
zeroes the first convolution's RGB weights, so that the stored net (an ordinary ``DepthNet``,
installable with ``vvn network learn-depth NET --from FILE``) ignores colour at test time too.
Truth of its own procedural cars only (seed 1000 + ``--seed``).

Usage::

    .venv/bin/python benchmarks/diag_depth_mask_only.py --models 50 --views 20 --out out/s12/depth_mask_car.npz

Prints one JSON object: the training's record.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np


def main() -> None:
    from vvn.reconstruct import learned_depth as ld

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--class", dest="class_name", default="car")
    ap.add_argument("--models", type=int, default=50)
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--rgb", action="store_true", help="keep the colours (the same training otherwise: the control)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    insts = ld.procedural_views(a.class_name, a.models, a.views, seed=1000 + a.seed, progress=True)
    maps = ld.depth_maps(insts)
    if not a.rgb:
        x = maps.x.copy()
        x[..., :3] = 0.0
        maps = replace(maps, x=x)
    info = ld.prior_info(a.class_name, a.models, a.views, a.epochs, a.seed, inputs="rgb+mask" if a.rgb else "mask")
    dn = ld.train_depth_net(maps, epochs=a.epochs, seed=a.seed, progress=True, info=info)
    if not a.rgb:
        w = np.array(dn.params["e1.0.w"], copy=True)
        w[:, :3] = 0.0  # they only ever saw zeros: colour has no say at test time either
        dn = ld.DepthNet(dict(dn.params, **{"e1.0.w": w}), dn.size, dn.info)
    dn.save(a.out)
    print(json.dumps(dn.info, indent=1))


if __name__ == "__main__":
    main()
