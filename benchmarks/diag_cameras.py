"""The test camera and the keypoint cameras' proportion prior: how much they matter to the shapes (issue 13).

DIAGNOSTIC, for TUNING collections (docs/fidelity.md section 2i); truth only scores, except where a
row says ORACLE. ``vvn cameras`` fits every instance's camera to the class's mean keypoint shape
with per-instance proportions (three axis scales, a Gaussian prior of standard deviation
``CameraSettings.aspect_sd`` on their logarithms). Four commands:

* ``scan DIR [DIR ...] [--aspect-sds 0,0.05,0.1,0.2,0.3,0.5]``: the cameras' rotation errors against
  the truth (median / mean / p90 degrees, front/back flips) for each prior, and the
  leave-one-keypoint-out error of the fit (each visible keypoint predicted from the frame's other
  keypoints with the fitted mean shape; median, in thousandths of the box diagonal): the one
  truth-free score a prior could be chosen by.
* ``keypoints DIR [DIR ...] [--variants "hidden_keypoints=off;;min_aspect=5,hidden_keypoints=off"]``
  (session 15): the rotation errors by the frames' number of visible keypoints (3-4, 5, 6 and
  more) for each variant of ``CameraSettings`` (``;``-separated, each ``KEY=VALUE,...``, empty =
  the defaults): by default the keypoint fit alone, today's (hidden keypoints held inside the mask),
  and rigid fits (``min_aspect`` 5) of the frames with fewer than 5 keypoints.
* ``copy DIR DEST --aspect-sd S``: DIR copied to DEST with every camera re-estimated with that prior
  (then ``bench_levers.py DEST --out RUN --variants default`` builds and scores a network on them).
* ``test DIR --out RUN --aspect-sd S``: the network prepared as ``vvn eval recon`` does (DIR's
  stored cameras; RUN reused), and every test object reconstructed (today's defaults) three times:
  docked and anchored with its stored camera, with the camera the prior S gives it (the whole
  collection re-estimated in memory; only the test objects' cameras are swapped), and with its TRUE
  camera (ORACLE).
* ``silhouette DIR --out RUN [--gains 0.5,1]``: the test camera turned about the object's up axis
  (azimuth) by ``g`` times the turn, within +-20 degrees (2-degree steps), at which the network's vote hull,
  seen with that rotation and put on the test mask's box as docking puts it, best overlaps the test
  mask (intersection over union, the hull's voxel centres closed by 2 pixels); each gain's camera
  error and reconstruction (today's defaults), beside the keypoint camera and the TRUE one (ORACLE).

Usage::

    .venv/bin/python benchmarks/diag_cameras.py scan out/fid/tune-car40 out/fid/tune-chair40 out/fid/cad-aero
    .venv/bin/python benchmarks/diag_cameras.py copy out/fid/tune-car40 out/cam/car-0.05 --aspect-sd 0.05
    .venv/bin/python benchmarks/diag_cameras.py test out/cam/car-0.3 --out out/cam/car-0.3.run --aspect-sd 0.05
    .venv/bin/python benchmarks/diag_cameras.py silhouette out/fid/tune-car40 --out out/s5/or-car

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

SDS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)


def loo_keypoint_error(col, settings, seed: int = 0) -> float:
    """Median error (box diagonals) of each visible keypoint predicted from the frame's others.

    The collection is fitted once (the mean shape, the cameras and proportions); then, for every
    keypoint z, every frame that sees it and at least 4 others is refitted to the mean shape
    without it (the same prior) and z is projected.
    """
    from vvn.cameras import _aspect, _fit_frames, _frames, _refine, _start

    fr = _frames(col, settings)
    X0, R0 = _start(fr, settings, settings.starts[0], seed)
    X, R, _, _, d, res, _ = _refine(fr, settings, X0, R0)
    ou = np.flatnonzero(fr.usable)
    x, obs = fr.x[ou], fr.obs[ou]
    Xk = np.where(fr.known[:, None], X, 0.0)
    med = float(np.median(res[fr.core])) + 1e-12
    errs = []
    for z in np.flatnonzero(fr.known):
        f = np.flatnonzero(obs[:, z] & (obs.sum(1) >= max(settings.min_visible + 1, 5)))
        if f.size == 0:
            continue
        o = obs[f].copy()
        o[:, z] = False
        if settings.aspect_sd > 0:
            prior = np.where(o.sum(1) >= settings.min_aspect, (med / settings.aspect_sd) ** 2, np.inf)
        else:
            prior = np.full(f.size, np.inf)
        Rf, sf, tf, df, _ = _fit_frames(x[f], o, Xk, R[ou][f], d[ou][f], prior)
        pred = sf[:, None] * ((Rf[:, :2] * _aspect(df)[:, None, :]) @ X[z]) + tf
        errs.append(np.linalg.norm(pred - x[f, z], axis=1))
    return float(np.median(np.concatenate(errs)))


def scan(dirs, sds) -> dict:
    from vvn.cameras import CameraSettings, camera_errors, fit_class_cameras
    from vvn.collection import load_collection

    out = {}
    for d in dirs:
        col = load_collection(d)
        rows = {}
        for sd in sds:
            st = CameraSettings(aspect_sd=sd)
            e = camera_errors(col, fit_class_cameras(col, st).cameras)
            rows[f"{sd:g}"] = {"median_deg": e["median_rotation_error_deg"], "mean_deg": e["mean_rotation_error_deg"],
                               "p90_deg": e["p90_rotation_error_deg"], "flips": e["flip_share"],
                               "loo_keypoint_error_milli_diag": 1000 * loo_keypoint_error(col, st)}
            r = rows[f"{sd:g}"]
            print(f"{d} aspect_sd {sd:g}: median {r['median_deg']:.2f} mean {r['mean_deg']:.2f} p90 {r['p90_deg']:.1f} "
                  f"flips {r['flips']:.3f} | held-out keypoint {r['loo_keypoint_error_milli_diag']:.1f}", file=sys.stderr,
                  flush=True)
        out[d] = rows
    return out


def _camera_settings(text: str) -> dict:
    """``KEY=VALUE,...`` CameraSettings fields (numbers, ``true``/``false``, other words as strings)."""
    out = {}
    for kv in filter(None, text.split(",")):
        k, v = (x.strip() for x in kv.split("=", 1))
        if v.lower() in ("true", "false"):
            out[k] = v.lower() == "true"
        else:
            try:
                out[k] = float(v) if "." in v else int(v)
            except ValueError:
                out[k] = v
    return out


def by_keypoints(dirs, variants, groups=((3, 4), (5, 5), (6, 99))) -> dict:
    """Rotation errors (median / mean degrees, objects over 15 degrees) by the frames' number of
    visible keypoints, for each variant of ``CameraSettings`` (``KEY=VALUE,...``; "" = the defaults)."""
    from vvn.cameras import CameraSettings, camera_errors, fit_class_cameras
    from vvn.collection import load_collection

    out = {}
    for d in dirs:
        col = load_collection(d)
        nkp = {i.id: int(np.isfinite(i.keypoints).all(1).sum()) for i in col.instances}
        rows = {}
        for var in variants:
            e = camera_errors(col, fit_class_cameras(col, CameraSettings(**_camera_settings(var))).cameras)["errors_deg"]
            row = {}
            for lo, hi in groups:
                v = [x for k, x in e.items() if lo <= nkp[k] <= hi]
                row[f"{lo}-{hi}"] = {"n": len(v), "median_deg": float(np.median(v)) if v else None,
                                     "mean_deg": float(np.mean(v)) if v else None, "over_15": int(sum(x > 15 for x in v))}
            rows[var or "default"] = row
            print(f"{d} {var or 'default'}: " + " | ".join(
                f"{g} kp: n {r['n']} median {r['median_deg'] or 0:.1f} mean {r['mean_deg'] or 0:.1f} >15 {r['over_15']}"
                for g, r in row.items()), file=sys.stderr, flush=True)
        out[d] = rows
    return out


def copy(src, dest, sd) -> dict:
    from vvn.cameras import CameraSettings, run_cameras

    if Path(dest).exists():
        raise SystemExit(f"{dest}: exists")
    shutil.copytree(src, dest)
    s = run_cameras(dest, CameraSettings(aspect_sd=sd))
    return {"collection": dest, "aspect_sd": sd, **{k: v for k, v in s.items() if k.endswith("_deg") or k == "flip_share"}}


def _prepared(collection, out):
    """(prepared network, aligner), the network as ``vvn eval recon`` builds it (SIFT; ``out`` reused)."""
    from vvn.evaluate.setup import prepare_network
    from vvn.features import make_config
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings

    prep = prepare_network(collection, out, BuildSettings(features=make_config("sift")), progress=False)
    return prep, Aligner(prep.net_dir)


def _scores(aligner, col, inst, R) -> list[float]:
    """``[chamfer, rotation_deg, depth_scale, camera error (deg)]`` of ``inst`` docked and anchored with
    rotation R and reconstructed with today's defaults."""
    from vvn.evaluate.reconstruction import score_reconstruction
    from vvn.geometry.rotations import rotation_angle_deg
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment

    al, descs = aligner.align_views(inst.image, inst.mask, R, test_id=inst.id)
    rec = reconstruct_from_alignment(aligner.network, al, inst.image, ReconstructionSettings(), descriptors=descs,
                                     class_name=col.class_name, mask=inst.mask)
    sc = score_reconstruction(rec, inst.truth)
    return [sc.chamfer, sc.rotation_deg, sc.depth_scale, rotation_angle_deg(R @ inst.truth.camera.R.T)]


