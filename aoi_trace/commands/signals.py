"""Record/replay/sweep/view jobs: SIGINT and SIGTERM as a request to stop, or as Ctrl-C.

The jobs that own files, viewer processes and clusters use these so that a signal leaves no
``.partial`` file and no process behind; :func:`sigint_blocked` lets the sweep's worker processes
leave Ctrl-C to it. Signal handlers can only be installed in a process's main thread; elsewhere (a
Dask worker thread) the context managers do nothing.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def stop_on_signals() -> Iterator[list[str]]:
    """Turn SIGINT and SIGTERM into a request to stop at the next block (the list gets its name)."""
    requested: list[str] = []
    if threading.current_thread() is not threading.main_thread():  # a worker thread (Dask): no handlers
        yield requested
        return

    def handler(signum: int, _frame: object) -> None:
        requested.append(signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield requested
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt, so that a long command cleans up as it does on Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def sigint_blocked() -> Iterator[Callable[[], None]]:
    """Block SIGINT while worker processes are started, so that they inherit it blocked (Ctrl-C reaches the
    whole terminal process group: the workers then ignore it and this process, the client, handles it).

    Threads started meanwhile (a cluster's event loop, the threads that spawn its workers) keep the mask,
    and each process they start inherits it. A thread started before may still take the signal: it is
    then only noted. The context gives a function that unblocks SIGINT and raises KeyboardInterrupt if
    Ctrl-C came meanwhile; leaving the context does the same. Outside the main thread, and where there
    are no signal masks (Windows), it does nothing.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield lambda: None
        return
    came: list[int] = []
    handler = signal.signal(signal.SIGINT, lambda signum, _frame: came.append(signum))
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    done = False

    def unblock() -> None:
        nonlocal done
        if done:
            return
        done = True
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a SIGINT pending on this thread is noted here
        signal.signal(signal.SIGINT, handler)
        if came:
            raise KeyboardInterrupt

    try:
        yield unblock
    finally:
        unblock()
