"""``vvn network build`` with the learned descriptor and warp prior options."""

from __future__ import annotations

import json
from dataclasses import replace

from click.testing import CliRunner

from vvn.cli import main
from vvn.collection import save_collection
from vvn.features.learned import LEARNED_FILE
from vvn.sources.procedural import make_procedural_collection


def test_network_build_learned_options(tmp_path):
    c = make_procedural_collection("car", 6, seed=6, progress=False)
    c.instances = [replace(i, camera=i.truth.camera) for i in c.instances]  # cameras are not what is tested
    d = str(save_collection(c, tmp_path / "C"))
    net = tmp_path / "net"
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(net), "--k", "4", "--learned", "--learned-dim",
                                  "16", "--no-precompute", "-q", "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.output)
    assert rep["learned"]["models"] == 6 and rep["learned"]["class"] == "car" and (net / LEARNED_FILE).is_file()
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "n2"), "--k", "4", "--learned-from",
                                  str(net), "--no-precompute", "-q"])
    assert r.exit_code == 0, r.output
    assert "learned descriptor: trained on" in r.output
    for args, msg in ((["--learned-dim", "8"], "--learned-dim applies with --learned only"),
                      (["--learned", "--learned-from", str(net)], "not both"),
                      (["--learned-from", d], "vvn: error:")):
        r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "n3"), "--k", "4", "-q", *args])
        assert r.exit_code == 2 and msg in r.output, r.output
        assert "Traceback" not in r.output


def test_network_build_prior_option(tmp_path, monkeypatch):
    from vvn.network.depth_prior import HULL_FILE
    from vvn.network.model import read_network_settings

    c = make_procedural_collection("car", 6, seed=7, progress=False)
    c.instances = [replace(i, camera=i.truth.camera) for i in c.instances]  # cameras are not what is tested
    d = str(save_collection(c, tmp_path / "C"))
    for prior, hull in (("depth", True), ("tps", False)):
        net = tmp_path / f"net-{prior}"
        r = CliRunner().invoke(main, ["network", "build", d, "--out", str(net), "--k", "4", "--prior", prior,
                                      "--no-precompute", "-q"])
        assert r.exit_code == 0, r.output
        rec = read_network_settings(net)["prior"]
        assert (rec is None) == (prior == "tps") and (net / HULL_FILE).is_file() == hull
    # the default (auto) on procedural cars, which the packaged learned depth serves: TPS edges, recorded as
    # chosen (they dock with the keypoint depth lift); a network of other settings in --out is refused
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "net-depth"), "--k", "4",
                                  "--no-precompute", "-q"])
    assert r.exit_code == 2 and "other settings" in r.output
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "net-auto"), "--k", "4",
                                  "--no-precompute", "-q"])
    assert r.exit_code == 0 and "warp prior: tps [auto: the car prior correlates" in r.output, r.output
    st = read_network_settings(tmp_path / "net-auto")
    assert st["prior"] == {"kind": "tps", "auto": True} and st["prior_choice"]["chose"] == "tps"
    assert not (tmp_path / "net-auto" / HULL_FILE).exists()
    from vvn.network.dock import DockSettings, resolve_dock_settings

    assert resolve_dock_settings(DockSettings(), st).prior == "depth"  # the keypoint lift docks it
    # built again on the same collection state: the recorded choice is taken, not measured again
    import vvn.reconstruct.learned_depth as ld

    def no_check(*a, **k):
        raise AssertionError("the learned depth's check ran again")

    with monkeypatch.context() as mp:
        mp.setattr(ld, "prior_serves_collection", no_check)
        r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "net-auto"), "--k", "4",
                                      "--no-precompute", "-q"])
    assert r.exit_code == 0 and "warp prior: tps [auto: the car prior correlates" in r.output, r.output
    assert resolve_dock_settings(DockSettings(), read_network_settings(tmp_path / "net-tps")).prior == "box"
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "n"), "--prior", "homography"])
    assert r.exit_code == 2 and "homography" in r.output and "Traceback" not in r.output
    (tmp_path / "net-depth" / HULL_FILE).unlink()
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "net-depth"), "--k", "4",
                                  "--prior", "depth", "--no-precompute", "-q"])
    assert r.exit_code == 2 and HULL_FILE in r.output, r.output


