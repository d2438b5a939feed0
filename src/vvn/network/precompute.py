"""Orchestration of the exact point-to-point precompute (paper section 3.3): N independent passes,
run in-process, on a local process pool, or on a Dask cluster; resumable; with a progress bar.

Each pass ``j`` (:func:`vvn.network.geodesics.object_pass`) is a multi-source Dijkstra on the
reversed graph seeded with the points of object ``j``; it writes column ``j`` of the table and a
marker (:mod:`vvn.network.table`). When every column is finished, the columns are consolidated
into one row block per object (also in parallel, also with markers), the table is marked complete
and the scratch is removed. Restarting after a crash or SIGKILL redoes only unfinished chunks; the
result is byte-identical to an uninterrupted run, whatever the number of workers or the backend.

Workers read the graph from ``OUT/graph/*.npy`` by memory map (shared page cache, nothing pickled)
and write their chunks themselves, so a Dask cluster needs ``OUT`` on a filesystem all workers see.
The local pool starts its processes with ``spawn`` (no fork of a process holding zarr/Dask threads):
a script that calls :func:`precompute_table` with ``workers > 1`` needs the usual
``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import threading
import time
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from ..errors import VvnError
from ..parallel import check_scheduler, process_pool
from ..progress import bar as progress_bar
from .geodesics import object_pass
from .graph import PointGraph
from .table import GeodesicTable, TableLayout

__all__ = ["PrecomputeResult", "precompute_table"]

#: Names a table directory may contain; anything else means it is not ours to overwrite.
_OWN_NAMES = {"table.zarr", "checksums", "graph", "done", ".lock"}


@dataclass(frozen=True)
class PrecomputeResult:
    """What :func:`precompute_table` did.

    Attributes
    ----------
    table : GeodesicTable
        The finished table, opened for reading.
    passes_run, blocks_written : int
        Columns computed and row blocks consolidated by this call (0 and 0 when it was complete).
    passes_s, consolidate_s, total_s : float
        Wall-clock seconds of the two phases and of the whole call.
    workers : int
        Process-pool size used (0 when a Dask scheduler ran the tasks).
    worker_peak_rss_mb : float
        Largest peak resident memory (MiB) of a process that ran tasks (this process when
        ``workers == 1``; a Dask worker process, threads included, with a scheduler).
    """

    table: GeodesicTable
    passes_run: int
    blocks_written: int
    passes_s: float
    consolidate_s: float
    total_s: float
    workers: int
    worker_peak_rss_mb: float


# ---------------------------------------------------------------------- worker side

_CACHE: dict[tuple[str, str], tuple[TableLayout, tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
_CACHE_LOCK = threading.Lock()


def _worker_state(root: str, fingerprint: str):
    key = (root, fingerprint)
    with _CACHE_LOCK:
        if key not in _CACHE:
            lay, attrs = TableLayout.open(Path(root))
            if attrs["graph_sha256"] != fingerprint:
                raise VvnError(f"{root}: the table on disk is for another graph")
            csr = tuple(np.load(lay.graph_file(n), mmap_mode="r") for n in ("indptr", "indices", "data"))
            _CACHE.clear()
            _CACHE[key] = (lay, csr)
        return _CACHE[key]


def _peak_rss_mb() -> float:
    """Peak resident memory of this process in MiB (VmHWM: reset by exec, unlike ru_maxrss)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:  # pragma: no cover - not Linux
        pass
    import resource  # pragma: no cover

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # pragma: no cover


def _column_task(root: str, fingerprint: str, j: int) -> float:
    """Compute and store column ``j`` (runs in a worker); returns the worker's peak RSS (MiB)."""
    lay, csr = _worker_state(root, fingerprint)
    dist, label = object_pass(csr, lay.offsets, j)
    lay.write_column(j, dist, label)
    return _peak_rss_mb()


def _rows_task(root: str, fingerprint: str, objects: list[int]) -> float:
    """Consolidate the row blocks of ``objects`` (runs in a worker); returns its peak RSS (MiB)."""
    lay, _ = _worker_state(root, fingerprint)
    lay.consolidate(np.asarray(objects, dtype=np.int64))
    return _peak_rss_mb()


# ---------------------------------------------------------------------- orchestration


