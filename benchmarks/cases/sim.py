"""The in-process batch simulator (``sim_bridge.backends.inprocess.BatchSim``).

Two questions: how fast does Study A's course run at a 100 Hz step (target
>= 50x real time), and how does the cost grow with the fleet (target: close to
linear in N)? Growth is measured on synthetic scenarios written to a temporary
directory: an obstacle-free straight column of N robots 1 m apart (the shipped
robot config, d_des = 1 m, so every follower starts on its set point), loaded
through the ordinary :func:`sim_bridge.scenario.load_scenario`.

Step times are taken around ``BatchSim.step()`` itself; scenario loading is not
timed. A LiDAR scan is simulated every ``lidar_every`` steps (10 at 10 Hz and
100 Hz), so windows of whole multiples of 10 steps are timed and the expensive
scan steps are counted at their true share.

The breakdown runs a further window of steps with the functions ``BatchSim.step``
calls wrapped in timers (see :class:`_Instrument`), so "where the time goes" is
measured on the code as it is; the remainder is the glue in ``step`` itself.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from benchmarks.cases.common import (
    ROOT,
    Baseline,
    Ctx,
    Result,
    Target,
    make_result,
    matched_inner,
    numpy_add_baseline,
)
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.scenario import load_scenario
from sim_bridge.world import fastpath

STUDY_A = ROOT / "configs" / "scenarios" / "study_a.yaml"
ROBOT_CONFIG = ROOT / "configs" / "study_a.yaml"


def column_scenario(n: int, directory: Path, spacing: float = 1.0) -> Path:
    """Write an obstacle-free straight column of ``n`` robots ``spacing`` m apart."""
    data = {
        "name": f"column_{n}",
        "description": f"benchmark: {n} robots in a straight column, no obstacles",
        "robot_config": str(ROBOT_CONFIG),
        "duration": 60.0,
        "dt": 0.01,
        "seed": 1,
        "world": {},
        "robots": [{"id": f"r{i}", "pose": [-spacing * i, 0.0, 0.0]} for i in range(n)],
        "leader": {"waypoints": [[spacing * n + 50.0, 0.0]]},
    }
    path = directory / f"column_{n}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _run_steps(
    sim: BatchSim, steps: int, base: Callable[[], Any], inner_base: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per-step ns of ``sim.step()`` and of the baseline, interleaved."""
    ns = time.perf_counter_ns
    out_s = np.empty(steps)
    out_b = np.empty(steps)
    rb = range(inner_base)
    for i in range(steps):
        t0 = ns()
        for _ in rb:
            base()
        t1 = ns()
        sim.step()
        t2 = ns()
        out_b[i] = (t1 - t0) / inner_base
        out_s[i] = t2 - t1
    return out_s, out_b


def _matched(sim: BatchSim, base: Callable[[], Any], warm_steps: int) -> int:
    """Warm up ``warm_steps`` steps; return baseline calls per sample matched to a step."""
    step_ns, base_ns = _run_steps(sim, warm_steps, base, 3)
    return matched_inner(float(np.median(step_ns)), float(np.median(base_ns)))


def _cadence(sim: BatchSim) -> tuple[int, int]:
    """(step counter, steps per LiDAR scan), wherever this version of BatchSim keeps them."""
    for owner in (sim.world, sim):
        if hasattr(owner, "k") and hasattr(owner, "lidar_every"):
            return int(owner.k), int(owner.lidar_every)
    return 0, 1


