"""A child process that ends with its parent.

``platoon-sim`` starts the sim bridge and every agent with
``PLATOON_PARENT_PID`` (:func:`child_env`) in their environment; each calls
:func:`watch_parent` first thing. When that parent is gone, by whatever
signal (SIGKILL of the parent alone included), the child gets SIGTERM and
takes its orderly exit path (an agent: motors zeroed, stats written, session
closed); if it has not ended ``grace_s`` later it runs the :func:`at_hard_exit`
hooks and exits hard, after printing every thread's stack to stderr (where
the orderly exit hung). Two mechanisms:

- ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` (Linux, through ctypes): the kernel
  sends SIGTERM the moment the parent exits. It fires when the *thread* that
  started the child ends, so the parent must start children from its main
  thread (``platoon-sim`` does).
- a daemon thread polling ``os.getppid()`` every ``poll_s``: a child reparented
  to init or a subreaper no longer has the recorded parent. It sends the
  SIGTERM where prctl is unavailable, and arms the hard exit in any case.

A process started without the variable (a robot under systemd, an agent run by
hand) is not watched. The variable is removed from ``os.environ`` so that the
child's own children do not compare their parent against a pid that is not it.
"""

from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

PARENT_ENV = "PLATOON_PARENT_PID"
PR_SET_PDEATHSIG = 1
GRACE_S = 3.0
"""Seconds an orphan gets for its orderly exit before it exits hard."""
POLL_S = 0.1
ORPHAN_EXIT = 1
_before_hard_exit: list[Callable[[], None]] = []


def at_hard_exit(fn: Callable[[], None]) -> None:
    """Run ``fn`` before an orphan's hard exit (the bridge continues the agents
    it froze: a stopped process acts on no signal, its own death signal included)."""
    _before_hard_exit.append(fn)


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: this process's) plus this process as the parent to watch."""
    return {**(os.environ if env is None else env), PARENT_ENV: str(os.getpid())}


def _pdeathsig(sig: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def watch_parent(
    name: str = "", poll_s: float = POLL_S, grace_s: float = GRACE_S
) -> threading.Thread | None:
    """End this process when the parent named in ``PLATOON_PARENT_PID`` is gone
    (see the module's doc); a no-op (None) when the variable is not set."""
    raw = os.environ.pop(PARENT_ENV, None)
    if not raw:
        return None
    try:
        parent = int(raw)
    except ValueError:
        return None
    kernel = _pdeathsig(signal.SIGTERM)

    def orphaned() -> bool:
        return os.getppid() != parent

    def watch() -> None:
        while not orphaned():
            time.sleep(poll_s)
        with contextlib.suppress(OSError):
            print(f"{name or 'child'}: parent {parent} gone; stopping", file=sys.stderr, flush=True)
        if not kernel:
            os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace_s)
        with contextlib.suppress(Exception):  # where the orderly exit hung, for its log
            print(
                f"{name or 'child'}: orderly exit not done in {grace_s:g} s; exiting hard."
                " Its threads:",
                file=sys.stderr,
                flush=True,
            )
            faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        for fn in _before_hard_exit:
            with contextlib.suppress(Exception):
                fn()
        os._exit(ORPHAN_EXIT)  # the orderly exit hung: no process outlives its parent

    th = threading.Thread(target=watch, name="parent-watch", daemon=True)
    th.start()
    if kernel and orphaned():
        # the parent died before prctl took effect: the kernel will not signal
        os.kill(os.getpid(), signal.SIGTERM)
    return th
