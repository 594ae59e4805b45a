"""Timing helpers and the result record shared by every benchmark case.

Why paired, interleaved timing: this machine has 2 cores shared with other
workers, so the absolute speed of the CPU we get changes from second to second.
Every case therefore times a *baseline* (a fixed, plain reference workload of
the same size, e.g. one numpy add over the same arrays) in the same process and
interleaved with the code under test: sample i of the baseline is taken right
before sample i of the code, and lasts about as long (the baseline op is
repeated to match), so both see the same load. The ratio is the median of the
per-sample ratios, far more stable across runs than either time alone.

Times come from ``time.perf_counter_ns``; the garbage collector is paused while
a micro-benchmark samples (as ``timeit`` does), and every timed function is
called ``warmup`` times first (caches, lazy imports, numpy's first-call paths).
"""

from __future__ import annotations

import gc
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
"""The repository root (configs live under it)."""

OPS = ("<", "<=", ">", ">=")


@dataclass
class Target:
    """A goal from the brief: ``<stat> <op> <value>`` in ``unit``.

    ``stat`` names what is compared: ``median``/``p99`` of the result, or its
    ``ratio`` to the baseline, or ``value`` for derived numbers (an exponent).
    """

    op: str
    value: float
    unit: str
    stat: str = "median"

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise ValueError(f"op: must be one of {OPS}")

    def met(self, measured: float | None) -> bool | None:
        if measured is None or not math.isfinite(measured):
            return None
        return {
            "<": measured < self.value,
            "<=": measured <= self.value,
            ">": measured > self.value,
            ">=": measured >= self.value,
        }[self.op]

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.stat} {self.op} {self.value:g}{unit}"


@dataclass
class Baseline:
    """The reference workload measured in the same run, and its median."""

    name: str
    description: str
    median: float
    unit: str


@dataclass
class Result:
    """One measured quantity. ``ratio`` is this result over its baseline."""

    name: str
    title: str
    unit: str
    median: float
    p90: float | None
    p99: float | None
    n: int
    baseline: Baseline
    ratio: float
    ratio_meaning: str
    target: Target | None = None
    target_stat_value: float | None = None
    """The number the target is checked against (median, p99, ratio or value)."""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def meets_target(self) -> bool | None:
        if self.target is None:
            return None
        return self.target.met(self.target_stat_value)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["meets_target"] = self.meets_target
        d["target_text"] = self.target.text() if self.target else None
        return d


def make_result(
    name: str,
    title: str,
    unit: str,
    samples: np.ndarray | list[float],
    baseline: Baseline,
    ratio_meaning: str,
    target: Target | None = None,
    *,
    ratio: float | None = None,
    value: float | None = None,
    extra: dict[str, Any] | None = None,
) -> Result:
    """Build a :class:`Result` from samples (already in ``unit``).

    Percentiles need enough samples to mean something: p90 from 10, p99 from
    100 samples; below that they are ``None`` rather than a dressed-up maximum.
    """
    arr = np.asarray(samples, dtype=float)
    med = float(np.median(arr))
    p90 = float(np.percentile(arr, 90)) if arr.size >= 10 else None
    p99 = float(np.percentile(arr, 99)) if arr.size >= 100 else None
    r = med / baseline.median if ratio is None else ratio
    res = Result(
        name=name,
        title=title,
        unit=unit,
        median=med,
        p90=p90,
        p99=p99,
        n=int(arr.size),
        baseline=baseline,
        ratio=float(r),
        ratio_meaning=ratio_meaning,
        target=target,
        extra=dict(extra or {}),
    )
    if target is not None:
        res.target_stat_value = {
            "median": med,
            "p99": p99,
            "p90": p90,
            "ratio": res.ratio,
            "value": value,
        }[target.stat]
    return res


@dataclass
class Ctx:
    """What a case gets: quick mode and a place to note the load it ran under."""

    quick: bool = False

    def pick(self, full: int, quick: int) -> int:
        return quick if self.quick else full