STAGES: list[tuple[str, str, str, str]] = [
    # (key, module, attribute, what it is); "Class.method" patches the class.
    (
        "sense",
        "sim_bridge.backends.stepper",
        "WorldStepper.sense",
        "sensors: WorldStepper.sense, itself (without the two below)",
    ),
    (
        "simulate_scan",
        "sim_bridge.backends.stepper",
        "simulate_scan",
        "sensors: simulate_scan (LiDAR)",
    ),
    (
        "simulate_detection",
        "sim_bridge.backends.stepper",
        "simulate_detection",
        "sensors: simulate_detection (camera)",
    ),
    ("pad_scans", "sim_bridge.backends.inprocess", "pad_scans", "perception: pad_scans"),
    (
        "compensate_motion",
        "sim_bridge.backends.inprocess",
        "compensate_motion",
        "perception: compensate_motion",
    ),
    (
        "range_bearing",
        "sim_bridge.backends.inprocess",
        "range_bearing",
        "perception: range_bearing",
    ),
    (
        "obstacle_distances",
        "sim_bridge.backends.inprocess",
        "obstacle_distances",
        "perception: obstacle_distances",
    ),
    ("apc_step", "sim_bridge.backends.inprocess", "apc_step", "control: apc_step (all followers)"),
    ("vfo_step", "sim_bridge.backends.inprocess", "vfo_step", "leader: vfo_step"),
    ("clamp_command", "sim_bridge.backends.inprocess", "clamp_command", "guard: clamp_command"),
    (
        "advance",
        "sim_bridge.backends.stepper",
        "WorldStepper.advance",
        "world: WorldStepper.advance",
    ),
    ("monitor_update", "sim_bridge.world.monitor", "Monitor.update", "monitor: Monitor.update"),
    ("trace_add", "sim_bridge.backends.inprocess", "Trace.add", "trace: Trace.add"),
]
"""The stages of one BatchSim step, timed by wrapping the names BatchSim calls.
Each stage's time is *exclusive*: a stage called inside another (the scan inside
``sense``) is subtracted from the outer one, so the stages add up to the step."""

NESTED: list[tuple[str, str, str, str]] = [
    ("world_raycast", "sim_bridge.world.world", "World.raycast", "of simulate_scan: World.raycast"),
    (
        "world_segment_clearance",
        "sim_bridge.world.world",
        "World.segment_clearance",
        "of sense + monitor: World.segment_clearance (LOS)",
    ),
    ("world_clearance", "sim_bridge.world.world", "World.clearance", "of monitor: World.clearance"),
]
"""Calls inside the stages above, timed inclusively (their time is part of those
stages too, so they are not added to the step)."""


class _Instrument:
    """Wrap named functions with perf_counter_ns accumulators; undo on exit.

    Why wrapping rather than mirroring ``BatchSim.step``'s calls here: the step
    is being reworked by others, and a mirror would silently drift from it.
    Wrapping the names it actually calls measures whatever the current code
    does; a stage the current code no longer calls shows as absent. Overhead is
    one Python call per wrapped call (~0.3 us), negligible beside the stages.
    """

    def __init__(self, specs: list[tuple[str, str, str, str]]) -> None:
        self.specs = specs
        self.durations: dict[str, list[int]] = {}
        self.top_level_ns = [0]
        """Running sum of outermost stage time (inclusive), for the per-step glue."""
        self._stack: list[int] = []
        """Per active stage call, the time spent in stages it called."""
        self._undo: list[tuple[Any, str, Any]] = []

    def __enter__(self) -> _Instrument:
        nested = {k for k, *_ in NESTED}
        for key, mod_name, attr, _ in self.specs:
            try:
                owner: Any = importlib.import_module(mod_name)
            except ImportError:
                continue
            *path, name = attr.split(".")
            for part in path:
                owner = getattr(owner, part, None)
            if owner is None or not hasattr(owner, name):
                continue
            orig = getattr(owner, name)
            self.durations[key] = []
            setattr(owner, name, self._wrap(self.durations[key], orig, key not in nested))
            self._undo.append((owner, name, orig))
        return self

    def _wrap(self, sink: list[int], fn: Callable[..., Any], top_level: bool) -> Callable[..., Any]:
        ns = time.perf_counter_ns
        stack = self._stack
        acc = self.top_level_ns

        if not top_level:

            @functools.wraps(fn)
            def inclusive(*a: Any, **kw: Any) -> Any:
                t0 = ns()
                try:
                    return fn(*a, **kw)
                finally:
                    sink.append(ns() - t0)

            return inclusive

        @functools.wraps(fn)
        def exclusive(*a: Any, **kw: Any) -> Any:
            stack.append(0)
            t0 = ns()
            try:
                return fn(*a, **kw)
            finally:
                dt = ns() - t0
                inner = stack.pop()
                sink.append(dt - inner)
                if stack:
                    stack[-1] += dt  # the caller's stage excludes this call
                else:
                    acc[0] += dt

        return exclusive

    def __exit__(self, *exc: object) -> None:
        for owner, name, orig in reversed(self._undo):
            setattr(owner, name, orig)
        self._undo.clear()


