"""Helpers for the tests that run platoon-sim as a real process tree."""

from __future__ import annotations

import subprocess
import sys
import time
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


def assert_none_left(pids: dict[str, int]) -> None:
    time.sleep(0.5)
    for name, pid in pids.items():
        assert not alive(pid), f"{name} outlived the run"