def _summary(rows: dict) -> dict:
    """{name: mean scores and the median camera error} of {name: [scores per test object]}, printed."""
    res = {}
    for name, v in rows.items():
        m = np.mean(v, 0)
        res[name] = {"chamfer": m[0], "rotation_deg": m[1], "depth_scale": m[2], "camera_error_deg": m[3],
                     "camera_error_median_deg": float(np.median(np.asarray(v)[:, 3]))}
        print(f"{name:16s} chamfer {m[0]:.4f} rot {m[1]:.2f} depth_scale {m[2]:.2f} camera error {m[3]:.2f} deg "
              f"(median {res[name]['camera_error_median_deg']:.2f})", file=sys.stderr)
    return res


def test(collection, out, sd) -> dict:
    from vvn.cameras import CameraSettings, fit_class_cameras

    prep, aligner = _prepared(collection, out)
    col = prep.collection
    refit = fit_class_cameras(col, CameraSettings(aspect_sd=sd)).cameras
    rows = {"stored": [], f"aspect_sd_{sd:g}": [], "true (ORACLE)": []}
    for iid in prep.split.test:
        inst = col[iid]
        if inst.camera is None or refit.get(iid) is None:
            continue
        for name, R in zip(rows, (inst.camera.R, refit[iid].R, inst.truth.camera.R)):
            rows[name].append(_scores(aligner, col, inst, R))
    return {"collection": collection, "test_objects": len(rows["stored"]), "methods": _summary(rows)}