def _breakdown_results(prefix: str, sim: BatchSim, steps: int) -> list[Result]:
    """Run ``steps`` more steps with the stages instrumented; one result per stage.

    The instrumented window is separate from the timed one, so the headline
    step times carry no wrapper overhead. On a loaded machine a preemption
    lands in whichever stage happens to run and a mean would smear it there,
    so each stage is its *median* call time times its calls per step, and the
    step itself is the median over whole LiDAR cycles of the cycle's time.
    """
    _, every = _cadence(sim)
    steps = max(every, steps - steps % every)
    step_ns = np.empty(steps)
    glue_ns = np.empty(steps)
    with _Instrument(STAGES + NESTED) as ins:
        for i in range(steps):
            s0 = ins.top_level_ns[0]
            t0 = time.perf_counter_ns()
            sim.step()
            step_ns[i] = time.perf_counter_ns() - t0
            glue_ns[i] = step_ns[i] - (ins.top_level_ns[0] - s0)
    cycle_step = float(np.median(step_ns.reshape(-1, every).sum(axis=1))) / every
    labels = {k: label for k, _, _, label in STAGES + NESTED}
    nested = {k for k, *_ in NESTED}
    est: dict[str, float] = {}
    for key, d in ins.durations.items():
        est[key] = float(np.median(d)) * len(d) / steps if d else 0.0
    top = [k for k, *_ in STAGES if k in est]
    order = sorted(top, key=lambda k: -est[k]) + [k for k, *_ in NESTED if k in est]
    glue = float(np.median(glue_ns))
    typical = sum(est[k] for k in top) + glue
    base = Baseline(
        "sim_step_parts",
        "a typical BatchSim.step(): sum of the median-based stage times and glue below",
        typical / 1e3,
        "us",
    )
    results = []
    for key in order:
        d = ins.durations[key]
        results.append(
            make_result(
                name=f"{prefix}.stage.{key}",
                title=f"{prefix}: {labels[key]}",
                unit="us/step",
                samples=[est[key] / 1e3],
                baseline=base,
                ratio_meaning="share of a typical step",
                extra={
                    "calls_per_step": len(d) / steps,
                    "median_call_us": float(np.median(d)) / 1e3 if d else None,
                    "mean_us_per_step": float(np.sum(d)) / steps / 1e3,
                    "nested": key in nested,
                },
            )
        )
    results.append(
        make_result(
            name=f"{prefix}.stage.glue",
            title=f"{prefix}: rest of BatchSim.step (median over steps of step - its stages)",
            unit="us/step",
            samples=[glue / 1e3],
            baseline=base,
            ratio_meaning="share of a typical step",
            extra={
                "steps": steps,
                "mean_step_us": float(step_ns.mean()) / 1e3,
                "median_step_us": float(np.median(step_ns)) / 1e3,
                "median_over_lidar_cycles_step_us": cycle_step / 1e3,
            },
        )
    )
    return results


