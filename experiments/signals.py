"""Process signals of a run: SIGTERM and SIGHUP end it like Ctrl-C, and output writes hold them.

`timeout`, CI runners, batch schedulers and a dropped SSH session stop a process with SIGTERM or
SIGHUP, whose default action kills it at once: no summary, a recording without its footer.
`terminate_on_signals` turns the first of them into `RunTerminated` in the main thread (the loop
then ends with status "terminated" and every hook closes its outputs); later ones are ignored so
that they cannot interrupt that shutdown. `signals_deferred` (from `sim.held_signals`, where the
loop uses it too) holds SIGINT, SIGTERM and SIGHUP while a file is being finished and delivers
them afterwards.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

from sim.exceptions import RunTerminated
from sim.held_signals import DEFERRED_SIGNALS, in_main_thread, signals_deferred

__all__ = ["DEFERRED_SIGNALS", "TERMINATING_SIGNALS", "signals_deferred", "terminate_on_signals"]

TERMINATING_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


@contextlib.contextmanager
def terminate_on_signals() -> Iterator[None]:
    """SIGTERM/SIGHUP raise `RunTerminated` (once) inside the block; previous handlers return
    afterwards. Outside the main thread (where Python cannot handle signals) it does nothing."""
    if not in_main_thread():
        yield
        return
    state = {"raised": False}

    def handler(signum: int, frame: object) -> None:
        if state["raised"]:
            return  # already ending: let the shutdown finish writing
        state["raised"] = True
        raise RunTerminated(signal.Signals(signum))

    previous = {sig: signal.signal(sig, handler) for sig in TERMINATING_SIGNALS}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