def test_network_build_hull_vote_option(tmp_path):
    from vvn.network.model import read_network_settings

    c = make_procedural_collection("car", 6, seed=7, progress=False)
    c.instances = [replace(i, camera=i.truth.camera) for i in c.instances]  # cameras are not what is tested
    d = str(save_collection(c, tmp_path / "C"))
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "n"), "--k", "4", "--hull-vote", "0.6",
                                  "--no-precompute", "-q"])
    assert r.exit_code == 0 and "warp prior: depth (vote hull at 60%; the hull met" in r.output, r.output
    st = read_network_settings(tmp_path / "n")
    assert st["prior"]["hull_vote"] == 0.6 and st["prior"]["surface"] == "auto"
    assert st["prior_surface"] == "hull" and st["hull_hit"] > 0.9  # renders of one class: the hull fits
    # --depth-surface forces the surface; the network says so, and holds no hull
    r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "kp"), "--k", "4",
                                  "--depth-surface", "keypoints", "--no-precompute", "-q"])
    assert r.exit_code == 0 and "warp prior: depth (lifted through the keypoints)" in r.output, r.output
    st = read_network_settings(tmp_path / "kp")
    assert st["prior"]["surface"] == st["prior_surface"] == "keypoints" and "hull_hit" not in st
    assert not (tmp_path / "kp" / "hull.npz").exists()
    for args, msg in ((["--hull-vote", "0.6", "--prior", "tps"], "--hull-vote applies with --prior depth (or auto) only"),
                      (["--depth-surface", "hull", "--prior", "tps"], "--depth-surface applies with --prior depth (or auto) only"),
                      (["--depth-surface", "voxels"], "voxels"),
                      (["--hull-vote", "1.5"], "--hull-vote")):
        r = CliRunner().invoke(main, ["network", "build", d, "--out", str(tmp_path / "m"), "--k", "4", "-q", *args])
        assert r.exit_code == 2 and msg in r.output and "Traceback" not in r.output, r.output


def test_a_hull_network_from_before_the_automatic_surface_is_reused_when_its_hull_fits(tmp_path):
    # a network recorded as built with surface "hull" and no prior_surface (sessions 4-13): the default
    # "auto" would build the same one when its stored hull meets its own lines of sight, so it is reused
    import numpy as np

    from vvn.network.depth_prior import HULL_FILE, VoteHull
    from vvn.network.model import read_network_settings

    c = make_procedural_collection("car", 6, seed=8, progress=False)
    c.instances = [replace(i, camera=i.truth.camera) for i in c.instances]
    d = str(save_collection(c, tmp_path / "C"))
    net = tmp_path / "net"
    # (the depth prior asked for: on procedural cars "auto" builds TPS edges since session 16)
    args = ["network", "build", d, "--out", str(net), "--k", "4", "--prior", "depth", "--no-precompute", "-q"]
    assert CliRunner().invoke(main, args + ["--depth-surface", "hull"]).exit_code == 0
    st = read_network_settings(net)
    st.pop("prior_surface")
    (net / "settings.json").write_text(json.dumps(st))
    edges = (net / "edges.npz").read_bytes()
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0 and "vote hull at 85%" in r.output, r.output
    assert (net / "edges.npz").read_bytes() == edges  # reused, not rebuilt
    # the same record with a hull that meets nothing: "auto" would build another network, so it is refused
    h = VoteHull.load(net / HULL_FILE)
    VoteHull(np.zeros_like(h.votes), h.origin, h.step, h.threshold).save(net / HULL_FILE)
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2 and "other settings" in r.output and "Traceback" not in r.output, r.output
