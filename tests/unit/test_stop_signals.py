"""agent/core/stop_signals.py: SIGTERM/SIGINT set a stop event even when they
arrive while the main thread holds that event's own lock (inside ``Event.set``
or ``Event.wait``), where a handler calling ``Event.set`` deadlocks. A fresh-
clone CI run caught an orphaned agent hung that way (four nested handlers in
``Event.set``); the naive handler is run here too, to show the case is real."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

from tests.sim_procs import REPO

CHILD = """
import os, signal, threading, time
from agent.core.stop_signals import set_on_signals
stop = threading.Event()
if {naive}:
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
else:
    set_on_signals(stop)
with stop._cond:  # the main thread holds the event's lock, as inside Event.set/wait
    for _ in range(3):  # an orphan's death signal and its bridge's, and more
        os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(0.2)  # the handlers run here, between bytecodes
print("handled", flush=True)
print("set", stop.wait(2.0), flush=True)
"""


def _run(naive: bool, timeout: float) -> subprocess.CompletedProcess[str] | None:
    code = textwrap.dedent(CHILD).format(naive=naive)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    try:
        return subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, env=env
        )
    except subprocess.TimeoutExpired:
        return None


def test_signals_while_the_main_thread_holds_the_events_lock_still_set_it() -> None:
    r = _run(naive=False, timeout=20.0)
    assert r is not None, "the process hung on its own signal handler"
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["handled", "set", "True"]


def test_the_naive_handler_deadlocks_there() -> None:
    """The case above is the one that hangs ``lambda *_: stop.set()`` (killed
    after 3 s): what the test guards against is real, not hypothetical."""
    assert _run(naive=True, timeout=3.0) is None
