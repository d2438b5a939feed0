"""Atomic outputs, versioned JSON headers, and OS errors as user errors: the one home of vvn's file I/O rules.

Every writer of vvn goes through this module, so that a failure (a kill, a full disk, a read-only
folder) leaves the previous state intact and is reported as one line naming the path:

- **Files** are written to a temporary sibling, flushed and fsync'ed, then renamed over the target
  with :func:`os.replace` (atomic on POSIX), and the folder is fsync'ed so the rename is durable.
  :func:`atomic_write` is the context manager; :func:`write_bytes`, :func:`write_text`,
  :func:`write_json`, :func:`write_png` and :func:`write_npz` are built on it.
- **Folders** (a collection, a network, a reconstruction) are built beside the target and swapped
  in whole by :func:`build_dir`; the previous folder is moved aside and deleted only after the swap.
- **Temporary names** follow one style: ``.{name}.{pid}-{token}.partial`` (and ``.old`` for a
  folder being replaced). Leftovers of a killed run are recognised by that style and removed by the
  next write of the same output (:func:`remove_stale`), unless the process that made them still runs.
- **Headers**: every vvn JSON record starts with ``{"format": F, "version": V}``;
  :func:`versioned` writes them and :func:`check_header` / :func:`read_versioned_json` check them.
- **OS errors** (permission denied, read-only file system, disk full, a file where a folder is
  expected, ...) become :class:`~vvn.errors.VvnError` naming the path: :func:`os_errors` is a
  context manager (and decorator) doing that conversion, :func:`user_error` the function behind it.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from .errors import VvnError

__all__ = [
    "PARTIAL_SUFFIX",
    "atomic_files",
    "atomic_write",
    "build_dir",
    "check_header",
    "check_output",
    "is_temp_name",
    "os_errors",
    "read_json",
    "read_versioned_json",
    "remove_stale",
    "replace_dir",
    "remove_stale_temps",
    "sha256_file",
    "temp_sibling",
    "user_error",
    "verify_sha256",
    "versioned",
    "write_bytes",
    "write_json",
    "write_npz",
    "write_png",
    "work_dir",
    "write_text",
]

#: Suffix of every temporary file or folder vvn writes (``.{name}.{pid}-{token}.partial``).
PARTIAL_SUFFIX = ".partial"
_OLD_SUFFIX = ".old"
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)-[0-9a-f]{8}(?P<kind>\.partial|\.old)$")
# Leftovers of vvn versions before this module (tempfile.mkdtemp names, ".tmpPID" suffixes).
_LEGACY_DIR_RE = re.compile(r"^\.(?P<name>.+)\.(partial|old)-[A-Za-z0-9_]{8}$")

# ---------------------------------------------------------------------------------------------
# OS errors -> VvnError

_REASONS = {
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "read-only file system",
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.ENOTDIR: "not a directory (a file is in the way)",
    errno.EISDIR: "is a directory",
    errno.EEXIST: "already exists",
    errno.ENOENT: "no such file or directory",
    errno.ENAMETOOLONG: "file name too long",
    errno.EMFILE: "too many open files",
    errno.ENOTEMPTY: "folder not empty",
    errno.EXDEV: "cannot rename across file systems",
    errno.EIO: "input/output error",
}


def user_error(exc: OSError, path: str | os.PathLike | None = None) -> VvnError:
    """The :class:`VvnError` for an OS error: ``"PATH: reason"``.

    The path is the one the OS names (``exc.filename``), else ``path``; the reason is a short
    phrase for the common cases (permission, read-only, disk full, not a directory, exists) and the
    OS's own text otherwise.
    """
    where = exc.filename if exc.filename is not None else path
    reason = _REASONS.get(exc.errno or -1) or exc.strerror or str(exc) or type(exc).__name__
    if where is None:
        return VvnError(reason)
    where = os.fsdecode(where)
    if getattr(exc, "filename2", None) is not None and exc.errno in (errno.EXDEV, errno.ENOTEMPTY):
        where = f"{where} -> {os.fsdecode(exc.filename2)}"
    return VvnError(f"{where}: {reason}")


@contextlib.contextmanager
def os_errors(path: str | os.PathLike | None = None) -> Iterator[None]:
    """Turn any :class:`OSError` raised inside into a :class:`VvnError` naming the path.

    Usable as ``with os_errors(out): ...`` or as a decorator ``@os_errors()``. ``path`` is named
    when the OS error carries no file name (a failed ``write`` on a full disk, for one).
    """
    try:
        yield
    except OSError as exc:
        raise user_error(exc, path) from exc


# ---------------------------------------------------------------------------------------------
# temporary names and leftovers


def temp_sibling(path: str | os.PathLike, kind: str = PARTIAL_SUFFIX) -> Path:
    """A fresh hidden temporary name beside ``path``: ``.{name}.{pid}-{token}.partial``."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}{kind}")


