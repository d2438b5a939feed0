"""Which pose hypothesis to keep for a photo alone: the choice rule, chosen on training photos (issue 11).

``vvn reconstruct NET --image photo.jpg`` tries the pose classifier's top bins and keeps the one
with the highest score of a :class:`vvn.photo.ChoiceRule` (classifier probability, reconstruction
residual, docking cost). This script chooses the rule's weights without touching the test photos:

1. **Tuning photos.** The training collection TRAIN (with its keypoint cameras) is split again by
   image (``--tune-fraction``, ``--tune-seed``); a network with NET's features and k is built on the
   rest (:func:`vvn.evaluate.setup.prepare_network`, into ``--work``), and every tuning photo goes
   through :func:`vvn.photo.run_photo` from its image file alone (GrabCut with the border prior, the
   classifier's top ``--hypotheses`` bins). Per hypothesis: bin, probability, residual, docking
   cost. The photo's own bin comes from its keypoint camera (the one ``vvn cameras`` estimated).
2. **The rule.** Weights on a small grid; the rule with the most tuning photos whose kept
   hypothesis has the keypoint camera's bin wins (ties: more within one bin, then fewer terms,
   then smaller weights).
3. **Test photos** (TEST, never used above): the same run with NET (the network on all of TRAIN);
   their bins from cameras resected against TRAIN's mean shape (:mod:`vvn.evaluate.crosscams`).
   Reported: accuracy of the tuned rule, of the named rules of :data:`vvn.photo.CHOICE_RULES` and of
   the classifier's top-1/top-k (the last is an oracle: the best of the k).

Per-photo rows are cached in ``--work`` (rerunning only refits). Prints one JSON object::

    .venv/bin/python benchmarks/photo_pose_choice.py RTRAIN RTEST NET \\
        --images ../shared/data/car_parts_photos/JPEGImages --work out/choice
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

GRID = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)


def _bin_distance(a, b, n: int = 24) -> int:
    d = abs(int(a) - int(b)) % n
    return min(d, n - d)


def _sample(ids: list[str], n: int | None, seed: int = 0) -> list[str]:
    """``n`` of ``ids`` drawn without replacement (seeded), in their sorted order; all when n is None."""
    ids = sorted(ids)
    if n is None or n >= len(ids):
        return ids
    pick = np.random.default_rng(seed).permutation(len(ids))[:n]
    return [ids[i] for i in sorted(pick)]


def photo_rows(net_dir: Path, ids: list[str], true_bins: dict[str, int], images: Path, hypotheses: int,
               cache: Path, cached_only: bool = False, dock_prior: str | None = None) -> list[dict]:
    """One row per photo: its true bin and per hypothesis (bin, probability, residual, docking cost).

    ``cached_only``: only the photos already in ``cache`` (a run cut short), nothing computed."""
    from vvn.errors import VvnError
    from vvn.network.align import Aligner
    from vvn.network.dock import dock_settings
    from vvn.photo import load_photo, run_photo
    from vvn.pose import load_network_pose

    rows = {r["id"]: r for r in json.loads(cache.read_text())} if cache.exists() else {}
    if cached_only:
        return [rows[i] for i in ids if i in rows]
    aligner, clf = None, None
    for n, iid in enumerate(ids):
        if iid in rows:
            continue
        if aligner is None:
            aligner, clf = Aligner(net_dir, dock_settings(prior=dock_prior)), load_network_pose(net_dir)
        t = time.perf_counter()
        row = {"id": iid, "true_bin": int(true_bins[iid])}
        try:
            res = run_photo(aligner, load_photo(images / f"{iid}.jpg"), hypotheses=hypotheses, classifier=clf,
                            choice="lowest_residual")
            row.update(bins=[h.bin for h in res.hypotheses], probability=[h.probability for h in res.hypotheses],
                       residual=[float(x) for x in res.residuals], docking=[float(x) for x in res.docking_costs])
        except VvnError as exc:
            row["error"] = str(exc)
        row["seconds"] = round(time.perf_counter() - t, 2)
        rows[iid] = row
        print(f"[choice] {cache.stem} {n + 1}/{len(ids)} {iid}: {row.get('error', 'ok')} ({row['seconds']} s)",
              file=sys.stderr, flush=True)
        tmp = cache.with_suffix(".tmp")
        tmp.write_text(json.dumps(list(rows.values())))
        os.replace(tmp, cache)
    return [rows[i] for i in ids]


def accuracy(rule, rows: list[dict]) -> dict:
    """Share of photos whose kept hypothesis has the true bin (and is within one bin of it)."""
    ok = [r for r in rows if "bins" in r]
    exact = near = 0
    for r in ok:
        s = rule.scores(r["probability"], np.array(r["residual"], float), np.array(r["docking"], float))
        s[~np.isfinite(np.array(r["residual"], float))] = -np.inf
        b = r["bins"][int(np.argmax(s))]
        exact += b == r["true_bin"]
        near += _bin_distance(b, r["true_bin"]) <= 1
    n = max(len(ok), 1)
    return {"exact": round(exact / n, 3), "within_one_bin": round(near / n, 3), "photos": len(ok)}


def classifier_accuracy(rows: list[dict], k: int) -> dict:
    ok = [r for r in rows if "bins" in r]
    n = max(len(ok), 1)
    return {"exact": round(sum(r["true_bin"] in r["bins"][:k] for r in ok) / n, 3),
            "within_one_bin": round(sum(min(_bin_distance(b, r["true_bin"]) for b in r["bins"][:k]) <= 1
                                        for r in ok) / n, 3), "photos": len(ok)}


def tune(rows: list[dict]):
    """The grid rule with the best tuning accuracy (module docstring for the ties)."""
    from vvn.photo import ChoiceRule

    best, key = None, None
    for prior, res, dock in itertools.product((0.0, 1.0), GRID, GRID):
        if prior == res == dock == 0:
            continue
        rule = ChoiceRule("combined", prior=prior, residual=res, docking=dock)
        a = accuracy(rule, rows)
        k = (a["exact"], a["within_one_bin"], -sum(w > 0 for w in (prior, res, dock)), -(res + dock))
        if key is None or k > key:
            best, key = rule, k
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("train", type=Path, help="Training collection (with keypoint cameras).")
    ap.add_argument("test", type=Path, help="Test collection (never used for the choice).")
    ap.add_argument("net", type=Path, help="Network on all of TRAIN (with its pose classifier).")
    ap.add_argument("--images", type=Path, required=True, help="Folder of the photos (<id>.jpg).")
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--hypotheses", type=int, default=4)
    ap.add_argument("--dock-prior", default=None, help="docking prior (box or depth; default DockSettings')")
    ap.add_argument("--tune-fraction", type=float, default=0.2)
    ap.add_argument("--tune-seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--cached-only", action="store_true",
                    help="Fit and report on the photos already cached in --work (a run cut short); compute none.")
    ap.add_argument("--max-photos", type=int, default=None,
                    help="Use only this many tuning and test photos (a seeded sample; each costs ~4 reconstructions).")
    args = ap.parse_args()

    from vvn.collection import load_collection
    from vvn.evaluate.crosscams import cameras_in_frame, remap_keypoints, training_shape
    from vvn.evaluate.setup import prepare_network
    from vvn.features import FeatureConfig
    from vvn.network.build import BuildSettings
    from vvn.network.model import read_network_settings
    from vvn.photo import CHOICE_RULES, DEFAULT_CHOICE
    from vvn.pose import azimuth_bin

    t0 = time.perf_counter()
    st = read_network_settings(args.net)
    from vvn.network.depth_prior import DepthPriorSettings

    rec = st.get("prior") or {}  # the warp prior NET was built with (None: the paper's TPS)
    build = BuildSettings(k=int(st["k"]), features=FeatureConfig.from_record(st["features"], st.get("weights")),
                          prior="depth" if rec else "tps",
                          depth_prior=DepthPriorSettings(hull_vote=rec.get("hull_vote")) if rec else DepthPriorSettings())
    prep = prepare_network(args.train, args.work / "tune", build, test_fraction=args.tune_fraction,
                           seed=args.tune_seed, workers=args.workers, progress=False)
    by_id = {i.id: i for i in prep.collection.instances}
    tune_ids = _sample([i for i in prep.split.test if by_id[i].camera is not None], args.max_photos)
    tune_bins = {i: azimuth_bin(by_id[i].camera.R) for i in tune_ids}
    rows_tune = photo_rows(prep.net_dir, tune_ids, tune_bins, args.images, args.hypotheses, args.work / "rows_tune.json",
                           args.cached_only, args.dock_prior)

    train = prep.collection
    test = remap_keypoints(load_collection(args.test), train.keypoint_names)
    cams = cameras_in_frame(test, training_shape(train))["cameras"]
    test_ids = _sample([i.id for i in test.instances if cams[i.id] is not None], args.max_photos)
    test_bins = {i: azimuth_bin(cams[i].R) for i in test_ids}
    rows_test = photo_rows(args.net, test_ids, test_bins, args.images, args.hypotheses, args.work / "rows_test.json",
                           args.cached_only, args.dock_prior)

    rule = tune(rows_tune)
    named = {k: v for k, v in CHOICE_RULES.items()}
    out = {
        "benchmark": "photo_pose_choice",
        "train": str(args.train), "test": str(args.test), "net": str(args.net), "hypotheses": args.hypotheses,
        "max_photos": args.max_photos, "cached_only": args.cached_only,
        "tuning": {"photos": len(rows_tune), "network": str(prep.net_dir), "tune_fraction": args.tune_fraction,
                   "tune_seed": args.tune_seed, "failed": sum("bins" not in r for r in rows_tune)},
        "tuned_rule": {"prior": rule.prior, "residual": rule.residual, "docking": rule.docking,
                       "describe": rule.describe()},
        "default_rule": {"name": DEFAULT_CHOICE, "prior": named[DEFAULT_CHOICE].prior,
                         "residual": named[DEFAULT_CHOICE].residual, "docking": named[DEFAULT_CHOICE].docking},
        "accuracy": {},
        "seconds": None,
    }
    for split, rows in (("tune", rows_tune), ("test", rows_test)):
        acc = {"tuned": accuracy(rule, rows)}
        acc.update({name: accuracy(r, rows) for name, r in named.items()})
        acc.update({f"classifier_top{k}": classifier_accuracy(rows, k) for k in (1, 2, args.hypotheses)})
        out["accuracy"][split] = acc
    out["seconds"] = round(time.perf_counter() - t0, 1)
    out["machine"] = {"cpus": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
