"""The on-disk point-to-point geodesic table (zarr v3), written in column chunks and read in row blocks.

Layout of a table directory ``OUT`` (everything below is written by
:func:`vvn.network.precompute.precompute_table`)::

    OUT/table.zarr/                 zarr v3 group; attrs["vvn_table"] = metadata (see below)
        offsets                     (N + 1,) int64, the PointGraph offsets
        positions                   (V, 2) float64 node locations (only when given)
        rows/<i:05d>/distance       (M_i, N) float64   D[offsets[i]:offsets[i+1], :], one chunk
        rows/<i:05d>/index          (M_i, N) int16 (int32 when some M_j > 32767)   P[...], one chunk
        columns/distance            (N, V) float64, chunk (1, V): row j = D[:, j]   [scratch]
        columns/index               (N, V) int, chunk (1, V): row j = P[:, j]       [scratch]
    OUT/graph/{indptr,indices,data}.npy   reversed CSR for the workers (memory-mapped) [scratch]
    OUT/done/columns/<j>, OUT/done/rows/<i>   one marker per finished chunk            [scratch]
    OUT/.lock                       held by a running precompute

``D[v, j]``, ``P[v, j]`` are defined in :mod:`vvn.network.geodesics` (``inf`` / ``-1`` when no
point of ``j`` is reachable from ``v``). Each precompute pass yields a *column* (all nodes to one
object) and writes its chunk of ``columns/*``; test time needs *rows* (the docking objects' nodes
to every object), so the columns are consolidated into one contiguous row block per object, and
the scratch is deleted once ``attrs["vvn_table"]["complete"]`` is set.

Every chunk is written whole and atomically (a temporary file renamed into place, as zarr's local
store does; chunks are written directly as raw bytes, which the zarr v3 spec defines), and
a marker is written (also temp + rename) only after both chunks of a column or row block exist, so
a run killed at any moment is resumed by redoing the chunks without a marker. All bytes are
deterministic: a resumed run gives a byte-identical ``table.zarr``.

Integrity: ``OUT/checksums/<i>`` holds a 64-bit checksum (FNV-1a in 4 lanes over the row's words,
:func:`row_hashes`) of every row of object ``i``'s row block (distance and index), written with the block; :class:`GeodesicTable` checks each row it is about to read
(test time reads a few MB, so checking whole blocks would cost more than the alignment), and
``offsets`` and ``positions`` against SHA-256 digests recorded (with those of the whole blocks and
of the checksum files) in ``attrs["vvn_table"]["sha256"]`` when the table is finalized. A bit flip or
an overwritten chunk is a :class:`VvnError` naming the chunk, never silent garbage costs. The zarr
crc32c codec is not used because the chunks must stay raw to be memory-mapped.

Arrays are stored uncompressed (``bytes`` codec, little endian, default ``c/0/0`` chunk keys), so
per the zarr v3 spec each chunk file is the raw C-order array: test time memory-maps the docking
objects' row-block chunk files directly (zarr's generic read path costs ~5 ms per 2 MB chunk here)
and reads only the rows it needs; it never loads the whole table.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from collections import OrderedDict
from pathlib import Path

import numba
import numpy as np
import zarr

from .. import io as vio
from ..errors import VvnError

__all__ = ["GeodesicTable", "TableLayout", "TABLE_FORMAT", "TABLE_VERSION"]

TABLE_FORMAT = "vvn-geodesic-table"
TABLE_VERSION = 2  # 2: row checksums and SHA-256 digests of the stored chunks
_ATTR = "vvn_table"


_FNV_OFFSET = np.uint64(0xCBF29CE484222325)
_FNV_PRIME = np.uint64(0x100000001B3)


@numba.njit(cache=True)
def _row_hashes(words, rows):  # pragma: no cover - numba
    """FNV-1a in 4 interleaved lanes over the 64- or 16-bit words of each selected row: (len(rows),) uint64.

    Word ``j`` goes to lane ``j % 4``; the four lane hashes are then folded by FNV-1a into one. Four
    independent multiply chains run about 4x faster than one on this hot path (the rows an alignment
    reads are checked before every first read). A change of any one word always changes the hash:
    xor and an odd multiplier are bijections, in the lane and again in the fold.
    """
    out = np.empty(rows.size, np.uint64)
    n = words.shape[1]
    n4 = n - n % 4
    for k in range(rows.size):
        r = rows[k]
        h0 = _FNV_OFFSET
        h1 = _FNV_OFFSET
        h2 = _FNV_OFFSET
        h3 = _FNV_OFFSET
        for j in range(0, n4, 4):
            h0 = (h0 ^ np.uint64(words[r, j])) * _FNV_PRIME
            h1 = (h1 ^ np.uint64(words[r, j + 1])) * _FNV_PRIME
            h2 = (h2 ^ np.uint64(words[r, j + 2])) * _FNV_PRIME
            h3 = (h3 ^ np.uint64(words[r, j + 3])) * _FNV_PRIME
        for j in range(n4, n):
            h0 = (h0 ^ np.uint64(words[r, j])) * _FNV_PRIME
        h = _FNV_OFFSET
        h = (h ^ h0) * _FNV_PRIME
        h = (h ^ h1) * _FNV_PRIME
        h = (h ^ h2) * _FNV_PRIME
        h = (h ^ h3) * _FNV_PRIME
        out[k] = h
    return out


def row_hashes(D: np.ndarray, P: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """Checksums (K, 2) uint64 of rows of a row block: distance rows (M, N) float64, index rows (M, N) int."""
    rows = np.arange(D.shape[0], dtype=np.int64) if rows is None else np.asarray(rows, dtype=np.int64)
    dw = np.asarray(D).view("<u8")
    pw = np.asarray(P).view("<u2" if P.dtype.itemsize == 2 else "<u4")
    return np.stack([_row_hashes(dw, rows), _row_hashes(pw, rows)], axis=1)


def _write_marker(path: Path, text: str) -> None:
    """A marker (temp + rename; not fsync'ed: markers guard against kills, digests against bad bytes)."""
    with vio.atomic_write(path, "w", fsync=False) as f:
        f.write(text)


def _write_chunk(path: Path, array: np.ndarray, dtype: np.dtype) -> str:
    """Store one whole chunk of an uncompressed zarr v3 array (raw little-endian C order); returns its SHA-256.

    Written as zarr's local store does: a temporary name in the same folder, then rename.
    """
    data = memoryview(np.ascontiguousarray(array, dtype=dtype)).cast("B")
    with vio.os_errors(path):
        path.parent.mkdir(parents=True, exist_ok=True)
    with vio.atomic_write(path, "wb", fsync=False) as f:
        f.write(data)
    return hashlib.sha256(data).hexdigest()


def _check_raw(meta_path: Path) -> dict:
    """Metadata of a zarr v3 array, checked to be uncompressed little-endian with default keys."""
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise VvnError(f"{meta_path}: cannot read zarr array metadata ({exc})") from None
    codecs = meta.get("codecs", [])
    enc = meta.get("chunk_key_encoding", {})
    if (
        len(codecs) != 1
        or codecs[0].get("name") != "bytes"
        or codecs[0].get("configuration", {}).get("endian", "little") != "little"
        or enc.get("name") != "default"
        or enc.get("configuration", {}).get("separator", "/") != "/"
    ):
        raise VvnError(f"{meta_path}: table arrays must be uncompressed zarr v3 with default chunk keys")
    return meta


@dataclass(frozen=True)
class TableLayout:
    """Paths and sizes of a table directory (see the module docstring)."""

    root: Path
    offsets: np.ndarray  # (N + 1,) int64
    index_dtype: np.dtype

    @property
    def zarr_path(self) -> Path:
        return self.root / "table.zarr"

    @property
    def n_objects(self) -> int:
        return int(self.offsets.size - 1)

    @property
    def n_nodes(self) -> int:
        return int(self.offsets[-1])

    def column_marker(self, j: int) -> Path:
        return self.root / "done" / "columns" / f"{j:05d}"

    def row_marker(self, i: int) -> Path:
        return self.root / "done" / "rows" / f"{i:05d}"

    def row_array(self, i: int, name: str) -> Path:
        return self.zarr_path / "rows" / f"{i:05d}" / name

    def row_chunk(self, i: int, name: str) -> Path:
        return self.row_array(i, name) / "c" / "0" / "0"

    def column_chunk(self, j: int, name: str) -> Path:
        return self.zarr_path / "columns" / name / "c" / str(j) / "0"

    def checksum_file(self, i: int) -> Path:
        """Checksum (:func:`row_hashes`) of every row of object ``i``'s row block: raw little-endian
        uint64, shape (M_i, 2) (distance row, index row)."""
        return self.root / "checksums" / f"{i:05d}"

    def graph_file(self, name: str) -> Path:
        return self.root / "graph" / f"{name}.npy"

    # ------------------------------------------------------------------ creation
    @staticmethod
    def index_dtype_for(offsets: np.ndarray) -> np.dtype:
        """int16 when every object has at most 32767 points, else int32 (-1 = unreachable)."""
        m = int(np.diff(offsets).max()) if offsets.size > 1 else 0
        return np.dtype("<i2") if m <= np.iinfo(np.int16).max else np.dtype("<i4")

    @classmethod
    def create(cls, root: Path, offsets: np.ndarray, reversed_csr, fingerprint: str, positions=None) -> "TableLayout":
        """Write the skeleton of a new table (group, offsets, scratch arrays, worker graph files)."""
        root = Path(root)
        offsets = np.asarray(offsets, dtype=np.int64)
        lay = cls(root, offsets, cls.index_dtype_for(offsets))
        N, V = lay.n_objects, lay.n_nodes
        (root / "graph").mkdir(parents=True, exist_ok=True)
        for name, arr in zip(("indptr", "indices", "data"), reversed_csr):
            with vio.atomic_write(lay.graph_file(name)) as f:
                np.save(f, np.ascontiguousarray(arr))
        (root / "done" / "columns").mkdir(parents=True, exist_ok=True)
        (root / "done" / "rows").mkdir(parents=True, exist_ok=True)
        g = zarr.open_group(lay.zarr_path, mode="w")
        g.create_array("offsets", data=offsets, chunks=(max(1, offsets.size),), compressors=None)
        if positions is not None:
            pos = np.ascontiguousarray(positions, dtype=np.float64)
            g.create_array("positions", data=pos, chunks=(max(1, V), 2), compressors=None)
        cols = g.create_group("columns")
        vchunk = max(1, V)
        cols.create_array("distance", shape=(N, V), chunks=(1, vchunk), dtype="<f8", compressors=None, fill_value=np.inf)
        cols.create_array("index", shape=(N, V), chunks=(1, vchunk), dtype=lay.index_dtype, compressors=None, fill_value=-1)
        rows = g.create_group("rows")
        lay._create_row_arrays(rows)
        # the metadata goes last: a table without it is an unfinished skeleton and is recreated
        g.attrs[_ATTR] = {
            "format": TABLE_FORMAT,
            "version": TABLE_VERSION,
            "objects": N,
            "nodes": V,
            "max_points": int(np.diff(offsets).max()) if N else 0,
            "index_dtype": lay.index_dtype.str,
            "graph_sha256": fingerprint,
            "complete": False,
        }
        return lay

    def _create_row_arrays(self, rows) -> None:
        """Create ``rows/<i>/{distance,index}`` (M_i, N), one chunk each, for every non-empty object.

        zarr creates the first object's group and arrays; the others get the same metadata documents
        with only the shape and chunk shape changed (thousands of zarr calls would take minutes).
        """
        N = self.n_objects
        sizes = np.diff(self.offsets)
        nonempty = np.flatnonzero(sizes > 0)
        if nonempty.size == 0:
            return
        first = int(nonempty[0])
        m0 = int(sizes[first])
        gi = rows.create_group(f"{first:05d}")
        for name, dtype, fill in (("distance", "<f8", np.inf), ("index", self.index_dtype, -1)):
            gi.create_array(name, shape=(m0, N), chunks=(m0, max(1, N)), dtype=dtype, compressors=None, fill_value=fill)
        group_doc = (self.zarr_path / "rows" / f"{first:05d}" / "zarr.json").read_text()
        docs = {name: json.loads(self.row_array(first, name).joinpath("zarr.json").read_text()) for name in ("distance", "index")}
        for i in nonempty[1:]:
            i = int(i)
            m = int(sizes[i])
            folder = self.zarr_path / "rows" / f"{i:05d}"
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "zarr.json").write_text(group_doc)
            for name, doc in docs.items():
                doc = dict(doc, shape=[m, N])
                doc["chunk_grid"] = {"name": "regular", "configuration": {"chunk_shape": [m, max(1, N)]}}
                (folder / name).mkdir(exist_ok=True)
                (folder / name / "zarr.json").write_text(json.dumps(doc, indent=2))

    @classmethod
    def open(cls, root: Path) -> tuple["TableLayout", dict]:
        """Layout and metadata of an existing table directory; VvnError when it is not one."""
        root = Path(root)
        meta_path = root / "table.zarr" / "zarr.json"
        try:
            meta = json.loads(meta_path.read_text())
        except FileNotFoundError:
            raise VvnError(f"{root}: not a geodesic table (no table.zarr/zarr.json)") from None
        except (OSError, ValueError) as exc:
            raise VvnError(f"{meta_path}: unreadable ({exc})") from None
        attrs = meta.get("attributes", {}).get(_ATTR)
        if not attrs or attrs.get("format") != TABLE_FORMAT:
            raise VvnError(f"{root}: not a geodesic table (missing {_ATTR} metadata)")
        if attrs.get("version") != TABLE_VERSION:
            raise VvnError(f"{root}: table format version {attrs.get('version')}, this vvn reads {TABLE_VERSION}")
        _check_raw(root / "table.zarr" / "offsets" / "zarr.json")
        offsets = np.fromfile(root / "table.zarr" / "offsets" / "c" / "0", dtype="<i8")
        if offsets.size != attrs["objects"] + 1 or offsets[-1] != attrs["nodes"]:
            raise VvnError(f"{root}: offsets do not match the table metadata")
        return cls(root, offsets, np.dtype(attrs["index_dtype"])), attrs

    # ------------------------------------------------------------------ writing (used by precompute)
    def write_column(self, j: int, dist: np.ndarray, index: np.ndarray) -> None:
        """Store column ``j`` (``D[:, j]``, ``P[:, j]``, each (V,)) and mark it finished."""
        dist = np.asarray(dist)
        index = np.asarray(index)
        if dist.shape != (self.n_nodes,) or index.shape != (self.n_nodes,):
            raise VvnError(f"column {j} must have shape ({self.n_nodes},)")  # pragma: no cover - internal
        _write_chunk(self.column_chunk(j, "distance"), dist, np.dtype("<f8"))
        _write_chunk(self.column_chunk(j, "index"), index, self.index_dtype)
        _write_marker(self.column_marker(j), "done\n")

    def finished_columns(self) -> np.ndarray:
        """(N,) bool, columns with a marker."""
        return self._finished(self.root / "done" / "columns")

    def finished_rows(self) -> np.ndarray:
        """(N,) bool, row blocks with a marker (objects without points count as finished)."""
        done = self._finished(self.root / "done" / "rows")
        done[np.diff(self.offsets) == 0] = True
        return done

    def _finished(self, folder: Path) -> np.ndarray:
        done = np.zeros(self.n_objects, dtype=bool)
        if folder.is_dir():
            for name in os.listdir(folder):
                if name.isdigit() and int(name) < self.n_objects:
                    done[int(name)] = True
        return done

    def consolidate(self, objects: np.ndarray) -> None:
        """Write the row blocks of ``objects`` (a contiguous run is cheapest) from all columns.

        Reads rows ``offsets[min]:offsets[max + 1]`` of every column chunk through memory maps
        (raw zarr chunk files), so memory is that many rows times ``N`` times 10 bytes.
        """
        objects = np.asarray(objects, dtype=np.int64)
        if objects.size == 0:
            return
        N, V = self.n_objects, self.n_nodes
        a, b = int(self.offsets[objects.min()]), int(self.offsets[objects.max() + 1])
        dist = np.empty((N, b - a), dtype="<f8")
        index = np.empty((N, b - a), dtype=self.index_dtype)
        for j in range(N):
            if not self.column_marker(j).exists():
                raise VvnError(f"{self.root}: column {j} is not finished; cannot consolidate")
            dist[j] = np.memmap(self.column_chunk(j, "distance"), dtype="<f8", mode="r", shape=(V,))[a:b]
            index[j] = np.memmap(self.column_chunk(j, "index"), dtype=self.index_dtype, mode="r", shape=(V,))[a:b]
        for i in objects:
            i = int(i)
            r0, r1 = int(self.offsets[i]) - a, int(self.offsets[i + 1]) - a
            if r1 == r0:
                continue
            Di = np.ascontiguousarray(dist[:, r0:r1].T, dtype="<f8")
            Pi = np.ascontiguousarray(index[:, r0:r1].T, dtype=self.index_dtype)
            crc = row_hashes(Di, Pi)
            digests = {
                "distance": _write_chunk(self.row_chunk(i, "distance"), Di, np.dtype("<f8")),
                "index": _write_chunk(self.row_chunk(i, "index"), Pi, self.index_dtype),
                "checksums": _write_chunk(self.checksum_file(i), crc, np.dtype("<u8")),
            }
            _write_marker(self.row_marker(i), json.dumps(digests) + "\n")

    def row_digests(self, i: int) -> dict[str, str] | None:
        """SHA-256 of object ``i``'s row-block chunks, from its marker (None for an object without points)."""
        if self.offsets[i + 1] == self.offsets[i]:
            return None
        try:
            rec = json.loads(self.row_marker(i).read_text())
            if isinstance(rec, dict) and set(rec) == {"distance", "index", "checksums"}:
                return rec
        except (OSError, ValueError):
            pass
        rec = {name: vio.sha256_file(self.row_chunk(i, name)) for name in ("distance", "index")}
        rec["checksums"] = vio.sha256_file(self.checksum_file(i))
        return rec

    def finalize(self) -> None:
        """Record the chunks' digests, mark the table complete, then delete the scratch (columns, graph, markers)."""
        g = zarr.open_group(self.zarr_path, mode="r+")
        attrs = dict(g.attrs[_ATTR])
        if not attrs.get("complete"):
            attrs["sha256"] = {
                "offsets": vio.sha256_file(self.zarr_path / "offsets" / "c" / "0"),
                "positions": vio.sha256_file(self.zarr_path / "positions" / "c" / "0" / "0")
                if (self.zarr_path / "positions" / "zarr.json").exists() else None,
                "rows": [self.row_digests(i) for i in range(self.n_objects)],
            }
            attrs["complete"] = True
            g.attrs[_ATTR] = attrs
        self.remove_scratch()

    def remove_partials(self) -> int:
        """Delete temporary files left by a killed writer (``*.partial``, ``*.tmp``); returns how many.

        Call only while holding the table's lock (no live writer may be using them).
        """
        n = 0
        for folder in (self.zarr_path, self.root / "checksums", self.root / "done", self.root / "graph"):
            if not folder.exists():
                continue
            for dirpath, _, files in os.walk(folder):
                for f in files:
                    if vio.is_temp_name(f) or f.endswith(".partial") or f.endswith(".tmp") or f.endswith(".tmp.npy"):
                        os.unlink(os.path.join(dirpath, f))
                        n += 1
        return n

    def remove_scratch(self) -> None:
        """Delete what a complete table no longer needs (idempotent)."""
        self.remove_partials()
        cols = self.zarr_path / "columns"
        if cols.exists():
            shutil.rmtree(cols)
        for name in ("graph", "done"):
            if (self.root / name).exists():
                shutil.rmtree(self.root / name)