def silhouette_turn(aligner, inst, deltas) -> tuple[float, np.ndarray]:
    """``(best turn (degrees), IoU per turn)``: the azimuth turn of the test rotation at which the vote
    hull's silhouette best overlaps the test mask (resized frame; scale and translation as docking)."""
    from scipy import ndimage
    from scipy.spatial.transform import Rotation

    from vvn.geometry.rotations import pairwise_pose_distance
    from vvn.network.align import feature_box
    from vvn.network.depth_prior import docking_camera, resized_mask

    pr, net = aligner.depth_prior, aligner.network
    h = pr.hull
    V = h.origin + h.step * np.argwhere(h.votes >= h.threshold)  # (K, 3) inside voxel centres
    f = aligner.features(inst.image, inst.mask)
    box = feature_box(f, inst.mask)
    M = resized_mask(inst.mask, f.scale, f.offset, f.size)
    H, W = M.shape
    R0 = inst.camera.R
    nearest = int(np.argmin(pairwise_pose_distance(R0[None], np.asarray(net.rotations))[0]))
    iou = []
    for dl in deltas:
        R = R0 @ Rotation.from_rotvec([0.0, 0.0, np.radians(dl)]).as_matrix()  # the object turned about its up axis
        s, t = docking_camera(pr, R, nearest, box)
        x = s * V @ R[:2].T + t
        img = np.zeros_like(M)
        img[np.clip(np.rint(x[:, 1]).astype(int), 0, H - 1), np.clip(np.rint(x[:, 0]).astype(int), 0, W - 1)] = True
        img = ndimage.binary_closing(img, iterations=2)
        iou.append((img & M).sum() / max((img | M).sum(), 1))
    iou = np.asarray(iou)
    return float(deltas[int(np.argmax(iou))]), iou


