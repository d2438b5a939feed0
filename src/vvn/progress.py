"""Progress bars: a clean tqdm bar on a terminal, a plain line now and then in a log, nothing when off.

Every stage reports progress through :func:`bar`. On a terminal (stderr is a TTY) it is a tqdm bar
that is removed when done; otherwise (a log file, a pipe, CI) it writes one line
``desc: n/total unit`` at most every :data:`LOG_INTERVAL_S` seconds and one when finished, never a
carriage return. A bar with nothing to do (``total == 0``) draws nothing.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Iterable, Iterator

__all__ = ["bar", "LOG_INTERVAL_S"]

#: Seconds between two progress lines when stderr is not a terminal.
LOG_INTERVAL_S = 10.0


class _Off:
    def __init__(self, iterable: Iterable | None = None):
        self._it = iterable

    def __iter__(self) -> Iterator:
        return iter(self._it if self._it is not None else ())

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, s: str) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Lines(_Off):
    """Line-based progress for logs: ``desc: n/total unit`` every LOG_INTERVAL_S seconds and at the end."""

    def __init__(self, iterable: Iterable | None, total: int | None, desc: str, unit: str, initial: int, stream):
        super().__init__(iterable)
        self.total, self.desc, self.unit, self.n, self.stream = total, desc, unit, initial, stream
        self._last = time.monotonic()
        self._closed = False
        self._printed = False

    def __iter__(self) -> Iterator:
        for x in super().__iter__():
            yield x
            self.update(1)
        self.close()

    def _line(self) -> None:
        tot = f"/{self.total}" if self.total is not None else ""
        self.stream.write(f"{self.desc}: {self.n}{tot} {self.unit}\n")
        self.stream.flush()
        self._printed = True

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self._last >= LOG_INTERVAL_S:
            self._last = now
            self._line()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._printed or self.n:
                self._line()


def bar(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
        progress: bool = True, initial: int = 0, stream: Any = None):
    """A progress reporter (iterate it, or call ``update(n)``; use it as a context manager).

    Parameters
    ----------
    iterable : what to iterate (optional; else call ``update``).
    total : number of steps (default ``len(iterable)`` when it has one).
    desc, unit : label and unit of the count.
    progress : False draws nothing.
    initial : steps already done (a resumed run).
    stream : where to write (default stderr).
    """
    stream = sys.stderr if stream is None else stream
    if total is None and iterable is not None and hasattr(iterable, "__len__"):
        total = len(iterable)
    if not progress or total == 0 or (total is not None and initial >= total):
        return _Off(iterable)
    if getattr(stream, "isatty", lambda: False)():
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, initial=initial, file=stream, leave=False,
                    dynamic_ncols=True)
    return _Lines(iterable, total, desc, unit, initial, stream)
