"""``vvn features``: computes and caches, reports reuse, and turns user errors into exit code 2."""

from __future__ import annotations

from dataclasses import replace

from click.testing import CliRunner

from vvn.cli import main
from vvn.collection import save_collection
from vvn.features import load_features

from toydata import SHARED, make_toy_collection


def _run(*args, env=None):
    return CliRunner().invoke(main, [str(a) for a in args], env=env)


def test_features_sift_then_cached(tmp_path):
    d = save_collection(make_toy_collection(3), tmp_path / "C")
    r = _run("features", d, "--backend", "sift", "--stride", "8", "-q")
    assert r.exit_code == 0, r.output
    assert "6 computed, 0 cached" in r.output
    r = _run("features", d, "-q")
    assert r.exit_code == 0 and "0 computed, 6 cached" in r.output
    r = _run("features", d, "-q", "--sift-size", "7", "--no-mirrors")
    assert r.exit_code == 0 and "3 computed, 0 cached, 3 stale removed" in r.output
    assert load_features(d, "m0_v000").settings["settings"]["size"] == 7.0


def test_features_default_stride_by_collection_kind(tmp_path):
    # renders: stride 6 (session 20); photographs and unknown origin: the paper's 8; --stride always wins
    col = make_toy_collection(2)
    d = save_collection(replace(col, meta={"source": "procedural"}), tmp_path / "R")
    r = _run("features", d, "-q", "--no-mirrors")
    assert r.exit_code == 0 and "2 computed" in r.output and "sift-s6" in r.output, r.output
    assert load_features(d, "m0_v000").stride == 6
    r = _run("features", d, "-q", "--no-mirrors", "--stride", "8")
    assert r.exit_code == 0 and "sift-s8" in r.output and "2 computed" in r.output, r.output
    p = save_collection(replace(col, meta={"source": "coco"}), tmp_path / "P")
    r = _run("features", p, "-q", "--no-mirrors")
    assert r.exit_code == 0 and "sift-s8" in r.output, r.output


def test_features_mobilenet_weights(tmp_path):
    d = save_collection(make_toy_collection(2), tmp_path / "C")
    w = SHARED / "models" / "mobilenet_v2_1.0_224_quant.tflite"
    r = _run("features", d, "--backend", "mobilenet", "--weights", w, "-q", "--sampling", "offsets")
    assert r.exit_code == 0, r.output
    assert load_features(d, "m1_v001~m", "mobilenet", 8).descriptors.shape[1] == 32 + 96
    r = _run("features", d, "--backend", "mobilenet", "-q", env={"VVN_MOBILENET_WEIGHTS": str(w)})
    assert r.exit_code == 0 and "4 computed" in r.output  # sampling changed back to the default


def test_features_errors(tmp_path):
    d = save_collection(make_toy_collection(2), tmp_path / "C")
    r = _run("features", d, "--backend", "mobilenet", "--weights", tmp_path / "none.tflite")
    assert r.exit_code == 2 and "vvn: error: mobilenet weights" in r.output and "none.tflite" in r.output
    r = _run("features", d, "--backend", "mobilenet", env={"VVN_MOBILENET_WEIGHTS": ""})
    assert r.exit_code == 2 and "VVN_MOBILENET_WEIGHTS" in r.output
    r = _run("features", d, "--sampling", "offsets")
    assert r.exit_code == 2 and "does not apply" in r.output
    r = _run("features", tmp_path / "missing")
    assert r.exit_code == 2 and "not a collection directory" in r.output
