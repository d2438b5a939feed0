"""The learned monocular depth (vvn.reconstruct.learned_depth).

The NumPy inference is checked against an independent reference (SciPy correlations, explicit
transposed convolutions) and, with PyTorch, against the trained torch module itself. Training needs
PyTorch (the ``learned-depth`` extra): those tests are skipped without it outside CI, and fail in CI
(``CI=true``; .ci/run installs it).
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.reconstruct import ReconstructionSettings, reconstruct_from_alignment
from vvn.reconstruct import learned_depth as ld

from recon_scene import exact_alignment, make_network


def _torch():
    try:
        import torch
    except ImportError:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("PyTorch is not installed (CI installs it, see .ci/run)")
        pytest.skip("PyTorch is not installed (pip install 'vvn[learned-depth]')")
    return torch


def _zero_params(c: int = 2) -> dict:
    """Every array of a width-c net, zero."""
    shapes = {}
    ins = {"e1": 4, "e2": c, "e3": 2 * c, "e4": 4 * c, "d3": 8 * c, "d2": 4 * c, "d1": 2 * c}
    outs = {"e1": c, "e2": 2 * c, "e3": 4 * c, "e4": 8 * c, "d3": 4 * c, "d2": 2 * c, "d1": c}
    for b in ins:
        shapes[f"{b}.0.w"], shapes[f"{b}.0.b"] = (outs[b], ins[b], 3, 3), (outs[b],)
        shapes[f"{b}.1.w"], shapes[f"{b}.1.b"] = (outs[b], outs[b], 3, 3), (outs[b],)
    for u, (i, o) in {"u3": (8 * c, 4 * c), "u2": (4 * c, 2 * c), "u1": (2 * c, c)}.items():
        shapes[f"{u}.w"], shapes[f"{u}.b"] = (i, o, 2, 2), (o,)
    shapes["out.w"], shapes["out.b"] = (1, c, 1, 1), (1,)
    return {k: np.zeros(s, np.float32) for k, s in shapes.items()}


def _reference_forward(p: dict, x: np.ndarray) -> np.ndarray:
    """The U-Net written out with SciPy's correlate and loops (the reference for :func:`ld.forward`)."""
    from scipy import ndimage

    def conv(h, w, b):
        out = np.zeros((len(w),) + h.shape[1:])
        for o in range(len(w)):
            for c in range(h.shape[0]):
                out[o] += ndimage.correlate(h[c].astype(np.float64), w[o, c].astype(np.float64), mode="constant")
            out[o] += b[o]
        return out

    def block(name, h):
        for k in (0, 1):
            h = np.maximum(conv(h, p[f"{name}.{k}.w"], p[f"{name}.{k}.b"]), 0)
        return h

    def pool(h):
        return np.array([[[h[c, 2 * i:2 * i + 2, 2 * j:2 * j + 2].max() for j in range(h.shape[2] // 2)]
                          for i in range(h.shape[1] // 2)] for c in range(h.shape[0])])

    def up(h, w, b):
        C, H, W = h.shape
        out = np.zeros((w.shape[1], 2 * H, 2 * W))
        for i in range(H):
            for j in range(W):
                for a in (0, 1):
                    for bb in (0, 1):
                        out[:, 2 * i + a, 2 * j + bb] = h[:, i, j] @ w[:, :, a, bb]
        return out + b[:, None, None]

    h = x.transpose(2, 0, 1)
    e1 = block("e1", h)
    e2 = block("e2", pool(e1))
    e3 = block("e3", pool(e2))
    e4 = block("e4", pool(e3))
    d3 = block("d3", np.concatenate([up(e4, p["u3.w"], p["u3.b"]), e3]))
    d2 = block("d2", np.concatenate([up(d3, p["u2.w"], p["u2.b"]), e2]))
    d1 = block("d1", np.concatenate([up(d2, p["u1.w"], p["u1.b"]), e1]))
    return np.tensordot(p["out.w"][:, :, 0, 0], d1, 1)[0] + p["out.b"][0]


def test_numpy_forward_equals_the_reference_unet():
    rng = np.random.default_rng(0)
    p = {k: rng.normal(0, 0.4, v.shape).astype(np.float32) for k, v in _zero_params(2).items()}
    x = rng.random((16, 16, 4), dtype=np.float32)
    net = ld.DepthNet(p, 16)
    np.testing.assert_allclose(ld.forward(net, x), _reference_forward(p, x), rtol=1e-4, atol=1e-4)
    with pytest.raises(VvnError, match="input"):
        ld.forward(net, x[:8])


def _channel_net(channel: int, size: int = 16, c: int = 2) -> ld.DepthNet:
    """A net whose output is input channel ``channel`` (through e1 and the d1 skip connection)."""
    p = _zero_params(c)
    p["e1.0.w"][0, channel, 1, 1] = 1
    p["e1.1.w"][0, 0, 1, 1] = 1
    p["d1.0.w"][0, c, 1, 1] = 1  # d1's input is [up(d2), e1]: e1's first channel is number c
    p["d1.1.w"][0, 0, 1, 1] = 1
    p["out.w"][0, 0, 0, 0] = 1
    return ld.DepthNet(p, size)


def test_predict_reads_the_map_at_the_points_in_box_heights():
    img = np.zeros((40, 60, 3), np.uint8)
    img[:, :, 0] = np.arange(60)[None, :] * 4  # red grows along x
    mask = np.zeros((40, 60), bool)
    mask[8:24, 10:42] = True  # box 32 wide, 16 tall
    net = _channel_net(0)
    x, box = ld.box_input(img, mask, 16)
    assert box == (10, 8, 42, 24) and x.shape == (16, 16, 4)
    np.testing.assert_allclose(ld.forward(net, x), x[..., 0], atol=1e-6)  # the construction passes red through
    pos = np.array([[10.0, 8.0], [41.0, 23.0], [26.0, 16.0], [100.0, -5.0]])
    got = ld.predict_depth(net, img, mask, pos)
    gx = np.clip(((pos[:, 0] - 10) / 32 * 16).astype(int), 0, 15)
    np.testing.assert_allclose(got, x[0, gx, 0] * 16, rtol=1e-6)  # red at the point's cell, times the box height
    assert got[1] > got[2] > got[0]
    np.testing.assert_allclose(ld.predict_depth(_channel_net(3), img, mask, pos), 16.0)  # the mask channel: 1 inside


def test_depth_net_files_round_trip_and_bad_files_say_so(tmp_path):
    rng = np.random.default_rng(1)
    p = {k: rng.normal(size=v.shape).astype(np.float32) for k, v in _zero_params(2).items()}
    net = ld.DepthNet(p, 16, {"views": 3, "loss": [0.5]})
    net.save(tmp_path / "d.npz")
    back = ld.DepthNet.load(tmp_path / "d.npz")
    assert back.size == 16 and back.info == net.info and set(back.params) == set(p)
    x = rng.random((16, 16, 4), dtype=np.float32)
    np.testing.assert_array_equal(ld.forward(back, x), ld.forward(net, x))
    assert not list(tmp_path.glob("*.tmp*"))
    np.savez(tmp_path / "bad.npz", a=np.zeros(2))
    with pytest.raises(VvnError, match="not a depth net"):
        ld.DepthNet.load(tmp_path / "bad.npz")
    (tmp_path / "junk.npz").write_text("junk")
    with pytest.raises(VvnError, match="junk.npz"):
        ld.DepthNet.load(tmp_path / "junk.npz")


def test_depth_maps_hold_the_true_depth_over_the_box_height(shared):
    from vvn.reconstruct.depth_transfer import box_grid
    from vvn.sources.cad import make_cad_collection

    col = make_cad_collection(shared / "data" / "pascal3d_cad", "car", 1, seed=3, progress=False)
    inst = col.instances[0]
    maps = ld.depth_maps([inst], 32)
    assert maps.x.shape == (1, 32, 32, 4) and maps.depth.shape == maps.valid.shape == (1, 32, 32)
    yi, xi, (x0, y0, x1, y1) = box_grid(inst.mask, 32)
    d = (inst.truth.depth * inst.truth.camera.s)[np.ix_(yi, xi)]
    v = maps.valid[0]
    assert v.sum() > 0.3 * v.size and np.array_equal(v, inst.mask[np.ix_(yi, xi)] & np.isfinite(d))
    np.testing.assert_allclose(maps.depth[0][v], ((d - np.median(d[v])) / (y1 - y0))[v], rtol=1e-5, atol=1e-6)
    assert np.all(maps.depth[0][~v] == 0)
    np.testing.assert_array_equal(maps.x[0, ..., 3] > 0, inst.mask[np.ix_(yi, xi)])
    with pytest.raises(VvnError, match="no truth"):
        ld.depth_maps([replace(inst, truth=None)], 32)


def test_settings_check_the_learned_depth_value():
    for v in (-0.1, 1.5, float("nan")):
        with pytest.raises(VvnError, match="learned_depth"):
            ReconstructionSettings(learned_depth=v)


def test_learned_depth_in_the_pipeline_moves_only_the_target_depth(scene, target):
    net = make_network(scene)
    al, descs, _ = exact_alignment(target, scene, net, noise=2.0, seed=1)
    base = reconstruct_from_alignment(net, al, target.image, descriptors=descs, mask=target.mask)
    dn = _channel_net(0, 32)  # "depth" = the red channel
    st = ReconstructionSettings(learned_depth=1.0, learned_depth_mirror="solved")
    rec = reconstruct_from_alignment(net, al, target.image, st, descriptors=descs, mask=target.mask, depth_net=dn)
    t = rec.target
    want = ld.predict_depth(dn, target.image, target.mask, rec.positions[t])
    gap = rec.points[t, 2] - want
    assert np.ptp(gap) < 1e-6 * max(1.0, np.ptp(want))  # the target's depth is the prediction up to an offset
    assert np.ptp(base.points[t, 2] - want) > 1.0  # and was not before
    np.testing.assert_allclose(rec.points[t, :2], base.points[t, :2])  # pixels kept
    np.testing.assert_array_equal(rec.points[rec.mirror], base.points[rec.mirror])  # mirror points as solved
    half = reconstruct_from_alignment(net, al, target.image, ReconstructionSettings(learned_depth=0.5,
                                                                                    learned_depth_mirror="solved"),
                                      descriptors=descs, mask=target.mask, depth_net=dn)
    dz_half, dz_full = half.points[t, 2] - base.points[t, 2], rec.points[t, 2] - base.points[t, 2]
    np.testing.assert_allclose(dz_half - np.median(dz_half), 0.5 * (dz_full - np.median(dz_full)), atol=1e-6)
    assert rec.summary()["settings"]["learned_depth"] == 1.0
    json.dumps(rec.summary())
    with pytest.raises(VvnError, match="mask"):
        reconstruct_from_alignment(net, al, target.image, st, descriptors=descs, depth_net=dn)
    with pytest.raises(VvnError, match="stored network"):
        reconstruct_from_alignment(net, al, target.image, st, descriptors=descs, mask=target.mask)


def test_the_mirror_points_follow_or_reflect_the_learned_depth(scene, target):
    """``learned_depth_mirror``: "follow" moves each mirror point as its source's target point, mirrored;
    "reflect" makes it the exact mirror image of that target point about one plane x = c."""
    from vvn.geometry.rotations import MIRROR

    net = make_network(scene)
    al, descs, _ = exact_alignment(target, scene, net, noise=2.0, seed=1)
    dn = _channel_net(0, 32)
    run = {mode: reconstruct_from_alignment(net, al, target.image, ReconstructionSettings(
        learned_depth=1.0, learned_depth_mirror=mode, silhouette=False), descriptors=descs, mask=target.mask,
        depth_net=dn) for mode in ("solved", "follow", "reflect")}
    base = reconstruct_from_alignment(net, al, target.image, ReconstructionSettings(silhouette=False),
                                      descriptors=descs, mask=target.mask)
    t, m = run["solved"].target, run["solved"].mirror
    assert m.sum() > 20
    for mode in ("follow", "reflect"):  # the target points are the same in every mode
        np.testing.assert_allclose(run[mode].object_points[t], run["solved"].object_points[t])
    np.testing.assert_array_equal(run["solved"].object_points[m], base.object_points[m])
    # follow: every mirror point that moved, moved along the mirrored line of sight of the target camera
    d = run["follow"].object_points[m] - base.object_points[m]
    moved = np.linalg.norm(d, axis=1) > 1e-9
    assert moved.mean() > 0.5
    axis = MIRROR @ run["solved"].camera.R[2]
    np.testing.assert_allclose(np.cross(d[moved], axis), 0.0, atol=1e-9)
    # reflect: each mirror point copies y, z of one target point, and Y_x + X_x is one constant 2c
    X, Y = run["reflect"].object_points[t], run["reflect"].object_points[m]
    assert np.abs(Y - base.object_points[m]).max() > 1e-6
    key = {tuple(np.round(x[1:], 9)): x[0] for x in X}
    pairs = [(y[0], key[tuple(np.round(y[1:], 9))]) for y in Y if tuple(np.round(y[1:], 9)) in key]
    assert len(pairs) > 0.8 * len(Y)
    sums = np.array([a + b for a, b in pairs])
    assert np.ptp(sums) < 1e-9 * max(1.0, np.abs(X).max())
    # "auto" (the default): reflected when the camera was refitted with the learned depth, else as solved
    from vvn.reconstruct.target_camera import CameraRefit

    assert ReconstructionSettings().learned_depth_mirror == "auto"
    auto = ReconstructionSettings(learned_depth=1.0, silhouette=False)
    cam = run["solved"].camera
    for refit, want in ((CameraRefit(cam, 3.0, 8), "reflect"), (CameraRefit(cam, why_off="off"), "solved"),
                        (None, "solved")):
        rec = reconstruct_from_alignment(net, al, target.image, auto, descriptors=descs, mask=target.mask,
                                         depth_net=dn, camera_refit=refit)
        np.testing.assert_allclose(rec.object_points, run[want].object_points, rtol=0, atol=1e-9)
        assert rec.summary()["depth_camera"] == (None if refit is None else refit.to_json())
    # about the refitted camera's symmetry plane: the same pairs in the object frame turned to it
    from vvn.collection import Camera
    from vvn.geometry.rotations import rotation_z

    R1 = cam.R @ rotation_z(np.deg2rad(8.0))
    rec = reconstruct_from_alignment(net, al, target.image, auto, descriptors=descs, mask=target.mask, depth_net=dn,
                                     camera_refit=CameraRefit(Camera(R=R1, s=cam.s, t=cam.t), 8.0, 8))
    turn = cam.R.T @ R1
    X, Y = rec.object_points[t] @ turn, rec.object_points[m] @ turn
    np.testing.assert_allclose(rec.object_points[t], run["reflect"].object_points[t])  # the visible side as before
    key = {tuple(np.round(x[1:], 9)): x[0] for x in X}
    sums = np.array([y[0] + key[tuple(np.round(y[1:], 9))] for y in Y if tuple(np.round(y[1:], 9)) in key])
    assert len(sums) > 0.8 * len(Y) and np.ptp(sums) < 1e-9 * max(1.0, np.abs(X).max())
    assert np.abs(rec.object_points[m] - run["reflect"].object_points[m]).max() > 1e-3  # another plane
    with pytest.raises(VvnError, match="learned_depth_mirror"):
        ReconstructionSettings(learned_depth_mirror="mirror")


def test_training_without_pytorch_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    maps = ld.DepthMaps(np.zeros((2, 8, 8, 4), np.float32), np.zeros((2, 8, 8), np.float32), np.ones((2, 8, 8), bool))
    with pytest.raises(VvnError, match="needs PyTorch"):
        ld.train_depth_net(maps)


def test_training_learns_a_depth_and_numpy_inference_matches_torch():
    torch = _torch()
    rng = np.random.default_rng(0)
    n, S = 48, 16
    # toy maps: a lit ramp whose slope the image shows (red = depth), its sign differing per map
    yy, xx = np.mgrid[:S, :S] / S
    slope = rng.uniform(-1, 1, n)
    depth = (slope[:, None, None] * xx[None]).astype(np.float32)
    x = np.zeros((n, S, S, 4), np.float32)
    x[..., 0] = 0.5 + 0.5 * depth
    x[..., 3] = 1
    maps = ld.DepthMaps(x, depth - depth.mean((1, 2), keepdims=True), np.ones((n, S, S), bool))
    net = ld.train_depth_net(maps, epochs=30, seed=0, channels=4, batch=16, lr=3e-3, threads=1, info={"toy": 1})
    loss = net.info["loss"]
    assert net.info["toy"] == 1 and net.info["maps"] == n and len(loss) == 30
    assert loss[-1] < 0.5 * loss[0]
    # the numpy forward of the folded net is the torch module's eval output
    torch.manual_seed(0)
    m = ld._torch_unet(3)
    for mod in m.modules():  # non-trivial batch norm statistics
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
            mod.bias.data.uniform_(-0.2, 0.2)
    m.eval()
    folded = ld.DepthNet(ld._fold(m), S)
    with torch.no_grad():
        ref = m(torch.tensor(x[:2]).permute(0, 3, 1, 2)).numpy()
    for k in range(2):
        np.testing.assert_allclose(ld.forward(folded, x[k]), ref[k], rtol=1e-4, atol=1e-5)
    # the trained net predicts the held-out slopes' sign
    test = np.array([-0.8, 0.8])
    got = []
    for s in test:
        xt = np.zeros((S, S, 4), np.float32)
        xt[..., 0] = 0.5 + 0.5 * s * xx
        xt[..., 3] = 1
        d = ld.forward(net, xt)
        got.append(np.polyfit(xx.ravel(), d.ravel(), 1)[0])
    assert got[0] < -0.3 and got[1] > 0.3


def test_a_network_learns_its_depth_from_renders_of_its_models(tmp_path, shared):
    _torch()
    from click.testing import CliRunner

    from vvn.cameras import run_cameras
    from vvn.cli import main
    from vvn.collection import save_collection
    from vvn.network.build import BuildSettings, build_network
    from vvn.network.model import load_network
    from vvn.sources.cad import make_cad_collection

    col = make_cad_collection(shared / "data" / "pascal3d_cad", "car", 3, seed=5, progress=False)
    train = col.of_sources(col.source_ids[:2])
    save_collection(train, tmp_path / "train")
    run_cameras(tmp_path / "train")
    out = build_network(tmp_path / "train", tmp_path / "net", BuildSettings(k=2), precompute=False, progress=False)
    views = ld.training_views(train, views=2, seed=4)
    assert len(views) == 4 and {v.source_id for v in views} == set(col.source_ids[:2])  # the network's models only
    r = CliRunner().invoke(main, ["network", "learn-depth", str(out), "--views", "2", "--epochs", "1",
                                  "--channels", "2", "--threads", "1", "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.output)
    assert rep["maps"] == 4 and rep["models"] == sorted(col.source_ids[:2]) and rep["views"] == 2
    f = out / ld.NET_FILE
    mtime = f.stat().st_mtime_ns
    ld.learn_network_depth(out, views=2, epochs=1, channels=2, threads=1, progress=False)  # same settings: kept
    assert f.stat().st_mtime_ns == mtime
    r = CliRunner().invoke(main, ["network", "learn-depth", str(out), "--views", "3", "--epochs", "1", "-q"])
    assert r.exit_code == 2 and "--overwrite" in r.output and f.stat().st_mtime_ns == mtime, r.output
    dn = ld.load_depth_net(load_network(out))
    assert (dn.info["class"], dn.info["models"]) == ("car", sorted(col.source_ids[:2]))
    # a net trained on a model outside the network (here one the network left out) is refused; one
    # trained on a part of its models serves it (it depends on the models, not on the graph)
    ld.DepthNet(dn.params, dn.size, dict(dn.info, models=sorted(col.source_ids[1:3]))).save(f)
    with pytest.raises(VvnError, match="other models"):
        ld.load_depth_net(load_network(out))
    ld.DepthNet(dn.params, dn.size, dict(dn.info, models=sorted(col.source_ids[1:2]))).save(f)
    assert ld.load_depth_net(load_network(out)).info["models"] == sorted(col.source_ids[1:2])
    ld.DepthNet(dn.params, dn.size, dict(dn.info, models=sorted(col.source_ids[1:3]))).save(f)
    with pytest.raises(VvnError, match="--overwrite"):
        ld.learn_network_depth(out, views=2, epochs=1, channels=2, threads=1, progress=False)
    # a collection that cannot be rendered again, and a missing file
    with pytest.raises(VvnError, match="cannot be rendered again"):
        ld.training_views(train.subset(train.instances, source="imported"), views=1)
    f.unlink()
    with pytest.raises(VvnError, match="learn-depth"):
        ld.load_depth_net(load_network(out))


def test_learn_depth_cli_errors_are_one_line(tmp_path):
    from click.testing import CliRunner

    from vvn.cli import main

    r = CliRunner().invoke(main, ["network", "learn-depth", str(tmp_path / "nope")])
    assert r.exit_code == 2 and "nope" in r.output
    (tmp_path / "empty").mkdir()
    r = CliRunner().invoke(main, ["network", "learn-depth", str(tmp_path / "empty")])
    assert r.exit_code == 2 and "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1, r.output


def test_eval_recon_and_reconstruct_use_the_learned_depth(tmp_path):
    """``vvn eval recon --learned-depth`` uses the network's trained net (trained first when it has
    none); ``vvn reconstruct --learned-depth`` without one is a one-line error and writes nothing."""
    _torch()
    from click.testing import CliRunner

    from vvn.cli import main
    from vvn.collection import save_collection
    from vvn.sources.procedural import make_procedural_collection

    col = make_procedural_collection("car", 12, seed=4, progress=False)
    c = save_collection(col, tmp_path / "C")
    base = ["eval", "recon", str(c), "--k", "4", "--methods", "full", "--max-instances", "1", "-q", "--json"]
    r = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "R")])
    assert r.exit_code == 0, r.output
    net = tmp_path / "R" / "net"
    r = CliRunner().invoke(main, ["network", "learn-depth", str(net), "--views", "2", "--epochs", "1", "--channels", "2",
                                  "--threads", "1", "-q"])
    assert r.exit_code == 0 and "learned depth: " in r.output, r.output
    mtime = (net / ld.NET_FILE).stat().st_mtime_ns
    # the extra procedural models' seed (1000 + seed) must not be the collection's own (seed 4): its test models
    r = CliRunner().invoke(main, ["network", "learn-depth", str(net), "--procedural", "1", "--seed", "-996",
                                  "--overwrite", "-q"])
    assert r.exit_code == 2 and "another --seed" in r.output and (net / ld.NET_FILE).stat().st_mtime_ns == mtime
    r = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "R"), "--learned-depth", "1", "--overwrite"])
    assert r.exit_code == 0, r.output
    assert (net / ld.NET_FILE).stat().st_mtime_ns == mtime  # the trained net is used, not retrained
    reps = {n: json.loads((tmp_path / n / "report.json").read_text()) for n in ("R",)}
    assert reps["R"]["settings"]["learned_depth"] == 1.0
    r = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "bad"), "--learned-depth", "2"])
    assert r.exit_code == 2 and "learned-depth" in r.output
    # vvn reconstruct on a test render, with and without the net
    test_id = reps["R"]["split"]["test_models"][0]
    inst = next(i for i in col.instances if i.source_id == test_id)
    vp = f"{inst.truth.azimuth},{inst.truth.elevation},{inst.truth.theta}"
    args = ["reconstruct", str(net), "--image", str(c / f"images/{inst.id}.png"), "--mask", str(c / f"masks/{inst.id}.png"),
            "--viewpoint", vp, "--json"]
    r = CliRunner().invoke(main, [*args, "--learned-depth", "1", "--learned-depth-mirror", "reflect",
                                  "--out", str(tmp_path / "rec")])
    assert r.exit_code == 0, r.output
    got = json.loads(r.output)["settings"]
    assert got["learned_depth"] == 1.0 and got["learned_depth_mirror"] == "reflect"
    r = CliRunner().invoke(main, [*args, "--learned-depth", "1", "--learned-depth-mirror", "nope",
                                  "--out", str(tmp_path / "rec-bad")])
    assert r.exit_code == 2 and "nope" in r.output and not (tmp_path / "rec-bad").exists()
    dn = ld.DepthNet.load(net / ld.NET_FILE)
    (net / ld.NET_FILE).unlink()
    r = CliRunner().invoke(main, [*args, "--learned-depth", "1", "--out", str(tmp_path / "rec-none")])
    assert r.exit_code == 2 and "learn-depth" in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "rec-none").exists()
    # a class prior (no network model, procedural models of another seed) may serve the network: --from installs it
    def prior(name, **info):
        f = tmp_path / name
        ld.DepthNet(dn.params, dn.size, dict(dn.info, models=[], procedural=3, **info)).save(f)
        return str(f)

    install = ["network", "learn-depth", str(net), "-q", "--from"]
    for f, why in ((prior("own-seed.npz", procedural_seed=4), "seed 4"),  # the collection's own seed: its test models
                   (prior("chair.npz", procedural_seed=1011, **{"class": "chair"}), "another class"),
                   (str(tmp_path / "none.npz"), "no such")):
        r = CliRunner().invoke(main, [*install, f])
        assert r.exit_code == 2 and why in r.output and len(r.output.strip().splitlines()) == 1, r.output
        assert not (net / ld.NET_FILE).exists()
    good = prior("prior.npz", procedural_seed=1011)
    r = CliRunner().invoke(main, [*install, good])
    assert r.exit_code == 0 and ld.DepthNet.load(net / ld.NET_FILE).info["procedural_seed"] == 1011, r.output
    r = CliRunner().invoke(main, [*install, good])  # the same net again: kept
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, [*install, str(net / ld.NET_FILE), "--overwrite"])  # the network's own file
    assert r.exit_code == 0 and ld.DepthNet.load(net / ld.NET_FILE).info["procedural_seed"] == 1011, r.output
    r = CliRunner().invoke(main, [*install, prior("prior2.npz", procedural_seed=1012)])
    assert r.exit_code == 2 and "--overwrite" in r.output
    r = CliRunner().invoke(main, [*args, "--learned-depth", "1", "--out", str(tmp_path / "rec-prior")])
    assert r.exit_code == 0, r.output