def loadavg() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # not on this platform
        return []


class _GcPaused:
    def __enter__(self) -> None:
        self.was = gc.isenabled()
        gc.collect()
        gc.disable()

    def __exit__(self, *exc: object) -> None:
        if self.was:
            gc.enable()


class Paired(NamedTuple):
    fn_ns: np.ndarray
    """Per-call ns of the code under test, one entry per sample."""
    base_ns: np.ndarray
    """Per-call ns of the baseline, sample i taken right before fn's sample i."""
    inner_base: int
    """Baseline calls per sample (chosen so a baseline sample lasts about as long
    as an fn sample, see :func:`matched_inner`)."""

    @property
    def ratio(self) -> float:
        """Median of the per-sample ratios fn_i / base_i (each pair saw the same load)."""
        return float(np.median(self.fn_ns / self.base_ns))


def matched_inner(fn_ns: float, base_ns: float, share: float = 0.5, cap: int = 5000) -> int:
    """Baseline calls per sample so a baseline sample lasts ``share`` of an fn sample.

    Why: a preemption by another process hits a 1 ms sample far more often than a
    1 us one. A baseline sample of similar length sees the same interruptions, so
    the per-sample ratio stays put when the machine's load changes.
    """
    return int(min(cap, max(1, round(share * fn_ns / max(base_ns, 1.0)))))


def paired(
    fn: Callable[[], Any],
    base: Callable[[], Any],
    samples: int,
    warmup: int,
    inner_fn: int = 1,
    inner_base: int | None = None,
    pause_gc: bool = True,
) -> Paired:
    """Per-call nanoseconds of ``fn`` and ``base``, sampled alternately.

    Each sample times ``inner`` back-to-back calls and divides, so a tiny
    baseline (a 1 us numpy add) is not swamped by the ~0.1 us timer call;
    ``inner_base=None`` picks the baseline's count with :func:`matched_inner`
    from the warm-up.
    """
    ns = time.perf_counter_ns
    for _ in range(max(1, warmup)):
        fn()
        base()
    if inner_base is None:
        # Medians of a few probes: one preempted probe must not set the count.
        tf, tb = [], []
        for _ in range(7):
            t0 = ns()
            for _ in range(inner_fn):
                fn()
            t1 = ns()
            for _ in range(10):
                base()
            t2 = ns()
            tf.append((t1 - t0) / inner_fn)
            tb.append((t2 - t1) / 10)
        inner_base = matched_inner(float(np.median(tf)), float(np.median(tb)))
    out_f = np.empty(samples)
    out_b = np.empty(samples)
    rf, rb = range(inner_fn), range(inner_base)
    ctx = _GcPaused() if pause_gc else _NoOp()
    with ctx:
        for i in range(samples):
            t0 = ns()
            for _ in rb:
                base()
            t1 = ns()
            for _ in rf:
                fn()
            t2 = ns()
            out_b[i] = (t1 - t0) / inner_base
            out_f[i] = (t2 - t1) / inner_fn
    return Paired(out_f, out_b, inner_base)


class _NoOp:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def time_each(fn: Callable[[], Any], samples: int, warmup: int, inner: int = 1) -> np.ndarray:
    """Per-call nanoseconds of ``fn`` alone (no baseline), gc paused."""
    ns = time.perf_counter_ns
    for _ in range(warmup):
        fn()
    out = np.empty(samples)
    r = range(inner)
    with _GcPaused():
        for i in range(samples):
            t0 = ns()
            for _ in r:
                fn()
            out[i] = (ns() - t0) / inner
    return out


def numpy_add_baseline(shape: tuple[int, ...]) -> tuple[Callable[[], Any], str]:
    """The reference op used across cases: one allocating ``a + b`` of float64."""
    a = np.full(shape, 1.5)
    b = np.full(shape, 2.5)

    def add() -> Any:
        return a + b

    return add, f"numpy a + b, float64, shape {shape} (one allocating elementwise op)"
