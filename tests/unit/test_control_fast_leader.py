"""The leader's step (agent.control.leader.vfo_step, Python floats where numpy
scalars cost a microsecond, the clearance barrier in one numba loop) and the
guard against verbatim copies of the code before (tests/reference/
leader_v1.py, guard_v1.py), bit for bit, with and without numba."""

from __future__ import annotations

import contextlib
import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control import batch
from agent.control.guard import clamp_command
from agent.control.leader import LeaderState, VfoParams, vfo_step
from tests.reference import guard_v1, leader_v1

PATHS: list[Any] = [
    pytest.param(
        contextlib.nullcontext,
        id="numba",
        marks=pytest.mark.skipif(not batch.jit_enabled(), reason="numba not installed"),
    ),
    pytest.param(batch.numpy_kernels, id="numpy"),
]


def _bits(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        return ("f", struct.pack("<d", float(v)))
    if isinstance(v, tuple):
        return tuple(_bits(x) for x in v)
    return (type(v).__name__, v)


@st.composite
def leader_cases(draw: Any) -> tuple[Any, ...]:
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    p = VfoParams(
        k_p=draw(st.floats(0.2, 3.0)),
        k_a=draw(st.floats(0.5, 4.0)),
        goal_tolerance=draw(st.floats(0.05, 0.5)),
        waypoint_tolerance=draw(st.floats(0.5, 2.0)),
        clearance_margin=draw(st.floats(0.0, 0.3)),
    )
    n = draw(st.integers(0, 4))
    wps = rng.uniform(-3.0, 3.0, (n, 2))
    pose = rng.uniform(-3.0, 3.0, 3)
    if n and draw(st.booleans()):
        pose[:2] = wps[0] + rng.normal(0.0, 0.3, 2)  # near a waypoint: the line check
    if draw(st.integers(0, 9)) == 0:
        pose[rng.integers(0, 3)] = math.nan
    q_in = draw(
        st.one_of(st.floats(-0.5, 1.5), st.sampled_from([math.nan, math.inf, -0.0, 0.0, 1.0]))
    )
    state = LeaderState(
        waypoint=draw(st.integers(0, max(n - 1, 0))),
        done=draw(st.integers(0, 9)) == 0,
        prev_u=draw(st.floats(0.0, 0.5)),
    )
    scan = None
    if draw(st.booleans()):
        scan = rng.uniform(-3.0, 3.0, (draw(st.sampled_from([0, 1, 5, 360])), 2))
        if len(scan) > 2:
            scan[rng.integers(0, len(scan), 2), rng.integers(0, 2)] = math.nan
    return p, state, pose, wps, q_in, scan


@pytest.mark.parametrize("path", PATHS)
def test_vfo_step_is_the_code_before_bit_for_bit(path: Callable[[], Any]) -> None:
    @settings(max_examples=200, deadline=None)
    @given(leader_cases())
    def check(case: tuple[Any, ...]) -> None:
        p, state, pose, wps, q_in, scan = case
        ref = leader_v1.vfo_step(p, state, pose, wps, q_in, scan)
        with path():
            new = vfo_step(p, state, pose, wps, q_in, scan)
        assert _bits(new.u) == _bits(ref.u)
        assert _bits(new.w) == _bits(ref.w)
        assert new.state.waypoint == ref.state.waypoint and new.state.done == ref.state.done
        assert _bits(new.state.prev_u) == _bits(ref.state.prev_u)
        assert _bits(new.target) == _bits(ref.target)

    check()


finite_or_not = st.one_of(
    st.floats(-2.0, 2.0), st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 0.0])
)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(finite_or_not, finite_or_not), min_size=1, max_size=8))
def test_clamp_command_is_the_code_before_bit_for_bit(uw: list[tuple[float, float]]) -> None:
    u = np.array([a for a, _ in uw])
    w = np.array([b for _, b in uw])
    u_max = np.full(len(uw), 0.5)
    w_max = np.linspace(0.4, 0.8, len(uw))
    for a, b in zip(
        clamp_command(u, w, u_max, w_max), guard_v1.clamp_command(u, w, u_max, w_max), strict=True
    ):
        assert a.tobytes() == b.tobytes()


def test_the_robots_process_does_not_import_numba() -> None:
    """platoon-agent imports agent/control (perception, leader, guard) and runs
    one robot's paths: numba's import time and memory belong to the batch
    simulator only (agent.control.batch_jit.load)."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "import agent.runtime.tick\n"
        "from agent.control.leader import LeaderState, VfoParams, vfo_step\n"
        "from agent.control.perception import compensate_motion, obstacle_distances\n"
        "from agent.control.guard import clamp_command\n"
        "pts = compensate_motion(np.ones((5, 2)), np.zeros(3), np.ones(3))\n"
        "obstacle_distances(pts, np.array([1.0, 0.0]), 0.3, 0.5)\n"
        "vfo_step(VfoParams(), LeaderState(), np.zeros(3), np.ones((2, 2)), 1.0, pts)\n"
        "clamp_command(np.ones(3), np.ones(3), 0.5, 0.5)\n"
        "print('numba' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "False"
