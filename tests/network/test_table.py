"""The on-disk table: row blocks equal the table, chunks are plain zarr v3, test time reads only docking blocks."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import zarr

from vvn.errors import VvnError
from vvn.network.geodesics import align, align_dijkstra, compare_alignments, dense_table
from vvn.network.graph import PointGraph
from vvn.network.synthetic import synthetic_docking, synthetic_network
from vvn.network.precompute import precompute_table
from vvn.network.table import GeodesicTable, TableLayout


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    rng = np.random.default_rng(0)
    sizes = [5, 0, 9, 7, 3, 8]
    offsets = np.r_[0, np.cumsum(sizes)]
    V = int(offsets[-1])
    g = PointGraph.from_edges(offsets, rng.integers(0, V, 90), rng.integers(0, V, 90), rng.uniform(0.1, 1, 90))
    pos = rng.uniform(0, 50, (V, 2))
    out = tmp_path_factory.mktemp("store") / "t"
    table = precompute_table(g, out, positions=pos, progress=False).table
    return g, pos, table


def test_rows_equal_the_dense_table(small):
    g, pos, table = small
    D, P = dense_table(g)
    assert table.n_objects == 6 and table.n_nodes == g.n_nodes
    assert table.index_dtype == np.int16
    assert table.graph_sha256 == g.fingerprint()
    for i in range(g.n_objects):
        Di, Pi = table.rows(i)
        a, b = g.offsets[i], g.offsets[i + 1]
        assert Di.shape == (b - a, 6)
        assert np.array_equal(Di, D[a:b]) and np.array_equal(Pi, P[a:b])
    Dd, Pd = table.to_dense()
    assert np.array_equal(Dd, D) and np.array_equal(Pd, P)
    nodes = np.array([20, 3, 3, 0, 31])
    Dn, Pn = table.node_rows(nodes)
    assert np.array_equal(Dn, D[nodes]) and np.array_equal(Pn, P[nodes])
    assert np.array_equal(table.positions, pos)


def test_chunks_are_plain_zarr_v3(small):
    g, pos, table = small
    root = zarr.open_group(table.path / "table.zarr", mode="r")
    assert root.metadata.zarr_format == 3
    assert np.array_equal(root["offsets"][:], g.offsets)
    D, P = dense_table(g)
    for i in (0, 2, 5):
        a, b = g.offsets[i], g.offsets[i + 1]
        assert np.array_equal(root[f"rows/{i:05d}/distance"][:], D[a:b])  # zarr's own read path
        assert np.array_equal(root[f"rows/{i:05d}/index"][:], P[a:b])
    assert "columns" not in root  # scratch removed once complete
    assert not (table.path / "graph").exists() and not (table.path / "done").exists()
    attrs = root.attrs["vvn_table"]
    assert attrs["complete"] is True and attrs["objects"] == 6


def test_test_time_reads_only_the_docking_blocks(tmp_path):
    net = synthetic_network(30, 12, k=5, seed=2)
    out = tmp_path / "t"
    table = precompute_table(net.graph, out, positions=net.positions, progress=False).table
    edges, dock = synthetic_docking(net, 7, docking=4)
    used = set(np.unique(net.graph.object_of(edges.nodes)).tolist())
    # remove every other object's row blocks: alignment must not need them
    for i in range(30):
        if i not in used:
            shutil.rmtree(out / "table.zarr" / "rows" / f"{i:05d}")
    fast = align(GeodesicTable.open(out), edges)
    ref = align_dijkstra(net.graph, edges, positions=net.positions)
    assert compare_alignments(fast, ref)["identical"]
    missing = next(i for i in range(30) if i not in used)
    with pytest.raises(VvnError, match=f"distance of object {missing} is missing"):
        table.rows(missing)


def test_open_rejects_what_is_not_a_finished_table(tmp_path, small):
    g, _, table = small
    with pytest.raises(VvnError, match="not a geodesic table"):
        GeodesicTable.open(tmp_path / "nothing")
    zarr.open_group(tmp_path / "foreign" / "table.zarr", mode="w").attrs["x"] = 1
    with pytest.raises(VvnError, match="not a geodesic table"):
        GeodesicTable.open(tmp_path / "foreign")
    lay = TableLayout.create(tmp_path / "unfinished", g.offsets, g.reversed_csr(), g.fingerprint())
    with pytest.raises(VvnError, match="unfinished"):
        GeodesicTable.open(tmp_path / "unfinished")
    with pytest.raises(VvnError, match="column 0"):
        lay.consolidate(np.array([0]))
    # a newer format version is refused
    shutil.copytree(table.path, tmp_path / "future")
    meta_path = tmp_path / "future" / "table.zarr" / "zarr.json"
    meta = json.loads(meta_path.read_text())
    meta["attributes"]["vvn_table"]["version"] = 99
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(VvnError, match="version"):
        GeodesicTable.open(tmp_path / "future")
    with pytest.raises(VvnError, match="out of range"):
        table.rows(6)
    with pytest.raises(VvnError, match="out of range"):
        table.node_rows(np.array([g.n_nodes]))


def test_damaged_blocks_are_reported(tmp_path, small):
    g, _, table = small
    shutil.copytree(table.path, tmp_path / "t")
    chunk = tmp_path / "t" / "table.zarr" / "rows" / "00003" / "index" / "c" / "0" / "0"
    chunk.write_bytes(chunk.read_bytes()[:-2])
    damaged = GeodesicTable.open(tmp_path / "t")
    with pytest.raises(VvnError, match="index of object 3 has"):
        damaged.rows(3)
    assert np.array_equal(damaged.rows(2)[0], table.rows(2)[0])


def test_index_dtype_widens_for_large_objects():
    assert TableLayout.index_dtype_for(np.array([0, 10, 32777])) == np.int16  # 32767 points
    assert TableLayout.index_dtype_for(np.array([0, 10, 32778])) == np.int32


def test_rows_of_an_empty_object(small):
    _, _, table = small
    D, P = table.rows(1)
    assert D.shape == (0, 6) and P.shape == (0, 6)


def _copy_table(small, tmp_path):
    g, pos, table = small
    dst = tmp_path / "t"
    shutil.copytree(table.path, dst)
    return g, dst


@pytest.mark.parametrize("name", ["distance", "index"])
def test_an_overwritten_chunk_is_an_error_naming_it(small, tmp_path, name):
    """Random bytes of the right size in a row block: reading it names the chunk, never garbage costs."""
    g, root = _copy_table(small, tmp_path)
    lay, _ = TableLayout.open(root)
    chunk = lay.row_chunk(2, name)
    size = chunk.stat().st_size
    chunk.write_bytes(np.random.default_rng(0).bytes(size))
    t = GeodesicTable(root)
    t.node_rows(np.arange(g.offsets[0], g.offsets[1]))  # other blocks still read
    with pytest.raises(VvnError, match=rf"{chunk}: geodesic table row block {name} of object 2 is corrupt"):
        t.node_rows(np.array([int(g.offsets[2]) + 1]))
    with pytest.raises(VvnError, match="corrupt"):
        t.to_dense()
    crc = lay.checksum_file(3)
    crc.write_bytes(bytes(crc.stat().st_size))  # damaged checksums: an alarm, never a silent pass
    with pytest.raises(VvnError, match="object 3 is corrupt"):
        GeodesicTable(root).node_rows(np.array([int(g.offsets[3])]))
    crc.write_bytes(b"")
    with pytest.raises(VvnError, match="row checksums of object 3 have 0 rows"):
        GeodesicTable(root).node_rows(np.array([int(g.offsets[3])]))


def test_corrupted_offsets_and_positions_are_named(small, tmp_path):
    g, root = _copy_table(small, tmp_path)
    p = root / "table.zarr" / "positions" / "c" / "0" / "0"
    b = bytearray(p.read_bytes())
    b[3] ^= 1
    p.write_bytes(bytes(b))
    with pytest.raises(VvnError, match="node positions is corrupt"):
        GeodesicTable(root).positions
    o = root / "table.zarr" / "offsets" / "c" / "0"
    raw = np.fromfile(o, dtype="<i8")
    raw[1] += 1  # same size and last value: only the digest notices
    raw.tofile(o)
    with pytest.raises(VvnError, match="geodesic table offsets is corrupt"):
        GeodesicTable(root)


def test_a_table_without_digests_is_refused(small, tmp_path):
    g, root = _copy_table(small, tmp_path)
    meta_path = root / "table.zarr" / "zarr.json"
    meta = json.loads(meta_path.read_text())
    del meta["attributes"]["vvn_table"]["sha256"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(VvnError, match="no chunk checksums"):
        GeodesicTable(root)