def is_temp_name(name: str) -> bool:
    """Whether a file or folder name is one of vvn's temporary names (current or legacy style)."""
    return bool(_TEMP_RE.match(name) or _LEGACY_DIR_RE.match(name))


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _stale(name: str, target: str | None) -> bool:
    m = _TEMP_RE.match(name)
    if m:
        return (target is None or m["name"] == target) and not _alive(int(m["pid"]))
    m = _LEGACY_DIR_RE.match(name)
    return bool(m) and (target is None or m["name"] == target)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def remove_stale(path: str | os.PathLike) -> int:
    """Delete the leftovers of killed writers of ``path`` (its temporary siblings); returns how many.

    A leftover whose process still runs (a concurrent writer) is kept.
    """
    path = Path(path)
    parent = path.parent
    if not parent.is_dir():
        return 0
    n = 0
    with os.scandir(parent) as it:
        for e in it:
            if e.name.startswith(f".{path.name}.") and _stale(e.name, path.name):
                _remove(parent / e.name)
                n += 1
    return n


def remove_stale_temps(folder: str | os.PathLike) -> int:
    """Delete every stale temporary file or folder anywhere under ``folder``; returns how many."""
    n = 0
    for root, dirs, files in os.walk(folder):
        for name in list(dirs) + files:
            if _stale(name, None):
                _remove(Path(root) / name)
                n += 1
                if name in dirs:
                    dirs.remove(name)
    return n


