"""Injected file-system faults for the reliability tests (root ignores chmod, so faults are injected).

:func:`read_only` makes every write under a folder fail with EROFS, as a read-only mount does (at
open for writing, mkdir, rename); :func:`disk_full` lets files be created but makes their writes
fail with ENOSPC after a few kilobytes, as a full disk does.
"""

from __future__ import annotations

import builtins
import errno
import io
import os
from pathlib import Path

_WRITE_MODES = set("wax+")


def _under(path, root: Path) -> bool:
    try:
        p = Path(os.fsdecode(path)).absolute()
    except TypeError:  # a file descriptor
        return False
    return p == root or root in p.parents


def read_only(monkeypatch, root) -> None:
    """Every write under ``root`` (open for writing, mkdir, rename, unlink) fails with EROFS."""
    root = Path(root).absolute()
    real_open, real_mkdir, real_replace, real_rename, real_unlink = builtins.open, os.mkdir, os.replace, os.rename, os.unlink

    def fail(path):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))

    def open_(file, mode="r", *a, **k):
        if _WRITE_MODES & set(mode) and _under(file, root):
            fail(file)
        return real_open(file, mode, *a, **k)

    def mkdir(path, *a, **k):
        if _under(path, root):
            fail(path)
        return real_mkdir(path, *a, **k)

    def replace(src, dst, *a, **k):
        if _under(dst, root) or _under(src, root):
            fail(dst)
        return real_replace(src, dst, *a, **k)

    def rename(src, dst, *a, **k):
        if _under(dst, root) or _under(src, root):
            fail(dst)
        return real_rename(src, dst, *a, **k)

    def unlink(path, *a, **k):
        if _under(path, root):
            fail(path)
        return real_unlink(path, *a, **k)

    monkeypatch.setattr(builtins, "open", open_)
    monkeypatch.setattr(io, "open", open_)
    monkeypatch.setattr(os, "mkdir", mkdir)
    monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setattr(os, "rename", rename)
    monkeypatch.setattr(os, "unlink", unlink)


class _FullFile:
    """A file whose writes fail with ENOSPC once ``budget`` bytes were written."""

    def __init__(self, f, budget: int):
        self._f, self._left = f, budget

    def write(self, data):
        n = len(data) if not isinstance(data, memoryview) else data.nbytes
        if n > self._left:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._left -= n
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()

    def __iter__(self):
        return iter(self._f)


def disk_full(monkeypatch, root, budget: int = 4096) -> None:
    """Files opened for writing under ``root`` accept ``budget`` bytes, then fail with ENOSPC."""
    root = Path(root).absolute()
    real_open = builtins.open

    def open_(file, mode="r", *a, **k):
        f = real_open(file, mode, *a, **k)
        if _WRITE_MODES & set(mode) and _under(file, root):
            return _FullFile(f, budget)
        return f

    monkeypatch.setattr(builtins, "open", open_)
    monkeypatch.setattr(io, "open", open_)


def tree(root) -> dict[str, bytes]:
    """Every file under ``root`` (relative path -> bytes), for before/after comparisons."""
    root = Path(root)
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
