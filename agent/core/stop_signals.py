"""Set a ``threading.Event`` on SIGTERM/SIGINT without taking a lock in the handler.

Why not ``signal.signal(SIGTERM, lambda *_: stop.set())``: Python runs a
signal handler in the main thread between two bytecodes, wherever that thread
is. ``Event.set`` takes the event's lock, and the main thread may hold it at
that moment. That happens inside the ``set`` of a first handler that a
second signal interrupts (an orphaned agent can get several SIGTERMs at once).
It also happens inside ``Event.wait``, before that call has released the lock
(the periodic scheduler waits on the stop event itself). ``set`` then waits
for a lock that its own thread holds. The process hangs with its motors not
zeroed, until something kills it. A fresh-clone CI run caught one such agent.
Its stack, printed by :mod:`agent.core.lifetime` before the hard exit, showed
four nested handlers stuck in ``Event.set``.

Here the handler only writes a byte to a pipe (no lock; a full pipe means a
byte is already waiting). A daemon thread blocked on the other end sets the
event, from an ordinary thread, where taking its lock is safe.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterable
from typing import Any

DEFAULT_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def set_on_signals(
    event: threading.Event, signals: Iterable[signal.Signals] = DEFAULT_SIGNALS
) -> None:
    """Install handlers (main thread only, as ``signal.signal``) that set ``event``
    soon after any of ``signals`` arrives, however many arrive and wherever they
    interrupt the main thread."""
    r, w = os.pipe()
    os.set_blocking(w, False)

    def handler(_signum: int, _frame: Any) -> None:
        with contextlib.suppress(OSError):  # BlockingIOError: a byte already waits
            os.write(w, b"\0")

    def relay() -> None:
        with contextlib.suppress(OSError):
            os.read(r, 1)
        event.set()

    threading.Thread(target=relay, name="stop-signal-relay", daemon=True).start()
    for sig in signals:
        signal.signal(sig, handler)