def test_the_packaged_car_prior_predicts_the_depth_of_other_cars():
    """The class prior shipped with the package (benchmarks/make_depth_prior.py) was trained on
    procedural cars of seed 1011 only; on cars of another seed its maps follow the true depth."""
    f = ld.packaged_prior("car")
    assert f is not None and ld.packaged_prior("no-such-class") is None
    dn = ld.DepthNet.load(f)
    assert (dn.info["class"], dn.info["models"], dn.info["procedural"], dn.info["procedural_seed"]) == ("car", [], 100, 1011)
    maps = ld.depth_maps(ld.procedural_views("car", 8, views=1, seed=3))  # 8 other cars, one view each
    corr = [np.corrcoef(ld.forward(dn, x)[v], d[v])[0, 1] for x, d, v in zip(maps.x, maps.depth, maps.valid)]
    flat = [np.corrcoef(x[..., 1][v], d[v])[0, 1] for x, d, v in zip(maps.x, maps.depth, maps.valid)]
    assert np.median(corr) > 0.9, corr  # a depth, not an image channel
    assert np.median(corr) > np.median(np.abs(flat)) + 0.3, (corr, flat)


def test_a_separate_test_collection_the_net_was_trained_on_is_refused():
    from types import SimpleNamespace as NS

    dn = ld.DepthNet({}, 64, {"class": "car", "models": ["car01"], "procedural": 10, "procedural_seed": 1011})

    def col(source, seed, *ids):
        return NS(meta={"source": source, "seed": seed, "class": "car"}, instances=[NS(source_id=i) for i in ids])

    ld.check_unseen(dn, col("procedural", 0, "car000"), "T")  # other procedural cars: fine
    ld.check_unseen(dn, col("procedural", 0, "car01"), "T")  # a procedural id is not a CAD mesh
    ld.check_unseen(dn, col("cad", 0, "car02"), "T")
    with pytest.raises(VvnError, match="T: .*seed 1011"):
        ld.check_unseen(dn, col("procedural", 1011, "car000"), "T")
    with pytest.raises(VvnError, match="T: .*car01"):
        ld.check_unseen(dn, col("cad", 0, "car01", "car02"), "T")


