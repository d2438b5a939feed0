"""End-to-end tests on a real CAD collection: build + precompute + dock + fast alignment, against
Dijkstra on the augmented graph; the stage's resume and settings checks; alignment files."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from vvn.cameras import run_cameras
from vvn.collection import save_collection
from vvn.errors import VvnError
from vvn.network.align import Aligner, align_image, align_instance, load_alignment, save_alignment
from vvn.network.build import BuildSettings, build_network
from vvn.network.dock import DockSettings
from vvn.network.geodesics import Alignment, compare_alignments
from vvn.network.model import load_network
from vvn.sources.cad import make_cad_collection

K = 5


@pytest.fixture(scope="module")
def cad(tmp_path_factory, shared):
    """Cars from the PASCAL3D+ CAD models: 2 models x 4 views in the network, a third model to test."""
    root = tmp_path_factory.mktemp("cad")
    col = make_cad_collection(shared / "data" / "pascal3d_cad", "car", 4, seed=3, progress=False)
    src = col.source_ids
    train, test = col.of_sources(src[:2]), col.of_sources(src[2:3])
    save_collection(train, root / "train")
    save_collection(test, root / "test")
    run_cameras(root / "train")
    net = build_network(root / "train", root / "net", BuildSettings(k=K), workers=1, progress=False)
    return {"root": root, "train": root / "train", "test": root / "test", "net": net, "test_col": test,
            "train_col": train}


def _as_geodesic(a) -> Alignment:
    return Alignment(a.index, a.cost, a.location, np.arange(a.num_points))


def test_network_from_collection(cad):
    net = load_network(cad["net"])
    ids = [i.id for i in cad["train_col"].instances]
    assert list(net.object_ids) == [x for i in ids for x in (i, i + "~m")]
    assert net.mirrored.tolist() == [False, True] * len(ids)
    assert net.settings["k"] == K and net.settings["backend"] == "sift"
    assert net.settings["features"]["backend"] == "sift"
    assert net.alpha > 0
    # nodes lie inside their resized frames, keypoints in the same frame
    for j in range(net.num_objects):
        p = net.positions[net.offsets[j]:net.offsets[j + 1]]
        assert len(p) > 50
        assert p.min() >= 0 and (p[:, 1] < net.sizes[j, 0]).all() and (p[:, 0] < net.sizes[j, 1]).all()
    assert (cad["net"] / "table").is_dir()


@pytest.mark.parametrize("rule", ["cheapest_incoming", "all"])
def test_fast_alignment_equals_dijkstra(cad, rule):
    al = Aligner(cad["net"], DockSettings(objects=10, rule=rule))
    inst = cad["test_col"].instances[1]
    res = align_instance(al, cad["test_col"], inst.id, pose="truth")
    for a in (res.original, res.mirror):
        ref = al.reference(a)
        cmp = compare_alignments(_as_geodesic(a), ref)
        assert cmp["identical"], cmp
        assert a.index.shape == (al.network.num_objects, a.num_points)
        ok = a.index >= 0
        nodes = al.network.offsets[:-1, None] + a.index
        np.testing.assert_array_equal(a.location[ok], al.network.positions[nodes[ok]])
        assert np.isnan(a.location[~ok]).all() and np.isinf(a.cost[~ok]).all()
        if rule == "all":
            assert not a.unmatched().any() and ok.all()
        else:
            assert (a.index[:, a.unmatched()] == -1).all()
    assert res.mirror.mirrored and res.mirror.test_id == inst.id + "~m"


def test_network_instance_aligns_to_itself(cad):
    """A network image used as the test image docks onto itself at ~zero cost: identity matches
    (with the paper's box prior, which maps a box onto itself exactly)."""
    al = Aligner(cad["net"], DockSettings(rule="all", prior="box"))
    inst = cad["train_col"].instances[2]
    from vvn.collection import load_collection

    stored = load_collection(cad["train"])[inst.id]
    res = al.align_image(stored.image, stored.mask, stored.camera.R, test_id=inst.id)
    for a, oid in ((res.original, inst.id), (res.mirror, inst.id + "~m")):
        j = al.network.object_index(oid)
        M = al.network.offsets[j + 1] - al.network.offsets[j]
        assert a.num_points == M
        np.testing.assert_array_equal(a.index[j], np.arange(M))
        assert a.cost[j].max() < 1e-6


def test_depth_docking_of_a_network_instance_finds_itself(cad):
    """With the depth prior (the default) a network image docked onto itself matches mostly itself:
    its lifted grid, in the mean proportions, is reprojected into its own view."""
    al = Aligner(cad["net"], DockSettings(rule="all"))
    inst = cad["train_col"].instances[2]
    from vvn.collection import load_collection

    stored = load_collection(cad["train"])[inst.id]
    res = al.align_image(stored.image, stored.mask, stored.camera.R, test_id=inst.id)
    j = al.network.object_index(inst.id)
    M = al.network.offsets[j + 1] - al.network.offsets[j]
    assert (res.original.index[j] == np.arange(M)).mean() > 0.9


def test_default_pose_is_the_estimated_camera(cad):
    """Docking uses the keypoint-estimated camera unless truth is asked for."""
    import dataclasses

    from vvn.collection import Camera
    from vvn.geometry.rotations import viewpoint_to_rotation
    from vvn.network.align import instance_rotation

    inst = cad["test_col"].instances[0]
    with pytest.raises(VvnError, match="no estimated camera"):
        instance_rotation(inst)
    R_est = viewpoint_to_rotation(17.0, 8.0, 0.0)
    tc = inst.truth.camera
    est = dataclasses.replace(inst, camera=Camera(R=R_est, s=tc.s, t=tc.t))
    np.testing.assert_array_equal(instance_rotation(est), R_est)
    np.testing.assert_array_equal(instance_rotation(est, "truth"), tc.R)
    with pytest.raises(VvnError, match="pose setting"):
        instance_rotation(est, "auto")


def test_unmatched_points_under_the_paper_rule(cad):
    al = Aligner(cad["net"], DockSettings(objects=1))
    a = align_instance(al, cad["test_col"], cad["test_col"].instances[0].id, pose="truth", mirror=False).original
    un = a.unmatched()
    assert un.any()  # one docking object has about as many points as the test: some lose every edge
    assert (a.index[:, un] == -1).all() and np.isinf(a.cost[:, un]).all()
    assert (a.index[:, ~un] >= 0).any()


def test_alignment_file_round_trip(cad, tmp_path):
    res = align_instance(cad["net"], cad["test"], cad["test_col"].instances[0].id, pose="truth")
    p = save_alignment(tmp_path / "m.npz", res)
    back = load_alignment(p)
    for a, b in ((res.original, back.original), (res.mirror, back.mirror)):
        assert a.test_id == b.test_id and a.mirrored == b.mirrored and a.object_ids == b.object_ids
        for k in ("index", "cost", "location", "positions", "rotation", "feature_offset"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        np.testing.assert_array_equal(a.docking.dst, b.docking.dst)
    assert not list(tmp_path.glob(".*tmp"))
    with pytest.raises(VvnError):
        load_alignment(tmp_path / "missing.npz")


def test_align_image_by_viewpoint(cad):
    inst = cad["test_col"].instances[0]
    t = inst.truth
    a = align_image(cad["net"], inst.image, inst.mask, viewpoint=(t.azimuth, t.elevation, t.theta), mirror=False)
    b = align_instance(cad["net"], cad["test_col"], inst.id, pose="truth", mirror=False)
    np.testing.assert_array_equal(a.original.index, b.original.index)
    assert a.mirror is None
    with pytest.raises(VvnError):
        align_image(cad["net"], inst.image, inst.mask)
    with pytest.raises(VvnError, match="rotation"):
        align_image(cad["net"], inst.image, inst.mask, rotation=np.ones((3, 3)))


def test_build_resume_and_settings_check(cad, tmp_path):
    out = tmp_path / "net2"
    build_network(cad["train"], out, BuildSettings(k=2), precompute=False, progress=False)
    assert not (out / "table").exists()
    with pytest.raises(VvnError):
        Aligner(out)
    before = os.stat(out / "edges.npz").st_mtime_ns
    build_network(cad["train"], out, BuildSettings(k=2), progress=False)  # reuses the graph, precomputes
    assert os.stat(out / "edges.npz").st_mtime_ns == before
    Aligner(out)
    with pytest.raises(VvnError, match="other settings"):
        build_network(cad["train"], out, BuildSettings(k=3), progress=False)
    build_network(cad["train"], out, BuildSettings(k=3), overwrite=True, precompute=False, progress=False)
    assert load_network(out).settings["k"] == 3


def test_build_needs_cameras(cad, tmp_path):
    with pytest.raises(VvnError, match="cameras"):
        build_network(cad["test"], tmp_path / "n", progress=False)


def test_cli_build_and_align(cad, tmp_path):
    from click.testing import CliRunner

    from vvn.cli import main

    runner = CliRunner()
    net = tmp_path / "net"
    r = runner.invoke(main, ["network", "build", str(cad["train"]), "--out", str(net), "--k", "2", "-q", "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output.strip().splitlines()[-1])
    assert summary["objects"] == 16 and summary["precomputed"]
    inst = cad["test_col"].instances[0]
    out = tmp_path / "m.npz"
    fig = tmp_path / "fig.png"
    # the default docks with the ESTIMATED camera: this test collection has none, so it refuses
    r = runner.invoke(main, ["align", str(net), "--collection", str(cad["test"]), "--instance", inst.id,
                             "--out", str(out)])
    assert r.exit_code == 2 and "no estimated camera" in r.output and inst.id in r.output
    assert not out.exists()
    r = runner.invoke(main, ["align", str(net), "--collection", str(cad["test"]), "--instance", inst.id,
                             "--pose", "truth", "--out", str(out), "--figure", str(fig)])
    assert r.exit_code == 0, r.output
    res = load_alignment(out)
    assert res.original.test_id == inst.id and res.mirror is not None
    from PIL import Image

    with Image.open(fig) as im:
        assert im.size[0] > 600 and im.size[1] > 300  # two rows (image and mirror) of panels
    t = inst.truth
    r = runner.invoke(main, ["align", str(net), "--image", str(cad["test"] / "images" / f"{inst.id}.png"),
                             "--mask", str(cad["test"] / "masks" / f"{inst.id}.png"),
                             "--viewpoint", f"{t.azimuth},{t.elevation},{t.theta}", "--out", str(tmp_path / "i.npz"),
                             "--no-mirror", "--dock-rule", "all"])
    assert r.exit_code == 0, r.output
    b = load_alignment(tmp_path / "i.npz")
    assert b.mirror is None and b.original.docking.rule == "all"
    # user errors: exit code 2 with a one-line message
    r = runner.invoke(main, ["align", str(tmp_path / "nope"), "--collection", str(cad["test"]), "--instance", inst.id,
                             "--out", str(tmp_path / "new.npz")])
    assert r.exit_code == 2 and "settings.json" in r.output
    r = runner.invoke(main, ["align", str(net), "--image", "x.png", "--out", str(out)])
    assert r.exit_code == 2
    r = runner.invoke(main, ["align", str(net), "--collection", str(cad["test"]), "--instance", "nobody",
                             "--out", str(tmp_path / "new.npz")])
    assert r.exit_code == 2 and "nobody" in r.output
    r = runner.invoke(main, ["network", "build", str(cad["train"]), "--out", str(net), "--k", "3", "-q"])
    assert r.exit_code == 2 and "other settings" in r.output


def test_alignment_figure_colours(cad, tmp_path):
    """Every drawn match on an object panel carries its test point's colour."""
    from vvn.viz.alignment import alignment_panels, pick_objects
    from vvn.viz.matches import position_colors

    al = Aligner(cad["net"], DockSettings(rule="all"))
    inst = cad["test_col"].instances[0]
    a = align_instance(al, cad["test_col"], inst.id, pose="truth", mirror=False).original
    picks = pick_objects(a.rotation, al.network.rotations, (0.0, 90.0, 180.0))
    assert [p[1] for p in picks] == sorted(p[1] for p in picks) and len(picks) == 3
    from vvn.collection import load_collection

    col = load_collection(cad["train"], with_truth=False)
    images = {}
    for i in col.instances:
        images[i.id] = i.image
        images[i.id + "~m"] = col.mirrored(i).image
    fig = alignment_panels(a, inst.image, al.network, images, angles=(0.0,), zoom=1.0, margin=6)
    assert fig.dtype == np.uint8 and fig.ndim == 3
    box = (a.positions[:, 0].min(), a.positions[:, 1].min(), a.positions[:, 0].max(), a.positions[:, 1].max())
    colors = position_colors(a.positions, box)
    # the test panel: the centre pixel of each (filled) test dot has the dot's colour
    top = 18
    q = np.rint(a.positions + 6).astype(int)
    got = fig[top + q[:, 1], q[:, 0]]
    np.testing.assert_array_equal(got, colors)
    # the object panel: at every matched location, the colour of the last test point matched there
    j = pick_objects(a.rotation, al.network.rotations, (0.0,))[0][0]
    idx, loc, _ = a.for_object(j)
    x0 = int(a.size[1]) + 12 + 10  # test panel width (W' + 2 margin) and the gap
    last = {}
    for t in range(a.num_points):
        last[int(idx[t])] = t
    for v, t in last.items():
        x, y = np.rint(loc[t] + 6).astype(int)
        np.testing.assert_array_equal(fig[top + y, x0 + x], colors[t])


def test_zeroed_graph_sha256_and_overwritten_chunk_are_refused(cad, tmp_path):
    """A table whose graph fingerprint does not match the network's, or whose chunk was overwritten
    with random bytes of the right size, gives one error line naming it (no garbage costs)."""
    import json
    import shutil

    from click.testing import CliRunner

    from vvn.cli import main
    from vvn.network.table import TableLayout

    net = tmp_path / "net"
    shutil.copytree(cad["net"], net)
    meta_path = net / "table" / "table.zarr" / "zarr.json"
    good = meta_path.read_text()
    meta = json.loads(good)
    meta["attributes"]["vvn_table"]["graph_sha256"] = "0" * 64
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(VvnError, match="computed for another graph"):
        Aligner(net)
    meta_path.write_text(good)
    inst = cad["test_col"].instances[0]
    lay, _ = TableLayout.open(net / "table")
    for i in range(lay.n_objects):  # every block overwritten: whichever objects dock, they are caught
        chunk = lay.row_chunk(i, "distance")
        chunk.write_bytes(np.random.default_rng(i).bytes(chunk.stat().st_size))
    r = CliRunner().invoke(main, ["align", str(net), "--collection", str(cad["test"]), "--instance", inst.id,
                                  "--pose", "truth", "--out", str(tmp_path / "a.npz")])
    assert r.exit_code == 2, r.output
    assert r.output.startswith("vvn: error: ") and r.output.count("\n") == 1
    assert "row block distance of object" in r.output and "corrupt" in r.output
    assert not (tmp_path / "a.npz").exists()


def test_hull_vote_follows_the_collection_source(cad, tmp_path):
    """The depth prior's vote hull is carved at 85% for renders and 50% for photographs; docking
    follows the network's prior (depth, else the box map)."""
    from vvn.network.depth_prior import VoteHull

    assert load_network(cad["net"]).settings["prior"]["hull_vote"] == 0.85  # a CAD (rendered) collection
    assert VoteHull.load(cad["net"] / "hull.npz").threshold == 0.85
    assert Aligner(cad["net"]).dock_settings.prior == "depth"
    photos = tmp_path / "photos"
    save_collection(cad["train_col"], photos)
    run_cameras(photos)
    m = json.loads((photos / "manifest.json").read_text())
    m["meta"] = {"source": "coco"}  # the same images, declared as photographs
    (photos / "manifest.json").write_text(json.dumps(m))
    out = build_network(photos, tmp_path / "pnet", BuildSettings(k=2), progress=False)
    assert load_network(out).settings["prior"]["hull_vote"] == 0.5 and VoteHull.load(out / "hull.npz").threshold == 0.5
    # the grid step follows the source too (BuildSettings.features None): renders 6, photographs the paper's 8
    assert load_network(cad["net"]).settings["stride"] == 6 and load_network(out).settings["stride"] == 8
    assert (cad["train"] / "features" / "sift-s6").is_dir() and (photos / "features" / "sift-s8").is_dir()
    # a vote given is the one used, whatever the source
    from vvn.network.depth_prior import DepthPriorSettings

    given = build_network(photos, tmp_path / "gnet", BuildSettings(k=2, depth_prior=DepthPriorSettings(hull_vote=0.85)),
                          precompute=False, progress=False)
    assert load_network(given).settings["prior"]["hull_vote"] == 0.85
    tps = build_network(photos, tmp_path / "tnet", BuildSettings(k=2, prior="tps"), progress=False)
    assert Aligner(tps).dock_settings.prior == "box"
    assert Aligner(tps, DockSettings(prior="depth")).dock_settings.prior == "depth"  # asked for: kept
