"""Train the learned depth's class prior that the package ships (``src/vvn/data/depth_prior_<class>.npz``).

The U-Net of :mod:`vvn.reconstruct.learned_depth`, trained on renders of procedural models only
(:func:`vvn.reconstruct.learned_depth.learn_procedural_depth`: seed 1000 + ``--seed``, another seed
than any collection of the docs, the demo or the tests; their truth is the training's, no test
model's). It serves any network of the class whose collection is not procedural with that seed
(``vvn network learn-depth NET --from packaged``); ``vvn demo`` installs it in its network.
Needs PyTorch (``pip install torch==2.13.0`` here, the CPU build). 100 models x 40 views, 12
epochs took about 30 minutes on this 2-core machine.

Usage::

    .venv/bin/python benchmarks/make_depth_prior.py --class car --models 100 --out src/vvn/data/depth_prior_car.npz

Prints one JSON object: the training's record (models, maps, loss per epoch, seconds).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    from vvn.reconstruct.learned_depth import learn_procedural_depth

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--class", dest="class_name", default="car")
    ap.add_argument("--models", type=int, default=100)
    ap.add_argument("--views", type=int, default=40)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--channels", type=int, default=24)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    dn = learn_procedural_depth(a.class_name, models=a.models, views=a.views, epochs=a.epochs, seed=a.seed,
                                channels=a.channels, threads=a.threads, progress=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    dn.save(a.out)
    print(json.dumps(dn.info, indent=1))


if __name__ == "__main__":
    main()
