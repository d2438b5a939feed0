"""Photo-only test time (vvn.photo, ``vvn reconstruct/align --image`` without mask or viewpoint) and
evaluations with a separate test collection, on a tiny CAD-render network."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from vvn.cameras import run_cameras
from vvn.cli import main
from vvn.collection import save_collection
from vvn.errors import VvnError
from vvn.network.align import Aligner
from vvn.network.build import BuildSettings, build_network
from vvn.photo import CHOICE_RULES, DEFAULT_CHOICE, ChoiceRule, load_photo, parse_box, photo_from_arrays, run_photo
from vvn.pose import POSE_FILE, load_network_pose
from vvn.sources.cad import make_cad_collection


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, shared):
    root = tmp_path_factory.mktemp("photo")
    col = make_cad_collection(shared / "data" / "pascal3d_cad", "car", 5, seed=1, progress=False)
    src = col.source_ids
    save_collection(col.of_sources(src[:2]), root / "train")
    test = col.of_sources(src[2:3])
    save_collection(test, root / "test")
    run_cameras(root / "train")
    net = build_network(root / "train", root / "net", BuildSettings(k=5), workers=1, progress=False)
    inst = test.instances[1]
    # the render on a grey textured background, bigger than the object: a "photo"
    rng = np.random.default_rng(0)
    H, W = inst.height + 40, inst.width + 60
    img = rng.integers(90, 130, (H, W, 3), dtype=np.uint8)
    img[20:20 + inst.height, 30:30 + inst.width][inst.mask] = inst.image[inst.mask]
    Image.fromarray(img).save(root / "photo.png")
    return {"root": root, "net": net, "photo": root / "photo.png", "box": (30, 20, inst.width, inst.height),
            "true_mask": inst.mask}


def test_network_build_stores_the_pose_classifier(tiny):
    clf = load_network_pose(tiny["net"])
    assert (tiny["net"] / POSE_FILE).exists() and clf.bin_rotations.shape == (24, 3, 3)


def test_run_photo_without_mask_or_viewpoint(tiny):
    photo = load_photo(tiny["photo"])
    assert photo.mask_source == "grabcut-border"
    x, y, w, h = tiny["box"]
    inside = photo.mask[y:y + h, x:x + w]
    assert (inside & tiny["true_mask"]).sum() / (inside | tiny["true_mask"]).sum() > 0.8
    assert photo.mask.sum() - inside.sum() < 0.1 * photo.mask.sum()  # little of the background
    aligner = Aligner(tiny["net"])
    res = run_photo(aligner, photo, hypotheses=3, choice="lowest_residual")
    assert len(res.hypotheses) == 3 and all(h.source == "classifier" for h in res.hypotheses)
    assert res.chosen == int(np.nanargmin(res.residuals))
    rep = res.report()
    assert rep["pose"]["rule_name"] == "lowest_residual" and rep["pose"]["rule"].startswith("lowest_residual: highest")
    assert rep["pose"]["hypotheses"][res.chosen]["residual_px"] == pytest.approx(res.reconstruction.residual)
    assert all(h["docking_cost"] > 0 for h in rep["pose"]["hypotheses"])
    # the default rule scores the same measures; its pick is the argmax of its own scores
    comb = run_photo(aligner, photo, hypotheses=3)
    assert comb.rule.name == DEFAULT_CHOICE
    np.testing.assert_allclose(comb.residuals, res.residuals)
    np.testing.assert_allclose(comb.docking_costs, res.docking_costs)
    assert comb.chosen == int(np.argmax(CHOICE_RULES[DEFAULT_CHOICE].scores(
        [h.probability for h in comb.hypotheses], comb.residuals, comb.docking_costs)))
    one = run_photo(aligner, photo, hypotheses=3, threads=1)  # reconstructions in threads: the same result
    assert one.chosen == comb.chosen and np.array_equal(one.residuals, comb.residuals)
    np.testing.assert_array_equal(one.reconstruction.points, comb.reconstruction.points)
    top = run_photo(aligner, photo, hypotheses=3, choice="classifier")
    assert top.chosen == 0  # the classifier's most probable bin comes first
    with pytest.raises(VvnError, match="choice rule"):
        run_photo(aligner, photo, hypotheses=2, choice="nope")
    given = run_photo(Aligner(tiny["net"]), photo, viewpoint=(30.0, 10.0, 0.0))
    assert len(given.hypotheses) == 1 and given.hypotheses[0].source == "given"


def test_choice_rule_scores():
    p, r, c = np.array([0.5, 0.3, 0.2]), np.array([40.0, 20.0, np.nan]), np.array([1.0, 2.0, 1.0])
    low = ChoiceRule("low", residual=1.0).scores(p, r, c)
    np.testing.assert_allclose(low[:2], [-1.0, 0.0])
    assert low[2] == -np.inf  # a failed reconstruction is never kept
    top = ChoiceRule("top", prior=1.0).scores(p, r, c)
    np.testing.assert_allclose(top, np.log(p))
    mix = ChoiceRule("mix", prior=1.0, residual=0.5, docking=2.0).scores(p, r, c)
    np.testing.assert_allclose(mix[:2], [np.log(0.5) - 0.5, np.log(0.3) - 2.0])
    assert int(np.argmax(mix)) == 0 and int(np.argmax(low)) == 1
    assert "log p" in ChoiceRule("mix", prior=1.0, residual=0.5).describe()
    for bad in ((0.0, 0.0, 0.0), (-1.0, 1.0, 0.0), (np.nan, 1.0, 0.0)):
        with pytest.raises(VvnError, match="weights"):
            ChoiceRule("bad", *bad)


def test_photo_inputs():
    img = np.zeros((40, 50, 3), np.uint8)
    img[10:30, 10:40] = 200
    m = np.zeros((40, 50), bool)
    m[10:30, 10:40] = True
    p = photo_from_arrays(img, m, box=(0, 0, 20, 40))
    assert p.mask_source == "given" and p.mask[:, 20:].sum() == 0
    with pytest.raises(VvnError, match="outside"):
        photo_from_arrays(img, None, box=(100, 100, 10, 10))
    with pytest.raises(VvnError, match="flat colour"):
        photo_from_arrays(np.full((40, 50, 3), 7, np.uint8))
    with pytest.raises(VvnError, match="--box"):
        parse_box("1,2,3")
    assert parse_box("1,2,3,4.5") == (1.0, 2.0, 3.0, 4.5)


def test_cli_reconstruct_and_align_a_photo(tiny, tmp_path):
    r = CliRunner().invoke(main, ["reconstruct", str(tiny["net"]), "--image", str(tiny["photo"]), "--out",
                                  str(tmp_path / "R"), "--hypotheses", "2", "--choice", "classifier", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)
    assert s["mask_source"] == "grabcut-border" and len(s["pose"]["hypotheses"]) == 2
    assert s["pose"]["rule_name"] == "classifier" and s["pose"]["chosen"] == 0
    assert (tmp_path / "R" / "pose.json").exists() and (tmp_path / "R" / "reconstruction.ply").exists()
    box = ",".join(str(v) for v in tiny["box"])
    r = CliRunner().invoke(main, ["align", str(tiny["net"]), "--image", str(tiny["photo"]), "--box", box,
                                  "--viewpoint", "30,10,0", "--out", str(tmp_path / "m.npz"), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["mask_source"] == "grabcut-box" and out["pose"]["hypotheses"][0]["source"] == "given"


def test_cli_bad_photo_input(tiny, tmp_path):
    base = ["reconstruct", str(tiny["net"]), "--out", str(tmp_path / "R")]
    r = CliRunner().invoke(main, base + ["--image", str(tiny["photo"]), "--box", "900,900,10,10"])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "outside" in r.output
    flat = tmp_path / "flat.png"
    Image.fromarray(np.full((60, 80, 3), 90, np.uint8)).save(flat)
    r = CliRunner().invoke(main, base + ["--image", str(flat)])
    assert r.exit_code == 2 and "no object" in r.output
    assert not (tmp_path / "R").exists()


def test_eval_align_and_recon_with_a_separate_test_collection(tiny, tmp_path):
    from vvn.collection import load_collection
    from vvn.evaluate.alignment import AlignEvalSettings, evaluate_alignment

    root = tiny["root"]
    st = AlignEvalSettings(build=BuildSettings(k=5), methods=("nn", "vvn", "vvn_pred_pose"), examples=0)
    # out = root: the evaluation's network (out/net, same collection and settings) is the fixture's
    rep = evaluate_alignment(root / "train", root, st, test=root / "test", progress=False)
    assert rep["bins_from"] == "truth" and rep["split"]["test_instances"] >= 3
    assert rep["test"]["test_cameras"].startswith("resected")
    # the same test objects without truth: bins from the estimated cameras
    t = load_collection(root / "test")
    t.instances = [replace(i, truth=None) for i in t.instances]
    save_collection(t, tmp_path / "test_photos")
    rep2 = evaluate_alignment(root / "train", root, st, test=tmp_path / "test_photos", progress=False, overwrite=True)
    assert rep2["bins_from"] == "estimated cameras" and rep2["pairs"] == rep["pairs"]
    v1 = [x for x in rep["methods"]["vvn"] if x is not None]
    assert v1 and all(np.isfinite(v1))
    r = CliRunner().invoke(main, ["eval", "recon", str(root / "train"), "--test", str(tmp_path / "test_photos"),
                                  "--k", "5", "--max-instances", "2", "--methods", "full,no_mirror,flat", "--json",
                                  "-q", "--out", str(root), "--overwrite"])
    assert r.exit_code == 0, r.output
    rr = json.loads(r.output)
    assert rr["instances_without_truth"] == rr["instances"] == 2 and "flat" not in rr["methods"]
    assert rr["methods"]["full"]["depth_extent"] > 0 and rr["methods"]["full"]["residual_px"] > 0
