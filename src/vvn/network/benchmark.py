"""Benchmarks of the exact precompute and of fast test-time alignment on synthetic VVN-shaped networks.

Used by ``vvn bench align`` / ``vvn bench precompute`` and ``benchmarks/bench_*.py``; each returns
one JSON-ready dict. Timings are wall-clock; the machine they ran on (and how busy it was) matters,
so the dict records the CPU count and the load average.
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from ..errors import VvnError
from ..parallel import DEFAULT_WORKERS
from .edges import DEFAULT_K
from .geodesics import align, align_dijkstra, compare_alignments
from .precompute import precompute_table
from .synthetic import synthetic_docking, synthetic_network

__all__ = ["bench_precompute", "bench_align"]


def _dir_bytes(path: Path) -> int:
    return sum(os.path.getsize(os.path.join(dp, f)) for dp, _, fs in os.walk(path) for f in fs)


def _maxrss_mb(who: int) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # Linux: kilobytes


def _machine() -> dict:
    return {"cpus": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2)}


def _build(objects: int, points: int, k: int, seed: int):
    if objects < 2 or points < 1:
        raise VvnError(f"benchmark needs --objects >= 2 and --points >= 1, got {objects} x {points}")
    t = time.perf_counter()
    net = synthetic_network(objects, points, k, seed=seed)
    return net, time.perf_counter() - t


def bench_precompute(
    objects: int,
    points: int,
    k: int = DEFAULT_K,
    *,
    workers: int = DEFAULT_WORKERS,
    scheduler: str | None = None,
    seed: int = 0,
    work_dir: str | os.PathLike | None = None,
    keep: bool = False,
    progress: bool = False,
) -> dict:
    """Build a synthetic network and time its full precompute (fresh table) with ``workers``.

    The table goes to ``work_dir/table`` (a temporary directory by default) and is deleted
    afterwards unless ``keep``.
    """
    net, build_s = _build(objects, points, k, seed)
    base = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="vvn-bench-"))
    out = base / "table"
    if out.exists():
        shutil.rmtree(out)
    try:
        res = precompute_table(net.graph, out, workers=workers, scheduler=scheduler, positions=net.positions, progress=progress)
        table_bytes = _dir_bytes(out)
    finally:
        if not keep:
            shutil.rmtree(out, ignore_errors=True)
            if work_dir is None:
                shutil.rmtree(base, ignore_errors=True)
    return {
        "objects": objects,
        "points_per_object": points,
        "k": k,
        "nodes": net.graph.n_nodes,
        "edges": net.graph.n_edges,
        "workers": workers if scheduler is None else None,
        "scheduler": scheduler,
        "build_s": round(build_s, 3),
        "precompute_s": round(res.total_s, 3),
        "passes_s": round(res.passes_s, 3),
        "consolidate_s": round(res.consolidate_s, 3),
        "per_pass_ms": round(1e3 * res.passes_s * (workers if scheduler is None else 1) / objects, 2),
        "table_bytes": table_bytes,
        "peak_rss_mb_main": round(_maxrss_mb(resource.RUSAGE_SELF), 1),
        "peak_rss_mb_worker": round(res.worker_peak_rss_mb, 1),
        "peak_memory_note": "main: ru_maxrss of the benchmark process (builds the synthetic network); worker: VmHWM of the largest task process",
        "build": "synthetic VVN-shaped network (vvn.network.synthetic.synthetic_network)",
        **_machine(),
    }


def bench_align(
    objects: int,
    points: int,
    k: int = DEFAULT_K,
    *,
    tests: int = 5,
    dijkstra_points: int = 4,
    docking: int = 10,
    workers: int = DEFAULT_WORKERS,
    seed: int = 0,
    work_dir: str | os.PathLike | None = None,
    progress: bool = False,
) -> dict:
    """Time fast test-time alignment against Dijkstra on the augmented graph, and check they agree.

    Builds a synthetic network, precomputes its table into ``work_dir/table`` (reused when it is
    already complete for the same graph; a temporary directory, deleted afterwards, by default),
    docks ``tests`` synthetic test objects (10 nearest objects, cheapest incoming edge per docking
    point) and for each times :func:`align` (after one warm-up object; once as it comes, once
    more with its rows in the page cache) and Dijkstra from
    ``dijkstra_points`` sampled test points; Dijkstra's time per test object is that time scaled to
    all test points. ``identical`` compares the two on the sampled points (same matched indices,
    costs to 1e-9 relative).
    """
    if tests < 1 or dijkstra_points < 1:
        raise VvnError("--tests and --dijkstra-points must be >= 1")
    net, build_s = _build(objects, points, k, seed)
    base = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="vvn-bench-"))
    out = base / "table"
    try:
        res = precompute_table(net.graph, out, workers=workers, positions=net.positions, progress=progress, overwrite=True)
        table = res.table
        table_bytes = _dir_bytes(out)
        rng = np.random.default_rng([seed, 99])
        cases = [synthetic_docking(net, seed=int(s), docking=docking) for s in rng.integers(0, 2**31, size=tests + 1)]
        align(table, cases[0][0])  # warm-up (numba, page cache of the first blocks)
        fast_ms, warm_ms, dijk_ms, read_mb = [], [], [], []
        identical = True
        worst = {"index_mismatches": 0, "reachability_mismatches": 0, "max_rel_cost_diff": 0.0}
        no_edge = 0
        checked = 0
        for edges, _ in cases[1:]:
            t = time.perf_counter()
            fast = align(table, edges)
            fast_ms.append(1e3 * (time.perf_counter() - t))
            t = time.perf_counter()
            align(table, edges)  # the same rows again: page cache warm
            warm_ms.append(1e3 * (time.perf_counter() - t))
            read_mb.append(np.unique(edges.nodes).size * objects * (8 + table.index_dtype.itemsize) / 2**20)
            no_edge += int(np.count_nonzero(np.diff(edges.indptr) == 0))
            sample = np.sort(rng.choice(edges.n_points, size=min(dijkstra_points, edges.n_points), replace=False))
            t = time.perf_counter()
            ref = align_dijkstra(net.graph, edges, positions=net.positions, points=sample)
            dijk_ms.append(1e3 * (time.perf_counter() - t) * edges.n_points / sample.size)
            cmp = compare_alignments(fast.select(sample), ref)
            checked += ref.index.size
            identical &= cmp["identical"]
            worst["index_mismatches"] += cmp["index_mismatches"]
            worst["reachability_mismatches"] += cmp["reachability_mismatches"]
            worst["max_rel_cost_diff"] = max(worst["max_rel_cost_diff"], cmp["max_rel_cost_diff"])
        # memory of one alignment (numpy allocations; the table rows are memory-mapped, and copied)
        tracemalloc.start()
        align(table, cases[1][0])
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    finally:
        if work_dir is None:
            shutil.rmtree(base, ignore_errors=True)
    fast_med, dijk_med = float(np.median(fast_ms)), float(np.median(dijk_ms))
    return {
        "objects": objects,
        "points_per_object": points,
        "nodes": net.graph.n_nodes,
        "k": k,
        "edges": net.graph.n_edges,
        "test_objects": tests,
        "docking_objects": docking,
        "fast_ms": round(fast_med, 3),
        "fast_ms_all": [round(x, 3) for x in fast_ms],
        "fast_ms_warm": round(float(np.median(warm_ms)), 3),
        "fast_note": (
            "fast_ms: first alignment of each test object (its docking rows read from disk unless cached); "
            "fast_ms_warm: the same alignment repeated at once (rows in the page cache)"
        ),
        "dijkstra_ms": round(dijk_med, 1),
        "dijkstra_sampled_points": int(min(dijkstra_points, points)),
        "dijkstra_scaled": True,
        "dijkstra_note": (
            "scipy.sparse.csgraph.dijkstra from each sampled test point on the augmented graph, "
            "time scaled to all test points of the object; median over test objects"
        ),
        "speedup": round(dijk_med / fast_med, 1),
        "identical": bool(identical),
        "identical_checked": f"{checked} (test point, object) matches: the Dijkstra-sampled test points of every timed test object",
        "comparison": worst,
        "test_points_without_edges": no_edge,
        "rows_read_mb_median": round(float(np.median(read_mb)), 2),
        "table_bytes": table_bytes,
        "align_peak_alloc_mb": round(peak / 2**20, 2),
        "build_s": round(build_s, 3),
        "precompute_s": round(res.total_s, 3),
        "precompute_reused": res.passes_run == 0,
        "workers": workers,
        "peak_rss_mb_main": round(_maxrss_mb(resource.RUSAGE_SELF), 1),
        **_machine(),
    }
