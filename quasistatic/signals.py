"""Two-stage SIGINT/SIGTERM handling, shared by a severing run and a local sweep's parent.

The first signal only sets a flag (and runs the caller's ``on_first``: say what happens,
pass it on); the caller finishes what it is doing, saves and stops.  A second signal, at
least :data:`SIGNAL_REPEAT_WINDOW` after the first, acts at once: the previous handlers
are restored (the default action where they ignored or only recorded the signal),
``on_second`` runs, then KeyboardInterrupt (SIGINT) or the signal's own action (SIGTERM).
"""
from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager

#: a second signal within this time [s] of the first is the same request delivered twice
#: (a batch system signals every process of a job, and a sweep's parent forwards it too)
SIGNAL_REPEAT_WINDOW = 1.0

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _quiet(handler) -> bool:
    """A handler that does not stop the process: none, ignored, or one that only records
    (marked ``records_only``, as a sweep worker's between runs)."""
    return handler in (None, signal.SIG_IGN) or getattr(handler, "records_only", False)


@contextmanager
def two_stage_signals(enabled=True, on_first=None, on_second=None, box=None):
    """Install the two-stage handler for SIGINT and SIGTERM while the block runs.

    Yields ``box`` (``{'signum': None, 't': 0.0}`` unless given, e.g. pre-filled with a
    stop recorded earlier): ``box['signum']`` is set at the first signal.  ``on_first(
    signum)`` and ``on_second(signum)`` are called from the handler.  Only in the main
    thread (Python delivers signals there) and when ``enabled``; the old handlers are
    restored after."""
    box = {"signum": None, "t": 0.0} if box is None else box
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield box
        return
    old = {s: signal.getsignal(s) for s in SIGNALS}

    def restore():
        for s in SIGNALS:
            signal.signal(s, signal.SIG_DFL if _quiet(old[s]) else old[s])

    def handler(signum, frame):
        if box["signum"] is not None:  # the second one: stop now
            if time.monotonic() - box["t"] < SIGNAL_REPEAT_WINDOW:
                return
            restore()
            if on_second is not None:
                on_second(signum)
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            signal.raise_signal(signum)
            return
        box["signum"], box["t"] = signum, time.monotonic()
        if on_first is not None:
            on_first(signum)

    for s in SIGNALS:
        signal.signal(s, handler)
    try:
        yield box
    finally:
        for s in SIGNALS:
            signal.signal(s, old[s] if old[s] is not None else signal.SIG_DFL)
