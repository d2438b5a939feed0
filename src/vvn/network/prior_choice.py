"""The edges' warp prior chosen on held-out TRAINING models (beyond the paper; session 17).

``BuildSettings.prior = "auto"`` takes the paper's TPS edges where the packaged learned depth serves
the collection (:func:`vvn.reconstruct.learned_depth.prior_serves_collection`: the depth then
comes from the image and the edges need only match well, docs/fidelity.md section 2q). Elsewhere
neither prior wins everywhere: on the CAD tuning car the TPS edges (docked with the keypoint-depth
lift) gave Chamfer 0.0174 against the depth prior's 0.0200, on the CAD tuning sofa and chair they
were 5% worse. This stage asks the collection itself, with the truth it holds of its TRAINING
models only (a network's collection holds no test model):

1. :func:`vvn.evaluate.protocol.split_by_source` splits the collection's models (the evaluations'
   fraction, seed 0): the held-out models play test objects.
2. A network is built on the rest with each candidate (:data:`CANDIDATES`: the depth prior, the TPS
   edges), in a temporary folder beside the network (the collection's cached features are linked,
   not computed again), and up to :data:`MAX_VIEWS` held-out views (evenly spaced) are reconstructed
   with the default :class:`vvn.reconstruct.ReconstructionSettings`, docked as the network would
   dock (the depth prior's docking: the hull's or the keypoint-depth lift).
3. The candidate with the lower mean Chamfer / diagonal against the held-out models' truth wins
   (:class:`PriorChoice`); a tie, or a failed candidate, keeps the depth prior.

It runs only where the collection has truth of every instance and at least :data:`MIN_MODELS`
models (renders: procedural or CAD); photographs and smaller collections keep the depth prior.
Where the learned depth serves the collection the TPS is taken without it (section 2q's rule).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import VvnError

__all__ = ["CANDIDATES", "MAX_VIEWS", "MIN_MODELS", "RULE", "PriorChoice", "choose_prior"]

CANDIDATES = ("depth", "tps")
MIN_MODELS = 4  # at least 3 models left to build the held-out networks on
MAX_VIEWS = 24  # held-out views reconstructed per candidate
RULE = "held-out"  # recorded with the choice: a choice made by another rule is made again


@dataclass(frozen=True)
class PriorChoice:
    """What the held-out check chose.

    Attributes
    ----------
    chose : "depth" or "tps".
    chamfer : candidate -> mean Chamfer / diagonal over the held-out views (None: the candidate failed).
    held_out : the held-out source models.
    views : held-out views reconstructed per candidate.
    why : one line for the build's record.
    """

    chose: str
    chamfer: dict
    held_out: list
    views: int
    why: str

    def to_json(self) -> dict:
        return {"chose": self.chose, "why": self.why, "rule": RULE,
                "chamfer": {k: (None if v is None else round(float(v), 6)) for k, v in self.chamfer.items()},
                "held_out": list(self.held_out), "views": int(self.views)}


def _link_features(src: Path, dst: Path, ids: set[str]) -> None:
    """Hard-link (else copy) the cached feature files of ``ids`` (and their mirrors) from collection
    ``src`` into collection ``dst`` (:mod:`vvn.features.cache` checks their hashes on reading)."""
    root = src / "features"
    if not root.is_dir():
        return
    for fdir in root.iterdir():
        if not fdir.is_dir():
            continue
        out = dst / "features" / fdir.name
        out.mkdir(parents=True, exist_ok=True)
        for f in fdir.iterdir():
            base = f.name[:-4] if f.name.endswith(".npz") else None
            if f.name == "settings.json" or (base is not None and base.split("~")[0] in ids):
                try:
                    os.link(f, out / f.name)
                except OSError:
                    shutil.copy2(f, out / f.name)


def choose_prior(collection: str | os.PathLike, settings, *, work_dir: str | os.PathLike | None = None,
                 seed: int = 0, max_views: int = MAX_VIEWS, progress: bool = True) -> PriorChoice | None:
    """The warp prior of the network on ``collection`` (a network's training collection, truth of
    every instance) by the held-out check of the module docstring; None (and the depth prior) where
    it cannot run: no truth, fewer than :data:`MIN_MODELS` models, fewer than 2 held-out or training
    instances with cameras. ``settings``: the :class:`vvn.network.build.BuildSettings` of the build
    (features, k, alpha; its prior is replaced by each candidate). ``work_dir``: where the temporary
    networks go (default: the system's temporary folder); removed afterwards."""
    from ..collection import load_collection, read_manifest, save_collection
    from ..evaluate.protocol import DEFAULT_TEST_FRACTION, split_by_source
    from ..evaluate.reconstruction import evaluate_reconstruction
    from ..reconstruct import ReconstructionSettings
    from .align import Aligner
    from .build import build_network
    from .dock import DockSettings

    cpath = Path(collection)
    man = read_manifest(cpath)
    if not man["instances"] or not all(e.get("truth") for e in man["instances"]):
        return None
    col = load_collection(cpath, with_truth=True)
    if len(col.source_ids) < MIN_MODELS:
        return None
    split = split_by_source(col, DEFAULT_TEST_FRACTION, seed)
    by_id = {i.id: i for i in col.instances}
    train = [by_id[i] for i in split.train if by_id[i].camera is not None]
    test = [i for i in split.test if by_id[i].camera is not None]
    if len(train) < 2 or len(test) < 2:
        return None
    if len(test) > max_views:
        test = [test[int(j)] for j in np.linspace(0, len(test) - 1, max_views).round().astype(int)]
    from ..features import compute_collection_features

    compute_collection_features(cpath, settings.features, mirrors=True, progress=progress)  # the build's, cached
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".vvn-prior-check-", dir=work_dir))
    except OSError:  # a missing or read-only folder: the system's temporary folder
        tmp = Path(tempfile.mkdtemp(prefix="vvn-prior-check-"))
    chamfer: dict[str, float | None] = {}
    try:
        inner = tmp / "train"
        save_collection(col.subset(train, split="prior-check"), inner)
        _link_features(cpath, inner, {i.id for i in train})
        for cand in CANDIDATES:
            if progress:
                print(f"[network] prior check: {cand} edges on {len(split.train_sources)} models, "
                      f"{len(test)} views of {', '.join(split.test_sources)} held out", file=sys.stderr, flush=True)
            try:
                st = replace(settings, prior=cand, k=min(settings.k, 2 * len(train) - 1))
                net_dir = build_network(inner, tmp / f"net-{cand}", st, progress=False)
                rep = evaluate_reconstruction(col, Aligner(net_dir, DockSettings(prior="depth")), split=test,
                                              methods=("full",), settings=ReconstructionSettings(), progress=False)
                chamfer[cand] = float(rep["methods"]["full"]["chamfer"]) if rep["instances"] else None
            except VvnError as e:
                if progress:
                    print(f"[network] prior check: {cand} failed ({e})", file=sys.stderr, flush=True)
                chamfer[cand] = None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    ok = {k: v for k, v in chamfer.items() if v is not None and np.isfinite(v)}
    chose = "tps" if "tps" in ok and ok["tps"] < ok.get("depth", np.inf) else "depth"
    text = ", ".join(f"{k} {'failed' if v is None else f'{v:.4f}'}" for k, v in chamfer.items())
    why = (f"held-out training models {', '.join(split.test_sources)} ({len(test)} views): mean Chamfer/diag "
           f"{text}")
    return PriorChoice(chose, chamfer, list(split.test_sources), len(test), why)
