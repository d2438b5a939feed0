"""Which way the reconstructions tilt (docs/fidelity.md section 2e): per test object, its true azimuth
and elevation and the signed tilt of the default reconstruction (pitch tilt_x_deg, yaw tilt_y_deg),
and per viewpoint bin the median signed error (dx, dy; px) of the network's matches and of the 2D
keypoint warp against the truth match of ``vvn eval dense`` (visible points).

DIAGNOSTIC: truth only scores and bins. The network is prepared as ``vvn eval recon`` does.

Usage::

    .venv/bin/python benchmarks/diag_tilt.py DIR --out OUT [--max-instances N]
"""

from __future__ import annotations

import json

import numpy as np

import _diag


def main() -> None:
    import vvn.evaluate.correspondence as ec
    from vvn.evaluate.reconstruction import evaluate_reconstruction
    from vvn.geometry.rotations import rotation_to_viewpoint

    a = _diag.parser(__doc__).parse_args()
    prep, al = _diag.prepared(a)
    rep = evaluate_reconstruction(prep.collection, al, split=prep.split, methods=("full",),
                                  settings=_diag.settings(a), max_instances=a.max_instances, progress=False)
    by = {i.id: i for i in prep.collection.instances}
    rows = []
    for iid, r in rep["per_instance"].items():
        az, el, _ = rotation_to_viewpoint(by[iid].truth.camera.R)
        f = r["full"]
        rows.append({"id": iid, "azimuth": az, "elevation": el, "pitch": f["tilt_x_deg"], "yaw": f["tilt_y_deg"],
                     "depth_scale": f["depth_scale"]})
    pitch = np.array([r["pitch"] for r in rows])
    el = np.array([r["elevation"] for r in rows])
    side = np.abs(np.sin(np.radians([r["azimuth"] for r in rows])))
    pairs = []
    summarise = ec.summarise_pairs
    ec.summarise_pairs = lambda ps: (pairs.extend(ps), summarise(ps))[1]
    try:
        ec.evaluate_correspondence(prep.collection, al, prep.split, max_instances=a.max_instances, progress=False)
    finally:
        ec.summarise_pairs = summarise
    signed = {}
    for b in range(6):
        ps = [p for p in pairs if p.bin == b]
        if ps:
            m = np.concatenate([p.match_error[~p.hidden] for p in ps])
            w = np.concatenate([p.warp_error[~p.hidden] for p in ps])
            signed[f"{30 * b}-{30 * b + 30}"] = {"match_dx": float(np.median(m[:, 0])), "match_dy": float(np.median(m[:, 1])),
                                                 "warp_dx": float(np.median(w[:, 0])), "warp_dy": float(np.median(w[:, 1]))}
    print(json.dumps({"collection": a.collection, "mean_pitch": float(pitch.mean()),
                      "corr_pitch_elevation": float(np.corrcoef(el, pitch)[0, 1]),
                      "corr_pitch_side_view": float(np.corrcoef(side, pitch)[0, 1]),
                      "per_instance": sorted(rows, key=lambda r: r["azimuth"]), "signed_errors": signed}, indent=1))


if __name__ == "__main__":
    main()