def sim_study_a(ctx: Ctx) -> list[Result]:
    """Study A's course, 100 Hz step; target >= 50x real time."""
    sim_seconds = 20.0 if not ctx.quick else 1.0
    ls = load_scenario(STUDY_A)
    sim = BatchSim(ls)
    steps = round(sim_seconds / sim.dt)
    beams = ls.scenario.lidar.beams
    base, base_desc = numpy_add_baseline((sim.m, beams))
    inner = _matched(sim, base, 10)  # warm-up: one lidar cycle
    step_ns, base_ns = _run_steps(sim, steps, base, inner)
    wall = float(step_ns.sum()) / 1e9
    rtf = steps * sim.dt / wall
    res = make_result(
        name="sim.study_a.step",
        title=f"BatchSim study_a ({sim.m} robots, dt {sim.dt} s), {steps * sim.dt:g} s of sim time",
        unit="ms",
        samples=step_ns / 1e6,
        baseline=Baseline("numpy_add", base_desc, float(np.median(base_ns)) / 1e6, "ms"),
        ratio_meaning=(
            "step time in units of one numpy add over the (robots, beams) array "
            "(median of per-step ratios)"
        ),
        ratio=float(np.median(step_ns / base_ns)),
        target=Target(">=", 50.0, "x real time", stat="value"),
        value=rtf,
        extra={
            "realtime_factor": rtf,
            "sim_seconds": steps * sim.dt,
            "wall_seconds": wall,
            "steps": steps,
            "robots": sim.m,
            "baseline_calls_per_sample": inner,
            "realtime_factor_from_median_step": sim.dt / (float(np.median(step_ns)) / 1e9),
            "headline": f"{rtf:.1f}x real time",
            "leader_waypoint_reached": int(sim.leader.waypoint),
        },
    )
    return [
        res,
        *_breakdown_results("sim.study_a", sim, ctx.pick(500, 50)),
        *_speedup_results(ctx),
        *_control_results(ctx),
        _step_results(ctx),
    ]


_CONTROL_REFERENCE = [
    ("apc_step", "tests.reference.apc_v1"),
    ("pad_scans", "tests.reference.perception_v1"),
    ("compensate_motion", "tests.reference.perception_v1"),
    ("obstacle_distances", "tests.reference.perception_v1"),
    ("range_bearing", "tests.reference.perception_v1"),
    ("vfo_step", "tests.reference.leader_v1"),
    ("clamp_command", "tests.reference.guard_v1"),
]
"""The agent/control functions ``BatchSim.step`` calls, and the verbatim copies of
them from before the batch fast path (agent/control/batch.py) that
:func:`reference_control` puts in their place."""


@contextlib.contextmanager
def reference_control() -> Any:
    """Run the block with ``BatchSim.step`` calling the reference copies of the
    control law, perception, leader and guard (tests/reference/*_v1.py) instead
    of agent/control's: the code before the fast path, in this process. Names the
    step no longer calls are left alone."""
    ip = importlib.import_module("sim_bridge.backends.inprocess")
    saved = []
    for name, mod in _CONTROL_REFERENCE:
        if hasattr(ip, name):
            saved.append((name, getattr(ip, name)))
            setattr(ip, name, getattr(importlib.import_module(mod), name))
    try:
        yield
    finally:
        for name, fn in saved:
            setattr(ip, name, fn)


def _interleaved_cpu(
    ctx: Ctx, sims: dict[str, BatchSim], reference: Callable[[], Any]
) -> tuple[dict[str, np.ndarray], bool, float]:
    """Step ``sims["fast"]`` and ``sims["ref"]`` (the latter inside ``reference()``)
    in turn one LiDAR cycle each, thread CPU time per step of each cycle (cycle -1
    warms up). Returns the CPU arrays, whether the poses ended equal bit for bit,
    and the median ratio ref / fast over the cycles."""
    _, every = _cadence(sims["fast"])
    cycles = ctx.pick(150, 5)
    ns = time.thread_time_ns
    cpu = {k: np.empty(cycles) for k in sims}
    for c in range(-1, cycles):
        for name, sim in sims.items():
            with reference() if name == "ref" else contextlib.nullcontext():
                t0 = ns()
                for _ in range(every):
                    sim.step()
                t1 = ns()
            if c >= 0:
                cpu[name][c] = (t1 - t0) / every
    same = bool(np.array_equal(sims["fast"].poses, sims["ref"].poses))
    return cpu, same, float(np.median(cpu["ref"] / cpu["fast"]))