class GeodesicTable:
    """Read access to a finished table: row blocks per object, memory-mapped.

    Attributes
    ----------
    path : Path
        The table directory.
    offsets : ndarray, shape (N + 1,), int64
    n_objects, n_nodes : int
    index_dtype : numpy dtype (int16 or int32)
    graph_sha256 : str
        Fingerprint of the PointGraph it was computed from (:meth:`PointGraph.fingerprint`).
    """

    def __init__(self, path: str | os.PathLike):
        lay, attrs = TableLayout.open(Path(path))
        if not attrs.get("complete"):
            raise VvnError(f"{path}: the geodesic table is unfinished; run the precompute again to finish it")
        self._layout = lay
        self.path = lay.root
        self.offsets = lay.offsets
        self.n_objects = lay.n_objects
        self.n_nodes = lay.n_nodes
        self.index_dtype = lay.index_dtype
        self.graph_sha256 = str(attrs["graph_sha256"])
        digests = attrs.get("sha256")
        if not isinstance(digests, dict) or len(digests.get("rows") or []) != self.n_objects:
            raise VvnError(f"{lay.zarr_path / 'zarr.json'}: the geodesic table metadata has no chunk checksums; "
                           "rebuild the network with --overwrite")
        self._digests = digests
        self._crc: dict[int, np.ndarray] = {}
        self._checked = np.zeros(self.n_nodes, dtype=bool)
        vio.verify_sha256(lay.zarr_path / "offsets" / "c" / "0", digests.get("offsets"), "geodesic table offsets")
        self._positions: np.ndarray | None = None
        self._positions_loaded = False
        sizes = np.diff(self.offsets)
        first = int(np.argmax(sizes > 0)) if np.any(sizes > 0) else None
        if first is not None and lay.row_array(first, "distance").exists():
            # every row block is written alike: check the codecs and dtypes of one (zarr v3, raw)
            for name, dtype in (("distance", np.dtype("<f8")), ("index", self.index_dtype)):
                meta = _check_raw(lay.row_array(first, name) / "zarr.json")
                if meta.get("shape") != [int(sizes[first]), self.n_objects] or np.dtype(meta.get("data_type")) != dtype:
                    raise VvnError(f"{self.path}: row block {name} of object {first} does not match the table metadata")
        self._maps: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()

    @classmethod
    def open(cls, path: str | os.PathLike) -> "GeodesicTable":
        """Open a finished table directory (VvnError if missing, foreign, or unfinished)."""
        return cls(path)

    @property
    def positions(self) -> np.ndarray | None:
        """(V, 2) float64 node locations if they were stored, else None (read once, 16 bytes per node)."""
        if not self._positions_loaded:
            p = self._layout.zarr_path / "positions"
            if (p / "zarr.json").exists():
                _check_raw(p / "zarr.json")
                vio.verify_sha256(p / "c" / "0" / "0", self._digests.get("positions"), "geodesic table node positions")
                self._positions = np.fromfile(p / "c" / "0" / "0", dtype="<f8").reshape(self.n_nodes, 2)
            self._positions_loaded = True
        return self._positions

    #: How many objects' memory maps stay open (least recently used are closed first).
    max_open_blocks = 64

    def rows(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Row block of object ``i``: ``D`` (M_i, N) float64 and ``P`` (M_i, N), memory-mapped, read-only.

        The rows are not checked here: call :meth:`verify_rows` for those you read (as
        :meth:`node_rows` and :func:`vvn.network.geodesics.align` do).

        Nothing is read until rows are accessed; the maps of recently used objects are kept open.
        """
        if not 0 <= i < self.n_objects:
            raise VvnError(f"object {i} out of range [0, {self.n_objects})")
        hit = self._maps.get(i)
        if hit is not None:
            self._maps.move_to_end(i)
            return hit
        m = int(self.offsets[i + 1] - self.offsets[i])
        N = self.n_objects
        if m == 0:
            return np.empty((0, N), dtype="<f8"), np.empty((0, N), dtype=self.index_dtype)
        maps = []
        for name, dtype in (("distance", np.dtype("<f8")), ("index", self.index_dtype)):
            path = self._layout.row_chunk(i, name)
            try:
                size = os.stat(path).st_size
            except OSError:
                raise VvnError(f"{self.path}: row block {name} of object {i} is missing") from None
            if size != m * N * dtype.itemsize:
                raise VvnError(f"{self.path}: row block {name} of object {i} has {size} bytes, expected {m * N * dtype.itemsize}")
            maps.append(np.memmap(path, dtype=dtype, mode="r", shape=(m, N)))
        D, P = maps
        self._maps[i] = (D, P)
        while len(self._maps) > self.max_open_blocks:
            self._maps.popitem(last=False)
        return D, P

    def _row_checksums(self, i: int) -> np.ndarray:
        """(M_i, 2) row checksums of object ``i`` (a damaged checksum file can only cause a false alarm,
        never let a damaged row through, so it is not checked itself on this hot path)."""
        crc = self._crc.get(i)
        if crc is None:
            path = self._layout.checksum_file(i)
            m = int(self.offsets[i + 1] - self.offsets[i])
            try:
                crc = np.fromfile(path, dtype="<u8")
            except OSError:
                raise VvnError(f"{path}: geodesic table row checksums of object {i} are missing; rebuild the network "
                               "with --overwrite") from None
            if crc.size != 2 * m:
                raise VvnError(f"{path}: geodesic table row checksums of object {i} have {crc.size // 2} rows, "
                               f"expected {m}; rebuild the network with --overwrite")
            crc = crc.reshape(m, 2)
            self._crc[i] = crc
        return crc

    def verify_rows(self, nodes: np.ndarray) -> None:
        """Check the rows of these global nodes against their checksums (each row once per table object).

        Only the rows about to be read are checked (a docking alignment reads a few MB of a table
        of GB): an overwritten or bit-flipped chunk is a VvnError naming the chunk and the object,
        never garbage costs. Checking costs about as much as reading the rows.
        """
        nodes = np.unique(np.asarray(nodes, dtype=np.int64).ravel())
        nodes = nodes[~self._checked[nodes]] if nodes.size else nodes
        if nodes.size == 0:
            return
        if nodes.min() < 0 or nodes.max() >= self.n_nodes:
            raise VvnError(f"node id out of range [0, {self.n_nodes})")
        obj = np.searchsorted(self.offsets, nodes, side="right") - 1
        starts = np.flatnonzero(np.r_[True, obj[1:] != obj[:-1]])  # nodes are sorted: one run per object
        for s, e in zip(starts, np.r_[starts[1:], nodes.size]):
            i = int(obj[s])
            D, P = self.rows(i)
            rows = nodes[s:e] - self.offsets[i]
            bad = row_hashes(D, P, rows) != self._row_checksums(i)[rows]
            if bad.any():
                r, k = (int(v[0]) for v in np.nonzero(bad))
                name = ("distance", "index")[k]
                raise VvnError(f"{self._layout.row_chunk(i, name)}: geodesic table row block {name} of object {i} "
                               f"is corrupt (checksum mismatch in row {int(rows[r])}); rebuild the network with --overwrite")
        self._checked[nodes] = True

    def node_rows(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows of the given global nodes: ``D`` (K, N) float64 and ``P`` (K, N), in the given order.

        Only the row blocks of the objects owning these nodes are touched, and of them only the
        pages of these rows.
        """
        nodes = np.asarray(nodes, dtype=np.int64).ravel()
        N = self.n_objects
        D = np.empty((nodes.size, N), dtype="<f8")
        P = np.empty((nodes.size, N), dtype=self.index_dtype)
        if nodes.size == 0:
            return D, P
        if nodes.min() < 0 or nodes.max() >= self.n_nodes:
            raise VvnError(f"node id out of range [0, {self.n_nodes})")
        self.verify_rows(nodes)
        obj = np.searchsorted(self.offsets, nodes, side="right") - 1
        if np.all(obj[1:] >= obj[:-1]):  # grouped by object already (e.g. sorted nodes): copy once
            starts = np.flatnonzero(np.r_[True, obj[1:] != obj[:-1]])
            self._prefetch(nodes, obj, starts)
            for s, e in zip(starts, np.r_[starts[1:], nodes.size]):
                i = int(obj[s])
                Di, Pi = self.rows(i)
                local = nodes[s:e] - self.offsets[i]
                np.take(Di, local, axis=0, out=D[s:e])
                np.take(Pi, local, axis=0, out=P[s:e])
            return D, P
        order = np.argsort(obj, kind="stable")
        Ds, Ps = self.node_rows(nodes[order])
        D[order] = Ds
        P[order] = Ps
        return D, P

    def prefetch(self, nodes: np.ndarray) -> None:
        """Hint that the rows of these global nodes are about to be read (see :meth:`_prefetch`)."""
        nodes = np.unique(np.asarray(nodes, dtype=np.int64))
        if nodes.size == 0:
            return
        obj = np.searchsorted(self.offsets, nodes, side="right") - 1
        self._prefetch(nodes, obj, np.flatnonzero(np.r_[True, obj[1:] != obj[:-1]]))

    def _prefetch(self, nodes: np.ndarray, obj: np.ndarray, starts: np.ndarray) -> None:
        """Ask the kernel to read all the needed rows at once (POSIX_FADV_WILLNEED), before copying.

        When the blocks are not in the page cache this lets the disk serve every row concurrently
        instead of one page fault at a time (about 2-3x faster here); it is a hint and never
        changes what is read.
        """
        if not hasattr(os, "posix_fadvise"):  # pragma: no cover - non-POSIX
            return
        N = self.n_objects
        for s, e in zip(starts, np.r_[starts[1:], nodes.size]):
            i = int(obj[s])
            local = nodes[s:e] - self.offsets[i]
            brk = np.flatnonzero(np.diff(local) != 1) + 1
            run0 = local[np.r_[0, brk]]
            run1 = local[np.r_[brk - 1, local.size - 1]] + 1
            for name, itemsize in (("distance", 8), ("index", self.index_dtype.itemsize)):
                row_bytes = N * itemsize
                if row_bytes * 2 <= 4096:  # several rows per page: the needed rows touch most pages anyway
                    spans = [(int(local.min()), int(local.max()) + 1)]
                else:
                    spans = zip(run0.tolist(), run1.tolist())
                try:
                    fd = os.open(self._layout.row_chunk(i, name), os.O_RDONLY)
                except OSError:
                    continue  # reported by rows()
                try:
                    for a, b in spans:
                        os.posix_fadvise(fd, a * row_bytes, (b - a) * row_bytes, os.POSIX_FADV_WILLNEED)
                finally:
                    os.close(fd)

    def to_dense(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole table ``D`` (V, N), ``P`` (V, N) int32 in memory (every row checked): for small tables and tests only."""
        self.verify_rows(np.arange(self.n_nodes))
        D = np.empty((self.n_nodes, self.n_objects))
        P = np.empty((self.n_nodes, self.n_objects), dtype=np.int32)
        for i in range(self.n_objects):
            a, b = self.offsets[i], self.offsets[i + 1]
            D[a:b], P[a:b] = self.rows(i)
        return D, P
