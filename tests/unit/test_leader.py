"""The VFO waypoint leader."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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


def _corner_run(check: bool, steps: int = 4000) -> tuple[float, bool]:
    """The leader alone in a corridor 1.4 m wide (surfaces) with a 90-degree left
    corner, waypoints on the centre line, switching 1 m early; LiDAR each tick.
    Returns its least clearance (distance to the walls minus its radius) and done."""
    from sim_bridge.world.sensors import LidarConfig, simulate_scan
    from sim_bridge.world.world import WallConfig, World, WorldConfig

    world = World.from_config(
        WorldConfig(
            walls=[
                WallConfig(start=[-2.0, -0.75], end=[10.75, -0.75], thickness=0.1),
                WallConfig(start=[10.75, -0.75], end=[10.75, 12.0], thickness=0.1),
                WallConfig(start=[-2.0, 0.75], end=[9.25, 0.75], thickness=0.1),
                WallConfig(start=[9.25, 0.75], end=[9.25, 12.0], thickness=0.1),
            ]
        )
    )
    p = VfoParams(waypoint_tolerance=1.0)
    lidar = LidarConfig(range_noise_std=0.0)
    rng = np.random.default_rng(0)
    st, pose, least = LeaderState(), np.array([[6.0, 0.0, 0.0]]), np.inf
    wps = np.array([[10.0, 0.0], [10.0, 8.0]])
    for _ in range(steps):
        scan = simulate_scan(world, pose, np.array([p.radius]), lidar, rng)[0] if check else None
        out = vfo_step(p, st, pose[0], wps, 1.0, scan)
        st = out.state
        pose = integrate_unicycle(pose, np.array([out.u]), np.array([out.w]), 0.01)
        least = min(least, float(world.clearance(pose[:, :2])[0]) - p.radius)
        if st.done:
            break
    return least, st.done


def test_leader_keeps_its_clearance_margin_at_an_inner_corner() -> None:
    """Issue 9 item 13: switching waypoints early cuts the inner corner; with its
    LiDAR the leader keeps radius + clearance_margin off the walls (line check
    before the switch, barrier on u) and still reaches its goal."""
    blind, _ = _corner_run(False)
    assert blind < VfoParams().clearance_margin  # the plain VFO cuts the corner
    least, done = _corner_run(True)
    assert done
    assert least >= VfoParams().clearance_margin - 0.01  # discrete time: up to u dt


def test_clearance_barrier_stops_only_the_approach() -> None:
    from agent.control.leader import clearance_cap

    p = VfoParams()
    wall_ahead = np.array([[p.radius + p.clearance_margin - 1e-9, 0.0]])
    assert clearance_cap(wall_ahead, p) == 0.0
    assert clearance_cap(np.array([[0.5, 0.0]]), p) == pytest.approx(p.k_clear * 0.2)
    out = vfo_step(p, LeaderState(), np.zeros(3), np.array([[5.0, 0.0]]), 1.0, wall_ahead)
    assert out.u == 0.0
    behind = np.array([[-0.35, 0.0]])  # the follower behind never slows the leader
    free = vfo_step(p, LeaderState(), np.zeros(3), np.array([[5.0, 0.0]]), 1.0, behind)
    assert free.u == pytest.approx(p.cruise_speed)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.sampled_from([1, 7, 360]))
def test_compiled_clearance_cap_is_the_numpy_one_bit_for_bit(seed: int, n: int) -> None:
    """The compiled clearance cap takes hypot only for points with x > 0 (no
    other point can be ahead); the cap must still be the numpy code's, bit for
    bit, per leader and over a batch of leaders, with points behind, on the
    axis, at the origin, NaN (padding) and at extreme ranges."""
    from agent.control import batch
    from agent.control.leader import clearance_cap
    from agent.control.leader_batch import _clearance_caps

    if not batch.jit_enabled():
        pytest.skip("numba (the fast extra) not installed")
    rng = np.random.default_rng(seed)
    b = 3
    pts = rng.normal(0, rng.choice([1e-10, 0.3, 3.0, 1e200]), (b, n, 2))
    pick = rng.random((b, n))
    pts[pick < 0.1] = np.nan
    pts[(pick >= 0.1) & (pick < 0.15), 0] = rng.choice([0.0, -0.0, 1e-300, -1e-300])
    pts[(pick >= 0.15) & (pick < 0.2), 1] = 0.0
    p = VfoParams()
    radius = np.full(b, p.radius)
    k = rng.uniform(0.1, 3.0, b)
    margin = np.full(b, p.clearance_margin)
    got = [clearance_cap(pts[i], p) for i in range(b)]
    rows = _clearance_caps(pts, radius, k, margin)
    with batch.numpy_kernels():
        want = [clearance_cap(pts[i], p) for i in range(b)]
        want_rows = _clearance_caps(pts, radius, k, margin)
    assert np.array_equal(got, want, equal_nan=True)
    assert np.array_equal(rows, want_rows, equal_nan=True)