def _control_results(ctx: Ctx) -> list[Result]:
    """agent/control's batch fast path against the reference copies, in one
    process: two BatchSims of Study A from the same start stepped in turn one
    LiDAR cycle each, thread CPU time per cycle (as :func:`_speedup_results`);
    then the stage breakdown of the reference run, for the before/after table."""
    sims = {"fast": BatchSim(load_scenario(STUDY_A)), "ref": BatchSim(load_scenario(STUDY_A))}
    cpu, same, ratio = _interleaved_cpu(ctx, sims, reference_control)
    ref = cpu["ref"]
    base = Baseline(
        "reference_control",
        "the same steps with agent/control's reference copies (tests/reference), same process",
        float(np.median(ref)) / 1e3,
        "us",
    )
    dt = sims["fast"].dt
    out = [
        make_result(
            name="sim.study_a.cpu_control_fast",
            title="BatchSim study_a CPU per step, agent/control fast path vs its reference copy",
            unit="us",
            samples=cpu["fast"] / 1e3,
            baseline=base,
            ratio_meaning="speed-up of the whole step: reference-control CPU over fast, median",
            ratio=ratio,
            extra={
                "cycles": len(ref),
                "same_trajectory": same,
                "saved_us_per_step": float(np.median(ref - cpu["fast"])) / 1e3,
                "realtime_factor_cpu": dt / (float(np.median(cpu["fast"])) / 1e9),
                "realtime_factor_cpu_reference": dt / (float(np.median(ref)) / 1e9),
                "headline": f"x{ratio:.2f} vs reference control"
                + ("" if same else " (TRAJECTORIES DIFFER)"),
            },
        )
    ]
    with reference_control():
        out += _breakdown_results("sim.study_a.reference_control", sims["ref"], ctx.pick(500, 50))
    return out


_STEP_REFERENCE = [
    # (module whose name the step reaches, name, verbatim copy from before the trim)
    ("agent.control.batch", "obstacle_distances_batch", "tests.reference.batch_v1"),
    ("agent.control.batch", "_fits", "tests.reference.batch_v1"),
    ("sim_bridge.backends.inprocess", "vfo_step", "tests.reference.leader_v2"),
    # the speed4 pass: apc_step_batch and the world's two queries before it (the
    # monitor's fast path before it is ReferenceBatchSim's own, monitor_fast_v1.py)
    ("agent.control.batch", "apc_step_batch", "tests.reference.batch_v2"),
    ("sim_bridge.world.fastgeom", "FastGeometry.clearance", "tests.reference.fastgeom_v1"),
    (
        "sim_bridge.world.fastgeom",
        "FastGeometry.segment_clearance",
        "tests.reference.fastgeom_v1",
    ),
]
"""What a ``ReferenceBatchSim`` (tests/reference/inprocess_v1.py: the step and,
through sensors_v1.py, the world's sensors and advance before issue 13 part 4's
trim) does not carry itself, put back by :func:`reference_step_code`
(``Class.attr``: a method, set back on the class)."""


@contextlib.contextmanager
def reference_step_code() -> Any:
    """Run the block with the functions of :data:`_STEP_REFERENCE` as they were
    before the single-run trims (agent/control's perception work arrays, the
    state check of ``apc_step_batch``, the leader's numpy scalars; speed4's
    ``apc_step_batch`` and the world's clearance queries)."""
    saved = []
    for mod_name, dotted, ref in _STEP_REFERENCE:
        owner: Any = importlib.import_module(mod_name)
        *cls, name = dotted.split(".")
        for c in cls:
            owner = getattr(owner, c)
        saved.append((owner, name, owner.__dict__[name] if cls else getattr(owner, name)))
        setattr(owner, name, getattr(importlib.import_module(ref), name))
    try:
        yield
    finally:
        for mod, name, fn in reversed(saved):
            setattr(mod, name, fn)


