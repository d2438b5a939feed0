"""Pool workers die with their parent; a bad scheduler address is reported at once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vvn.errors import VvnError
from vvn.parallel import check_scheduler

_PARENT = """
import sys, time
from vvn.parallel import process_pool
ex = process_pool(2)
futs = [ex.submit(time.sleep, 120) for _ in range(2)]
time.sleep(1.0)
print(" ".join(str(p) for p in ex._processes), flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_workers_exit_when_the_parent_is_killed():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1] / "src"),
                                                        os.environ.get("PYTHONPATH", "")]))
    p = subprocess.Popen([sys.executable, "-c", _PARENT], env=env, stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(x) for x in p.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(x) for x in pids)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        t0 = time.monotonic()
        while any(_alive(x) for x in pids) and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        assert not any(_alive(x) for x in pids), "pool workers outlived their killed parent"
    finally:
        p.kill()


def test_every_pool_is_a_vvn_pool():
    """Local worker processes are started only through vvn.parallel.process_pool."""
    src = Path(__file__).parents[1] / "src" / "vvn"
    users = [p.relative_to(src).as_posix() for p in src.rglob("*.py") if "ProcessPoolExecutor(" in p.read_text()]
    assert users == ["parallel.py"]


def test_check_scheduler():
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    check_scheduler(f"tcp://127.0.0.1:{port}")  # something listens: fine
    check_scheduler(f"127.0.0.1:{port}")
    srv.close()
    t0 = time.perf_counter()
    with pytest.raises(VvnError, match=rf"--scheduler 'tcp://127.0.0.1:{port}': no Dask scheduler answers there"):
        check_scheduler(f"tcp://127.0.0.1:{port}", timeout_s=2)
    assert time.perf_counter() - t0 < 5
    with pytest.raises(VvnError, match="HOST:PORT"):
        check_scheduler("tcp://:")
