"""Shared test fixtures, and a leak check that runs around every test.

The leak check exists because one test that leaves a Zenoh session, a child
process or a pseudo-terminal open slows or breaks the tests after it (a stray
agent keeps answering on a port, a session keeps a router link up, a pty
keeps a fake device's reader thread alive). Each test must clean up what it
opened; the check fails the test that did not, naming what it left.

- Zenoh sessions: ``zenoh.open`` is wrapped for the whole run; every session a
  test opens must be closed when the test ends (sessions opened by fixtures of
  a wider scope are opened before the test starts and are not counted).
- Processes: every process a test starts inherits ``PLATOON_TEST_CASE`` from
  the environment, so its children and grandchildren do too, even after they
  are re-parented to init. After the test no running process may carry that
  test's token. Zombies (exited, not yet reaped) do not count.
- Pseudo-terminals: the set of this process's open file descriptors on
  ``/dev/ptmx`` or ``/dev/pts/*`` must be the same after the test as before.

Opt out with ``@pytest.mark.leaks_ok`` only where the leak is the thing being
tested and the test cleans up itself.
"""

from __future__ import annotations

import contextlib
import os
import time
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh
from hypothesis import HealthCheck, settings

# Hypothesis's default 200 ms deadline per example and its "input generation is
# slow" health check are wall-clock rates a loaded CI machine decides, not
# properties of the code: off (issue 16). Examples are drawn from a fixed seed,
# so a CI failure is the same failure on every run and on a developer's machine
# (a fresh clone has no example database to replay it from); set
# HYPOTHESIS_PROFILE=explore to draw new examples. An explicit @settings on a
# test still wins for what it sets.
settings.register_profile(
    "platoon", deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "explore", deadline=None, suppress_health_check=[HealthCheck.too_slow], max_examples=500
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "platoon"))

_CASE_ENV = "PLATOON_TEST_CASE"
_opened: list[Any] = []
_real_open = zenoh.open


def _recording_open(*args: Any, **kwargs: Any) -> Any:
    session = _real_open(*args, **kwargs)
    _opened.append(session)
    return session


zenoh.open = _recording_open


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "leaks_ok: the test checks its own cleanup")


def _state(pid: str) -> str:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def processes_with_token(token: str) -> list[tuple[int, str]]:
    """Running processes whose environment carries ``PLATOON_TEST_CASE=token``."""
    needle = f"{_CASE_ENV}={token}".encode()
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                env = f.read()
        except OSError:
            continue
        if needle in env.split(b"\0") and _state(pid) not in ("Z", "X", "gone"):
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    cmd = f.read().replace(b"\0", b" ").decode(errors="replace")[:160]
            except OSError:
                cmd = "?"
            found.append((int(pid), cmd))
    return found


def _pty_fds() -> set[str]:
    fds = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target == "/dev/ptmx" or target.startswith("/dev/pts/"):
            fds.add(f"{fd}->{target}")
    return fds


@pytest.fixture(autouse=True)
def no_leaks(request: pytest.FixtureRequest) -> Iterator[None]:
    """Fail the test that leaves a Zenoh session, a process or a pty open."""
    token = uuid.uuid4().hex
    os.environ[_CASE_ENV] = token
    _opened.clear()
    ptys_before = _pty_fds()
    yield
    os.environ.pop(_CASE_ENV, None)
    if request.node.get_closest_marker("leaks_ok"):
        return
    problems = []
    sessions = [s for s in _opened if not s.is_closed()]
    _opened.clear()
    for s in sessions:
        s.close()
    if sessions:
        problems.append(f"{len(sessions)} Zenoh session(s) left open")
    # A process told to stop at the very end of a test may need a moment to exit.
    deadline = time.monotonic() + 3.0
    left = processes_with_token(token)
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = processes_with_token(token)
    for pid, cmd in left:
        problems.append(f"process {pid} left running: {cmd}")
        with contextlib.suppress(OSError):
            os.kill(pid, 9)
    new_ptys = _pty_fds() - ptys_before
    if new_ptys:
        problems.append(f"pty file descriptors left open: {sorted(new_ptys)}")
    if problems:
        pytest.fail("leak check: " + "; ".join(problems), pytrace=False)
