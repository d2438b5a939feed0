"""The learned descriptor: discriminant projection, training pairs from truth, storage, use in a network."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vvn.errors import VvnError
from vvn.features import make_config
from vvn.features.learned import (
    LEARNED_FILE,
    LearnedProjection,
    LearnedSettings,
    fit_projection,
    learn_projection,
    load_projection,
    training_pairs,
)
from vvn.sources.procedural import make_procedural_collection


def _synthetic(n: int, rng: np.random.Generator, D: int = 16, signal: int = 4):
    """Matching pairs differ by large nuisance in dims >= signal; non-matching also in the signal dims."""
    base = rng.normal(size=(n, D))
    nuis = np.zeros((n, D))
    nuis[:, signal:] = rng.normal(scale=1.5, size=(n, D - signal))
    pa, pb = base, base + nuis
    other = base.copy()
    other[:, :signal] += rng.normal(scale=1.0, size=(n, signal))
    other[:, signal:] += rng.normal(scale=1.5, size=(n, D - signal))
    return pa, pb, base, other


def _separation(da_pos, db_pos, da_neg, db_neg) -> float:
    """Share of (positive, negative) pairs whose positive is closer (an AUC)."""
    p = np.linalg.norm(da_pos - db_pos, axis=1)
    q = np.linalg.norm(da_neg - db_neg, axis=1)
    return float((p[:, None] < q[None, :]).mean())


def test_projection_separates_better_than_the_raw_descriptor():
    rng = np.random.default_rng(0)
    W, ev = fit_projection(*_synthetic(2000, rng), dim=4)
    assert W.shape == (16, 4) and np.all(np.diff(ev) <= 0) and ev[0] > 1
    proj = LearnedProjection(np.zeros(16), W, ev)
    test = _synthetic(500, np.random.default_rng(1))  # held-out draws
    raw = _separation(*test)
    learned = _separation(*(proj.apply(x) for x in test))
    assert raw < 0.75 and learned > raw + 0.15, (raw, learned)
    # the learned directions live in the signal dimensions
    assert np.abs(W[:4]).sum() > 5 * np.abs(W[4:]).sum()


def test_fit_is_deterministic_and_checks_its_input():
    a = fit_projection(*_synthetic(300, np.random.default_rng(2)), dim=3)
    b = fit_projection(*_synthetic(300, np.random.default_rng(2)), dim=3)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    with pytest.raises(VvnError, match="dim"):
        fit_projection(*_synthetic(50, np.random.default_rng(2)), dim=17)
    with pytest.raises(VvnError, match="pairs"):
        fit_projection(np.zeros((1, 4)), np.zeros((1, 4)), np.zeros((5, 4)), np.zeros((5, 4)), dim=2)


def test_apply_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(3)
    W, ev = fit_projection(*_synthetic(300, rng), dim=5)
    proj = LearnedProjection(rng.normal(size=16), W, ev, {"backend": "sift"}, {"dim": 5}, {"class": "x"})
    y = proj.apply(rng.normal(size=(7, 16)))
    assert y.shape == (7, 5) and y.dtype == np.float32 and np.allclose(np.linalg.norm(y, axis=1), 1, atol=1e-5)
    proj.save(tmp_path / "p.npz")
    back = load_projection(tmp_path / "p.npz")
    assert back.digest == proj.digest and back.info == {"class": "x"} and back.base == {"backend": "sift"}
    x = rng.normal(size=(4, 16))
    assert np.array_equal(back.apply(x), proj.apply(x))
    with pytest.raises(VvnError, match=r"\(M, 16\)"):
        proj.apply(np.zeros((3, 8)))
    with pytest.raises(VvnError, match="no learned descriptor"):
        load_projection(tmp_path)
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(VvnError, match="unreadable"):
        load_projection(tmp_path / "bad.npz")


@pytest.mark.parametrize("kw", [{"dim": 0}, {"max_angle": 0}, {"neg_min": 3, "neg_max": 2}, {"reg": -1},
                                {"negatives": 1.5}, {"mining": "easy"}])
def test_bad_settings(kw):
    with pytest.raises(VvnError):
        LearnedSettings(**kw)


def test_feature_config_with_a_projection(tmp_path):
    from vvn.features import FeatureConfig, update_collection_features

    base = make_config("sift", 8)
    D = 128
    rng = np.random.default_rng(4)
    proj = LearnedProjection(np.zeros(D), np.linalg.qr(rng.normal(size=(D, 16)))[0], np.ones(16), base.record())
    cfg = replace(base, learned=proj)
    rec = cfg.record()
    assert rec["learned"] == {"sha256": proj.digest, "dim": 16} and cfg.base() == base
    img = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    m = np.zeros((60, 80), bool)
    m[10:50, 10:70] = True
    f0, f1 = base.extract(img, m), cfg.extract(img, m)
    assert f1.descriptors.shape == (len(f0), 16)
    assert np.allclose(f1.descriptors, proj.apply(f0.descriptors))
    assert FeatureConfig.from_record(rec, learned=proj).record() == rec
    with pytest.raises(VvnError, match="learned descriptor"):
        FeatureConfig.from_record(rec)
    other = LearnedProjection(np.zeros(D), proj.matrix[:, ::-1], np.ones(16), base.record())
    with pytest.raises(VvnError, match="reproduced"):
        FeatureConfig.from_record(rec, learned=other)
    with pytest.raises(VvnError, match="trained on features"):
        replace(make_config("sift", 4), learned=proj)
    with pytest.raises(VvnError, match="not cached"):
        update_collection_features(tmp_path, cfg)


@pytest.fixture(scope="module")
def cars():
    c = make_procedural_collection("car", 8, seed=5, progress=False)
    c.instances = [replace(i, camera=i.truth.camera) for i in c.instances]  # cameras are not what is tested
    return c


def _features(col, config):
    out = {}
    for inst in col.instances:
        out[inst.id] = config.extract(inst.image, inst.mask)
        m = col.mirrored(inst)
        out[m.id] = config.extract(m.image, m.mask)
    return out


def test_training_pairs_come_from_truth_across_models(cars):
    config = make_config("sift", 8)
    feats = _features(cars, config)
    st = LearnedSettings(max_angle=180, pairs_per_object=3, points_per_pair=20, negatives=2)
    s = training_pairs(cars, feats, st)
    assert s.info["positives"] == len(s.pos_a) > 50 and len(s.neg_a) == s.info["negatives"] <= 2 * len(s.pos_a)
    assert s.info["models"] == 8 and s.info["objects"] == 16
    # matching pairs are closer in descriptor space than the near non-matching ones, on average
    dp = np.linalg.norm(s.pos_a - s.pos_b, axis=1).mean()
    dn = np.linalg.norm(s.neg_a - s.neg_b, axis=1).mean()
    assert dp < dn
    again = training_pairs(cars, feats, st)
    assert np.array_equal(again.pos_b, s.pos_b) and np.array_equal(again.neg_b, s.neg_b)
    hard = training_pairs(cars, feats, replace(st, mining="hard"))
    assert np.array_equal(hard.pos_b, s.pos_b)  # same points, harder negatives: nearer in descriptor space
    assert np.linalg.norm(hard.neg_a - hard.neg_b, axis=1).mean() < dn
    other = training_pairs(cars, feats, replace(st, seed=1))
    assert not (len(other.pos_b) == len(s.pos_b) and np.array_equal(other.pos_b, s.pos_b))
    proj = learn_projection(cars, feats, config.record(), replace(st, dim=16))
    assert proj.dim == 16 and proj.base == config.record() and proj.info["positives"] == s.info["positives"]
    no_truth = replace(cars, instances=[replace(cars.instances[0], truth=None)] + cars.instances[1:])
    with pytest.raises(VvnError, match="no ground truth"):
        training_pairs(no_truth, feats, st)
    with pytest.raises(VvnError, match="too few"):
        training_pairs(cars, feats, replace(st, max_angle=0.001))


def test_network_built_with_a_learned_descriptor(cars, tmp_path):
    from vvn.collection import save_collection
    from vvn.network.align import Aligner
    from vvn.network.build import BuildSettings, build_network
    from vvn.network.model import load_network, read_network_settings

    d = save_collection(cars, tmp_path / "C")
    st = LearnedSettings(dim=24, max_angle=180, pairs_per_object=3, points_per_pair=20)
    net = build_network(d, tmp_path / "net", BuildSettings(k=4, learned=st), progress=False)
    proj = load_projection(net)
    assert (net / LEARNED_FILE).is_file() and proj.dim == 24 and proj.info["models"] == 8
    s = read_network_settings(net)
    assert s["features"]["learned"]["sha256"] == proj.digest and s["learned"] == {"train": st.to_json()}
    network = load_network(net)
    assert network.descriptors.shape[1] == 24
    al = Aligner(net)
    inst = cars.instances[0]
    f = al.features(inst.image, inst.mask)
    assert f.descriptors.shape[1] == 24
    assert np.allclose(f.descriptors, network.descriptors[network.offsets[0]:network.offsets[1]], atol=1e-5)
    a = al.align_one(inst.image, inst.mask, inst.camera.R)
    assert np.isfinite(a.location).any()
    # the same settings resume; the projection is deterministic (a second build gives the same file)
    build_network(d, net, BuildSettings(k=4, learned=st), progress=False)
    net2 = build_network(d, tmp_path / "net2", BuildSettings(k=4, learned=st), progress=False, precompute=False)
    assert load_projection(net2).digest == proj.digest
    # another network may use it (e.g. on a class it never saw), and other settings are refused
    net3 = build_network(d, tmp_path / "net3", BuildSettings(k=4, learned_from=str(net)), progress=False,
                         precompute=False)
    assert load_projection(net3).digest == proj.digest
    with pytest.raises(VvnError, match="other settings"):
        build_network(d, net, BuildSettings(k=4), progress=False)
    with pytest.raises(VvnError, match="no learned descriptor"):
        build_network(d, tmp_path / "net4", BuildSettings(k=4, learned_from=str(tmp_path / "nowhere")), progress=False)
    with pytest.raises(VvnError, match="not both"):
        BuildSettings(learned=st, learned_from=str(net))
    (net / LEARNED_FILE).unlink()
    with pytest.raises(VvnError, match="missing"):
        build_network(d, net, BuildSettings(k=4, learned=st), progress=False)
