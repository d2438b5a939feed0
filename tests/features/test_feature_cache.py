"""Per-collection feature cache: layout, mirrors, reuse, invalidation, errors, worker processes."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from vvn.collection import read_manifest, save_collection
from vvn.errors import VvnError
from vvn.features import (
    FeatureConfig,
    DEFAULT_STRIDE,
    RENDER_STRIDE,
    THIN_POINTS,
    THIN_STRIDE,
    cached_config,
    collection_stride,
    compute_collection_features,
    default_stride,
    extract_features,
    features_dir,
    grid_size,
    load_collection_features,
    load_features,
    make_config,
    object_points,
    update_collection_features,
)
from vvn.sources.procedural import make_procedural_collection

from feature_synth import weights  # noqa: F401 (pytest fixtures)


@pytest.fixture
def col_dir(toy_collection, tmp_path):
    return save_collection(toy_collection, tmp_path / "col")


def _mtimes(d):
    return {f.name: f.stat().st_mtime_ns for f in d.glob("*.npz")}


def test_layout_and_values(col_dir, toy_collection):
    out = compute_collection_features(col_dir, make_config("sift", 8), progress=False)
    assert out == features_dir(col_dir, "sift", 8) == col_dir / "features" / "sift-s8"
    ids = [i.id for i in toy_collection.instances]
    assert sorted(f.name for f in out.glob("*.npz")) == sorted(f"{i}.npz" for i in ids + [i + "~m" for i in ids])
    assert not list(out.glob(".*"))  # no temporary files left
    meta = json.loads((out / "settings.json").read_text())
    assert meta["record"]["backend"] == "sift" and meta["record"]["stride"] == 8 and meta["record"]["height"] == 150
    inst = toy_collection.instances[1]
    f = load_features(col_dir, inst.id, "sift", 8)
    g = extract_features(inst.image, inst.mask, "sift", 8)
    np.testing.assert_array_equal(f.positions, g.positions)
    np.testing.assert_array_equal(f.descriptors, g.descriptors)
    assert f.scale == g.scale and f.size == g.size and np.array_equal(f.offset, g.offset)
    m = load_features(col_dir, inst.id + "~m", "sift", 8)
    gm = extract_features(toy_collection.mirrored(inst).image, toy_collection.mirrored(inst).mask, "sift", 8)
    np.testing.assert_array_equal(m.descriptors, gm.descriptors)
    allf = load_collection_features(col_dir, "sift", 8)
    assert len(allf) == 2 * len(ids) and allf[inst.id].positions.shape == f.positions.shape


def test_reuse_and_invalidation(col_dir, toy_collection):
    r1 = update_collection_features(col_dir, make_config("sift", 8), progress=False)
    assert len(r1.computed) == 8 and r1.reused == 0
    out = r1.path
    before = _mtimes(out)
    r2 = update_collection_features(col_dir, make_config("sift", 8), progress=False)
    assert r2.computed == () and r2.reused == 8 and _mtimes(out) == before
    # a setting changes: everything is recomputed, and the stored settings follow
    r3 = update_collection_features(col_dir, make_config("sift", 8, size=7.0), progress=False)
    assert len(r3.computed) == 8
    assert json.loads((out / "settings.json").read_text())["record"]["settings"]["size"] == 7.0
    # another stride is another directory, the first is untouched
    r4 = update_collection_features(col_dir, make_config("sift", 4, size=7.0), progress=False)
    assert r4.path.name == "sift-s4" and len(r4.computed) == 8
    assert update_collection_features(col_dir, make_config("sift", 8, size=7.0), progress=False).computed == ()


def test_changed_and_removed_instances(col_dir, toy_collection):
    update_collection_features(col_dir, make_config("sift", 8), progress=False)
    first, last = toy_collection.instances[0], toy_collection.instances[-1]
    # edit the collection in place (save_collection(overwrite=True) replaces the whole directory)
    Image.fromarray(255 - first.image).save(col_dir / f"images/{first.id}.png")
    manifest = json.loads((col_dir / "manifest.json").read_text())
    manifest["instances"] = [e for e in manifest["instances"] if e["id"] != last.id]
    (col_dir / "manifest.json").write_text(json.dumps(manifest))
    r = update_collection_features(col_dir, make_config("sift", 8), progress=False)
    assert sorted(r.computed) == sorted([first.id, first.id + "~m"])
    assert r.reused == 4 and r.removed == 2
    assert not (r.path / f"{last.id}.npz").exists() and not (r.path / f"{last.id}~m.npz").exists()


def test_no_mirrors_and_existing_mirrors(col_dir, toy_collection, tmp_path):
    r = update_collection_features(col_dir, make_config("sift", 8), mirrors=False, progress=False)
    assert len(r.computed) == 4 and not list(r.path.glob("*~m.npz"))
    # a collection that already holds a mirrored instance: its mirror (the original) is not duplicated
    col = toy_collection
    col.instances = [col.instances[0], col.mirrored(col.instances[0])]
    d = save_collection(col, tmp_path / "withmirror")
    r = update_collection_features(d, make_config("sift", 8), progress=False)
    assert sorted(r.computed) == sorted([col.instances[0].id, col.instances[0].id + "~m"])


def test_load_errors(col_dir):
    with pytest.raises(VvnError, match="no sift features at stride 8.*vvn features"):
        load_features(col_dir, "m0_v000", "sift", 8)
    update_collection_features(col_dir, make_config("sift", 8), progress=False, mirrors=False)
    with pytest.raises(VvnError, match="'nope'"):
        load_features(col_dir, "nope", "sift", 8)
    with pytest.raises(VvnError, match="bad instance id"):
        load_features(col_dir, "../x", "sift", 8)
    # settings.json rewritten by a run with other settings that was interrupted: stale files refuse to load
    d = features_dir(col_dir, "sift", 8)
    meta = json.loads((d / "settings.json").read_text())
    meta["digest"] = "0" * 64
    (d / "settings.json").write_text(json.dumps(meta))
    with pytest.raises(VvnError, match="other settings"):
        load_features(col_dir, "m0_v000", "sift", 8)
    (d / "m0_v000.npz").write_bytes(b"garbage")
    with pytest.raises(VvnError, match="unreadable"):
        load_features(col_dir, "m0_v000", "sift", 8)
    # ... and the next run repairs it: settings.json rewritten, only the broken file recomputed
    r = update_collection_features(col_dir, make_config("sift", 8), progress=False, mirrors=False)
    assert r.computed == ("m0_v000",) and r.reused == 3
    load_features(col_dir, "m0_v000", "sift", 8)


def test_bad_settings_and_weights(col_dir, tmp_path, monkeypatch):
    monkeypatch.delenv("VVN_MOBILENET_WEIGHTS", raising=False)
    with pytest.raises(VvnError, match="VVN_MOBILENET_WEIGHTS"):
        update_collection_features(col_dir, make_config("mobilenet", 8), progress=False)
    with pytest.raises(VvnError, match="no such file"):
        update_collection_features(col_dir, make_config("mobilenet", 8, weights=tmp_path / "x.tflite"), progress=False)
    with pytest.raises(VvnError, match="workers"):
        update_collection_features(col_dir, make_config("sift", 8), workers=0, progress=False)
    with pytest.raises(VvnError, match="not a collection"):
        update_collection_features(tmp_path / "nothing", make_config("sift", 8), progress=False)
    assert not (col_dir / "features").exists()  # nothing written on a user error


def test_mobilenet_and_workers(col_dir, weights, monkeypatch):
    monkeypatch.setenv("VVN_MOBILENET_WEIGHTS", str(weights))
    r1 = update_collection_features(col_dir, make_config("mobilenet", 8), mirrors=False, progress=False)
    meta = json.loads((r1.path / "settings.json").read_text())
    assert len(meta["record"]["weights_sha256"]) == 64 and len(r1.computed) == 4
    one = load_collection_features(col_dir, "mobilenet", 8)
    # the same with two worker processes, into a fresh directory: identical bytes
    for f in r1.path.glob("*.npz"):
        f.unlink()
    r2 = update_collection_features(col_dir, make_config("mobilenet", 8), mirrors=False, workers=2, progress=False)
    assert sorted(r2.computed) == sorted(one)
    two = load_collection_features(col_dir, "mobilenet", 8)
    for k in one:
        np.testing.assert_array_equal(one[k].descriptors, two[k].descriptors)


@pytest.mark.parametrize("source, stride", [("procedural", RENDER_STRIDE), ("cad", RENDER_STRIDE), ("coco", DEFAULT_STRIDE),
                                            ("pascal", DEFAULT_STRIDE), (None, DEFAULT_STRIDE)])
def test_default_stride_follows_the_collection_kind(toy_collection, tmp_path, source, stride):
    # renders get the finer grid (session 20), photographs and collections of unknown origin the paper's 8
    assert (RENDER_STRIDE, DEFAULT_STRIDE) == (6, 8)
    meta = {} if source is None else {"source": source}
    assert collection_stride(meta) == stride
    d = save_collection(replace(toy_collection, meta=meta), tmp_path / "col")
    assert default_stride(d) == stride
    # every stride-less entry point reads and writes that stride's cache
    out = compute_collection_features(d, mirrors=False, progress=False)
    assert out == features_dir(d) == d / "features" / f"sift-s{stride}"
    assert cached_config(d) == make_config("sift", stride)
    inst = toy_collection.instances[0]
    f = load_features(d, inst.id)
    assert f.stride == stride
    np.testing.assert_array_equal(f.positions, extract_features(inst.image, inst.mask, "sift", stride).positions)
    assert set(load_collection_features(d)) == {i.id for i in toy_collection.instances}
    with pytest.raises(VvnError, match="not a collection directory"):
        default_stride(tmp_path / "nowhere")


def test_thin_renders_get_the_finer_grid(tmp_path):
    # session 21: renders whose objects hold fewer than THIN_POINTS grid points at stride 6 (chairs)
    # get stride 3; cars keep 6; photographs keep the paper's 8 whatever their shape
    assert (THIN_STRIDE, THIN_POINTS) == (3, 300)
    chairs = make_procedural_collection("chair", 4, seed=3, progress=False)
    cars = make_procedural_collection("car", 4, seed=3, progress=False)
    d = save_collection(chairs, tmp_path / "chairs")
    n = object_points(d)
    counts = [grid_size(i.mask, RENDER_STRIDE) for i in chairs.instances]
    assert n == float(np.median(counts)) < THIN_POINTS  # all 4 instances read
    assert object_points(d, sample=1) == counts[0]
    assert default_stride(d) == THIN_STRIDE
    assert compute_collection_features(d, mirrors=False, progress=False) == d / "features" / "sift-s3"
    assert load_features(d, chairs.instances[0].id).stride == 3
    c = save_collection(cars, tmp_path / "cars")
    assert object_points(c) >= THIN_POINTS and default_stride(c) == RENDER_STRIDE
    p = save_collection(replace(chairs, meta={"source": "pascal"}), tmp_path / "photos")
    assert default_stride(p) == DEFAULT_STRIDE
    assert collection_stride({"source": "cad"}, THIN_POINTS - 1) == THIN_STRIDE
    assert collection_stride({"source": "cad"}, THIN_POINTS) == collection_stride({"source": "cad"}) == RENDER_STRIDE
    # a rewritten manifest is read again (the count is remembered per manifest, not per path)
    save_collection(cars, tmp_path / "chairs", overwrite=True)
    assert default_stride(d) == RENDER_STRIDE
    # a missing mask is named
    e = read_manifest(c)["instances"][0]
    (c / e["mask"]).unlink()
    (c / "manifest.json").write_text((c / "manifest.json").read_text() + " ")  # a new manifest: counted again
    with pytest.raises(VvnError, match=e["mask"].split("/")[-1]):
        default_stride(c)


def test_cached_config_and_from_record(col_dir):
    # nothing cached: the defaults; cached with other settings: those settings
    assert cached_config(col_dir) == make_config()
    update_collection_features(col_dir, make_config("sift", 4, size=7.0), mirrors=False, progress=False)
    got = cached_config(col_dir, "sift", 4)
    assert got == make_config("sift", 4, size=7.0) and got != make_config("sift", 4)
    assert FeatureConfig.from_record(got.record()) == got
    with pytest.raises(VvnError, match="malformed"):
        FeatureConfig.from_record({"backend": "sift"})
    with pytest.raises(TypeError, match="FeatureConfig"):
        update_collection_features(col_dir, "sift", progress=False)
