"""agent/control/leader_batch.py: B leaders' VFO step in one call gives each
leader the bits :func:`agent.control.leader.vfo_step` gives it alone.

Random batches (hypothesis) of poses near and far from their waypoints (so the
waypoint switch, the goal and the line check all occur), states (done, some
waypoint, a previous u), incoming q (NaN, negative, above 1 included), scans or
none, and per-leader parameters; the outputs are compared with ``==`` on every
float, not to a tolerance.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.control import batch
from agent.control.leader import LeaderState, VfoParams, vfo_step
from agent.control.leader_batch import vfo_batch, vfo_step_batch


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or (
        a == b and math.copysign(1, a) == math.copysign(1, b)
    )


@st.composite
def leaders(draw: st.DrawFn) -> tuple[Any, ...]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    b = draw(st.integers(1, 7))
    params, wps, states = [], [], []
    scans: list[np.ndarray | None] = []
    poses = np.empty((b, 3))
    q = np.empty(b)
    for i in range(b):
        params.append(
            VfoParams(
                cruise_speed=float(rng.uniform(0.1, 0.6)),
                k_p=float(rng.uniform(0.3, 2.0)),
                k_a=float(rng.uniform(0.5, 3.0)),
                u_max=float(rng.uniform(0.2, 0.8)),
                w_max=float(rng.uniform(0.3, 1.5)),
                goal_tolerance=float(rng.uniform(0.05, 0.4)),
                waypoint_tolerance=float(rng.uniform(0.4, 0.8)),
                clearance_margin=float(rng.uniform(0.0, 0.2)),
            )
        )
        n = int(rng.integers(0, 4))
        w = rng.uniform(-3, 3, (n, 2))
        wps.append(w)
        k = int(rng.integers(0, n)) if n else 0
        states.append(LeaderState(k, bool(rng.random() < 0.1), float(rng.uniform(0, 0.5))))
        # near a waypoint half the time (switches, goal, line checks)
        if n and rng.random() < 0.5:
            poses[i, :2] = w[k] + rng.normal(0, 0.3, 2)
        else:
            poses[i, :2] = rng.uniform(-3, 3, 2)
        poses[i, 2] = rng.uniform(-4, 4)
        if rng.random() < 0.05:
            poses[i, int(rng.integers(0, 3))] = np.nan
        q[i] = rng.choice([np.nan, -0.2, -0.0, 0.3, 1.0, 1.7, float(rng.random())])
        if rng.random() < 0.6:
            pts = rng.uniform(-2, 2, (int(rng.integers(0, 30)), 2))
            scans.append(pts)
        else:
            scans.append(None)
    return params, wps, states, poses, q, scans


def _check(case: tuple[Any, ...]) -> None:
    params, wps, states, poses, q, scans = case
    got = vfo_step_batch(vfo_batch(params, wps), states, poses, q, scans)
    for b in range(len(states)):
        want = vfo_step(params[b], states[b], poses[b], wps[b], float(q[b]), scans[b])
        g = got[b]
        assert _same(g.u, want.u) and _same(g.w, want.w), (b, g, want)
        assert g.state == want.state, (b, g.state, want.state)
        assert g.target == want.target


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(leaders())
def test_batched_vfo_step_is_the_per_leader_call_bit_for_bit(case: tuple[Any, ...]) -> None:
    """With numba's kernels loaded (as in the simulator) where installed."""
    if batch.jit_enabled():  # loads them
        assert batch.jit_loaded()
    _check(case)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(leaders())
def test_batched_vfo_step_on_numpy_kernels_is_the_per_leader_call(case: tuple[Any, ...]) -> None:
    with batch.numpy_kernels():
        _check(case)
