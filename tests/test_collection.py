from __future__ import annotations

import json

import numpy as np
import pytest

from vvn.collection import Camera, load_collection, mirror_instance, save_collection, update_cameras
from vvn.errors import VvnError
from vvn.geometry.rotations import viewpoint_to_rotation

from toydata import make_toy_collection


def _same_instance(a, b):
    assert a.id == b.id and a.source_id == b.source_id and a.mirrored == b.mirrored
    assert np.array_equal(a.image, b.image) and np.array_equal(a.mask, b.mask)
    assert np.array_equal(a.keypoints, b.keypoints, equal_nan=True)
    assert (a.camera is None) == (b.camera is None)
    if a.truth is not None:
        ta, tb = a.truth, b.truth
        assert np.array_equal(ta.camera.R, tb.camera.R) and ta.camera.s == tb.camera.s
        assert np.array_equal(ta.camera.t, tb.camera.t)
        assert (ta.azimuth, ta.elevation, ta.theta) == (tb.azimuth, tb.elevation, tb.theta)
        assert np.array_equal(ta.keypoints_3d, tb.keypoints_3d, equal_nan=True)
        assert np.array_equal(ta.visible_points, tb.visible_points, equal_nan=True)
        assert np.array_equal(ta.surface_samples, tb.surface_samples)


def test_round_trip_is_exact(tmp_path, toy_collection):
    out = save_collection(toy_collection, tmp_path / "C")
    back = load_collection(out)
    assert back.class_name == "toy" and back.keypoint_names == toy_collection.keypoint_names
    assert back.mirror_pairs == toy_collection.mirror_pairs and back.meta == toy_collection.meta
    for a, b in zip(toy_collection.instances, back.instances, strict=True):
        _same_instance(a, b)


def test_save_refuses_existing_and_leaves_no_partial(tmp_path, toy_collection, monkeypatch):
    out = tmp_path / "C"
    save_collection(toy_collection, out)
    with pytest.raises(VvnError, match="already exists"):
        save_collection(toy_collection, out)
    # an interrupted write leaves neither a partial DIR nor a temp directory
    import vvn.collection as mod

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(mod.vio, "write_json", boom)
    with pytest.raises(KeyboardInterrupt):
        save_collection(toy_collection, tmp_path / "D")
    assert not (tmp_path / "D").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["C"]


def test_overwrite_replaces(tmp_path):
    save_collection(make_toy_collection(3), tmp_path / "C")
    save_collection(make_toy_collection(2, seed=1), tmp_path / "C", overwrite=True)
    assert len(load_collection(tmp_path / "C")) == 2


