"""The trace-replay leader (agent/control/trace_leader.py): it reproduces the
recorded joystick commands through the guard, drives the recorded path whatever q
does, stands still while the guard zeroes, and its file is checked at load."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agent.control.leader import LeaderState, VfoParams
from agent.control.trace_leader import mirror_clock, trace_rate, trace_sample, trace_step
from agent.core.config import robot_config_from_dict
from agent.core.joystick_trace import read_trace
from agent.core.schema import ConfigError
from agent.runtime.tick import FollowerQ, Policy, TickInputs, TickState, decide
from sim_bridge.paths import SCENARIOS
from sim_bridge.plots import trace_path

TRACE = SCENARIOS / "experiment_joystick.csv"
P = VfoParams(u_max=0.25, w_max=0.33, radius=0.18)  # the AmigoBot's diamond


def _unicycle(pose: np.ndarray, u: float, w: float, dt: float, sub: int = 10) -> np.ndarray:
    x, y, th = pose
    for _ in range(sub):
        x, y = x + u * math.cos(th) * dt / sub, y + u * math.sin(th) * dt / sub
        th += w * dt / sub
    return np.array([x, y, th])


def test_the_shipped_trace_is_inside_the_diamond_and_has_stop_and_go() -> None:
    tr = read_trace(TRACE)
    assert tr.shape[1] == 3 and np.all(np.diff(tr[:, 0]) > 0)
    assert np.all(np.abs(tr[:, 1]) / P.u_max + np.abs(tr[:, 2]) / P.w_max <= 1.0)
    still = (tr[:, 1] == 0) & (tr[:, 2] == 0)
    assert np.count_nonzero(np.diff(still.astype(int)) == 1) >= 4  # several stops


def test_with_q_one_the_commands_are_the_trace_and_it_ends_done() -> None:
    tr = read_trace(TRACE)
    dt = 0.01
    st = LeaderState()
    for k in range(int(tr[-1, 0] / dt) + 5):
        out = trace_step(P, st, tr, 1.0, dt)
        if out.state.done:
            break
        assert (out.u, out.w) == trace_sample(tr, st.clock)
        assert math.isclose(out.state.clock, (k + 1) * dt, abs_tol=1e-9)
        st = out.state
    assert out.state.done and (out.u, out.w) == (0.0, 0.0)
    assert trace_step(P, out.state, tr, 1.0, dt).state.done  # stays done


def test_the_path_is_the_recorded_one_whatever_q_does() -> None:
    """q slows the replay (eq. 23) but scales u and w alike, so the curvature and
    the path are the trace's; the ideal path is plots.trace_path."""
    tr = read_trace(TRACE)
    dt = 0.01
    rng = np.random.default_rng(4)
    qs = np.repeat(rng.choice([0.0, 0.3, 1.0], size=800), 25)  # held q, stops included
    pose, st = np.zeros(3), LeaderState()
    for q in qs:
        out = trace_step(P, st, tr, float(q), dt)
        assert out.u <= q * trace_sample(tr, st.clock)[0] + 1e-12
        pose, st = _unicycle(pose, out.u, out.w, dt), out.state
        if st.done:
            break
    assert st.done  # the replay is over, later than with q = 1
    ideal = trace_path(tr, np.zeros(3))[-1]
    # the only difference: where a held sample ends between two ticks
    assert np.hypot(*(pose[:2] - ideal[:2])) < 0.02 and abs(pose[2] - ideal[2]) < 0.02


def test_the_clearance_barrier_slows_u_and_w_together() -> None:
    wall = np.array([[0.35, y] for y in np.linspace(-0.5, 0.5, 21)])  # 0.35 m ahead
    r = trace_rate(P, 0.2, 0.1, 1.0, wall)
    assert 0.0 <= r < 1.0
    out = trace_step(P, LeaderState(clock=5.0), read_trace(TRACE), 1.0, 0.01, wall)
    u_tr, w_tr = trace_sample(read_trace(TRACE), 5.0)
    assert out.u < u_tr and math.isclose(out.w * u_tr, out.u * w_tr, abs_tol=1e-12)


def test_the_bridge_reconstructs_the_clock_from_the_commands() -> None:
    tr = read_trace(TRACE)
    st, s_mirror = LeaderState(), 0.0
    for q in np.linspace(0, 1, 3000):
        out = trace_step(P, st, tr, float(q), 0.01)
        s_mirror = mirror_clock(tr, s_mirror, out.u, out.w, 0.01, P)
        st = out.state
    assert abs(s_mirror - st.clock) < 1e-9


def _leader_policy(trace: str) -> Policy:
    data = {
        "robot": {"id": "amigo1", "fleet": "lab", "role": "leader", "follower": "amigo2"},
        "geometry": {"radius": 0.18, "predecessor_radius": 0.18, "half_wheelbase": 0.0909},
        "controller": {"u_max": 0.25, "w_max": 0.33, "beta_con": 0.28, "zeta_beta": 0.238},
        "leader": {"trace": trace, "clearance_check": False},
        "loop": {"rate_hz": 100.0},
        "drivers": {"motor": {"type": "sim"}, "pose": {"type": "sim"}},
        "link": {"mode": "peer", "listen": ["tcp/127.0.0.1:7447"]},
    }
    return Policy.from_config(robot_config_from_dict(data))


def test_on_board_the_replay_goes_through_the_guard_and_holds_while_zeroed() -> None:
    p = _leader_policy(str(TRACE))
    x = TickInputs(
        now=0.0,
        state=TickState.initial(p),
        motor_connected=True,
        odometry=None,
        estop=False,
        q=FollowerQ(0.5, False, 0.0),
    )
    st = x.state
    for k in range(300):  # 3 s: the first second is a recorded pause
        r = decide(p, replace(x, now=k * 0.01, state=st))
        ref = trace_step(p.vfo, st.leader, read_trace(TRACE), 0.5, 0.01)
        assert (r.u, r.w) == (ref.u, ref.w) and r.zeroed == ()
        st = r.state
    assert r.u == 0.5 * trace_sample(read_trace(TRACE), st.leader.clock - 0.005)[0]
    for estop, connected in ((True, True), (False, False)):
        held = decide(p, replace(x, state=st, estop=estop, motor_connected=connected))
        assert (held.u, held.w) == (0.0, 0.0) and held.state.leader.clock == st.leader.clock


@pytest.mark.parametrize(
    "text, why",
    [
        ("t,u\n0,0\n1,0\n", "header"),
        ("t,u,w\n0,0.1,0\n0,0.1,0\n", "not after"),
        ("t,u,w\n0,0.1,nan\n1,0,0\n", "finite"),
        ("t,u,w\n0,0.1,0\n", "at least 2 rows"),
        ("t,u,w\n0,fast,0\n1,0,0\n", "not three numbers"),
    ],
)
def test_a_bad_trace_file_is_one_line_naming_the_field(tmp_path: Path, text: str, why: str) -> None:
    f = tmp_path / "trace.csv"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        _leader_policy(str(f))
    assert e.value.path.endswith("trace") and why in e.value.reason
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="cannot read"):
        _leader_policy(str(tmp_path / "missing.csv"))
