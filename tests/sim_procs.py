"""Helpers for the tests that run platoon-sim as a real process tree."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from sim_bridge.paths import SCENARIOS

REPO = Path(__file__).resolve().parent.parent
SHORT = SCENARIOS / "short.yaml"


def sim_cmd(out: Path, *extra: str, step_timeout: str = "20") -> list[str]:
    """platoon-sim on the short course; ``extra`` arguments come last."""
    return [
        sys.executable,
        "-m",
        "sim_bridge.cli",
        "--scenario",
        str(SHORT),
        "--out",
        str(out),
        "--step-timeout",
        step_timeout,
        *extra,
    ]


def platoon_sim(
    out: Path, *extra: str, step_timeout: str = "20", timeout: float = 240
) -> subprocess.CompletedProcess:
    return subprocess.run(
        sim_cmd(out, *extra, step_timeout=step_timeout),
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=timeout,
    )


def start_sim(out: Path, *extra: str, **popen: object) -> subprocess.Popen:
    """platoon-sim on the short course in the background."""
    return subprocess.Popen(sim_cmd(out, *extra), cwd=REPO, **popen)  # type: ignore[call-overload]


def alive(pid: int) -> bool:
    """Running (a zombie is not): the state field of /proc/<pid>/stat."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_for(pred: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll ``pred`` until it holds or ``timeout`` seconds have passed."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll)
    return True


def read_pids(out: Path, names: Iterable[str], timeout: float = 120) -> dict[str, int]:
    """``OUT/pids.json`` once it names every one of ``names`` (it is replaced
    atomically, so a read sees the whole file or none)."""
    path = out / "pids.json"
    got: dict[str, int] = {}

    def complete() -> bool:
        nonlocal got
        try:
            got = {k: int(v) for k, v in json.loads(path.read_text()).items()}
        except (OSError, ValueError):
            return False
        return set(names) <= set(got)

    assert wait_for(complete, timeout), f"{path} never named all of {sorted(names)}"
    return got


def gone_within(pids: dict[str, int], bound: float) -> dict[str, float | None]:
    """Seconds from now until each pid is no longer running (None: still running
    after ``bound`` seconds)."""
    t0 = time.monotonic()
    ended: dict[str, float | None] = {}

    def check() -> bool:
        for name, pid in pids.items():
            if name not in ended and not alive(pid):
                ended[name] = round(time.monotonic() - t0, 3)
        return len(ended) == len(pids)

    wait_for(check, bound, poll=0.02)
    return {name: ended.get(name) for name in pids}


def assert_none_left(pids: dict[str, int], timeout: float = 0.5) -> None:
    left = [name for name, t in gone_within(pids, timeout).items() if t is None]
    assert not left, f"{left} outlived the run"