# ---------------------------------------------------------------------------------------------
# atomic files


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems cannot fsync a folder
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", *, fsync: bool = True) -> Iterator[IO[Any]]:
    """Open a temporary sibling of ``path`` for writing; on success it replaces ``path`` atomically.

    ``mode`` is ``"wb"`` or ``"w"`` (text, UTF-8). On any exception the temporary file is removed
    and ``path`` is left as it was. OS errors come out as :class:`VvnError` naming ``path``.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_write mode must be 'wb' or 'w', not {mode!r}")
    path = Path(path)
    tmp = temp_sibling(path)
    with os_errors(path):
        f = open(tmp, mode, **({"encoding": "utf-8"} if mode == "w" else {}))
    try:
        with os_errors(path):
            with f:
                yield f
                f.flush()
                if fsync:
                    os.fsync(f.fileno())
            os.replace(tmp, path)
            _fsync_dir(path.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def _null_nonfinite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _null_nonfinite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_null_nonfinite(v) for v in obj]
    return obj


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 1, sort_keys: bool = False,
               default: Any = None, nonfinite_as_null: bool = False) -> Path:
    """Write ``obj`` as strict JSON (no NaN/Infinity) to ``path`` atomically.

    ``default`` converts objects JSON cannot hold (e.g. ``float`` for numpy scalars);
    ``nonfinite_as_null`` writes NaN and infinities as ``null`` (for reports, where they mean "no
    value"). Otherwise a non-finite number, or an unconvertible object, is a :class:`VvnError`
    naming the path, and nothing is written. Leftovers of killed writers of ``path`` are removed
    first (:func:`remove_stale`): a record rewritten on every run (a collection's manifest) would
    otherwise keep a killed run's temporary file beside it for good.
    """
    remove_stale(path)
    if nonfinite_as_null:
        obj = _null_nonfinite(json.loads(json.dumps(obj, default=default)))
    try:
        text = json.dumps(obj, indent=indent, allow_nan=False, sort_keys=sort_keys, default=default)
    except (ValueError, TypeError) as exc:
        raise VvnError(f"{path}: cannot write as JSON ({exc})") from None
    return write_text(path, text + "\n")


def write_png(path: str | os.PathLike, image: Any, mode: str | None = None) -> Path:
    """Write an image (a PIL image, or an array (H, W) / (H, W, 3) / (H, W, 4) uint8) as PNG atomically.

    ``mode`` is passed to :func:`PIL.Image.fromarray` for arrays (``"L"``, ``"RGB"``, ``"RGBA"``).
    """
    from PIL import Image

    if not isinstance(image, Image.Image):
        arr = np.ascontiguousarray(image)
        if arr.dtype == bool:
            arr = arr.astype(np.uint8) * 255
        if arr.dtype != np.uint8:
            raise ValueError(f"write_png: expected uint8 pixels, got {arr.dtype}")
        image = Image.fromarray(arr, mode) if mode else Image.fromarray(arr)
    with atomic_write(path, "wb") as f:
        image.save(f, format="PNG")
    return Path(path)


def write_npz(path: str | os.PathLike, *, compressed: bool = False, **arrays: Any) -> Path:
    """Write named arrays as ``.npz`` to ``path`` atomically (``compressed`` for ``savez_compressed``).

    The bytes depend only on the arrays (numpy's zip entries carry a fixed timestamp).
    """
    save = np.savez_compressed if compressed else np.savez
    with atomic_write(path, "wb") as f:
        save(f, **arrays)
    return Path(path)


@contextlib.contextmanager
def atomic_files(*paths: str | os.PathLike | None, overwrite: bool = True) -> Iterator[tuple[Path | None, ...]]:
    """Several output files written together: all appear, or none.

    Yields one temporary sibling per path (None stays None) for any writer to fill; when the block
    succeeds they are renamed over their targets, else deleted. With ``overwrite`` False an
    existing target is refused before anything is written. OS errors name the final path.
    """
    targets = [None if p is None else Path(p) for p in paths]
    for t in targets:
        if t is not None:
            check_output(t, overwrite)
    temps = [None if t is None else temp_sibling(t) for t in targets]
    try:
        try:
            yield tuple(temps)
        except OSError as exc:
            if exc.filename is not None:
                for t, tmp in zip(targets, temps):
                    if tmp is not None and os.fsdecode(exc.filename) == str(tmp):
                        exc = OSError(exc.errno, exc.strerror, str(t))
            raise user_error(exc, next((t for t in targets if t is not None), None)) from exc
        for t, tmp in zip(targets, temps):
            if t is not None:
                if not tmp.exists():
                    raise RuntimeError(f"atomic_files: {t} was not written")  # pragma: no cover - caller bug
                with os_errors(t):
                    os.replace(tmp, t)
                    _fsync_dir(t.parent)
    finally:
        for tmp in temps:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    tmp.unlink()


# ---------------------------------------------------------------------------------------------
# atomic folders


def check_output(path: str | os.PathLike, overwrite: bool) -> bool:
    """Refuse an existing output unless ``overwrite``; returns whether ``path`` exists.

    An empty folder counts as absent. A :class:`VvnError` names the path and the flag to use.
    """
    path = Path(path)
    with os_errors(path):
        exists = path.exists() or path.is_symlink()
        occupied = exists and (not path.is_dir() or any(path.iterdir()))
    if occupied and not overwrite:
        raise VvnError(f"{path}: already exists (use --overwrite to replace it)")
    return exists


def _outside(exc: OSError, tmp: Path, out: Path) -> OSError:
    """``exc`` with a file name inside the temporary folder ``tmp`` renamed to the same place under ``out``."""
    if exc.filename is not None:
        try:
            rel = Path(os.fsdecode(exc.filename)).relative_to(tmp)
        except ValueError:
            return exc
        return OSError(exc.errno, exc.strerror, str(out / rel))
    return exc


@contextlib.contextmanager
def build_dir(out: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Build a folder beside ``out`` and swap it in when the block succeeds.

    Yields the temporary folder (a hidden sibling of ``out``) to fill. On success the previous
    ``out`` (allowed only with ``overwrite``) is moved aside, the new one renamed into place, and
    the old one deleted; on any failure the temporary folder is deleted and ``out`` is untouched.
    Leftovers of killed earlier runs of the same output are removed first. OS errors (also those
    raised inside the block) come out as :class:`VvnError` naming the path as it will be under ``out``.
    """
    out = Path(out)
    check_output(out, overwrite)
    with os_errors(out):
        out.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(out)
        tmp = temp_sibling(out)
        tmp.mkdir()
    try:
        try:
            yield tmp
        except OSError as exc:
            raise user_error(_outside(exc, tmp, out), out) from exc
        with os_errors(out):
            if out.exists() or out.is_symlink():
                old = temp_sibling(out, _OLD_SUFFIX)
                os.replace(out, old)
                os.replace(tmp, out)
                _remove(old)
            else:
                os.replace(tmp, out)
            _fsync_dir(out.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def replace_dir(out: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Write the folder ``out`` in place, restoring its previous state if the block fails.

    For outputs whose files record their own location (a network names its collection, an
    alignment its network), which cannot be built under another name: an existing ``out`` (allowed
    only with ``overwrite``) is moved aside first, the block fills ``out``, and on success the old
    folder is deleted; on failure the new ``out`` is deleted and the old one moved back. A kill
    leaves the old folder as a hidden sibling, which the next write of ``out`` removes.
    """
    out = Path(out)
    exists = check_output(out, overwrite)
    old = None
    with os_errors(out):
        out.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(out)
        if exists:
            old = temp_sibling(out, _OLD_SUFFIX)
            os.replace(out, old)
        out.mkdir()
    try:
        try:
            yield out
        except OSError as exc:
            raise user_error(exc, out) from exc
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        if old is not None:
            with contextlib.suppress(OSError):
                os.replace(old, out)
        raise
    if old is not None:
        _remove(old)


@contextlib.contextmanager
def work_dir(out: str | os.PathLike) -> Iterator[Path]:
    """A working folder (reused by later runs, e.g. an evaluation's network); removed again if this
    run created it and fails with an error (an interrupted run keeps it, to be resumed)."""
    out = Path(out)
    with os_errors(out):
        if out.exists() and not out.is_dir():
            raise VvnError(f"{out}: exists and is not a directory")
        created = not out.exists()
        out.mkdir(parents=True, exist_ok=True)
    try:
        try:
            yield out
        except OSError as exc:
            raise user_error(exc, out) from exc
    except Exception:
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise


# ---------------------------------------------------------------------------------------------
# versioned JSON


def versioned(fmt: str, version: int, body: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A JSON record starting with its header: ``{"format": fmt, "version": version, **body}``."""
    rec: dict[str, Any] = {"format": fmt, "version": version}
    if body:
        rec.update({k: v for k, v in body.items() if k not in ("format", "version")})
    return rec


def check_header(obj: Any, path: str | os.PathLike, fmt: str, version: int | tuple[int, ...], what: str | None = None) -> dict[str, Any]:
    """Check the ``format``/``version`` header of a record read from ``path``; returns it.

    ``version`` may be a tuple of accepted versions. :class:`VvnError` naming the file otherwise.
    """
    what = what or fmt
    if not isinstance(obj, dict) or obj.get("format") != fmt:
        raise VvnError(f"{path}: not a {fmt} file")
    ok = version if isinstance(version, tuple) else (version,)
    if obj.get("version") not in ok:
        raise VvnError(f"{path}: unsupported {what} version {obj.get('version')!r} (this vvn reads {', '.join(map(str, ok))})")
    return obj


def read_json(path: str | os.PathLike, what: str = "JSON", missing: str | None = None) -> Any:
    """Read a JSON file; :class:`VvnError` naming it when missing (``missing`` is the hint), unreadable or corrupt."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise VvnError(f"{path}: missing" + (f" ({missing})" if missing else "")) from None
    except IsADirectoryError:
        raise VvnError(f"{path}: is a directory, expected a {what} file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise VvnError(f"{path}: corrupt {what} ({exc})") from None
    except OSError as exc:
        raise user_error(exc, path) from None


def read_npz(path: str | os.PathLike, what: str, parse: Callable[[Any], Any], missing: str | None = None) -> Any:
    """``parse(z)`` of the open ``.npz`` file ``path`` (no pickles); :class:`VvnError` naming the file
    when it is missing (``missing`` is the hint), not an npz, lacks a key or does not parse.

    The shared loader of the project's array files (vote hull, learned descriptor, alignment, pose
    classifier): ``parse`` reads the arrays it needs (and may raise VvnError itself)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return parse(z)
    except FileNotFoundError:
        raise VvnError(f"{path}: missing" + (f" ({missing})" if missing else "")) from None
    except IsADirectoryError:
        raise VvnError(f"{path}: is a directory, expected a {what} file") from None
    except VvnError:
        raise
    except Exception as exc:  # zip, key and value errors of a corrupt or foreign file
        raise VvnError(f"{path}: unreadable {what} ({type(exc).__name__}: {exc})") from None


def read_versioned_json(
    path: str | os.PathLike, fmt: str, version: int | tuple[int, ...], what: str | None = None, missing: str | None = None
) -> dict[str, Any]:
    """Read a JSON record and check its header (:func:`read_json` then :func:`check_header`)."""
    return check_header(read_json(path, what or fmt, missing), path, fmt, version, what)


# ---------------------------------------------------------------------------------------------
# digests


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 22) -> str:
    """SHA-256 hex digest of a file, read in chunks (bounded memory); OS errors as :class:`VvnError`."""
    h = hashlib.sha256()
    with os_errors(path), open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def verify_sha256(path: str | os.PathLike, expected: str | None, what: str) -> None:
    """Check a file against its recorded digest; :class:`VvnError` naming it (and ``what`` it is) on a mismatch.

    ``expected`` None means the record holds no digest (written by an older vvn): nothing to check.
    """
    if expected is None:
        return
    if not Path(path).exists():
        raise VvnError(f"{path}: {what} is missing")
    if sha256_file(path) != expected:
        raise VvnError(f"{path}: {what} is corrupt (checksum mismatch); rebuild it")
