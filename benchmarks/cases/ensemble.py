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
from sim_bridge.backends.ensemble import NO_TRACE, EnsembleSim, run_ensemble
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


STUDY_A = ROOT / "configs" / "scenarios" / "study_a.yaml"


def _study_runs(n_short: int, n_study: int) -> list[LoadedScenario]:
    """Issue 13's second workload: the short course (3 robots) with seeds and
    k_d cycling over 0.5, 1, 2, then Study A (5 robots) with seeds, each at
    its full duration (a run ends at its goal + settle, stall or duration)."""
    short = [
        load_run(SHORT, [f"controller.k_d={K_D[i % 3]}"], [], "inprocess", seed=i)
        for i in range(n_short)
    ]
    study = [load_run(STUDY_A, [], [], "inprocess", seed=i) for i in range(n_study)]
    return short + study


def _cpu_alone(ls: LoadedScenario) -> float:
    c0 = time.process_time()
    BatchSim(ls, trace_every=NO_TRACE).run()
    return time.process_time() - c0


def ensemble_study(ctx: Ctx) -> list[Result]:
    """Target (issue 13): 1000 short runs + 100 Study A runs through
    ``run_ensemble`` in under 10 minutes of wall time on this 2-core machine.

    One process (one core: the machine's other core is the other engineers').
    ``--quick`` runs a twentieth (50 + 5) and extrapolates, labelled as such.
    The baseline, for the ratio: 3 short runs and 1 Study A run alone (CPU
    time, medians), scaled to the workload's run counts: an estimate of the
    same study run one ``BatchSim`` after another.
    """
    import sys

    n_short, n_study = (1000, 100) if not ctx.quick else (50, 5)
    scale = 1100 / (n_short + n_study)
    alone_short = float(np.median([_cpu_alone(ls) for ls in _study_runs(3, 0)]))
    alone_study = _cpu_alone(_study_runs(0, 1)[0])
    sequential = n_short * alone_short + n_study * alone_study
    w0 = time.perf_counter()
    runs = _study_runs(n_short, n_study)
    load_s = time.perf_counter() - w0
    last = [0.0]

    def progress(done: int, total: int, t: float) -> None:
        now = time.perf_counter() - w0
        if now - last[0] >= 30.0 or done == total:
            last[0] = now
            print(
                f"  sim_ensemble_study: {done}/{total} runs, sim t {t:.0f} s, {now:.0f} s",
                file=sys.stderr,
            )

    w1, c1 = time.perf_counter(), time.process_time()
    got = run_ensemble(runs, progress)
    wall, cpu = time.perf_counter() - w1, time.process_time() - c1
    steps = sum(s["fleet"]["steps"] * len(s["robots"]) for s in got)
    passed = sum(bool(s["fleet"]["passed"]) for s in got)
    total_wall = (wall + load_s) * scale
    label = (
        "measured" if not ctx.quick else f"extrapolated x{scale:g} from {n_short}+{n_study} runs"
    )
    return [
        make_result(
            name="sim.ensemble.study",
            title=f"run_ensemble: {n_short} short (3 robots) + {n_study} Study A (5 robots) runs",
            unit="s",
            samples=[total_wall],
            baseline=Baseline(
                "sequential_estimate",
                "3 short + 1 Study A run alone (CPU s), scaled to 1000 + 100 runs",
                sequential * scale,
                "s",
            ),
            ratio_meaning="the study's wall time (loading included) over the sequential estimate",
            target=Target("<", 600.0, "s wall for 1000 + 100 runs"),
            extra={
                "runs": len(got),
                "scale_to_1000_plus_100": scale,
                "label": label,
                "load_s": load_s,
                "ensemble_wall_s": wall,
                "ensemble_cpu_s": cpu,
                "robot_steps": steps,
                "ensemble_cpu_us_per_robot_step": cpu / steps * 1e6,
                "alone_cpu_s_short": alone_short,
                "alone_cpu_s_study_a": alone_study,
                "speedup_cpu_vs_sequential_estimate": sequential / cpu,
                "passed": passed,
                "headline": (
                    f"{total_wall:.0f} s wall for 1000 + 100 runs "
                    f"({label}; CPU {cpu * scale:.0f} s)"
                ),
            },
        )
    ]