def _step_results(ctx: Ctx) -> Result:
    """The single-run step trim (issue 13, part 4: the step's glue, the sensors,
    the perception's work arrays) against the code before it, in one process: a
    BatchSim and a ReferenceBatchSim of Study A from the same start stepped in
    turn one LiDAR cycle each, thread CPU time per cycle (as
    :func:`_control_results`); ratio reference / fast, median over cycles."""
    ref_cls = importlib.import_module("tests.reference.inprocess_v1").ReferenceBatchSim
    sims = {"fast": BatchSim(load_scenario(STUDY_A)), "ref": ref_cls(load_scenario(STUDY_A))}
    cpu, same, ratio = _interleaved_cpu(ctx, sims, reference_step_code)
    ref = cpu["ref"]
    dt = sims["fast"].dt
    rtf = dt / (float(np.median(cpu["fast"])) / 1e9)
    return make_result(
        name="sim.study_a.cpu_step_fast",
        title="BatchSim study_a CPU per step, the trimmed step vs its reference copy",
        unit="us",
        samples=cpu["fast"] / 1e3,
        baseline=Baseline(
            "reference_step",
            "the same steps by tests/reference/inprocess_v1.ReferenceBatchSim, same process",
            float(np.median(ref)) / 1e3,
            "us",
        ),
        ratio_meaning="speed-up of the whole step: reference CPU over trimmed, median",
        ratio=ratio,
        target=Target(">=", 50.0, "x real time (CPU)", stat="value"),
        value=rtf,
        extra={
            "cycles": len(ref),
            "same_trajectory": same,
            "saved_us_per_step": float(np.median(ref - cpu["fast"])) / 1e3,
            "realtime_factor_cpu": rtf,
            "realtime_factor_cpu_reference": dt / (float(np.median(ref)) / 1e9),
            "headline": f"{rtf:.1f}x real time by CPU, x{ratio:.2f} vs the step before"
            + ("" if same else " (TRAJECTORIES DIFFER)"),
        },
    )


_PATHS: list[tuple[str, Callable[[], Any]]] = [
    ("fast", contextlib.nullcontext),
    ("numpy", fastpath.numpy_kernels),
    ("reference", fastpath.reference),
]
"""The simulator's kernel paths (sim_bridge/world/fastpath.py): the default (numba
when the ``fast`` extra is installed), its pure-numpy fallback, and the reference
kernels the fast ones must equal bit for bit."""


def _speedup_results(ctx: Ctx) -> list[Result]:
    """Before/after in one process: three BatchSims of Study A from the same start,
    one per kernel path, stepped in turn one LiDAR cycle each; per cycle the
    thread's CPU time (a preemption by another process does not count, so the
    ratio holds on a loaded machine). Ratio: median over cycles of reference /
    fast; they stay in step (the paths give the same trajectory bit for bit)."""
    sims = {name: BatchSim(load_scenario(STUDY_A)) for name, _ in _PATHS}
    _, every = _cadence(sims["fast"])
    cycles = ctx.pick(150, 5)
    ns = time.thread_time_ns
    cpu = {name: np.empty(cycles) for name, _ in _PATHS}
    for c in range(-1, cycles):  # cycle -1 warms up (numba compiles, caches fill)
        for name, ctx_path in _PATHS:
            sim = sims[name]
            with ctx_path():
                t0 = ns()
                for _ in range(every):
                    sim.step()
                t1 = ns()
            if c >= 0:
                cpu[name][c] = (t1 - t0) / every
    same = bool(
        np.array_equal(sims["fast"].poses, sims["reference"].poses)
        and np.array_equal(sims["numpy"].poses, sims["reference"].poses)
    )
    ref = cpu["reference"]
    base = Baseline(
        "reference_kernels",
        "the same steps on the reference kernels (fastpath.reference()), same process",
        float(np.median(ref)) / 1e3,
        "us",
    )
    out = []
    for name in ("fast", "numpy"):
        dt = sims[name].dt
        ratio = float(np.median(ref / cpu[name]))
        out.append(
            make_result(
                name=f"sim.study_a.cpu_{name}",
                title=f"BatchSim study_a CPU per step, {name} kernels vs reference (interleaved)",
                unit="us",
                samples=cpu[name] / 1e3,
                baseline=base,
                ratio_meaning="speed-up: reference CPU time over this path's, median over cycles",
                ratio=ratio,
                extra={
                    "cycles": len(ref),
                    "numba": fastpath.jit_enabled() if name == "fast" else False,
                    "same_trajectory": same,
                    "realtime_factor_cpu": dt / (float(np.median(cpu[name])) / 1e9),
                    "realtime_factor_cpu_reference": dt / (float(np.median(ref)) / 1e9),
                    "headline": f"x{ratio:.2f} vs reference"
                    + ("" if same else " (TRAJECTORIES DIFFER)"),
                },
            )
        )
    return out


