"""agent/core/lifetime.py: a child started with ``child_env`` ends when its
parent is SIGKILLed, through the kernel's death signal or, without it, the
polling thread; one that ignores SIGTERM runs its at_hard_exit hooks and exits
hard after the grace, its threads' stacks in its log."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from tests.sim_procs import REPO, alive, gone_within

CHILD = """
import signal, sys, time
from agent.core import lifetime
if {no_prctl}:
    lifetime._pdeathsig = lambda sig: False
if {ignore_term}:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
else:
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
lifetime.at_hard_exit(lambda: open({marker!r}, "w").close())
lifetime.watch_parent("child", grace_s={grace})
print("ready", flush=True)
while True:
    time.sleep(1)
"""

PARENT = """
import subprocess, sys
from agent.core.lifetime import child_env
c = subprocess.Popen([sys.executable, "-c", sys.argv[1]], env=child_env(), stdout=subprocess.PIPE,
                     stderr=open(sys.argv[2], "w"), text=True)
assert c.stdout.readline().strip() == "ready"
print(c.pid, flush=True)
sys.stdin.read()  # until killed
"""


def _parent_with_child(child_code: str, stderr: str) -> tuple[subprocess.Popen, int]:
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, child_code, stderr],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert parent.stdout is not None
    line = parent.stdout.readline()
    assert line.strip().isdigit(), line
    return parent, int(line)


@pytest.mark.parametrize(
    "no_prctl, ignore_term, grace, bound",
    [
        (False, False, 3.0, 1.0),  # PR_SET_PDEATHSIG: SIGTERM at once
        (True, False, 3.0, 1.0),  # the polling thread (0.1 s) sends it
        (False, True, 0.5, 2.0),  # SIGTERM ignored: hard exit after the grace
    ],
    ids=["pdeathsig", "poll", "hard-exit"],
)
def test_child_ends_when_its_parent_is_sigkilled(
    tmp_path, no_prctl: bool, ignore_term: bool, grace: float, bound: float
) -> None:
    marker = str(tmp_path / "hard-exit-hook-ran")
    code = textwrap.dedent(CHILD).format(
        no_prctl=no_prctl, ignore_term=ignore_term, grace=grace, marker=marker
    )
    err = tmp_path / "child.err"
    parent, child = _parent_with_child(code, str(err))
    try:
        time.sleep(0.3)  # the child keeps running while its parent lives
        assert alive(child)
        parent.kill()
        parent.wait()
        ended = gone_within({"child": child}, bound)["child"]
    finally:
        if alive(child):
            os.kill(child, signal.SIGKILL)
    assert ended is not None, f"the child outlived its parent by more than {bound} s"
    # the hard exit (and only it) runs the at_hard_exit hooks first
    assert os.path.exists(marker) == ignore_term
    log = err.read_text()
    if ignore_term:
        assert ended >= grace - 0.2  # it was the hard exit, not SIGTERM
        # ...and its log says where the orderly exit hung: every thread's stack
        assert "gone; stopping" in log
        assert "orderly exit not done in 0.5 s; exiting hard" in log
        assert "Current thread" in log and "in <module>" in log, log
    else:
        assert "exiting hard" not in log


def test_not_watched_without_the_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    from agent.core import lifetime

    monkeypatch.delenv(lifetime.PARENT_ENV, raising=False)
    assert lifetime.watch_parent() is None
