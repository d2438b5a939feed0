"""Diagnostic (session 16): the test camera fitted to its keypoints AND the learned depth at them.

A scaled-orthographic camera fitted to 2D keypoints trades the object's proportions against its
rotation: near a side view a longer car seen more obliquely explains the keypoints as well
(docs/fidelity.md section 2i), so the keypoint camera errs mostly in azimuth. The depth differences
between keypoints break that trade: for two keypoints at image separation ``s L cos(az)`` the depth
difference is ``s L sin(az)``. The learned depth (:mod:`vvn.reconstruct.learned_depth`) gives them
from the image alone. For every test object of a prepared network this refits the estimated camera
(rotation, scale, translation, the axis scales ``a`` of the network's mean keypoint shape with the
cameras' prior ``aspect_sd``, and a depth offset) by least squares on

    sum_k ||s R[:2] diag(a) X_k + t - x_k||^2 / sigma^2 + w sum_k (s (R diag(a) X_k)_z + c - d_k)^2 / sigma_d^2
        + ||log a||^2 / aspect_sd^2

over its visible keypoints ``x_k`` (``sigma``: the estimated camera's own RMS residual, at least 0.5%
of the mask box diagonal; ``d_k``: the learned depth at the keypoint, the median of the nearest grid
points' predictions; ``sigma_d``: the net's RMS error on the network's own images), and prints the
rotation and yaw errors against the TRUE camera before and after (truth only scores); with
``--reconstruct`` also the reconstructions docked with each camera (the package's
:func:`vvn.reconstruct.target_camera.refit_camera`)::

    .venv/bin/python benchmarks/diag_depth_camera.py out/s16/tune-car40 --net out/s16/tune-car40.run/net [--weights 0.25,1,4] \\
        [--reconstruct 0.25]

Prints one JSON object: per weight the mean rotation and yaw errors, and per object the yaws.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main() -> None:
    from vvn.collection import load_collection
    from vvn.evaluate.reconstruction import network_test_ids
    from vvn.geometry.rotations import rotation_angle_deg
    from vvn.network.align import Aligner
    from vvn.evaluate.reconstruction import score_reconstruction
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
    from vvn.reconstruct.learned_depth import auto_depth_net, predict_depth
    from vvn.collection import Camera
    from vvn.reconstruct.target_camera import CameraRefit, keypoint_depths, refit_camera

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from diag_target_yaw import object_yaw

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--net", required=True)
    ap.add_argument("--weights", default="0.25,1,4", help="comma-separated depth-term weights w to try")
    ap.add_argument("--aspect-sd", type=float, default=0.3)
    ap.add_argument("--max-instances", type=int, default=None)
    ap.add_argument("--depth-net", default=None, metavar="FILE",
                    help="a DepthNet file to use instead of the automatic learned depth, past its gate (e.g. the "
                         "packaged car prior on a CAD network: src/vvn/data/depth_prior_car.npz)")
    ap.add_argument("--reconstruct", default="", metavar="W,...",
                    help="also dock and reconstruct with the camera of these weights (and the keypoint camera, "
                         "the TRUE camera: ORACLE), each with the mirror points as solved and reflected")
    a = ap.parse_args()
    col = load_collection(a.collection)
    aligner = Aligner(a.net)
    net, prior = aligner.network, aligner.depth_prior
    insts = [col[i] for i in network_test_ids(col, net) if col[i].camera is not None][: a.max_instances]
    if a.depth_net:  # a given net, past the automatic learned depth's gate: its error on the network's images
        from vvn.reconstruct.learned_depth import AutoDepth, DepthNet, network_depth_error

        err = network_depth_error(a.depth_net, a.net)
        auto = AutoDepth(DepthNet.load(a.depth_net), float(err["mse"]), "given", "", err)
        print(f"{a.depth_net}: correlation {err['correlation']:.2f} with the network images' true depth, "
              f"rms {err['rms']:.3f} box heights", file=sys.stderr, flush=True)
    else:
        auto = auto_depth_net(net, col.class_name)
    if auto.net is None:
        raise SystemExit(f"no learned depth on this network: {auto.why_off}")
    weights = [float(w) for w in a.weights.split(",")]
    shape = prior.shape  # (Z, 3) the network's mean keypoint shape (class frame of the cameras)
    rows = {w: [] for w in [0.0] + weights}
    per, recon = {}, {}
    recon_cams = (["keypoints"] + [f"w{float(w):g}" for w in a.reconstruct.split(",")] + ["truth"]) if a.reconstruct else []
    weights += [float(w) for w in a.reconstruct.split(",") if a.reconstruct and float(w) not in weights]
    for inst in insts:
        cam = inst.camera
        kp_all = np.asarray(inst.keypoints, np.float64)
        vis = np.isfinite(kp_all).all(1) & np.isfinite(shape).all(1)
        kp, X = kp_all[vis], shape[vis]
        m = np.asarray(inst.mask, bool)
        d = keypoint_depths(lambda p: predict_depth(auto.net, inst.image, m, p), m, kp)
        ys, xs = np.nonzero(m)
        diag = float(np.hypot(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1))
        bh = float(ys.max() - ys.min() + 1)
        R0 = np.asarray(cam.R, np.float64)
        sigma_d = float(np.sqrt(auto.mse)) * bh
        Rt = np.asarray(inst.truth.camera.R, np.float64)
        line = {"visible": int(vis.sum()), "yaw_error": round(object_yaw(R0, Rt), 1),
                "rotation_error": round(rotation_angle_deg(R0.T @ Rt), 1)}
        rows[0.0].append((rotation_angle_deg(R0.T @ Rt), object_yaw(R0, Rt)))
        cams = {"keypoints": R0, "truth": Rt}
        for w in weights:
            R = refit_camera(cam, X, kp, d, sigma_d, weight=w, aspect_sd=a.aspect_sd, diagonal=diag).R
            rows[w].append((rotation_angle_deg(R.T @ Rt), object_yaw(R, Rt)))
            line[f"w{w:g}"] = (round(rows[w][-1][0], 1), round(rows[w][-1][1], 1))
            cams[f"w{w:g}"] = R
        aligned = {}
        for name in recon_cams:
            al, descs = aligned[name] = aligner.align_views(inst.image, inst.mask, cams[name], test_id=inst.id)
            for mir in ("solved", "reflect"):
                st = ReconstructionSettings(learned_depth_mirror=mir)
                rec = reconstruct_from_alignment(net, al, inst.image, st, descriptors=descs,
                                                 class_name=col.class_name, mask=inst.mask)
                sc = score_reconstruction(rec, inst.truth)
                recon.setdefault(f"{name}/{mir}", []).append((sc.chamfer, sc.depth_scale, sc.rotation_deg))
                line[f"{name}/{mir}"] = round(sc.chamfer, 4)
        for name in recon_cams:  # docked with the keypoint camera, reflected about this camera's plane
            if name == "keypoints":
                continue
            al, descs = aligned["keypoints"]
            refit = CameraRefit(Camera(R=cams[name], s=cam.s, t=cam.t), 1.0, len(kp))
            rec = reconstruct_from_alignment(net, al, inst.image, ReconstructionSettings(), descriptors=descs,
                                             class_name=col.class_name, mask=inst.mask, camera_refit=refit)
            sc = score_reconstruction(rec, inst.truth)
            recon.setdefault(f"keypoints/reflect about {name}", []).append((sc.chamfer, sc.depth_scale, sc.rotation_deg))
            line[f"keypoints/reflect about {name}"] = round(sc.chamfer, 4)
        per[inst.id] = line
        print(inst.id, line, file=sys.stderr, flush=True)
    out = {"collection": a.collection, "objects": len(insts), "per_object": per, "weights": {}}
    for w, r in rows.items():
        A = np.array(r)
        out["weights"][f"{w:g}"] = {"rotation_error_mean": float(A[:, 0].mean()),
                                    "rotation_error_median": float(np.median(A[:, 0])),
                                    "yaw_error_mean_abs": float(np.abs(A[:, 1]).mean())}
    out["reconstruction"] = {k: dict(zip(("chamfer", "depth_scale", "rotation_deg"), np.mean(v, 0).tolist()))
                             for k, v in recon.items()}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