def _scaling_speedup(ctx: Ctx) -> Result:
    """Before/after for the growth case, in one process: per N, a fast-path and a
    reference-path BatchSim of the column stepped in turn one LiDAR cycle each,
    thread CPU time (robust to other processes' load); ratio reference / fast."""
    sizes = [50] if ctx.quick else [5, 50, 200, 1000]
    ratios: dict[str, float] = {}
    per_robot: dict[str, dict[str, float]] = {}
    ns = time.thread_time_ns
    paths = [p for p in _PATHS if p[0] != "numpy"]
    with tempfile.TemporaryDirectory(prefix="platoon-bench-") as tmp:
        for n in sizes:
            sims = {
                name: BatchSim(load_scenario(column_scenario(n, Path(tmp)))) for name, _ in paths
            }
            _, every = _cadence(sims["fast"])
            cycles = 1 if ctx.quick else (10 if n <= 200 else 2)
            cpu: dict[str, list[float]] = {name: [] for name, _ in paths}
            for c in range(-1, cycles):
                for name, path_ctx in paths:
                    with path_ctx():
                        t0 = ns()
                        for _ in range(every):
                            sims[name].step()
                        t1 = ns()
                    if c >= 0:
                        cpu[name].append((t1 - t0) / every / n)
            f, r = np.asarray(cpu["fast"]), np.asarray(cpu["reference"])
            ratios[str(n)] = float(np.median(r / f))
            per_robot[str(n)] = {
                "fast_us": float(np.median(f)) / 1e3,
                "reference_us": float(np.median(r)) / 1e3,
            }
    top = str(sizes[-1])
    return make_result(
        name="sim.scaling.cpu_fast",
        title=f"BatchSim column, CPU per robot-step, fast vs reference kernels, N = {sizes}",
        unit="us",
        samples=[per_robot[top]["fast_us"]],
        baseline=Baseline(
            "reference_kernels",
            f"the same column of {top} on the reference kernels, same process",
            per_robot[top]["reference_us"],
            "us",
        ),
        ratio_meaning=f"speed-up at N = {top}: reference CPU over fast (per N in extra)",
        ratio=ratios[top],
        extra={
            "speedup_by_n": ratios,
            "per_robot_step": per_robot,
            "headline": " ".join(f"N={k}: x{v:.2f}" for k, v in ratios.items()),
        },
    )


def _fit_exponent(ns_: list[int], times: list[float]) -> float:
    if len(ns_) < 2:
        return math.nan
    slope, _ = np.polyfit(np.log(ns_), np.log(times), 1)
    return float(slope)