class _Lock:
    """An exclusive, non-blocking flock on ``OUT/.lock`` for the duration of a run."""

    def __init__(self, root: Path):
        self.path = root / ".lock"
        self.fd: int | None = None

    def __enter__(self):
        self.fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            self.fd = None
            raise VvnError(f"{self.path.parent}: another precompute is running on this table") from None
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


def _prepare(root: Path, graph: PointGraph, fingerprint: str, positions, overwrite: bool) -> tuple[TableLayout, dict | None]:
    """Open the table at ``root`` for resuming, or (re)create it. Returns (layout, attrs or None if new)."""
    if (root / "table.zarr" / "zarr.json").exists():
        try:
            lay, attrs = TableLayout.open(root)
        except VvnError:
            attrs = None  # a skeleton whose metadata was never written: recreate below
        if attrs is not None:
            if attrs["graph_sha256"] == fingerprint:
                lay.remove_partials()
                return lay, attrs
            if not overwrite:
                raise VvnError(
                    f"{root}: holds a geodesic table of another graph; choose a new output or allow overwriting"
                )
    foreign = sorted(set(os.listdir(root)) - _OWN_NAMES)
    if foreign:
        raise VvnError(f"{root}: not empty and not a geodesic table (contains {foreign[0]!r}); choose another output")
    for name in _OWN_NAMES - {".lock"}:
        if (root / name).exists():
            shutil.rmtree(root / name)
    if positions is not None:
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != (graph.n_nodes, 2):
            raise VvnError(f"positions must have shape ({graph.n_nodes}, 2), got {positions.shape}")
    lay = TableLayout.create(root, graph.offsets, graph.reversed_csr(), fingerprint, positions)
    return lay, None


