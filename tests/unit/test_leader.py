"""The VFO waypoint leader."""

from __future__ import annotations

import numpy as np
import pytest

from agent.control.leader import LeaderState, VfoParams, vfo_step
from sim_bridge.world.kinematics import integrate_unicycle

P = VfoParams()


def drive(pose, wps, q=1.0, steps=6000, dt=0.01):
    st = LeaderState()
    poses = np.array([pose], dtype=float)
    us = []
    for _ in range(steps):
        out = vfo_step(P, st, poses[0], np.array(wps, float), q)
        st = out.state
        assert abs(out.u) / P.u_max + abs(out.w) / P.w_max <= 1 + 1e-12
        us.append(out.u)
        poses = integrate_unicycle(poses, np.array([out.u]), np.array([out.w]), dt)
        if st.done:
            break
    return st, poses[0], np.array(us)


def test_reaches_waypoints_in_order_including_one_behind() -> None:
    st, pose, us = drive([0, 0, 0], [[3, 0], [3, 3], [-1, 2]])
    assert st.done
    assert np.hypot(pose[0] + 1, pose[1] - 2) <= P.goal_tolerance
    assert us.min() >= 0.0  # never backwards
    assert us.max() <= P.cruise_speed + 1e-12


def test_q_zero_halts_translation_only() -> None:
    out = vfo_step(P, LeaderState(), np.array([0.0, 0.0, 1.0]), np.array([[3.0, 0.0]]), 0.0)
    assert out.u == 0.0 and out.w != 0.0


def test_q_scales_speed() -> None:
    a = vfo_step(P, LeaderState(), np.zeros(3), np.array([[5.0, 0.0]]), 1.0)
    b = vfo_step(P, LeaderState(), np.zeros(3), np.array([[5.0, 0.0]]), 0.5)
    assert b.u == pytest.approx(0.5 * a.u)


def test_bad_pose_means_zero() -> None:
    out = vfo_step(P, LeaderState(), np.array([np.nan, 0, 0]), np.array([[5.0, 0.0]]), 1.0)
    assert (out.u, out.w) == (0.0, 0.0)
