"""Signals held for the length of a block and delivered after it, to the handlers in place.

A stop signal (Ctrl-C, SIGTERM, SIGHUP) raises in the main thread wherever it lands; code that
must finish a step as one piece (a tick's hooks and its count in `sim.closed_loop`, a file's
footer in the recorder) holds them at the Python level: a process-directed signal may be taken by
any thread that does not mask it (BLAS and OpenMP pools), so masking in the main thread alone
does not hold it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

DEFERRED_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


def in_main_thread() -> bool:
    """Python handles signals in the main thread only."""
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP during the block, then deliver them to the handlers that
    were in place (main thread only; elsewhere a no-op)."""
    if not in_main_thread():
        yield
        return
    received: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: received.append(signum))
                for sig in DEFERRED_SIGNALS}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        for signum in dict.fromkeys(received):
            _deliver(signum, previous[signal.Signals(signum)])


def _deliver(signum: int, handler: object) -> None:
    """Act on a held signal as its handler would have."""
    if callable(handler):
        handler(signum, None)
    elif handler == signal.SIG_DFL:
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        os.kill(os.getpid(), signum)  # the default action (terminate), now that it is restored