def _strips(objects: np.ndarray, offsets: np.ndarray, n_objects: int, max_bytes: int, min_strips: int) -> list[list[int]]:
    """Split objects (sorted) into contiguous runs whose rows fit in ``max_bytes`` (10 B per entry)."""
    per_row = max(1, n_objects) * 10
    rows_cap = max(1, max_bytes // per_row)
    total_rows = int(sum(offsets[i + 1] - offsets[i] for i in objects))
    rows_cap = min(rows_cap, max(1, -(-total_rows // max(1, min_strips))))
    strips: list[list[int]] = []
    cur: list[int] = []
    rows = 0
    for i in objects:
        m = int(offsets[i + 1] - offsets[i])
        if cur and (rows + m > rows_cap or i != cur[-1] + 1):
            strips.append(cur)
            cur, rows = [], 0
        cur.append(int(i))
        rows += m
    if cur:
        strips.append(cur)
    return strips


def _bar(total: int, initial: int, desc: str, progress: bool):
    return progress_bar(total=total, initial=initial, desc=desc, unit="obj", progress=progress)


def _run_tasks(fn, args_list, weights, executor, client, bar) -> float:
    """Run ``fn(*args)`` for every args in ``args_list``; advance ``bar`` by the matching weight.

    Returns the largest value the tasks returned (their peak memory).
    """
    peak = 0.0
    if client is not None:
        futures = {client.submit(fn, *args, pure=False): w for args, w in zip(args_list, weights)}
        from distributed import as_completed as dask_completed

        for fut in dask_completed(futures):
            peak = max(peak, fut.result())
            bar.update(futures[fut])
    elif executor is not None:
        futures = {executor.submit(fn, *args): w for args, w in zip(args_list, weights)}
        for fut in as_completed(futures):
            peak = max(peak, fut.result())
            bar.update(futures[fut])
    else:
        for args, w in zip(args_list, weights):
            peak = max(peak, fn(*args))
            bar.update(w)
    return peak


def precompute_table(
    graph: PointGraph,
    out: str | os.PathLike,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    positions: np.ndarray | None = None,
    progress: bool = True,
    overwrite: bool = False,
    strip_bytes: int = 256 * 2**20,
) -> PrecomputeResult:
    """Compute (or finish) the exact point-to-point table of ``graph`` into directory ``out``.

    Parameters
    ----------
    graph : PointGraph
        The network (N objects, V nodes).
    out : path
        Table directory (created; see :mod:`vvn.network.table` for its layout). If it already holds
        an unfinished table of the same graph, only the missing chunks are computed; if it holds a
        finished one, nothing is recomputed.
    workers : int
        Local process-pool size; 1 runs in this process.
    scheduler : str, optional
        Address of a Dask distributed scheduler (e.g. ``"tcp://host:8786"``); the tasks run on its
        workers instead of a local pool. ``out`` must be on a filesystem the workers share.
    positions : ndarray, shape (V, 2), optional
        Node locations stored with the table (used for :attr:`Alignment.location`).
    progress : bool
        Report progress on stderr (vvn.progress: a bar on a terminal, a line now and then in a log).
    overwrite : bool
        Replace a table of a *different* graph found in ``out`` (never anything that is not a table).
    strip_bytes : int
        Memory budget per consolidation task.

    Returns
    -------
    PrecomputeResult
    """
    if not isinstance(graph, PointGraph):
        raise VvnError("precompute_table needs a vvn.network.graph.PointGraph")
    if scheduler is not None:
        check_scheduler(scheduler)
    if workers < 1:
        raise VvnError(f"workers must be >= 1, got {workers}")
    t0 = time.perf_counter()
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise VvnError(f"{root}: exists and is not a directory")
    root.mkdir(parents=True, exist_ok=True)
    fingerprint = graph.fingerprint()
    with _Lock(root):
        lay, attrs = _prepare(root, graph, fingerprint, positions, overwrite)
        if attrs is not None and attrs.get("complete"):
            lay.remove_scratch()
            (root / ".lock").unlink(missing_ok=True)  # a run killed after finishing left it
            return PrecomputeResult(
                GeodesicTable(root), 0, 0, 0.0, 0.0, time.perf_counter() - t0, workers if scheduler is None else 0, 0.0
            )
        if positions is not None and attrs is not None:
            g = zarr.open_group(lay.zarr_path, mode="r+")
            if "positions" not in g:
                g.create_array("positions", data=np.ascontiguousarray(positions, dtype=np.float64), chunks=(max(1, lay.n_nodes), 2), compressors=None)
        N = lay.n_objects
        key = str(root.resolve())
        client = executor = None
        try:
            if scheduler is not None:
                try:
                    from distributed import Client

                    client = Client(scheduler, timeout="30s")
                except (OSError, ValueError, TypeError) as exc:
                    raise VvnError(f"cannot connect to the Dask scheduler {scheduler!r} ({exc})") from None
            elif workers > 1:
                executor = process_pool(workers)
            # phase 1: one pass per unfinished column
            t1 = time.perf_counter()
            done = lay.finished_columns()
            todo = np.flatnonzero(~done)
            with _bar(N, int(done.sum()), "geodesic passes", progress) as bar:
                peak = _run_tasks(_column_task, [(key, fingerprint, int(j)) for j in todo], [1] * todo.size, executor, client, bar)
            t2 = time.perf_counter()
            # phase 2: consolidate columns into row blocks
            rdone = lay.finished_rows()
            rtodo = np.flatnonzero(~rdone)
            par = max(1, workers if client is None else len(client.scheduler_info().get("workers", {})) or 1)
            strips = _strips(rtodo, lay.offsets, N, strip_bytes, min_strips=2 * par if (executor or client) else 1)
            with _bar(N, int(rdone.sum()), "row blocks", progress) as bar:
                peak = max(peak, _run_tasks(_rows_task, [(key, fingerprint, s) for s in strips], [len(s) for s in strips], executor, client, bar))
            t3 = time.perf_counter()
        finally:
            if executor is not None:
                executor.shutdown(wait=True, cancel_futures=True)
            if client is not None:
                client.close()
        if not lay.finished_rows().all() or not lay.finished_columns().all():
            raise VvnError(f"{root}: some chunks did not finish")  # pragma: no cover - defensive
        lay.finalize()
    try:
        (root / ".lock").unlink()
    except FileNotFoundError:  # pragma: no cover
        pass
    return PrecomputeResult(
        GeodesicTable(root),
        int(todo.size),
        int(rtodo.size),
        t2 - t1,
        t3 - t2,
        time.perf_counter() - t0,
        workers if scheduler is None else 0,
        float(peak),
    )