def silhouette(collection, out, gains) -> dict:
    from scipy.spatial.transform import Rotation

    prep, aligner = _prepared(collection, out)
    col = prep.collection
    if aligner.depth_prior is None or aligner.depth_prior.hull is None:
        raise SystemExit(f"{prep.net_dir}: no vote hull (build the network with the hull depth prior)")
    deltas = np.arange(-20.0, 20.1, 2.0)
    names = ["keypoint camera", *[f"gain {g:g}" for g in gains], "true (ORACLE)"]
    rows = {n: [] for n in names}
    turns = []
    for iid in prep.split.test:
        inst = col[iid]
        if inst.camera is None:
            continue
        best, _ = silhouette_turn(aligner, inst, deltas)
        err = Rotation.from_matrix(inst.truth.camera.R.T @ inst.camera.R).as_rotvec()[2]  # about the up axis
        turns.append((np.degrees(err), best))
        Rs = [inst.camera.R, *[inst.camera.R @ Rotation.from_rotvec([0, 0, np.radians(g * best)]).as_matrix()
                               for g in gains], inst.truth.camera.R]
        for name, R in zip(names, Rs):
            rows[name].append(_scores(aligner, col, inst, R))
    t = np.asarray(turns)
    res = _summary(rows)
    corr = float(np.corrcoef(t[:, 0], t[:, 1])[0, 1])
    print(f"correlation of the turn with the azimuth error: {corr:.2f} ({len(t)} objects)", file=sys.stderr)
    return {"collection": collection, "test_objects": len(t), "turn_error_correlation": corr, "methods": res,
            "turns": {"azimuth_error_deg": t[:, 0].tolist(), "silhouette_turn_deg": t[:, 1].tolist()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("scan")
    p.add_argument("collections", nargs="+")
    p.add_argument("--aspect-sds", default=",".join(f"{s:g}" for s in SDS))
    p = sub.add_parser("keypoints")
    p.add_argument("collections", nargs="+")
    p.add_argument("--variants", default="hidden_keypoints=off;;min_aspect=5,hidden_keypoints=off",
                   help="';'-separated CameraSettings variants, each KEY=VALUE,... ('' = the defaults)")
    p = sub.add_parser("copy")
    p.add_argument("collection")
    p.add_argument("dest")
    p.add_argument("--aspect-sd", type=float, required=True)
    p = sub.add_parser("test")
    p.add_argument("collection")
    p.add_argument("--out", required=True)
    p.add_argument("--aspect-sd", type=float, required=True)
    p = sub.add_parser("silhouette")
    p.add_argument("collection")
    p.add_argument("--out", required=True)
    p.add_argument("--gains", default="0.5,1", help="shares of the silhouette's turn applied")
    a = ap.parse_args()
    if a.cmd == "scan":
        out = scan(a.collections, [float(s) for s in a.aspect_sds.split(",") if s])
    elif a.cmd == "keypoints":
        out = by_keypoints(a.collections, a.variants.split(";"))
    elif a.cmd == "copy":
        out = copy(a.collection, a.dest, a.aspect_sd)
    elif a.cmd == "test":
        out = test(a.collection, a.out, a.aspect_sd)
    else:
        out = silhouette(a.collection, a.out, [float(g) for g in a.gains.split(",") if g])
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
