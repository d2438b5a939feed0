"""A small pipeline run (and killed) by tests/test_fault_pipeline.py: collection -> cameras -> network
(features, graph, precompute) -> alignment. Every step resumes or redoes its work when run again.

Usage: python fault_pipeline.py ROOT WORKERS
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(root: Path, workers: int) -> None:
    from vvn.cameras import run_cameras
    from vvn.collection import load_collection, save_collection
    from vvn.network.align import Aligner, align_instance, save_alignment
    from vvn.network.build import BuildSettings, build_network
    from vvn.sources.procedural import make_procedural_collection

    C, N, A = root / "C", root / "N", root / "a.npz"
    if not C.exists():
        save_collection(make_procedural_collection("car", 6, seed=0, progress=False), C)
    run_cameras(C, seed=0)  # deterministic: the same manifest bytes every time
    build_network(C, N, BuildSettings(k=3), workers=workers, progress=False)  # resumes features and precompute
    if not A.exists():
        col = load_collection(C)
        save_alignment(A, align_instance(Aligner(N), col, col.instances[0].id))


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]))
