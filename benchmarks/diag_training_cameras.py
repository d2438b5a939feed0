"""Diagnostic (session 18): how much do the network images' keypoint cameras cost? An ORACLE.

The CAD acceptance sets' keypoint cameras are good on the whole (median 3-6 degrees) but poor on a
few training models (CAD car08: median 12.6 degrees, its rear views pulled 20-35 degrees in
azimuth towards the diagonals; sofa05 14.1). This writes a copy of a collection in which every
instance of the TRAINING models (all models but the ``--test`` ones) has its true rotation, expressed in the
estimated class frame (the best global rotation of :func:`vvn.cameras.camera_errors`; scale and
translation as estimated), while the test model's views keep their keypoint cameras. Building a
network on the copy (``bench_levers.py``) says what better network cameras, e.g. a rigid fit per
CAD model, could give at most. Truth enters the method's input here: a diagnostic, never a setting.

Usage::

    .venv/bin/python benchmarks/diag_training_cameras.py out/s17/acc-car out/s18/orc-car --test car04
    .venv/bin/python benchmarks/bench_levers.py out/s18/orc-car --out out/s18/orc-car.tps --prior tps --variants dock_depth

Prints one JSON object: the camera errors (median, per model) before and after.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np


def _per_model(col, errors: dict) -> dict:
    out = {}
    for m in col.source_ids:
        v = [errors[i.id] for i in col.instances if i.source_id == m and i.id in errors]
        out[m] = round(float(np.median(v)), 2) if v else None
    return out


def main() -> None:
    from vvn.cameras import camera_errors
    from vvn.collection import Camera, load_collection, save_collection
    from vvn.network.prior_choice import _link_features

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection", help="a collection with truth and keypoint cameras (vvn cameras)")
    ap.add_argument("out", help="the copy to write")
    ap.add_argument("--test", required=True, help="the test models (comma-separated), whose views keep their keypoint "
                    "cameras")
    a = ap.parse_args()
    col = load_collection(a.collection, with_truth=True)
    test = set(a.test.split(","))
    if not test <= set(col.source_ids):
        raise SystemExit(f"{a.collection}: no model {sorted(test - set(col.source_ids))} (models: "
                         f"{', '.join(col.source_ids)})")
    before = camera_errors(col, {i.id: i.camera for i in col.instances})
    G = np.asarray(before["global_rotation"])
    insts = [replace(i, camera=Camera(i.truth.camera.R @ G, i.camera.s, i.camera.t))
             if i.source_id not in test and i.camera is not None else i for i in col.instances]
    save_collection(replace(col, instances=insts), a.out)
    _link_features(Path(a.collection), Path(a.out), {i.id for i in col.instances})
    new = load_collection(a.out, with_truth=True)
    after = camera_errors(new, {i.id: i.camera for i in new.instances})
    print(json.dumps({"collection": a.collection, "out": a.out, "test": sorted(test),
                      "median_deg_per_model": {"before": _per_model(col, before["errors_deg"]),
                                               "after": _per_model(new, after["errors_deg"])}}, indent=1))


if __name__ == "__main__":
    main()
