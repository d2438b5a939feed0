"""The edges' warp prior chosen on held-out TRAINING models (beyond the paper; session 17).

``BuildSettings.prior = "auto"`` takes the paper's TPS edges where the packaged learned depth serves
the collection (:func:`vvn.reconstruct.learned_depth.prior_serves_collection`: the depth then
comes from the image and the edges need only match well, docs/fidelity.md section 2q). Elsewhere
neither prior wins everywhere: on the CAD tuning car the TPS edges (docked with the keypoint-depth
lift) gave Chamfer 0.0174 against the depth prior's 0.0200, on the CAD tuning sofa and chair they
were 5% worse, and over eight splits of the three tuning sets the TPS won five, the winner
following the held-out models rather than the class (section 2r). This stage asks the collection itself, with the truth it holds of its TRAINING
models only (a network's collection holds no test model):

1. The collection's models are dealt into :data:`FOLDS` groups (:func:`model_folds`, seeded);
   each group in turn plays the test objects.
2. A network is built on the other models with each candidate (:data:`CANDIDATES`: the depth
   prior, the TPS edges; a caller may add :data:`HULL`, the depth prior with the vote hull, which
   the build does not: on three splits of the CAD tuning chair, whose depth prior lifts through the
   keypoints, the check never preferred it, docs/fidelity.md section 2t), in a temporary folder
   beside the network (the collection's cached
   features are linked, not computed again), and up to :data:`MAX_VIEWS` views of the held-out
   group (evenly spaced) are reconstructed with the default
   :class:`vvn.reconstruct.ReconstructionSettings`, docked as the network would dock (the depth
   prior's docking: the hull's or the keypoint-depth lift). With the build's ``workers`` > 1 the
   folds' networks are built and scored in that many worker processes, each fold and candidate one
   job: the same scores, sooner. Every job runs with one BLAS and numba thread.
3. The candidate with the lowest mean Chamfer / diagonal over all held-out views, scored against the
   held-out models' truth, wins (:class:`PriorChoice`); a tie keeps the earlier candidate (the depth
   prior first), and a candidate that fails is out (all failing: the depth prior; the record names
   each failure). A failure to read or write files (a full disk) is not a candidate's and stops the
   build with its message: in session 22 a full disk failed every fold of both candidates and the
   build went on with the depth prior without saying why.

One held-out group is not enough: on the CAD tuning sofa and chair a single one (sofa05, chair08)
preferred the TPS by 6-7% where the tuning sets' own test models preferred the depth prior by 5%
(docs/fidelity.md section 2r); the models differ more than the priors do.

It runs only where the collection has truth of every instance and at least :data:`MIN_MODELS`
models (renders: procedural or CAD); photographs and smaller collections keep the depth prior.
Where the learned depth serves the collection the TPS is taken without it (section 2q's rule).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import VvnError

__all__ = ["CANDIDATES", "FOLDS", "HULL", "MAX_VIEWS", "MIN_MODELS", "RULE", "PriorChoice", "candidate_settings", "choose_prior",
           "fold_collection",
           "model_folds"]

CANDIDATES = ("depth", "tps")
#: A candidate the build does not try (``choose_prior(candidates=...)``): the depth prior with the
#: vote hull as its surface, different from "depth" where the automatic surface gives the hull up
#: for the keypoints (:data:`vvn.network.depth_prior.HULL_MIN_HIT`: the chairs; section 2t).
HULL = "hull"
MIN_MODELS = 4  # at least 3 models left to build the held-out networks on
FOLDS = 4  # groups of held-out models (every model is held out once)
MAX_VIEWS = 12  # held-out views of a fold reconstructed per candidate
RULE = "held-out-4"  # recorded with the choice: a choice made by another rule is made again


@dataclass(frozen=True)
class PriorChoice:
    """What the held-out check chose.

    Attributes
    ----------
    chose : "depth", "tps" or "hull" (:data:`HULL`: the depth prior with the vote hull).
    chamfer : candidate -> mean Chamfer / diagonal over the held-out views (None: the candidate failed;
        a view one candidate could not reconstruct is left out of its mean).
    held_out : the held-out source models (every fold's).
    views : held-out views reconstructed per candidate, over all folds.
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


_LABEL = {"depth": "depth edges", "tps": "tps edges", HULL: "depth edges with the vote hull"}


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


def model_folds(sources: list[str], folds: int = FOLDS, seed: int = 0) -> list[list[str]]:
    """``min(folds, len(sources))`` groups of the models (a seeded permutation dealt round): every
    model is held out once.

    >>> groups = model_folds(["a", "b", "c", "d", "e"], 4, seed=0)
    >>> sorted(m for g in groups for m in g), sorted(len(g) for g in groups)
    (['a', 'b', 'c', 'd', 'e'], [1, 1, 1, 2])
    """
    order = [sources[i] for i in np.random.default_rng(seed).permutation(len(sources))]
    n = min(int(folds), len(order))
    return [sorted(order[j::n]) for j in range(n)]


def fold_collection(col, cpath: Path, held: list[str], max_views: int, out: Path):
    """One fold of the check: the instances of the models not in ``held`` (with a camera) saved as
    the collection ``out`` with ``cpath``'s cached features linked (:func:`_link_features`), and up
    to ``max_views`` evenly spaced views of the ``held`` models to reconstruct; ``(training
    instances, held-out view ids)``. Nothing is written when either side is empty (fewer than 2
    training instances, or no held-out view)."""
    from ..collection import save_collection

    keep = set(held)
    train = [i for i in col.instances if i.source_id not in keep and i.camera is not None]
    test = [i.id for i in col.instances if i.source_id in keep and i.camera is not None]
    if len(train) < 2 or not test:
        return train, []
    if len(test) > max_views:
        test = [test[int(j)] for j in np.linspace(0, len(test) - 1, max_views).round().astype(int)]
    save_collection(col.subset(train, split="prior-check"), out)
    _link_features(cpath, out, {i.id for i in train})
    return train, test


def _one_thread() -> None:
    """Worker initializer: one BLAS and one numba thread per worker process (the check's jobs are
    many small products, which the libraries' threads only slow down: on this 2-core machine one
    process took 313 s with their default threads, 249 s with one, and two one-thread workers 129 s;
    docs/fidelity.md section 2s)."""
    import numba
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    numba.set_num_threads(1)


@contextmanager
def _one_thread_here():
    """:func:`_one_thread` in this process for the ``with`` block (the check on one process)."""
    import numba
    from threadpoolctl import threadpool_limits

    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        numba.set_num_threads(old)


def candidate_settings(settings, cand: str, ntrain: int):
    """The :class:`vvn.network.build.BuildSettings` a candidate builds with on ``ntrain`` training
    views (``k`` clipped to them): ``prior`` set to the candidate, :data:`HULL` the depth prior with
    ``surface="hull"``."""
    k = min(settings.k, 2 * ntrain - 1)
    if cand == HULL:
        return replace(settings, prior="depth", k=k, depth_prior=replace(settings.depth_prior, surface="hull"))
    return replace(settings, prior=cand, k=k)


def _fold_job(train_dir: str, net_dir: str, settings, collection: str, test: list[str]) -> dict | str:
    """One candidate of one fold: build its network on ``train_dir`` into ``net_dir`` and reconstruct
    the held-out views ``test`` of ``collection``; {view id: Chamfer / diagonal}, or the error's
    message when the candidate fails. A failure to read or write files (a full disk, a folder
    without permission) is not the candidate's: it is raised, and stops the check and the build,
    instead of dropping the candidate. Runs in a worker process when the check has several."""
    from ..collection import load_collection
    from ..evaluate.reconstruction import evaluate_reconstruction
    from ..reconstruct import ReconstructionSettings
    from .align import Aligner
    from .build import build_network
    from .dock import DockSettings

    try:
        net = build_network(train_dir, net_dir, settings, progress=False)
        rep = evaluate_reconstruction(load_collection(collection, with_truth=True, ids=set(test)),
                                      Aligner(net, DockSettings(prior="depth")), split=test, methods=("full",),
                                      settings=ReconstructionSettings(), progress=False)
    except VvnError as e:
        if isinstance(e.__cause__ or e.__context__, OSError):  # the disk or a file, not the candidate
            raise
        return str(e)
    return {i: float(r["full"]["chamfer"]) for i, r in rep["per_instance"].items()}


def _failure(message: str | None, width: int = 120) -> str:
    """How the check's record names a failed candidate: ``failed (its first error, shortened)``."""
    if not message:
        return "failed"
    one = " ".join(str(message).split())
    return f"failed ({one if len(one) <= width else one[:width - 3] + '...'})"


def choose_prior(collection: str | os.PathLike, settings, *, work_dir: str | os.PathLike | None = None,
                 folds: int = FOLDS, seed: int = 0, max_views: int = MAX_VIEWS, workers: int = 1,
                 candidates: tuple[str, ...] = CANDIDATES, progress: bool = True) -> PriorChoice | None:
    """The warp prior of the network on ``collection`` (a network's training collection, truth of
    every instance) by the held-out check of the module docstring; None (and the depth prior) where
    it cannot run: no truth, fewer than :data:`MIN_MODELS` models. ``settings``: the
    :class:`vvn.network.build.BuildSettings` of the build (features, k, alpha; its prior is replaced
    by each candidate). ``folds`` groups of models (:func:`model_folds`, ``seed``) are held out in
    turn, ``max_views`` evenly spaced views of each reconstructed by every one of ``candidates``
    (default :data:`CANDIDATES`; "depth", "tps" and :data:`HULL`, the depth prior first). ``work_dir``:
    where the temporary networks go (default: the system's temporary folder); removed afterwards.
    ``workers`` > 1: the folds' networks are built and scored in that many worker processes
    (:func:`vvn.parallel.process_pool`; the same choice as with one, about ``workers`` times sooner,
    each worker holding one small network)."""
    from ..collection import load_collection, read_manifest
    from ..features import compute_collection_features

    cands = tuple(dict.fromkeys(candidates))
    if not cands or cands[0] != "depth" or any(c not in _LABEL for c in cands):
        raise VvnError(f"prior check candidates must start with 'depth' and be among {', '.join(_LABEL)}, "
                       f"got {', '.join(candidates) or 'none'}")
    cpath = Path(collection)
    man = read_manifest(cpath)
    if not man["instances"] or not all(e.get("truth") for e in man["instances"]):
        return None
    col = load_collection(cpath, with_truth=True)
    if len(col.source_ids) < MIN_MODELS:
        return None
    compute_collection_features(cpath, settings.features, mirrors=True, progress=progress)  # the build's, cached
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".vvn-prior-check-", dir=work_dir))
    except OSError:  # a missing or read-only folder: the system's temporary folder
        tmp = Path(tempfile.mkdtemp(prefix="vvn-prior-check-"))
    groups = model_folds(col.source_ids, folds, seed)
    got: dict[tuple[int, str], dict | str] = {}  # (fold, candidate) -> {view: Chamfer} or the failure
    plan: list[tuple[int, list[str], list[str], int]] = []  # (fold, held-out models, views, training views)
    try:
        for f, held in enumerate(groups):
            train, test = fold_collection(col, cpath, held, max_views, tmp / f"fold{f}" / "train")
            if test:
                plan.append((f, held, test, len(train)))
        jobs = [(f, cand, test, candidate_settings(settings, cand, ntrain))
                for f, _, test, ntrain in plan for cand in cands]

        def args(f, cand, test, st):
            inner = tmp / f"fold{f}"
            return str(inner / "train"), str(inner / f"net-{cand}"), st, str(cpath), test

        def say(f, cand, test, res):
            if progress:
                held = ", ".join(groups[f])
                line = (f"{_LABEL[cand]} failed ({res})" if isinstance(res, str) else
                        f"{_LABEL[cand]}, {len(test)} views of {held} held out: mean Chamfer/diag "
                        f"{np.mean(list(res.values())) if res else float('nan'):.4f}")
                print(f"[network] prior check, fold {f + 1}/{len(groups)}: {line}", file=sys.stderr, flush=True)

        if int(workers) > 1 and len(jobs) > 1:
            from ..parallel import process_pool

            if progress:
                print(f"[network] prior check: {len(jobs)} networks on {min(int(workers), len(jobs))} workers",
                      file=sys.stderr, flush=True)
            with process_pool(min(int(workers), len(jobs)), initializer=_one_thread) as pool:
                futs = {pool.submit(_fold_job, *args(*j)): j for j in jobs}
                for fut in futs:  # in submission order: the same messages as one worker gives
                    f, cand, test, _ = futs[fut]
                    got[(f, cand)] = fut.result()
                    say(f, cand, test, got[(f, cand)])
        else:
            skip: set[str] = set()
            with _one_thread_here():
                for f, cand, test, st in jobs:
                    if cand in skip:  # a candidate that failed once is not tried again
                        continue
                    got[(f, cand)] = _fold_job(*args(f, cand, test, st))
                    say(f, cand, test, got[(f, cand)])
                    if isinstance(got[(f, cand)], str):
                        skip.add(cand)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    failed: dict[str, str] = {}  # candidate -> its first failure's message
    for (_, c), r in got.items():
        if isinstance(r, str):
            failed.setdefault(c, r)
    scores: dict[str, list[float]] = {c: [] for c in cands}  # per held-out view, every candidate
    views = 0
    held_all: list[str] = []
    for f, held, test, _ in plan:
        for c in cands:
            r = got.get((f, c))
            scores[c] += [float(r[i]) if isinstance(r, dict) and i in r else np.nan for i in test]
        views += len(test)
        held_all += held
    mean: dict[str, float | None] = {}
    for c in cands:
        v = np.asarray(scores[c], float)
        mean[c] = None if c in failed or not len(v) or not np.isfinite(v).any() else float(np.nanmean(v))
    chose = "depth"
    for c in cands:  # the lowest wins; a tie keeps the earlier candidate
        if mean[c] is not None and (mean[chose] is None or mean[c] < mean[chose]):
            chose = c
    text = ", ".join(f"{k} {_failure(failed.get(k)) if v is None else f'{v:.4f}'}" for k, v in mean.items())
    why = f"{len(groups)} folds of held-out training models ({views} views): mean Chamfer/diag {text}"
    return PriorChoice(chose, mean, sorted(held_all), views, why)