def sim_scaling(ctx: Ctx) -> list[Result]:
    """Time per robot-step for N = 5, 50, 200, 1000 on an obstacle-free column.

    Target ("close to linear"): step time ~ N^k with k <= 1.1 over N >= 50, i.e.
    the cost per robot-step at N = 1000 at most ~1.35x the cost at N = 50.
    """
    sizes = [5, 50, 200] if ctx.quick else [5, 50, 200, 1000]
    results: list[Result] = []
    per_robot: dict[int, float] = {}
    step_med: dict[int, float] = {}
    last_sim: BatchSim | None = None
    with tempfile.TemporaryDirectory(prefix="platoon-bench-") as tmp:
        for n in sizes:
            ls = load_scenario(column_scenario(n, Path(tmp)))
            sim = BatchSim(ls)
            beams = ls.scenario.lidar.beams
            base, base_desc = numpy_add_baseline((n, beams))
            steps = 10 if ctx.quick else (100 if n <= 50 else (50 if n <= 200 else 30))
            inner = _matched(sim, base, 2)
            # Align the window to whole lidar cycles.
            while _cadence(sim)[0] % _cadence(sim)[1]:
                sim.step()
            step_ns, base_ns = _run_steps(sim, steps, base, inner)
            # Per step over whole lidar cycles (a median of single steps would
            # hide the scan step); the median over cycles keeps a preemption
            # by another process out of it.
            every = _cadence(sim)[1]
            per_step = float(np.median(step_ns.reshape(-1, every).sum(axis=1))) / every
            per_robot[n] = per_step / n
            step_med[n] = per_step
            base_med = float(np.median(base_ns))
            results.append(
                make_result(
                    name=f"sim.scaling.n{n}",
                    title=f"BatchSim column of {n} robots: time per robot-step",
                    unit="us",
                    samples=step_ns / n / 1e3,
                    baseline=Baseline("numpy_add", base_desc, base_med / n / 1e3, "us"),
                    ratio_meaning=(
                        "step time over one numpy add over the (N, beams) array, "
                        "median over LiDAR cycles of the cycle's ratio"
                    ),
                    ratio=float(
                        np.median(
                            step_ns.reshape(-1, every).sum(axis=1)
                            / base_ns.reshape(-1, every).sum(axis=1)
                        )
                    ),
                    extra={
                        "robots": n,
                        "steps": steps,
                        "baseline_calls_per_sample": inner,
                        "step_ms": per_step / 1e6,
                        "per_robot_step_us": per_step / n / 1e3,
                        "mean_step_ms": float(step_ns.mean()) / 1e6,
                        "headline": f"{per_step / n / 1e3:.1f} us/robot-step (per cycle)",
                    },
                )
            )
            last_sim = sim
    fit_sizes = [n for n in sizes if n >= 50]
    k = _fit_exponent(fit_sizes, [step_med[n] for n in fit_sizes])
    lo, hi = fit_sizes[0], fit_sizes[-1]
    growth = per_robot[hi] / per_robot[lo]
    results.append(
        make_result(
            name="sim.scaling.exponent",
            title=f"BatchSim growth: step time ~ N^k, fit over N = {fit_sizes}",
            unit="",
            samples=[k],
            baseline=Baseline(
                f"per_robot_step_n{lo}",
                f"time per robot-step at N = {lo} (median over LiDAR cycles), same run",
                per_robot[lo] / 1e3,
                "us",
            ),
            ratio_meaning=f"per-robot-step cost at N = {hi} over N = {lo} (1.0 = linear)",
            ratio=growth,
            target=Target("<=", 1.1, "", stat="value"),
            value=k,
            extra={
                "exponent": k,
                "per_robot_step_us": {str(n): per_robot[n] / 1e3 for n in sizes},
                "headline": f"k = {k:.2f}; per robot-step x{growth:.2f} from N={lo} to {hi}",
            },
        )
    )
    results.append(_scaling_speedup(ctx))
    if last_sim is not None:
        # Outside the temporary directory: the loaded scenario no longer needs its file.
        results += _breakdown_results(f"sim.scaling.n{last_sim.m}", last_sim, ctx.pick(20, 10))
    return results