# ---------------------------------------------------------------- the automatic weight (session 13)

def test_auto_weight_is_the_reconstructions_share_of_the_gap_variance():
    """W = 1 - n / var(gap): the gap (net - reconstruction, over the box height, median removed) has
    variance n + r when the errors are independent, and r / (n + r) is the best share."""
    solved = np.array([10.0, 10.0, 10.0, 10.0, 10.0, np.nan])
    pred = solved + np.array([-4.0, -2.0, 0.0, 2.0, 4.0, 1.0])  # over box height 2: -2..2, mean square 2
    assert ld.auto_weight(pred, solved, 2.0, 0.5) == pytest.approx(0.75)
    assert ld.auto_weight(pred + 7.0, solved, 2.0, 0.5) == pytest.approx(0.75)  # the offset does not count
    assert ld.auto_weight(pred, solved, 2.0, 2.0) == 0.0  # the net as poor as the gap: off
    assert ld.auto_weight(pred, solved, 2.0, 0.0) == 1.0  # a perfect net: all the way
    assert ld.auto_weight(solved + 3.0, solved, 2.0, 0.1) == 0.0  # no gap: nothing to move
    assert ld.auto_weight(pred[:2], solved[:2], 2.0, 0.1) == 0.0  # too few points


def test_the_automatic_learned_depth_uses_the_prior_weighed_by_its_error_on_the_network(tmp_path):
    """The default (``learned_depth="auto"``): on a car network without a net of its own the packaged
    prior, its error measured on the network's images (cached), each target's share in [0, 1]
    reported; a net trained on the network's own models is passed over (its error there would be in
    sample); a class without a prior, or a collection without truth, goes without it and says why."""
    import shutil
    from types import SimpleNamespace as NS

    from click.testing import CliRunner

    from vvn.cli import main
    from vvn.collection import save_collection
    from vvn.network.model import load_network
    from vvn.sources.procedural import make_procedural_collection

    assert ReconstructionSettings().learned_depth == "auto"
    col = make_procedural_collection("car", 12, seed=4, progress=False)
    c = save_collection(col, tmp_path / "C")
    base = ["eval", "recon", str(c), "--k", "4", "--methods", "full", "--max-instances", "2", "-q", "--json"]
    r = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "R")])
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "R" / "report.json").read_text())
    assert rep["settings"]["learned_depth"] == "auto" and rep["learned_depth_source"] == {"full": ["prior"]}
    w = [s["full"]["learned_depth_weight"] for s in rep["per_instance"].values()]
    assert len(w) == 2 and all(0 <= v <= 1 for v in w) and max(w) > 0, w
    # the test cameras were refitted with the learned depth at their keypoints (depth_camera="auto")
    assert rep["settings"]["depth_camera"] == "auto" and rep["settings"]["learned_depth_mirror"] == "auto"
    assert rep["depth_camera"]["refitted"] == 2 and rep["depth_camera"]["of"] == 2, rep["depth_camera"]
    turned = [s["full"]["camera_refit_deg"] for s in rep["per_instance"].values()]
    assert all(0 < v < 30 for v in turned) and json.loads(r.output)["depth_camera"]["refitted"] == 2, turned
    r = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "R"), "--depth-camera", "off", "--overwrite"])
    assert r.exit_code == 0, r.output
    off = json.loads((tmp_path / "R" / "report.json").read_text())
    assert off["depth_camera"] == {"mode": "off", "refitted": 0, "of": 2, "mean_turned_deg": None, "why_off": ["off"]}
    assert all(s["full"]["camera_refit_deg"] == 0 for s in off["per_instance"].values())
    assert off["methods"]["full"]["chamfer"] != rep["methods"]["full"]["chamfer"]
    net_dir = tmp_path / "R" / "net"
    cache = json.loads((net_dir / ld.ERROR_FILE).read_text())
    (key, err), = cache.items()
    from vvn.collection import read_manifest

    held = read_manifest(json.loads((net_dir / "settings.json").read_text())["collection"])["instances"]
    assert err["images"] == min(ld.ERROR_SAMPLE, len(held)) and len(held) < len(col.instances)  # training images only
    assert err["correlation"] > 0.9 and 0 < err["rms"] < 0.2, err  # procedural cars: the prior's own domain
    # the cache is read, not recomputed
    (net_dir / ld.ERROR_FILE).write_text(json.dumps({key: dict(err, mse=123.0)}))
    assert ld.network_depth_error(ld.packaged_prior("car"), net_dir)["mse"] == 123.0
    (net_dir / ld.ERROR_FILE).unlink()
    assert ld.network_depth_error(ld.packaged_prior("car"), net_dir)["mse"] == pytest.approx(err["mse"])
    # vvn reconstruct says what the default learned depth did, in its text and in reconstruction.json
    inst = next(i for i in col.instances if i.source_id == rep["split"]["test_models"][0])
    vp = f"{inst.truth.azimuth},{inst.truth.elevation},{inst.truth.theta}"
    r = CliRunner().invoke(main, ["reconstruct", str(net_dir), "--image", str(c / f"images/{inst.id}.png"), "--mask",
                                  str(c / f"masks/{inst.id}.png"), "--viewpoint", vp, "--out", str(tmp_path / "rec")])
    assert r.exit_code == 0 and "learned depth: share" in r.output and "(prior)" in r.output, r.output
    got = json.loads((tmp_path / "rec" / "reconstruction.json").read_text())["learned_depth"]
    assert got["source"] == "prior" and 0 <= got["weight"] <= 1
    net = load_network(net_dir, mmap=True, edges=False)
    auto = ld.auto_depth_net(net)
    assert auto.source == "prior" and auto.mse == pytest.approx(err["mse"]) and auto.error == err
    # a net out of its domain (its depth correlates < AUTO_MIN_CORRELATION with the network's truth): off
    low = dict(err, correlation=ld.AUTO_MIN_CORRELATION - 0.01)
    (net_dir / ld.ERROR_FILE).write_text(json.dumps({key: low}))
    ld._AUTO.clear()
    off = ld.auto_depth_net(net)
    assert off.net is None and "correlates 0.89" in off.why_off and off.error["correlation"] == low["correlation"]
    (net_dir / ld.ERROR_FILE).write_text(json.dumps({key: err}))
    ld._AUTO.clear()
    # a net trained on the network's own models: passed over for the prior; one trained on none: used
    prior = ld.DepthNet.load(ld.packaged_prior("car"))
    models = ld.network_models(net_dir)[1]
    ld.DepthNet(prior.params, prior.size, dict(prior.info, models=models[:2], procedural=0)).save(net_dir / ld.NET_FILE)
    auto = ld.auto_depth_net(net)
    assert auto.source == "prior"
    shutil.copyfile(ld.packaged_prior("car"), net_dir / ld.NET_FILE)
    assert ld.auto_depth_net(net).source == "network"
    # no prior for the class
    off = ld.auto_depth_net(NS(path=tmp_path / "nowhere", settings={"class": "chair"}))
    assert off.net is None and "class" in off.why_off
    assert ld.auto_depth_net(NS(path=None, settings={})).why_off == "not a stored network"
    # a network whose collection holds no truth (photographs): off, and the reconstruction says why
    bare = save_collection(col.subset([replace(i, truth=None) for i in col.instances]), tmp_path / "bare")
    fake = tmp_path / "fake-net"
    fake.mkdir()
    st = json.loads((net_dir / "settings.json").read_text())
    (fake / "settings.json").write_text(json.dumps(dict(st, collection=str(bare))))
    off = ld.auto_depth_net(NS(path=fake, settings={"class": "car"}))
    assert off.net is None and "no truth" in off.why_off, off
    (fake / "settings.json").write_text(json.dumps(dict(st, collection=str(tmp_path / "moved"))))  # gone: off, no error
    off = ld.auto_depth_net(NS(path=fake, settings={"class": "car"}))
    assert off.net is None and "missing" in off.why_off, off
    # a fixed share still asks for the network's own file
    assert ReconstructionSettings(learned_depth=0.5).learned_depth_share == 0.5
    assert ReconstructionSettings().learned_depth_share == 0.0 and ReconstructionSettings().learned_depth_auto
    r = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "bad"), "--learned-depth", "sometimes"])
    assert r.exit_code == 2 and "auto" in r.output and not (tmp_path / "bad").exists()


