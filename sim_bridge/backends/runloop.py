"""The loop both backends share: step until the duration ends, the platoon
stalls, or the leader has been at its goal for ``settle_seconds``; report
progress every ``progress_every`` seconds of sim time; summarise."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sim_bridge.faults.report import judge
from sim_bridge.scenario import LoadedScenario
from sim_bridge.world.monitor import Monitor

Progress = Callable[[float, dict[str, Any]], None]


def _fmt(value: Any) -> str:
    """A progress value a person reads: floats to 3 decimals, numpy scalars as numbers."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float | np.floating):
        return f"{float(value):.3f}"
    if isinstance(value, int | np.integer):
        return str(int(value))
    return str(value)


class ProgressReport:
    """Every ``progress_every`` s of sim time: on a terminal one bar redrawn in place
    (sim time, real-time factor, ETA), otherwise (a log, a pipe) one line each."""

    def __init__(self, prefix: str, quiet: bool, duration: float, tty: bool) -> None:
        self.prefix, self.quiet, self.duration, self.tty = prefix, quiet, duration, tty
        self.start = time.monotonic()
        self.drawn = False

    def __call__(self, t: float, info: dict[str, Any]) -> None:
        if self.quiet:
            return
        wall = max(time.monotonic() - self.start, 1e-9)
        rtf = t / wall
        eta = (self.duration - t) / rtf if rtf > 0 else float("inf")
        bits = " ".join(f"{k}={_fmt(v)}" for k, v in info.items())
        timing = f"x{rtf:.1f} real time, ETA <= {eta:.0f} s"
        if self.tty:
            done = int(24 * min(t / self.duration, 1.0))
            bar = "#" * done + "." * (24 - done)
            line = f"[{bar}] t = {t:6.1f} / {self.duration:.0f} s  {timing}  {bits}"
            width = shutil.get_terminal_size((100, 20)).columns - 1
            print("\r" + line[:width].ljust(width), end="", flush=True)
            self.drawn = True
        else:
            print(
                f"{self.prefix} t = {t:6.1f} / {self.duration:.0f} s  {timing}  {bits}", flush=True
            )

    def end(self) -> None:
        if self.drawn:
            print(flush=True)  # leave the bar; the table starts on its own line
            self.drawn = False


def run_steps(
    ls: LoadedScenario,
    monitor: Monitor,
    step: Callable[[], bool],
    info: Callable[[], dict[str, Any]],
    progress: Progress | None,
    progress_every: float = 5.0,
) -> tuple[float, bool]:
    """Run ``step`` (False: abort) to the end; returns (wall seconds, completed)."""
    sc = ls.scenario
    t0 = time.perf_counter()
    next_report = progress_every
    for _ in range(round(sc.duration / sc.dt)):
        if not step():
            return time.perf_counter() - t0, False
        if progress is not None and monitor.t >= next_report:
            next_report += progress_every
            progress(
                monitor.t, {**info(), "violations": sum(f.violations for f in monitor.followers)}
            )
        if settled(ls, monitor):
            break
    return time.perf_counter() - t0, True


def settled(ls: LoadedScenario, monitor: Monitor) -> bool:
    """The run is over before its duration: stalled, or the leader at its goal
    for ``settle_seconds``."""
    goal = monitor.goal_time if monitor.goal_reached else None
    return monitor.stalled or (
        goal is not None and monitor.t - goal >= ls.scenario.monitor.settle_seconds
    )


def summarise(
    ls: LoadedScenario, monitor: Monitor, wall: float, backend: str, **extra: Any
) -> dict[str, Any]:
    """``summary.json``: the monitor's verdict plus what the run was, judged
    against the faults' required halts (both backends: the same verdict)."""
    sc = ls.scenario
    ctrl = ls.configs[1].controller
    summary = monitor.summary(
        wall,
        {
            "scenario": sc.name,
            "backend": backend,
            "robots": ls.ids,
            "q_reading": ctrl.q_reading,
            "obstacle_sign": ctrl.obstacle_sign,
            "dt": sc.dt,
            "seed": sc.seed,
            "expect": sc.expect,
            "realtime_factor": round(monitor.t / max(wall, 1e-9), 2),
            # where each robot's odometry frame sits in the world (platoon-export's
            # /tf_static): a tool reading the run needs no scenario loader
            "start_poses": {
                rid: [float(v) for v in pose]
                for rid, pose in zip(ls.ids, ls.start_poses(), strict=True)
            },
            **extra,
        },
    )
    return judge(summary)
