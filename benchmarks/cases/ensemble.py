"""Ensemble throughput: B runs in one :class:`sim_bridge.backends.ensemble.EnsembleSim`
against the same B runs stepped one after another by ``BatchSim``.

The runs are the short course (3 robots) with B seeds and k_d cycling over
0.5, 1, 2 (issue 13's example sweep), each cut to ``duration`` seconds so
the sequential half stays affordable: 200 runs of 5 s (500 steps each) in
full, 12 runs of 1 s with ``--quick``. Loading is not timed.

Both are timed in the same process and interleaved against the machine's
load: the first half of the runs alone, then the whole ensemble, then the
second half alone; the ratio is (sum of the lone runs' times) / (the
ensemble's time), in wall and in process CPU time (CPU time is the steadier
of the two on a shared machine). The baseline is the median lone run. The
case also checks that every ensemble run's summary equals its lone run's
(but for the wall-time fields): a speed-up that changed a result would be
no speed-up.
"""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np

from benchmarks.cases.common import ROOT, Baseline, Ctx, Result, Target, make_result
from sim_bridge.backends.ensemble import EnsembleSim
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.scenario import LoadedScenario, load_run

SHORT = ROOT / "configs" / "scenarios" / "short.yaml"
K_D = (0.5, 1.0, 2.0)


def _runs(n: int, duration: float) -> list[LoadedScenario]:
    return [
        load_run(SHORT, [f"controller.k_d={K_D[i % 3]}"], [], "inprocess", duration, seed=i)
        for i in range(n)
    ]


def _comparable(summary: dict[str, Any]) -> dict[str, Any]:
    s = copy.deepcopy(summary)
    s["fleet"].pop("wall_time")
    s.pop("realtime_factor")
    return s


def _alone(runs: list[LoadedScenario]) -> tuple[list[float], list[float], list[dict[str, Any]]]:
    """Per run (wall s, CPU s, summary), each stepped alone."""
    walls, cpus, sums = [], [], []
    for ls in runs:
        sim = BatchSim(ls)
        w0, c0 = time.perf_counter(), time.process_time()
        sums.append(sim.run())
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return walls, cpus, sums


def ensemble(ctx: Ctx) -> list[Result]:
    """Target (issue 13): >= 5x the throughput of sequential runs on 200 runs."""
    n = ctx.pick(200, 12)
    duration = 5.0 if not ctx.quick else 1.0
    half = n // 2
    first = _alone(_runs(n, duration)[:half])
    ens = EnsembleSim(_runs(n, duration))
    w0, c0 = time.perf_counter(), time.process_time()
    got = ens.run()
    e_wall, e_cpu = time.perf_counter() - w0, time.process_time() - c0
    second = _alone(_runs(n, duration)[half:])
    walls = first[0] + second[0]
    cpus = first[1] + second[1]
    alone = first[2] + second[2]
    identical = all(_comparable(a) == _comparable(b) for a, b in zip(alone, got, strict=True))
    speedup = sum(walls) / e_wall
    speedup_cpu = sum(cpus) / e_cpu
    steps = sum(s["fleet"]["steps"] for s in got)
    per_run_alone = np.asarray(walls) * 1e3
    return [
        make_result(
            name="sim.ensemble.throughput",
            title=f"EnsembleSim, {n} short runs of {duration:g} s (3 robots), vs each alone",
            unit="ms/run",
            samples=[e_wall / n * 1e3],
            baseline=Baseline(
                "batchsim_alone",
                "the same runs, each BatchSim(ls).run() alone (median run)",
                float(np.median(per_run_alone)),
                "ms/run",
            ),
            ratio_meaning=(
                "ensemble wall time per run over the median lone run's "
                "(the throughput gain is the inverse, see value)"
            ),
            target=Target(">=", 5.0, "x throughput", stat="value"),
            value=speedup,
            extra={
                "runs": n,
                "duration_s": duration,
                "robot_steps": steps * 3,
                "speedup_wall": speedup,
                "speedup_cpu": speedup_cpu,
                "ensemble_wall_s": e_wall,
                "ensemble_cpu_s": e_cpu,
                "alone_wall_s": sum(walls),
                "alone_cpu_s": sum(cpus),
                "ensemble_us_per_robot_step": e_wall / (steps * 3) * 1e6,
                "alone_us_per_robot_step": sum(walls) / (steps * 3) * 1e6,
                "summaries_identical": identical,
                "headline": f"{speedup:.2f}x throughput (CPU time {speedup_cpu:.2f}x)",
            },
        )
    ]