def test_bad_manifest_errors_name_the_file(tmp_path, toy_collection):
    out = save_collection(toy_collection, tmp_path / "C")
    with pytest.raises(VvnError, match="manifest.json: missing"):
        load_collection(tmp_path)
    (out / "manifest.json").write_text("{not json")
    with pytest.raises(VvnError, match="corrupt manifest"):
        load_collection(out)
    (out / "manifest.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(VvnError, match="not a vvn-collection"):
        load_collection(out)


def test_missing_image_is_named(tmp_path, toy_collection):
    out = save_collection(toy_collection, tmp_path / "C")
    victim = toy_collection.instances[1].id
    (out / "images" / f"{victim}.png").unlink()
    with pytest.raises(VvnError, match=f"{victim}.png: missing"):
        load_collection(out)


def test_empty_mask_rejected(tmp_path, toy_collection):
    from dataclasses import replace

    bad = toy_collection.instances[0]
    toy_collection.instances[0] = replace(bad, mask=np.zeros_like(bad.mask))
    with pytest.raises(VvnError, match=f"instance {bad.id}: empty mask"):
        save_collection(toy_collection, tmp_path / "C")


def test_mirror_is_consistent_and_involutive(toy_collection):
    perm = toy_collection.mirror_permutation()
    assert list(perm) == [1, 0, 2, 4, 3]
    for inst in toy_collection.instances:
        m = mirror_instance(inst, perm)
        assert m.id == inst.id + "~m" and m.mirrored
        # mirrored truth still explains the mirrored keypoints
        vis = m.visible()
        proj = m.truth.camera.project(m.truth.keypoints_3d[vis])
        assert np.allclose(proj, m.keypoints[vis], atol=1e-9)
        assert np.isclose(np.linalg.det(m.truth.camera.R), 1.0)
        # the same visible surface, mirrored: depth maps are mirror images
        assert np.allclose(m.truth.depth, inst.truth.depth[:, ::-1], equal_nan=True, atol=1e-5)
        # viewpoint of the mirror is (-az, el, -theta)
        assert np.isclose((m.truth.azimuth + inst.truth.azimuth) % 360, 0, atol=1e-6) or np.isclose(
            (m.truth.azimuth + inst.truth.azimuth) % 360, 360, atol=1e-6)
        assert np.isclose(m.truth.theta, -inst.truth.theta, atol=1e-6)
        back = mirror_instance(m, perm)
        assert back.id == inst.id and not back.mirrored
        assert np.allclose(back.keypoints, inst.keypoints, equal_nan=True)
        assert np.allclose(back.truth.camera.R, inst.truth.camera.R)
        assert np.array_equal(back.image, inst.image)


def test_update_cameras_round_trip(tmp_path, toy_collection):
    out = save_collection(toy_collection, tmp_path / "C")
    cam = Camera(viewpoint_to_rotation(10, 20, 3), 2.5, [1.0, 2.0])
    update_cameras(out, {toy_collection.instances[0].id: cam})
    back = load_collection(out)
    assert np.array_equal(back.instances[0].camera.R, cam.R) and back.instances[0].camera.s == 2.5
    assert back.instances[1].camera is None
    with pytest.raises(VvnError, match="unknown instance"):
        update_cameras(out, {"nope": cam})


def test_camera_frame_round_trip():
    """``from_camera_frame`` inverts ``to_camera_frame`` (pixels and pixel-unit depth back to the object frame)."""
    cam = Camera(viewpoint_to_rotation(30, 15, -5), 3.5, [40.0, -7.0])
    X = np.random.default_rng(0).normal(size=(20, 3))
    P = cam.to_camera_frame(X)
    assert np.allclose(cam.from_camera_frame(P), X)
    assert np.allclose(P[:, :2], cam.project(X)) and np.allclose(P[:, 2], cam.s * cam.depth(X))


def test_camera_validation():
    with pytest.raises(VvnError):
        Camera(np.eye(3), 0.0, [0, 0])
    with pytest.raises(VvnError):
        Camera(np.full((3, 3), np.nan), 1.0, [0, 0])


def test_leftover_of_a_killed_save_is_removed_by_the_next(tmp_path, toy_collection):
    """A SIGKILL'ed `collection make` leaves a hidden partial folder; the next save of the same output removes it."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import os, signal\n"
        "from toydata import make_toy_collection\n"
        "import vvn.collection as mod\n"
        "mod.vio.write_json = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)\n"
        f"mod.save_collection(make_toy_collection(3), {str(tmp_path / 'C')!r})\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path[:1] + [str(Path(__file__).parent)] + sys.path))
    r = subprocess.run([sys.executable, "-c", code], env=env)
    assert r.returncode == -signal.SIGKILL
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(".C.") and left[0].endswith(".partial")
    save_collection(toy_collection, tmp_path / "C")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["C"]


def test_subset_and_of_sources_keep_the_class_and_add_meta(toy_collection):
    col = toy_collection
    first = col.source_ids[0]
    sub = col.of_sources([first])
    assert sub.class_name == col.class_name and sub.keypoint_names == col.keypoint_names
    assert sub.mirror_pairs == col.mirror_pairs
    assert [i.id for i in sub.instances] == [i.id for i in col.instances if i.source_id == first]
    assert sub.meta == col.meta
    picked = col.subset(reversed(col.instances[:2]), split="train")
    assert [i.id for i in picked.instances] == [col.instances[1].id, col.instances[0].id]
    assert picked.meta == dict(col.meta, split="train") and "split" not in col.meta
