"""Wall time of the network build's held-out prior check (:mod:`vvn.network.prior_choice`) on one
process and on worker processes (session 18).

The check builds two networks per fold of the collection's training models and reconstructs up to
12 held-out views with each, every job with one BLAS and numba thread; with ``--workers`` it runs
those eight jobs in worker processes. ``--candidates depth,tps,hull`` adds a third network per fold,
the depth prior with the vote hull (session 19, docs/fidelity.md section 2t: on the chairs, whose
depth prior lifts through the keypoints). This
times :func:`vvn.network.prior_choice.choose_prior` ``--repeats`` times for each worker count on a
network's training collection (truth of every instance, at least four models) and checks that every
run makes the same choice from the same scores.

Usage::

    .venv/bin/python benchmarks/bench_prior_check.py out/s17/tune-sofa.sift/train --workers 1 2 --repeats 1
    .venv/bin/python benchmarks/bench_prior_check.py out/s17/tune-chair.s0.auto/train --workers 2 --candidates depth,tps,hull

Prints one JSON object: sizes, the median seconds per worker count, the choice and its scores.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time


def main() -> None:
    from vvn.collection import load_collection
    from vvn.errors import VvnError
    from vvn.network.build import BuildSettings
    from vvn.network.prior_choice import CANDIDATES, HULL, choose_prior

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection", help="a network's training collection (truth, >= 4 models)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--k", type=int, default=30)
    ap.add_argument("--candidates", default=",".join(CANDIDATES),
                    help=f"the check's candidates, the depth prior first (default {','.join(CANDIDATES)}; "
                         f"also {HULL}: the depth prior with the vote hull)")
    a = ap.parse_args()
    col = load_collection(a.collection, with_truth=False)
    out = {"collection": a.collection, "instances": len(col), "models": len(col.source_ids), "k": a.k,
           "candidates": a.candidates,
           "repeats": a.repeats, "seconds": {}, "choices": {}}
    for w in a.workers:
        times, got = [], []
        for _ in range(a.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                try:
                    ch = choose_prior(a.collection, BuildSettings(k=a.k), work_dir=tmp, workers=w, progress=False,
                                      candidates=tuple(c.strip() for c in a.candidates.split(",") if c.strip()))
                except VvnError as exc:
                    raise SystemExit(f"error: {exc}")
                times.append(time.perf_counter() - t0)
            if ch is None:
                raise SystemExit(f"{a.collection}: the check does not run here (no truth, or fewer than 4 models)")
            got.append(ch.to_json())
        out["seconds"][str(w)] = round(statistics.median(times), 1)
        out["choices"][str(w)] = got[0]
        if any(g != got[0] for g in got):
            raise SystemExit(f"workers {w}: the repeats disagree: {got}")
    first = next(iter(out["choices"].values()))
    out["same_choice"] = all(c == first for c in out["choices"].values())
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
