"""The loop both backends share: step until the duration ends, the platoon
stalls, or the leader has been at its goal for ``settle_seconds``; report
progress every ``progress_every`` seconds of sim time; summarise."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from sim_bridge.faults.report import judge
from sim_bridge.scenario import LoadedScenario
from sim_bridge.world.monitor import Monitor

Progress = Callable[[float, dict[str, Any]], None]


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
        goal = monitor.goal_time if monitor.goal_reached else None
        if monitor.stalled or (goal is not None and monitor.t - goal >= sc.monitor.settle_seconds):
            break
    return time.perf_counter() - t0, True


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
