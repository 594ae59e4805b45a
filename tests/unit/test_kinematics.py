"""Exact unicycle integration: closed forms, fine-step integration, and the w -> 0 limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_bridge.world.kinematics import integrate_unicycle, wrap_angle

finite = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-math.pi, math.pi)


def rk4_unicycle(pose: np.ndarray, u: float, w: float, dt: float, steps: int) -> np.ndarray:
    """Independent reference: classic RK4 on (x, y, theta), unwrapped theta."""
    s = np.array(pose, dtype=float)
    h = dt / steps

    def f(v: np.ndarray) -> np.ndarray:
        return np.array([u * math.cos(v[2]), u * math.sin(v[2]), w])

    for _ in range(steps):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def test_straight_line_when_w_is_zero() -> None:
    poses = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, math.pi / 2], [-1.0, 3.0, -3 * math.pi / 4]])
    out = integrate_unicycle(poses, np.array([2.0, 0.5, 1.0]), 0.0, 1.5)
    expected = poses.copy()
    expected[:, 0] += np.array([2.0, 0.5, 1.0]) * 1.5 * np.cos(poses[:, 2])
    expected[:, 1] += np.array([2.0, 0.5, 1.0]) * 1.5 * np.sin(poses[:, 2])
    np.testing.assert_allclose(out, expected, atol=1e-15)


def test_full_circle_returns_to_start() -> None:
    poses = np.array([[1.0, -2.0, 0.3], [5.0, 5.0, -2.0]])
    out = integrate_unicycle(poses, np.array([0.7, 3.0]), np.array([2 * math.pi, -math.pi]), 1.0)
    # robot 0 turns exactly once; robot 1 turns half a circle: diameter 2 u / |w| away
    np.testing.assert_allclose(out[0], poses[0], atol=1e-12)
    r = 3.0 / math.pi
    th = poses[1, 2]
    # Turning right (w < 0): centre is at p + r * (sin th, -cos th); half a turn lands opposite.
    centre = poses[1, :2] + r * np.array([math.sin(th), -math.cos(th)])
    np.testing.assert_allclose(out[1, :2], 2 * centre - poses[1, :2], atol=1e-12)
    assert out[1, 2] == pytest.approx(wrap_angle(th - math.pi))


def test_matches_textbook_closed_form_for_moderate_turn_rates() -> None:
    x, y, th, u, w, dt = 0.5, -1.0, 0.4, 1.2, 0.8, 0.7
    out = integrate_unicycle(np.array([[x, y, th]]), u, w, dt)[0]
    assert out[0] == pytest.approx(x + u / w * (math.sin(th + w * dt) - math.sin(th)), abs=1e-14)
    assert out[1] == pytest.approx(y - u / w * (math.cos(th + w * dt) - math.cos(th)), abs=1e-14)
    assert out[2] == pytest.approx(th + w * dt, abs=1e-15)


@settings(max_examples=60, deadline=None)
@given(x=finite, y=finite, th=angle, u=st.floats(-2, 2), w=st.floats(-4, 4), dt=st.floats(0, 2))
def test_agrees_with_fine_rk4(x: float, y: float, th: float, u: float, w: float, dt: float) -> None:
    exact = integrate_unicycle(np.array([[x, y, th]]), u, w, dt)[0]
    ref = rk4_unicycle(np.array([x, y, th]), u, w, dt, steps=400)
    np.testing.assert_allclose(exact[:2], ref[:2], atol=1e-9)
    assert abs(wrap_angle(exact[2] - ref[2])) < 1e-12


@settings(max_examples=60, deadline=None)
@given(
    th=angle,
    u=st.floats(-2, 2),
    w=st.floats(-3, 3),
    dt=st.floats(0.001, 1.0),
    split=st.floats(0.05, 0.95),
)
def test_two_substeps_equal_one_step(
    th: float, u: float, w: float, dt: float, split: float
) -> None:
    """Exactness for constant inputs: the flow over dt is the flow over a then over dt - a."""
    p0 = np.array([[0.3, -0.2, th]])
    one = integrate_unicycle(p0, u, w, dt)
    two = integrate_unicycle(integrate_unicycle(p0, u, w, split * dt), u, w, (1 - split) * dt)
    np.testing.assert_allclose(one[:, :2], two[:, :2], atol=1e-12)
    assert abs(wrap_angle(one[0, 2] - two[0, 2])) < 1e-12


@settings(max_examples=100, deadline=None)
@given(
    th=angle,
    u=st.floats(-3, 3),
    wdt=st.one_of(st.floats(-1e-2, 1e-2), st.floats(-2e-4, 2e-4), st.just(0.0)),
    dt=st.floats(0.01, 1.0),
)
def test_small_turn_rates_follow_the_series(th: float, u: float, wdt: float, dt: float) -> None:
    """As w -> 0 the arc is continuous with the straight line (4th-order Taylor in w dt)."""
    w = wdt / dt
    out = integrate_unicycle(np.array([[0.0, 0.0, th]]), u, w, dt)[0]
    # x = u int_0^dt cos(th + w s) ds expanded in w; the next term is O((w dt)^4 / 120).
    c, s = math.cos(th), math.sin(th)
    ud, e = u * dt, wdt
    x_ref = ud * (c - e / 2 * s - e**2 / 6 * c + e**3 / 24 * s)
    y_ref = ud * (s + e / 2 * c - e**2 / 6 * s - e**3 / 24 * c)
    tol = abs(ud) * e**4 / 100 + 1e-15
    assert abs(out[0] - x_ref) <= tol
    assert abs(out[1] - y_ref) <= tol


def test_continuous_across_the_series_threshold() -> None:
    """The switch between series and sin(h)/h (|w dt / 2| = 1e-4) leaves no step."""
    h = 1e-4
    dt = 1.0
    ws = 2 * np.array([h * (1 - 1e-9), h * (1 + 1e-9)]) / dt
    out = integrate_unicycle(np.array([[0.0, 0.0, 0.7]] * 2), 1.0, ws, dt)
    np.testing.assert_allclose(out[0], out[1], atol=1e-13)


def test_theta_is_wrapped_and_inputs_broadcast() -> None:
    out = integrate_unicycle(np.array([[0.0, 0.0, 3.0], [0.0, 0.0, -3.0]]), 0.0, [1.0, -1.0], 1.0)
    assert out[0, 2] == pytest.approx(4.0 - 2 * math.pi)
    assert out[1, 2] == pytest.approx(-4.0 + 2 * math.pi)
    assert np.all(out[:, :2] == 0.0)


def test_rejects_bad_pose_shape() -> None:
    with pytest.raises(ValueError, match="poses"):
        integrate_unicycle(np.zeros((3,)), 1.0, 0.0, 0.1)


@given(a=st.floats(-1e6, 1e6))
def test_wrap_angle_range_and_equivalence(a: float) -> None:
    r = float(wrap_angle(a))
    assert -math.pi < r <= math.pi
    k = (a - r) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-6


def test_wrap_angle_edges() -> None:
    np.testing.assert_array_equal(
        wrap_angle(np.array([math.pi, -math.pi, 0.0, -1e-20, 1e-20])),
        np.array([math.pi, math.pi, 0.0, -1e-20, 1e-20]),
    )
