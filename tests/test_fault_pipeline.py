"""Fault test: a small pipeline killed by SIGKILL at random moments (several seeds), restarted, ends
with artifacts byte-equal to an uninterrupted run (no partial or stale file either)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from faults import tree

from vvn.io import is_temp_name

SCRIPT = Path(__file__).with_name("fault_pipeline.py")


def _env() -> dict:
    paths = [str(Path(__file__).parents[1] / "src"), os.environ.get("PYTHONPATH", "")]
    return dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in paths if p))


def _run(root: Path, workers: int, kill_after: float | None = None) -> float:
    """Run the pipeline; SIGKILL it after ``kill_after`` seconds (its pool workers are not told).
    Returns the seconds it ran; asserts a completed run succeeded."""
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, str(SCRIPT), str(root), str(workers)], env=_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        out, _ = p.communicate(timeout=kill_after)
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGKILL)
        p.communicate()
        return time.perf_counter() - t0
    assert p.returncode == 0, out.decode()
    return time.perf_counter() - t0


def test_killed_pipeline_resumes_to_the_same_bytes(tmp_path):
    root = tmp_path / "run"  # the same path for every run: the network records its collection's path
    full = _run(root, 1)
    want = tree(root)
    assert {"C/manifest.json", "N/settings.json", "a.npz"} <= set(want)
    rng = np.random.default_rng(12)
    for seed, workers in enumerate((1, 2, 1)):
        shutil.rmtree(root)
        kills = 0
        for _ in range(2):  # killed twice at random moments, then run to the end
            t = float(rng.uniform(1.0, full))
            if _run(root, workers, kill_after=t) >= t:
                kills += 1
        _run(root, workers)
        got = tree(root)
        assert sorted(got) == sorted(want), (seed, set(got) ^ set(want))
        assert [k for k in got if got[k] != want[k]] == [], seed
        assert not [p for p in tmp_path.rglob("*") if is_temp_name(p.name)]
