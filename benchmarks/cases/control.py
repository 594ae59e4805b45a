"""The follower's control law (``agent.control.apc.apc_step``) and its perception geometry
(``agent.control.perception.obstacle_distances``).

``apc_step`` runs in two namespaces: ``SCALAR`` (Python floats), the on-board
path ``agent/runtime/runtime.py`` takes once per tick for its one follower, and
``NUMPY`` (arrays of shape (M,)), the batch simulator's. The < 50 us target is
for the on-board tick, so it is judged on the scalar row; the array row with
M = 1 is kept beside it (no target) to show what the scalar path saves.

Inputs are plausible mid-run values (a predecessor near d_des, a small bearing,
an obstacle on one side, the envelope already shrunk part way), so no branch is
skipped that a real run takes. The baseline is one allocating numpy add over
arrays of the same size: ``apc_step`` is a chain of small elementwise ops, so the
ratio reads as "costs about this many plain numpy ops".
"""

from __future__ import annotations

import numpy as np

from agent.control.apc import SCALAR, ApcInput, ApcParams, ApcState, apc_step
from agent.control.perception import obstacle_distances
from benchmarks.cases.common import Baseline, Ctx, Result, Target, make_result, numpy_add_baseline
from benchmarks.cases.common import paired as _paired

DT = 0.01


def _apc_inputs(m: int, seed: int = 0) -> tuple[ApcParams, ApcState, ApcInput]:
    rng = np.random.default_rng(seed)
    p = ApcParams()
    st = ApcState.initial(p, m)
    x = ApcInput(
        d=1.0 + 0.2 * rng.standard_normal(m),
        beta=0.1 * rng.standard_normal(m),
        d_l=rng.uniform(0.4, 3.0, m),
        d_r=np.where(rng.random(m) < 0.5, np.inf, rng.uniform(0.4, 3.0, m)),
        d_wl=rng.uniform(0.5, 3.0, m),
        d_wr=np.where(rng.random(m) < 0.5, np.inf, rng.uniform(0.5, 3.0, m)),
        q_in=rng.uniform(0.5, 1.0, m),
    )
    # A few hundred ticks in, so the bounds sit inside their intervals.
    for _ in range(300):
        st = apc_step(p, st, x, DT).state
    return p, st, x


def _scalar_inputs(seed: int = 0) -> tuple[ApcParams, ApcState, ApcInput]:
    """Follower 0 of :func:`_apc_inputs` as Python floats (``ApcInput`` of floats,
    ``ApcState.initial_scalar``), warmed up the same 300 ticks on the SCALAR path."""
    p, _, xa = _apc_inputs(1, seed)
    x = ApcInput(*(float(np.asarray(getattr(xa, f))[0]) for f in ApcInput.__dataclass_fields__))
    st = ApcState.initial_scalar(p)
    for _ in range(300):
        st = apc_step(p, st, x, DT, SCALAR).state
    return p, st, x


def _apc_case(ctx: Ctx, m: int, target_us: float | None, scalar: bool = False) -> Result:
    p, st, x = _scalar_inputs() if scalar else _apc_inputs(m)
    xp = SCALAR if scalar else None
    base, base_desc = numpy_add_baseline((m,))
    samples = ctx.pick(3000, 300) if m == 1 else ctx.pick(1500, 150)
    pr = _paired(lambda: apc_step(p, st, x, DT, xp), base, samples, warmup=ctx.pick(200, 30))
    f, b = pr.fn_ns, pr.base_ns
    if scalar:
        name, title = "apc_step.m1.scalar", "apc_step, 1 follower, scalar (on-board path)"
    else:
        name = f"apc_step.m{m}"
        title = f"apc_step, {m} follower{'s' if m > 1 else ''} per call, arrays (NUMPY)"
    return make_result(
        name=name,
        title=title,
        unit="us",
        samples=f / 1e3,
        baseline=Baseline("numpy_add", base_desc, float(np.median(b)) / 1e3, "us"),
        ratio_meaning="apc_step time in units of one numpy add of shape (M,)",
        target=None if target_us is None else Target("<", target_us, "us"),
        ratio=pr.ratio,
        extra={
            "followers": m,
            "namespace": "SCALAR" if scalar else "NUMPY",
            "per_follower_us": float(np.median(f)) / 1e3 / m,
            "baseline_calls_per_sample": pr.inner_base,
        },
    )


def apc(ctx: Ctx) -> list[Result]:
    """Targets: < 50 us median for the on-board tick (one follower, SCALAR path),
    < 2 ms for a batch of 1000 (arrays); the array path at M = 1 is reported
    beside the scalar one without a target."""
    return [
        _apc_case(ctx, 1, 50.0, scalar=True),
        _apc_case(ctx, 1, None),
        _apc_case(ctx, 1000, 2000.0),
    ]


def synthetic_scan(k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A (K, 2) body-frame scan of a corridor with a pillar, ~10 % beams without echo,
    plus the predecessor's estimate 1 m ahead (its own returns are in the scan too)."""
    rng = np.random.default_rng(seed)
    ang = -np.pi + 2 * np.pi * np.arange(k) / k
    # Corridor walls at y = +-1.2 m, far wall at x = 6 m.
    with np.errstate(divide="ignore"):
        r_wall = np.where(np.sin(ang) != 0, 1.2 / np.abs(np.sin(ang)), np.inf)
        r_end = np.where(np.cos(ang) > 0, 6.0 / np.cos(ang), np.inf)
    r = np.minimum(r_wall, r_end)
    # The predecessor (r = 0.2 m) 1 m ahead.
    near = np.abs(ang) < 0.2
    r[near] = np.minimum(r[near], 0.8 + 0.2 * (1 - np.cos(ang[near] * 5)))
    r = np.where(r <= 8.0, r + 0.01 * rng.standard_normal(k), np.nan)
    r[rng.random(k) < 0.1] = np.nan
    pts = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    return pts, np.array([1.0, 0.02])


def perception(ctx: Ctx) -> list[Result]:
    """Target: obstacle_distances on a 720-beam scan, one robot, < 100 us median."""
    k = 720
    pts, pred = synthetic_scan(k)
    mask_r = 0.3
    base, base_desc = numpy_add_baseline((1, k))
    pr = _paired(
        lambda: obstacle_distances(pts, pred, mask_r),
        base,
        samples=ctx.pick(3000, 300),
        warmup=ctx.pick(200, 30),
    )
    f, b = pr.fn_ns, pr.base_ns
    return [
        make_result(
            name="obstacle_distances.k720",
            title="obstacle_distances, one robot, 720-beam scan",
            unit="us",
            samples=f / 1e3,
            baseline=Baseline("numpy_add", base_desc, float(np.median(b)) / 1e3, "us"),
            ratio_meaning="time in units of one numpy add over the scan's (1, 720) array",
            target=Target("<", 100.0, "us"),
            ratio=pr.ratio,
            extra={
                "beams": k,
                "finite_points": int(np.isfinite(pts[:, 0]).sum()),
                "baseline_calls_per_sample": pr.inner_base,
            },
        )
    ]
