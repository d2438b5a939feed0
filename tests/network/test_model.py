"""Tests of vvn.network.model: storage of a network."""

from __future__ import annotations

import json

import numpy as np
import pytest
from net_objects import synthetic_objects

from vvn.errors import VvnError
from vvn.network.build import BuildSettings, build_graph
from vvn.network.model import load_network, save_network


def test_save_load_round_trip(tmp_path):
    objs = synthetic_objects(5, seed=7)
    net = build_graph(objs, BuildSettings(k=2), progress=False, extra_settings={"collection": "/x"})
    out = save_network(net, tmp_path / "net")
    back = load_network(out)
    assert back.object_ids == net.object_ids
    for name in ("offsets", "positions", "rotations", "boxes", "pairs", "edge_src", "edge_dst", "edge_cost",
                 "viewpoints", "sizes"):
        assert np.array_equal(getattr(back, name), getattr(net, name)), name
    assert np.array_equal(np.asarray(back.descriptors), net.descriptors)
    np.testing.assert_array_equal(back.keypoints, net.keypoints)
    assert back.settings["collection"] == "/x" and back.alpha == net.alpha
    assert not list(tmp_path.glob(".net.partial-*"))
    with pytest.raises(VvnError, match="already exists"):
        save_network(net, out)
    save_network(net, out, overwrite=True)


def test_load_errors(tmp_path):
    with pytest.raises(VvnError, match="settings.json"):
        load_network(tmp_path)
    (tmp_path / "settings.json").write_text("{not json")
    with pytest.raises(VvnError, match="corrupt"):
        load_network(tmp_path)
    (tmp_path / "settings.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(VvnError, match="not a vvn-network"):
        load_network(tmp_path)



@pytest.mark.parametrize("name", ["nodes.npz", "descriptors.npy", "edges.npz"])
def test_a_corrupted_network_file_is_named(tmp_path, name):
    """Every graph file's SHA-256 is in settings.json; a flipped byte is an error naming the file."""
    objs = synthetic_objects(4, seed=1)
    out = save_network(build_graph(objs, BuildSettings(k=2), progress=False), tmp_path / "net")
    st = json.loads((out / "settings.json").read_text())
    assert set(st["sha256"]) == {"nodes.npz", "descriptors.npy", "edges.npz"} and len(st["graph_sha256"]) == 64
    p = out / name
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, one byte different
    p.write_bytes(bytes(data))
    with pytest.raises(VvnError, match=rf"{name}: network .* is corrupt \(checksum mismatch\)"):
        load_network(out)


def test_graph_fingerprint_matches_the_precompute(tmp_path):
    objs = synthetic_objects(4, seed=2)
    net = build_graph(objs, BuildSettings(k=2), progress=False)
    out = save_network(net, tmp_path / "net")
    back = load_network(out)
    assert back.settings["graph_sha256"] == back.graph().fingerprint()
