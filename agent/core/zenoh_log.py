"""Zenoh's own log, routed through Python's :mod:`logging`.

Why: zenoh-python 1.x starts its Rust log with ``init_log_from_env_or(level)``
and offers no hook into Python's logging (checked in 1.10: the bindings export
only that and ``try_init_log_from_env``); the Rust subscriber writes its lines to
file descriptor 1 in its own coloured format, mixed into whatever the program
prints on stdout. With ``--log-level debug`` a person wants Zenoh's lines beside
ours, as ``DEBUG zenoh.net.runtime: ...`` on stderr, filtered by the same handler.

How: fd 1 becomes a pipe read by a daemon thread; Python's own ``sys.stdout`` is
re-opened on a duplicate of the original stdout, so what the program prints goes
where it always went, directly. Each line from the pipe that parses as a Zenoh
log line (``<time> <LEVEL> ThreadId(..) <target>: <message>``, ANSI colours
stripped) is re-logged on the logger named after its target (``zenoh::net::runtime``
-> ``zenoh.net.runtime``); any other line (a child process that inherited stdout,
an old reference to the previous ``sys.stdout``) is copied to the original stdout
unchanged. At exit fd 1 is restored and the pipe drained.

Only :func:`route` installs this, and only ``--log-level debug`` calls it
(:func:`agent.core.cliargs.setup_logging`): a child that inherits the piped stdout
writes through this process, which is fine for a diagnostic run but would be a
surprise for a viewer left running after a normal one.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import re
import sys
import threading

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_LINE = re.compile(
    r"^\S+\s+(?P<level>TRACE|DEBUG|INFO|WARN|ERROR)\s+(?:ThreadId\(\d+\)\s+)?"
    r"(?P<target>[A-Za-z_][\w:]*)(?:\{[^}]*\})?:\s?(?P<message>.*)$"
)
_ZENOH_START = re.compile(rb"^(?:\x1b\[|\d{4}-)")
"""How a Zenoh log line begins (a colour code or its timestamp): only such a partial
line is held until its newline."""
LEVELS = {
    "TRACE": logging.DEBUG,
    "DEBUG": logging.DEBUG,
    "INFO": logging.INFO,
    "WARN": logging.WARNING,
    "ERROR": logging.ERROR,
}

_routed: _Router | None = None


def parse(line: str) -> tuple[int, str, str] | None:
    """``(level, logger name, message)`` of one Zenoh log line, or None if it is not one."""
    m = _LINE.match(_ANSI.sub("", line).rstrip("\r\n"))
    if m is None:
        return None
    return LEVELS[m["level"]], m["target"].replace("::", "."), m["message"]


class _Router:
    """The pipe on fd 1 and the thread that turns its lines into log records."""

    def __init__(self) -> None:
        sys.stdout.flush()
        self.original = os.dup(1)
        read, write = os.pipe()
        os.dup2(write, 1)
        os.close(write)
        self._read = read
        tty = os.isatty(self.original)
        encoding = getattr(sys.stdout, "encoding", None) or "utf-8"
        self.stdout = open(  # noqa: SIM115  (the process's stdout from now on)
            self.original, "w", buffering=1 if tty else -1, encoding=encoding, closefd=False
        )
        sys.stdout = self.stdout
        self._thread = threading.Thread(target=self._run, name="zenoh-log", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    def _run(self) -> None:
        pending = b""
        while True:
            try:
                chunk = os.read(self._read, 65536)
            except OSError:
                return
            if not chunk:
                if pending:
                    self._line(pending)
                return
            pending += chunk
            *lines, pending = pending.split(b"\n")
            for raw in lines:
                self._line(raw + b"\n")
            if pending and not _ZENOH_START.match(pending):
                self._passthrough(pending)  # a prompt or a "\r" bar: not held back
                pending = b""

    def _line(self, raw: bytes) -> None:
        text = raw.decode("utf-8", "replace")
        parsed = parse(text)
        if parsed is None:
            self._passthrough(raw)  # not Zenoh's: where it was going anyway
            return
        level, name, message = parsed
        logging.getLogger(name).log(level, "%s", message)

    def _passthrough(self, raw: bytes) -> None:
        with contextlib.suppress(OSError):
            os.write(self.original, raw)

    def close(self) -> None:
        """Restore fd 1 and read what is left in the pipe (at most about a second)."""
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        with contextlib.suppress(OSError):
            os.dup2(self.original, 1)  # the pipe's last writer here: the reader sees EOF
        self._thread.join(1.0)


def route() -> bool:
    """Route Zenoh's log (fd 1) through :mod:`logging`; idempotent. False if fd 1
    cannot be replaced (no stdout at all)."""
    global _routed
    if _routed is not None:
        return True
    try:
        os.fstat(1)
    except OSError:
        return False
    _routed = _Router()
    return True
