"""Diagnostic (session 16): the docking lift through the test object's own keypoints and camera.

Docking lifts the test grid to 3D before projecting it into the docking objects
(:func:`vvn.network.depth_prior.lift_test_view`): the test image is taken to have no keypoints, the
class's mean proportions, and a scale and translation that put the vote hull's silhouette onto its
mask box (or, on the keypoint surface, the nearest docking object's lifted grid onto its grid's
box); its "visible keypoints" are those the nearest docking object sees, at the mean shape's
projection. Where the test object's keypoints are known (they gave its camera), the lift can use
them as a network image's lift does: its keypoint camera's scale and translation, its proportions
fitted to its keypoints (:func:`vvn.network.depth_prior.fit_aspect`), and the thin-plate spline of
its own visible keypoints' depths (:func:`vvn.network.depth_prior.lift_points`). This swaps that lift
into docking (the image and, mirrored, its mirror) for every test object of a prepared network and
scores the reconstructions with and without it (truth only scores)::

    .venv/bin/python benchmarks/diag_test_lift.py out/s16/tune-chair --net out/s16/tune-chair.sift/net [--max-instances N] [--refit]

Prints one JSON object: the means per variant and the per-object Chamfer.
"""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import contextmanager
from dataclasses import replace

import numpy as np


@contextmanager
def own_keypoint_lift(cases):
    """Docking lifts through the given views' own keypoints: ``cases`` is a list of (R (3, 3), s, t (2,),
    keypoints (Z, 2)) in the features' resized frame; a docking rotation equal to one of them uses it."""
    import vvn.network.depth_prior as dp

    orig = dp.lift_test_view

    def lift(prior, rotation, positions, nearest, box=None):
        R = np.asarray(rotation, np.float64)
        for Rc, s, t, kp in cases:
            if np.allclose(R, Rc, atol=1e-9):
                a = dp.fit_aspect(R, s, t, kp, prior.shape, prior.settings)
                P = dp.lift_points(R, s, t, kp, prior.shape * a, positions, where="test object",
                                   hull=prior.hull, aspect=a, behind=prior.settings.surface == "hull_keypoints")
                return P / a  # the mean shape's proportions, as DepthPrior.project expects
        return orig(prior, rotation, positions, nearest, box=box)

    dp.lift_test_view = lift
    try:
        yield
    finally:
        dp.lift_test_view = orig


def main() -> None:
    from vvn.collection import load_collection
    from vvn.evaluate.reconstruction import network_test_ids
    from vvn.evaluate.reconstruction import score_reconstruction
    from vvn.network.align import Aligner
    from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
    from vvn.reconstruct.target_camera import refine_target_camera

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--net", required=True)
    ap.add_argument("--max-instances", type=int, default=None)
    ap.add_argument("--refit", action="store_true",
                    help="dock both variants with the camera refitted with the learned depth (the default of "
                         "ReconstructionSettings.depth_camera where the learned depth is on)")
    a = ap.parse_args()
    col = load_collection(a.collection)
    aligner = Aligner(a.net)
    net = aligner.network
    insts = [col[i] for i in network_test_ids(col, net) if col[i].camera is not None][: a.max_instances]
    st = ReconstructionSettings()
    rows = {"default": [], "own keypoints": []}
    per = {}
    for inst in insts:
        refit = None
        if a.refit:
            refit = refine_target_camera(net, inst.image, inst.mask, inst.keypoints, inst.camera, class_name=col.class_name,
                                         depth_prior=lambda: aligner.depth_prior)
            inst = replace(inst, camera=refit.camera)
        mir = col.mirrored(inst)
        cases = []
        for v in (inst, mir):
            f = aligner.features(v.image, v.mask)
            kp = f.to_resized(np.asarray(v.keypoints, np.float64))
            cases.append((np.asarray(v.camera.R, np.float64), float(v.camera.s) * f.scale,
                          (np.asarray(v.camera.t, np.float64) - f.offset) * f.scale, kp))
        line = {}
        for name in rows:
            if name == "default":
                al, descs = aligner.align_views(inst.image, inst.mask, inst.camera.R, test_id=inst.id)
            else:
                with own_keypoint_lift(cases):
                    al, descs = aligner.align_views(inst.image, inst.mask, inst.camera.R, test_id=inst.id)
            rec = reconstruct_from_alignment(net, al, inst.image, st, descriptors=descs, class_name=col.class_name,
                                             mask=inst.mask, camera_refit=refit)
            sc = score_reconstruction(rec, inst.truth)
            rows[name].append((sc.chamfer, sc.depth_scale, sc.rotation_deg))
            line[name] = round(sc.chamfer, 4)
        per[inst.id] = line
        print(inst.id, line, file=sys.stderr, flush=True)
    out = {"collection": a.collection, "objects": len(insts), "per_object": per,
           "variants": {k: dict(zip(("chamfer", "depth_scale", "rotation_deg"), np.mean(v, 0).tolist()))
                        for k, v in rows.items()}}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
