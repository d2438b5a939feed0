"""Diagnostic (session 13): the learned depth's weight from its own error on the network's images.

The learned depth and the reconstruction are two estimates of the target's visible depth. With
independent errors of variance ``n`` (the net) and ``r`` (the reconstruction) the best share of the
way to the net is ``r / (r + n)``. Neither is known at test time, but both can be had without the
test's truth: ``n`` is the net's error on the NETWORK's images (renders of the training models,
whose truth the method may use), and ``r + n`` is the variance of the gap between the two
estimates on the target itself, so ``W = 1 - n / var(gap)``, clipped to [0, 1], per target.

This patches :func:`vvn.reconstruct.pipeline._learned_depth` to use a weight rule and runs ``vvn eval
recon`` (``--learned-depth 1``, in-process, one worker) on an existing evaluation directory whose
network holds a net (``NET/depth_net.npz``) trained on none of its models; the packaged car prior
is installed when it holds none. Rules (``--rule``): ``ivar`` the formula above with one n (the
package's ``learned_depth="auto"`` before its correlation gate), ``better`` all or nothing (W = 1
when var(gap) > 2 n), ``local`` the formula with n over the ``--local`` network images nearest the
target's camera in rotation. Session 13 compared them on the tuning sets only (docs/fidelity.md
section 2m).

Usage::

    .venv/bin/python benchmarks/diag_depth_weight.py out/fid/tune-car40 --out out/s5/or-car [--rule ivar|better|local]
    .venv/bin/python benchmarks/diag_depth_weight.py out/s13/cadtune/train --test out/s13/cadtune/test --out out/s13/cadtune/sift

Prints one JSON object: the rule, the net's rms error on the network images, each target's weight,
and the mean scores.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import numpy as np


def main() -> None:
    from vvn.cli import main as cli_main
    from vvn.collection import load_collection
    from vvn.network.model import read_network_settings
    from vvn.reconstruct import learned_depth as ld
    from vvn.reconstruct import pipeline
    from vvn.reconstruct.depth_transfer import box_grid

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection")
    ap.add_argument("--out", required=True)
    ap.add_argument("--sample", type=int, default=64)
    ap.add_argument("--json", default=None)
    ap.add_argument("--rule", choices=("ivar", "better", "local"), default="ivar",
                    help="ivar: W = 1 - n / var(gap); better: W = 1 when the net's error is the smaller (var(gap) > 2 n), "
                         "else 0; local: ivar with n over the --local network images nearest the target in rotation")
    ap.add_argument("--local", type=int, default=16)
    ap.add_argument("--test", default=None, help="a separate test collection (vvn eval recon --test)")
    a = ap.parse_args()
    net_dir = f"{a.out}/net"
    from pathlib import Path

    f = Path(net_dir) / ld.NET_FILE
    if not f.exists():
        ld.install_depth_net(net_dir, ld.packaged_prior("car"))
    dn = ld.DepthNet.load(f)
    col = load_collection(read_network_settings(net_dir)["collection"], with_truth=True)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(col.instances), min(a.sample, len(col.instances)), replace=False)
    if a.rule == "local":
        pick = np.arange(len(col.instances))
    insts = [col.instances[i] for i in sorted(pick)]
    rots = np.stack([i.camera.R for i in insts])
    errs = []
    for inst in insts:
        maps = ld.depth_maps([inst], dn.size)
        x, d, v = maps.x[0], maps.depth[0], maps.valid[0]
        e = (ld.forward(dn, x) - d)[v]
        errs.append(np.mean((e - np.median(e)) ** 2))
    noise = float(np.mean(errs))
    print(f"net error on {len(errs)} network images: rms {np.sqrt(noise):.4f} box heights", file=sys.stderr)
    weights = []
    orig = pipeline._learned_depth

    def patched(net, cls, vr, views, pos, pts, object_points, cam, image, mask, settings, depth_net):
        target = vr.view == 0
        z = ld.predict_depth(ld.load_depth_net(net) if depth_net is None else depth_net, image, mask, pos[target])
        _, _, (x0, y0, x1, y1) = box_grid(mask, dn.size)
        gap = (z - pts[target, 2]) / (y1 - y0)
        gap = gap[np.isfinite(gap)]
        var = float(np.mean((gap - np.median(gap)) ** 2))
        n_t = noise
        if a.rule == "local":
            from vvn.geometry.rotations import rotation_angle_deg

            ang = rotation_angle_deg(rots @ cam.R.T)
            n_t = float(np.mean(np.asarray(errs)[np.argsort(ang)[:a.local]]))
        w = float(np.clip(1 - n_t / var, 0, 1)) if var > 0 else 0.0
        if a.rule == "better":
            w = float(var > 2 * noise)
        weights.append(w)
        return orig(net, cls, vr, views, pos, pts, object_points, cam, image, mask, replace(settings, learned_depth=w),
                    depth_net)

    pipeline._learned_depth = patched
    sys.argv = ["vvn", "eval", "recon", a.collection, "--out", a.out, "--methods", "full", "--learned-depth", "1",
                "--overwrite", "--json", "-q", "--workers", "1"] + (["--test", a.test] if a.test else [])
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            cli_main()
        except SystemExit:
            pass
    rep = json.loads(buf.getvalue())
    m = rep["methods"]["full"] if "methods" in rep else rep
    out = {"rule": a.rule, "noise_rms": np.sqrt(noise), "weights": weights, "mean_weight": float(np.mean(weights)),
           "chamfer": m.get("chamfer"), "depth_scale": m.get("depth_scale"), "rotation_deg": m.get("rotation_deg")}
    print(json.dumps(out, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"summary": out, "report": rep}, f, indent=1)


if __name__ == "__main__":
    main()