def test_the_automatic_learned_depth_steps_aside_for_a_test_collection_of_the_priors_seed(tmp_path):
    """``vvn eval recon --test T`` with T procedural of the prior's seed (1011): its models are the
    prior's training models, so the automatic learned depth is off (a fixed share is refused)."""
    from click.testing import CliRunner

    from vvn.cli import main
    from vvn.collection import save_collection
    from vvn.sources.procedural import make_procedural_collection

    train = save_collection(make_procedural_collection("car", 10, seed=4, progress=False), tmp_path / "C")
    tcol = make_procedural_collection("car", 2, seed=1011, progress=False)
    test = save_collection(tcol.subset([replace(i, id=f"t{i.id}") for i in tcol.instances]), tmp_path / "T")
    r = CliRunner().invoke(main, ["eval", "recon", str(train), "--test", str(test), "--k", "4", "--methods", "full",
                                  "-q", "--json", "--out", str(tmp_path / "R")])
    assert r.exit_code == 0, r.output
    assert "seed 1011" in r.output and "learned depth is off" in r.output
    rep = json.loads((tmp_path / "R" / "report.json").read_text())
    assert rep["settings"]["learned_depth"] == 0.0
    assert all(s["full"]["learned_depth_weight"] == 0 for s in rep["per_instance"].values())


