"""``vvn bench``: performance benchmarks on synthetic VVN-shaped networks (``--json`` for one JSON object).

The targets (2-core machine, 1000 objects x 300 points, k = 30): ``vvn bench align`` median
``fast_ms`` <= 20 with ``identical`` true and ``speedup`` >= 1000; ``vvn bench precompute`` with
2 workers ``precompute_s`` <= 600. Each result carries its ``targets`` and ``meets_targets``.
"""

from __future__ import annotations

import click

from .common import emit, json_option, quiet_option

__all__ = ["register"]


@click.group("bench")
def bench_group() -> None:
    """Benchmarks of the exact precompute and of fast test-time alignment."""


#: Targets of the two benchmarks (2-core machine, 1000 objects x 300 points, k = 30).
ALIGN_TARGETS = {"fast_ms": 20.0, "speedup": 1000.0, "identical": True}
PRECOMPUTE_TARGETS = {"precompute_s": 600.0}


@bench_group.command("align")
@click.option("--objects", type=click.IntRange(min=2), default=1000, show_default=True, help="Network objects N.")
@click.option("--points", type=click.IntRange(min=1), default=300, show_default=True, help="Points per object M.")
@click.option("--k", type=click.IntRange(min=1), default=30, show_default=True, help="Pose neighbours per object.")
@click.option("--tests", type=click.IntRange(min=1), default=5, show_default=True, help="Test objects timed (median).")
@click.option("--dijkstra-points", type=click.IntRange(min=1), default=4, show_default=True,
              help="Test points per test object timed with Dijkstra (scaled to all points).")
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True, help="Precompute processes.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--work-dir", type=click.Path(file_okay=False), default=None,
              help="Keep the table here and reuse it on the next run (default: a temporary folder).")
@json_option
@quiet_option
def bench_align_cmd(objects, points, k, tests, dijkstra_points, workers, seed, work_dir, as_json, quiet) -> None:
    """Fast test-time alignment vs Dijkstra on the augmented graph (same test objects, same run)."""
    from ..network.benchmark import bench_align

    res = bench_align(objects, points, k, tests=tests, dijkstra_points=dijkstra_points, workers=workers, seed=seed,
                      work_dir=work_dir, progress=not quiet)
    res["targets"] = ALIGN_TARGETS
    res["meets_targets"] = bool(res["fast_ms"] <= ALIGN_TARGETS["fast_ms"] and res["speedup"] >= ALIGN_TARGETS["speedup"]
                                and res["identical"])
    emit(res, as_json, lambda r: [f"{k:>22}: {r[k]}" for k in ("objects", "points_per_object", "nodes", "fast_ms",
                                                                "dijkstra_ms", "speedup", "identical", "meets_targets")])


@bench_group.command("precompute")
@click.option("--objects", type=click.IntRange(min=2), default=1000, show_default=True, help="Network objects N.")
@click.option("--points", type=click.IntRange(min=1), default=300, show_default=True, help="Points per object M.")
@click.option("--k", type=click.IntRange(min=1), default=30, show_default=True, help="Pose neighbours per object.")
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True, help="Local processes.")
@click.option("--scheduler", metavar="ADDR", default=None, help="Dask scheduler address (instead of local processes).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--work-dir", type=click.Path(file_okay=False), default=None, help="Where the table is written.")
@click.option("--keep", is_flag=True, help="Keep the table (in --work-dir) afterwards.")
@json_option
@quiet_option
def bench_precompute_cmd(objects, points, k, workers, scheduler, seed, work_dir, keep, as_json, quiet) -> None:
    """Build a synthetic network and time its full precompute."""
    from ..network.benchmark import bench_precompute

    res = bench_precompute(objects, points, k, workers=workers, scheduler=scheduler, seed=seed, work_dir=work_dir,
                           keep=keep, progress=not quiet)
    res["targets"] = PRECOMPUTE_TARGETS
    res["meets_targets"] = bool(res["precompute_s"] <= PRECOMPUTE_TARGETS["precompute_s"])
    emit(res, as_json, lambda r: [f"{k:>22}: {r[k]}" for k in ("objects", "points_per_object", "nodes", "workers",
                                                                "build_s", "precompute_s", "meets_targets")])


def register(group: click.Group) -> None:
    group.add_command(bench_group)
