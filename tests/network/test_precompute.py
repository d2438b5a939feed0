"""The precompute orchestration: same bytes in-process, on a pool, on Dask; resume after SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.network.geodesics import dense_table
from vvn.network.synthetic import synthetic_network
from vvn.network.precompute import _column_task, _Lock, precompute_table
from vvn.network.table import TableLayout


def tree_bytes(root: Path) -> dict[str, bytes]:
    """Every file of a table's zarr store, by relative path."""
    base = Path(root) / "table.zarr"
    return {str(p.relative_to(base)): p.read_bytes() for p in sorted(base.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def net():
    return synthetic_network(24, 10, k=5, seed=11)


@pytest.fixture(scope="module")
def reference(net, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "t"
    res = precompute_table(net.graph, out, positions=net.positions, progress=False)
    return out, tree_bytes(out), res


def test_in_process_table_is_exact(net, reference):
    _, _, res = reference
    D, P = dense_table(net.graph)
    Dt, Pt = res.table.to_dense()
    assert np.array_equal(D, Dt) and np.array_equal(P, Pt)
    assert res.passes_run == 24 and res.blocks_written == 24 and res.workers == 1


def test_pool_and_dask_give_the_same_bytes(net, reference, tmp_path):
    _, ref, _ = reference
    res = precompute_table(net.graph, tmp_path / "pool", workers=2, positions=net.positions, progress=False)
    assert res.workers == 2 and 0 < res.worker_peak_rss_mb < 4096
    assert tree_bytes(tmp_path / "pool") == ref
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        res = precompute_table(
            net.graph, tmp_path / "dask", scheduler=cluster.scheduler_address, positions=net.positions, progress=False
        )
    assert res.workers == 0 and res.passes_run == 24
    assert tree_bytes(tmp_path / "dask") == ref


def test_resume_from_any_partial_state(net, reference, tmp_path):
    _, ref, _ = reference
    g = net.graph
    out = tmp_path / "t"
    lay = TableLayout.create(out, g.offsets, g.reversed_csr(), g.fingerprint(), net.positions)
    for j in range(0, 24, 3):
        _column_task(str(out.resolve()), g.fingerprint(), j)
    (out / "table.zarr" / "columns" / "distance" / "c" / "5").mkdir(parents=True)
    (out / "table.zarr" / "columns" / "distance" / "c" / "5" / "0.abc.partial").write_bytes(b"torn")
    # a column whose chunk was written but whose marker was not: redone
    lay.write_column(1, np.zeros(g.n_nodes), np.zeros(g.n_nodes, dtype=np.int32))
    lay.column_marker(1).unlink()
    res = precompute_table(g, out, progress=False)
    assert res.passes_run == 24 - 8
    assert tree_bytes(out) == ref
    # interrupted during consolidation: all columns, some row blocks
    out2 = tmp_path / "t2"
    lay = TableLayout.create(out2, g.offsets, g.reversed_csr(), g.fingerprint(), net.positions)
    for j in range(24):
        _column_task(str(out2.resolve()), g.fingerprint(), j)
    lay.consolidate(np.arange(4, 9))
    res = precompute_table(g, out2, progress=False)
    assert res.passes_run == 0 and res.blocks_written == 24 - 5
    assert tree_bytes(out2) == ref


_KILLED_RUN = textwrap.dedent(
    """
    import sys
    from vvn.network.synthetic import synthetic_network
    from vvn.network.precompute import precompute_table
    if __name__ == "__main__":
        net = synthetic_network(160, 40, k=8, seed=5)
        precompute_table(net.graph, sys.argv[1], workers=int(sys.argv[2]), positions=net.positions, progress=False)
    """
)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The 160-object network of the SIGKILL test and its table from one uninterrupted run."""
    net = synthetic_network(160, 40, k=8, seed=5)
    out = tmp_path_factory.mktemp("fresh") / "t"
    assert precompute_table(net.graph, out, positions=net.positions, progress=False).passes_run == 160
    return net, tree_bytes(out)


@pytest.mark.slow
@pytest.mark.parametrize("phase, workers", [("columns", 2), ("rows", 1)])
def test_resume_after_sigkill_is_byte_identical(tmp_path, uninterrupted, phase, workers):
    script = tmp_path / "run.py"
    script.write_text(_KILLED_RUN)
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, str(script), str(out), str(workers)], start_new_session=True, stderr=subprocess.PIPE
    )
    markers = out / "done" / phase
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if markers.is_dir() and len(os.listdir(markers)) >= (3 if phase == "columns" else 1):
                break
            time.sleep(0.002)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the run and its pool workers (its own session)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    lay, attrs = TableLayout.open(out)
    assert not attrs["complete"]
    n_cols = int(lay.finished_columns().sum())
    assert 0 < n_cols <= 160 if phase == "columns" else n_cols == 160
    net, fresh = uninterrupted
    res = precompute_table(net.graph, out, positions=net.positions, progress=False)
    assert res.passes_run == 160 - n_cols  # only the missing chunks
    assert tree_bytes(out) == fresh


def test_complete_table_is_reused_and_other_graphs_are_refused(net, reference, tmp_path):
    out, ref, _ = reference
    res = precompute_table(net.graph, out, progress=False)
    assert res.passes_run == 0 and res.blocks_written == 0
    assert tree_bytes(out) == ref
    other = synthetic_network(24, 10, k=5, seed=12).graph
    copy = tmp_path / "copy"
    precompute_table(net.graph, copy, progress=False)
    with pytest.raises(VvnError, match="another graph"):
        precompute_table(other, copy, progress=False)
    res = precompute_table(other, copy, progress=False, overwrite=True)
    assert res.passes_run == 24 and res.table.graph_sha256 == other.fingerprint()
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    with pytest.raises(VvnError, match="not a geodesic table"):
        precompute_table(net.graph, tmp_path / "foreign", progress=False, overwrite=True)
    assert (tmp_path / "foreign" / "notes.txt").exists()


def test_concurrent_runs_are_refused(net, tmp_path):
    out = tmp_path / "t"
    out.mkdir()
    with _Lock(out):
        with pytest.raises(VvnError, match="another precompute"):
            precompute_table(net.graph, out, progress=False)
    with pytest.raises(VvnError, match="workers"):
        precompute_table(net.graph, out, workers=0)
    with pytest.raises(VvnError, match="PointGraph"):
        precompute_table("graph", out)
    with pytest.raises(VvnError, match="positions"):
        precompute_table(net.graph, tmp_path / "p", positions=np.zeros((3, 2)))