def test_the_packaged_prior_serves_procedural_cars_and_not_other_classes_or_photographs(tmp_path):
    """``prior_serves_collection`` (what ``BuildSettings.prior = "auto"`` asks): procedural cars of
    another seed than the prior's, yes (correlation >= 0.9, said in the reason); a class without a
    prior, a collection without truth, or one of the prior's own seed, no, and says why."""
    from vvn.collection import save_collection
    from vvn.sources.procedural import make_procedural_collection

    cars = make_procedural_collection("car", 4, seed=4, progress=False)
    ok, why = ld.prior_serves_collection(save_collection(cars, tmp_path / "cars"), "car")
    assert ok and "correlates" in why and ">= 0.9" in why, why
    chairs = save_collection(make_procedural_collection("chair", 3, seed=4, progress=False), tmp_path / "chairs")
    assert ld.prior_serves_collection(chairs, "chair") == (False, "no learned depth is packaged for 'chair'")
    bare = save_collection(cars.subset([replace(i, truth=None) for i in cars.instances]), tmp_path / "bare")
    ok, why = ld.prior_serves_collection(bare, "car")
    assert not ok and "no truth" in why
    own = save_collection(make_procedural_collection("car", 2, seed=1011, progress=False), tmp_path / "own")
    ok, why = ld.prior_serves_collection(own, "car")
    assert not ok and "seed 1011" in why, why
