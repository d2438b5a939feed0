"""Worker processes that die with their parent, and an early check of a Dask scheduler address.

:func:`process_pool` is the one way vvn starts local worker processes (a spawn-context
:class:`~concurrent.futures.ProcessPoolExecutor`). Each worker runs :func:`_watch_parent`: a
daemon thread that exits the worker as soon as its parent is gone (the parent id changes when the
parent dies, even by SIGKILL; the worker is re-parented). So a killed ``vvn network build`` leaves
no worker computing or idling behind it. (``prctl(PR_SET_PDEATHSIG)`` is not used: it fires when
the *thread* that spawned the worker ends, which a pool's helper thread may do while the parent lives.)

:func:`check_scheduler` connects to a scheduler address with a short timeout before any work, so a
typo in ``--scheduler`` is reported at once, not after the graph is built.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Callable
from urllib.parse import urlsplit

from .errors import VvnError

__all__ = ["check_scheduler", "process_pool", "PARENT_CHECK_S", "DEFAULT_WORKERS"]

#: Local worker processes of the evaluations, the demo and the benchmarks (this project's 2-core laptop).
DEFAULT_WORKERS = 2

#: How often (seconds) a worker checks that its parent is alive.
PARENT_CHECK_S = 0.5


def _watch_parent(parent: int) -> None:
    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(PARENT_CHECK_S)

    if os.getppid() != parent:  # the parent died before we got here
        os._exit(1)
    threading.Thread(target=watch, name="vvn-parent-watch", daemon=True).start()


def _init(parent: int, initializer: Callable | None, initargs: tuple) -> None:
    _watch_parent(parent)
    if initializer is not None:
        initializer(*initargs)


def process_pool(workers: int, initializer: Callable | None = None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """A spawn-context process pool of ``workers`` whose processes exit when this process dies."""
    return ProcessPoolExecutor(max_workers=int(workers), mp_context=get_context("spawn"), initializer=_init,
                               initargs=(os.getpid(), initializer, tuple(initargs)))


def check_scheduler(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast (VvnError naming the address) when nothing answers at a Dask scheduler address.

    ``tcp://host:port`` (or ``host:port``) is checked with a plain TCP connection; other schemes
    (``tls://``, ``ws://``, ...) with a Dask client connection, both within ``timeout_s`` seconds.
    """
    text = str(address).strip()
    url = urlsplit(text if "://" in text else f"tcp://{text}")
    if url.scheme == "tcp":
        try:
            host, port = url.hostname, url.port
        except ValueError:
            host, port = None, None
        if not host or port is None:
            raise VvnError(f"--scheduler {address!r}: expected tcp://HOST:PORT")
        try:
            with socket.create_connection((host, port), timeout=timeout_s):
                return
        except OSError as exc:
            raise VvnError(f"--scheduler {address!r}: no Dask scheduler answers there "
                           f"({exc.strerror or exc.__class__.__name__})") from None
    try:
        from distributed import Client

        Client(text, timeout=f"{timeout_s}s").close()
    except Exception as exc:  # distributed raises OSError, TimeoutError, ValueError...
        raise VvnError(f"--scheduler {address!r}: cannot connect ({exc})") from None
