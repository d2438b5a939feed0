"""Reproduce the README's evaluation tables: alignment (paper fig. 4-6) and reconstruction.

For every class of the shared PASCAL3D+ CAD models and every procedural class, make the collection
(seeded), then run ``vvn eval align`` with each feature backend and ``vvn eval recon``; print one JSON
object with every report and write ``tables.md`` (markdown tables) under the work folder.

Usage::

    .venv/bin/python benchmarks/eval_tables.py [--work DIR] [--views 30] [--procedural 120]
        [--classes car,chair] [--features sift,mobilenet] [--skip-recon] [--skip-align]
        [--sources cad,procedural] [--collect-only]

Reports already under ``--work`` are reused and merged into the tables, so separate runs (e.g. one
per source, on different cores) can share a work folder; ``--collect-only`` just rebuilds the tables.

The CAD collections use ``--views`` views per model (models are split 80/20 by model, seed 0); the
procedural ones ``--procedural`` instances, each its own model (split by instance = by model).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
CAD_CLASSES = ("aeroplane", "bicycle", "car", "chair", "sofa", "tvmonitor")
PROC_CLASSES = ("car", "chair", "aeroplane")
VVN = [sys.executable, "-m", "vvn"]


def _run(args: list[str]) -> str:
    r = subprocess.run(VVN + args, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"vvn {' '.join(args)} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return r.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default=str(ROOT / "out" / "eval"))
    ap.add_argument("--views", type=int, default=30)
    ap.add_argument("--procedural", type=int, default=120)
    ap.add_argument("--classes", default=None, help="restrict to these classes (comma-separated)")
    ap.add_argument("--features", default="sift,mobilenet")
    ap.add_argument("--siftflow-pairs", type=int, default=10)
    ap.add_argument("--skip-align", action="store_true")
    ap.add_argument("--skip-recon", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sources", default="cad,procedural", help="which sources to run (comma-separated)")
    ap.add_argument("--collect-only", action="store_true", help="only assemble the tables from reports in --work")
    ap.add_argument("--paper-priors", action="store_true",
                    help="the paper's priors and docking (--prior tps --dock-prior box --docking-objects 10) and "
                         "the reconstruction before session 6 (--robust-scale 10 --match-quantile 1 "
                         "--no-silhouette --learned-depth 0), as docs/results.md was made")
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    only = set(a.classes.split(",")) if a.classes else None
    weights = SHARED / "models" / "mobilenet_v2_1.0_224_quant.tflite"
    sources = a.sources.split(",")
    jobs = [("cad", c) for c in CAD_CLASSES] + [("procedural", c) for c in PROC_CLASSES]
    for src, cls in jobs:
        if a.collect_only or (only and cls not in only) or src not in sources:
            continue
        name = f"{src}-{cls}"
        cdir = work / name
        t0 = time.perf_counter()
        if not (cdir / "manifest.json").exists():
            if src == "cad":
                _run(["collection", "make", "cad", str(SHARED / "data" / "pascal3d_cad"), "--class", cls,
                      "--views", str(a.views), "--seed", "0", "--out", str(cdir)])
            else:
                _run(["collection", "make", "procedural", cls, "--instances", str(a.procedural), "--seed", "0",
                      "--out", str(cdir)])
        paper = (["--prior", "tps", "--dock-prior", "box", "--docking-objects", "10", "--stride", "8"]
                 if a.paper_priors else [])  # the paper's grid too (renders default to 6 since session 20)
        if not a.skip_align:
            for feat in a.features.split(","):
                args = ["eval", "align", str(cdir), "--backend", feat, "--out", str(work / f"{name}.align-{feat}"),
                        "--siftflow-pairs", str(a.siftflow_pairs), "--workers", str(a.workers), "--json", "-q",
                        "--overwrite", *paper]
                if feat == "mobilenet":
                    args += ["--weights", str(weights)]
                _run(args)  # writes <name>.align-<feat>/report.json
        if not a.skip_recon:
            # as docs/results.md was made: also the reconstruction before session 6 (its loss; no silhouette
            # hold; no learned depth, the default since session 13)
            loss = (["--robust-scale", "10", "--match-quantile", "1", "--no-silhouette", "--learned-depth", "0"]
                    if a.paper_priors else [])
            _run(["eval", "recon", str(cdir), "--out", str(work / f"{name}.recon"), "--json", "-q", "--overwrite",
                  *paper, *loss])
        print(f"[eval_tables] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    collected = _collect(work, jobs)
    (work / "tables.md").write_text(_markdown(collected))
    print(json.dumps(collected, indent=1))


def _collect(work: Path, jobs) -> dict[str, dict]:
    """Every report found under ``work``, by collection name (so separate runs can be merged)."""
    out: dict[str, dict] = {}
    for src, cls in jobs:
        name = f"{src}-{cls}"
        res = {}
        for rep in sorted(work.glob(f"{name}.align-*/report.json")):
            res["align_" + rep.parent.name.split(".align-")[1]] = json.loads(rep.read_text())
        rep = work / f"{name}.recon" / "report.json"
        if rep.exists():
            r = json.loads(rep.read_text())
            r.pop("per_instance", None)
            res["recon"] = r
        if res:
            out[name] = res
    return out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.1f}"


def _markdown(results: dict[str, dict]) -> str:
    lines = []
    align_keys = sorted({k for r in results.values() for k in r if k.startswith("align_")})
    for key in align_keys:
        lines += [f"### Alignment, {key[6:]} features: mean keypoint-transfer error (px, 150-px frame)", ""]
        first = next(r[key] for r in results.values() if key in r)
        bins = [f"{lo}-{hi}" for lo, hi in first["bins_deg"]]
        lines += ["| collection | method | " + " | ".join(bins) + " | pairs | pose top1/2/4 |",
                  "|---|---|" + "---|" * len(bins) + "---|---|"]
        for name, r in results.items():
            if key not in r:
                continue
            rep = r[key]
            acc = rep.get("pose_accuracy") or {}
            pa = "/".join(f"{acc[k]:.2f}" for k in ("top1", "top2", "top4")) if acc else "-"
            for m, vals in rep["methods"].items():
                lines.append(f"| {name} | {m} | " + " | ".join(_fmt(v) for v in vals) + f" | {rep['pairs']} | {pa} |")
        lines.append("")
    if any("recon" in r for r in results.values()):
        lines += ["### Reconstruction: shape error against the true visible surface", "",
                  "| collection | method | chamfer / bbox diagonal | depth error / bbox diagonal | rotation (deg) | depth scale |",
                  "|---|---|---|---|---|---|"]
        for name, r in results.items():
            if "recon" not in r:
                continue
            for m, s in r["recon"]["methods"].items():
                lines.append(f"| {name} | {m} | {s['chamfer']:.4f} | {s['depth_error']:.4f} | "
                             f"{s.get('rotation_deg', float('nan')):.1f} | {s.get('depth_scale', float('nan')):.2f} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
