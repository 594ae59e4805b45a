"""The follower law, eqs. (8)-(30): hand-worked numbers and invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control.apc import (
    ApcInput,
    ApcParams,
    ApcState,
    apc_step,
    bump,
    desired_velocities,
    obstacle_terms,
    projection,
    q_signal,
    saturate_diamond,
    transformed_error,
)

P = ApcParams()  # Study A numbers
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
anything = st.floats(allow_nan=True, allow_infinity=True)


def one(v: float) -> np.ndarray:
    return np.array([v], dtype=float)


def inp(d=1.0, beta=0.0, dl=math.inf, dr=math.inf, dwl=math.inf, dwr=math.inf, q=1.0) -> ApcInput:
    return ApcInput(*(one(v) for v in (d, beta, dl, dr, dwl, dwr, q)))


# ---- hand-worked numbers -------------------------------------------------


def test_bump_eq25() -> None:
    assert bump(0.25, 0.5) == pytest.approx(0.5)
    assert bump(0.0, 0.5) == 1.0
    assert bump(0.7, 0.5) == 0.0


def test_transformed_error_step2() -> None:
    eps, xi, ex = transformed_error(one(0.0), one(-0.5), one(3.0), 1e-3)
    assert xi[0] == pytest.approx(0.5 / 3.5)
    assert eps[0] == pytest.approx(math.log(0.5 / 3.0))
    assert not ex[0]


def test_transformed_error_clamps_an_exit() -> None:
    eps, _, ex = transformed_error(one(5.0), one(-0.5), one(3.0), 1e-3)
    assert ex[0] and np.isfinite(eps[0])
    assert eps[0] == pytest.approx(math.log(0.999 / 0.001))


def test_desired_velocities_eq20_21() -> None:
    u_d, w_d = desired_velocities(one(0.5), one(0.2), one(2.0), one(0.3), P)
    assert u_d[0] == pytest.approx(0.5 / math.cos(0.3))
    assert w_d[0] == pytest.approx(0.5 * math.sin(0.3) / 2.0 + 0.2)  # u_d clipped to u_max=0.5


def test_diamond_eq22() -> None:
    u, w, sat = saturate_diamond(one(1.0), one(0.56), 0.5, 0.56)
    assert sat[0]
    assert u[0] == pytest.approx(1 / 3) and w[0] == pytest.approx(0.56 / 3)


def test_obstacle_terms() -> None:
    f_l, f_r, f_d = obstacle_terms(one(0.5), one(math.inf), one(2.0), one(math.inf), P)
    assert f_l[0] == pytest.approx(0.4 / 0.3) and f_r[0] == 0.0
    assert f_d[0] == 0.0  # one-sided: |f_r - f_l| > delta
    f_l, f_r, f_d = obstacle_terms(one(0.5), one(0.5), one(2), one(2), P)
    assert f_l[0] == f_r[0] and f_d[0] == 1.0


def test_projection_eq30() -> None:
    # inside |z| <= eps: untouched; at the edge an outward rate is stopped.
    assert projection(one(1.0), one(0.0), -1.0, 1.0, 0.75)[0] == 1.0
    assert projection(one(1.0), one(1.0), -1.0, 1.0, 0.75)[0] == pytest.approx(0.0)
    assert projection(one(-1.0), one(1.0), -1.0, 1.0, 0.75)[0] == -1.0  # inward passes
    w = (0.81 - 0.5625) / (1 - 0.5625)
    assert projection(one(2.0), one(0.9), -1.0, 1.0, 0.75)[0] == pytest.approx(2.0 * (1 - w))


def test_q_readings_in_steady_state() -> None:
    st_ = ApcState(one(-0.1), one(0.1), one(-0.1), one(0.1), one(0), one(0))
    printed = q_signal("printed", st_, one(0.0), one(0.0), P)[0]
    assert printed == pytest.approx((1 - 0.1 / 0.5) * (1 - 0.1 / 0.408))  # ~0.6
    for reading in ("excess", "width", "guarded"):
        assert q_signal(reading, st_, one(0.0), one(0.0), P)[0] == pytest.approx(1.0)


def test_guarded_reading_slows_near_hard_limits() -> None:
    st_ = ApcState(one(-0.1), one(0.1), one(-0.1), one(0.1), one(0), one(0))
    near_dcon = q_signal("guarded", st_, one(4.0 - 1.0 - 0.25), one(0.0), P)[0]
    assert near_dcon == pytest.approx(0.5)
    near_bcon = q_signal("guarded", st_, one(0.0), one(0.48 - 0.05), P)[0]
    assert near_bcon == pytest.approx(0.5)


def test_initial_envelope_and_startup_backs_off() -> None:
    p = P.with_(start_envelope="printed")  # the initial values printed below eq. (29)
    s0 = ApcState.initial(p, 1)
    assert (s0.rho_lo_d[0], s0.rho_hi_d[0]) == (-0.5, 3.0)
    assert (s0.rho_lo_b[0], s0.rho_hi_b[0]) == (-0.48, 0.48)
    out = apc_step(p, s0, inp(d=1.0), 0.01)
    assert out.u[0] < 0  # centre of the initial envelope lies beyond d_des
    assert out.q_out[0] == 0.0  # and the predecessor waits (start-up wait)


def test_closing_sign_lowers_distance_bounds_between_two_obstacles() -> None:
    s0 = ApcState(one(-0.1), one(0.1), one(-0.1), one(0.1), one(0), one(0))
    x = inp(d=1.0, dl=0.45, dr=0.45, dwl=1.0, dwr=1.0)
    closing = apc_step(P, s0, x, 0.01).state
    printed = apc_step(P.with_(obstacle_sign="printed"), s0, x, 0.01).state
    assert closing.rho_hi_d[0] < 0.1 < printed.rho_hi_d[0]


def test_invalid_measurement_gives_zero_and_q_zero() -> None:
    s0 = ApcState.initial(P, 1)
    out = apc_step(P, s0, inp(d=math.nan), 0.01)
    assert out.u[0] == 0 and out.w[0] == 0 and out.q_out[0] == 0
    assert out.state.rho_hi_d[0] == s0.rho_hi_d[0]


def test_follower_q_scales_only_linear_velocity_eq23_24() -> None:
    s0 = ApcState(one(-0.1), one(0.1), one(-0.1), one(0.1), one(0), one(0))
    a = apc_step(P, s0, inp(d=1.05, beta=0.05, q=1.0), 0.01)
    b = apc_step(P, s0, inp(d=1.05, beta=0.05, q=0.25), 0.01)
    assert b.u[0] == pytest.approx(0.25 * a.u[0])
    assert b.w[0] == pytest.approx(a.w[0])


# ---- invariants ----------------------------------------------------------


@given(finite, finite)
def test_saturation_stays_in_diamond_and_keeps_direction(u: float, w: float) -> None:
    us, ws, _ = saturate_diamond(one(u), one(w), 0.5, 0.56)
    assert abs(us[0]) / 0.5 + abs(ws[0]) / 0.56 <= 1 + 1e-9
    assert us[0] * w == pytest.approx(ws[0] * u, abs=1e-6 * (1 + abs(u * w)))
    assert us[0] * u >= 0 and ws[0] * w >= 0
    if abs(u) / 0.5 + abs(w) / 0.56 <= 1:
        assert (us[0], ws[0]) == (u, w)


def _state_strategy():
    iv = P.intervals()

    def build(fr):
        vals = []
        for key in ("lo_d", "hi_d", "lo_b", "hi_b"):
            lo, hi = (float(v) for v in iv[key])
            vals.append(lo + fr.pop() * (hi - lo))
        lo_d, hi_d, lo_b, hi_b = vals
        if hi_d - lo_d < 0.1 or hi_b - lo_b < 0.1:
            return None
        return ApcState(one(lo_d), one(hi_d), one(lo_b), one(hi_b), one(0), one(0), one(1))

    return (
        st.lists(st.floats(0, 1), min_size=4, max_size=4).map(build).filter(lambda s: s is not None)
    )


@settings(max_examples=300, deadline=None)
@given(
    _state_strategy(),
    anything,
    anything,
    anything,
    anything,
    anything,
    anything,
    anything,
    st.sampled_from(["printed", "excess", "width", "guarded"]),
    st.sampled_from(["printed", "closing"]),
    st.sampled_from([0.001, 0.01, 0.1]),
)
def test_every_output_finite_and_bounds_ordered_in_their_intervals(
    s, d, beta, dl, dr, dwl, dwr, q, reading, sign, dt
) -> None:
    p = P.with_(q_reading=reading, obstacle_sign=sign)
    out = apc_step(p, s, inp(d, beta, dl, dr, dwl, dwr, q), dt)
    assert np.isfinite(out.u).all() and np.isfinite(out.w).all()
    assert 0.0 <= out.q_out[0] <= 1.0
    assert abs(out.u[0]) / p.u_max + abs(out.w[0]) / p.w_max <= 1 + 1e-9
    for k, v in out.diag.items():
        assert np.isfinite(np.asarray(v, dtype=float)).all(), k
    ns = out.state
    iv = p.intervals()
    for key, val in (
        ("lo_d", ns.rho_lo_d),
        ("hi_d", ns.rho_hi_d),
        ("lo_b", ns.rho_lo_b),
        ("hi_b", ns.rho_hi_b),
    ):
        lo, hi = (float(x) for x in iv[key])
        assert lo - 1e-12 <= val[0] <= hi + 1e-12, key
    assert ns.rho_hi_d[0] - ns.rho_lo_d[0] >= p.min_gap - 1e-12
    assert ns.rho_hi_b[0] - ns.rho_lo_b[0] >= p.min_gap - 1e-12


@settings(max_examples=50, deadline=None)
@given(st.floats(0, 1e-3), st.floats(-math.pi / 2, math.pi / 2))
def test_extremes_d_to_zero_and_beta_to_half_pi(d: float, beta: float) -> None:
    s = ApcState.initial(P, 1)
    for _ in range(50):
        out = apc_step(P, s, inp(d, beta, 0.0, 0.0, 0.0, 0.0, 1.0), 0.01)
        s = out.state
        assert np.isfinite(out.u).all() and np.isfinite(out.w).all()
        assert s.rho_lo_d[0] < s.rho_hi_d[0] and s.rho_lo_b[0] < s.rho_hi_b[0]


def test_batch_equals_single() -> None:
    rng = np.random.default_rng(0)
    m = 64
    s = ApcState.initial(P, m)
    x = ApcInput(
        rng.uniform(0.6, 3.5, m),
        rng.uniform(-0.4, 0.4, m),
        rng.uniform(0.2, 3, m),
        rng.uniform(0.2, 3, m),
        rng.uniform(0.3, 3, m),
        rng.uniform(0.3, 3, m),
        rng.uniform(0, 1, m),
    )
    batch = apc_step(P, s, x, 0.01)
    for i in (0, 17, 63):
        xi = ApcInput(*(np.asarray(getattr(x, f))[i : i + 1] for f in x.__dataclass_fields__))
        single = apc_step(P, s.take(slice(i, i + 1)), xi, 0.01)
        assert single.u[0] == batch.u[i] and single.w[0] == batch.w[i]
        assert single.q_out[0] == batch.q_out[i]


def test_steady_state_converges_to_rho_inf_envelope() -> None:
    # Error held at the envelope's centre (eps = 0, so no saturation): the
    # bounds follow -lambda (rho -+ rho_inf) of eqs. (26)-(29) to +-rho_inf.
    s = ApcState.initial(P, 1)
    for _ in range(3000):  # 30 s
        e = 0.5 * (s.rho_lo_d[0] + s.rho_hi_d[0])
        s = apc_step(P, s, inp(d=1.0 + e), 0.01).state
    assert s.rho_hi_d[0] == pytest.approx(0.1, abs=1e-3)
    assert s.rho_lo_d[0] == pytest.approx(-0.1, abs=1e-3)


@settings(max_examples=300, deadline=None)
@given(
    _state_strategy(),
    finite,
    finite,
    finite,
    finite,
    finite,
    finite,
    st.floats(0, 1),
    st.sampled_from(["printed", "excess", "width", "guarded"]),
    st.sampled_from(["printed", "closing"]),
)
def test_scalar_step_is_the_batch_step(s, d, beta, dl, dr, dwl, dwr, q, reading, sign) -> None:
    """The on-board path (Python floats) and the batch path (arrays) are one code;
    they agree to rounding (libm and numpy may differ in the last ulp of log/sin)."""
    from agent.control.apc import SCALAR

    p = P.with_(q_reading=reading, obstacle_sign=sign)
    vals = (abs(d) % 6, beta % 3, abs(dl) % 5, abs(dr) % 5, abs(dwl) % 5, abs(dwr) % 5, q)
    arr = apc_step(p, s, inp(*vals), 0.01)
    ss = ApcState(*(float(np.asarray(getattr(s, f))[0]) for f in s.__dataclass_fields__))
    sca = apc_step(p, ss, ApcInput(*vals), 0.01, SCALAR)
    assert sca.u == pytest.approx(float(arr.u[0]), rel=1e-12, abs=1e-12)
    assert sca.w == pytest.approx(float(arr.w[0]), rel=1e-12, abs=1e-12)
    assert sca.q_out == pytest.approx(float(arr.q_out[0]), rel=1e-12, abs=1e-12)
    for f in ("rho_lo_d", "rho_hi_d", "rho_lo_b", "rho_hi_b"):
        assert getattr(sca.state, f) == pytest.approx(float(getattr(arr.state, f)[0]), abs=1e-12)
    for k, v in arr.diag.items():
        assert float(sca.diag[k]) == pytest.approx(float(v[0]), rel=1e-9, abs=1e-9), k


@settings(max_examples=200, deadline=None)
@given(st.floats(0.5001, 3.9999), st.floats(-0.4799, 0.4799), st.floats(0, 1))
def test_centred_start_contains_the_error_in_the_projection_sets(d, beta, q) -> None:
    """Issue 9 item 12: the centred start (first valid tick) keeps what Theorem 1
    needs, rho_lo(0) < e(0) < rho_hi(0) (eps(0) finite) and every bound inside its
    set of eq. (30), for every start that meets eq. (6); and the same on both paths."""
    from agent.control.apc import SCALAR

    s0 = ApcState.initial(P, 1)
    assert not s0.started[0]
    out = apc_step(P, s0, inp(d=d, beta=beta, q=q), 0.01)
    assert not out.diag["exit_d"][0] and not out.diag["exit_b"][0]
    assert 0.0 < out.diag["xi_d"][0] < 1.0 and 0.0 < out.diag["xi_beta"][0] < 1.0
    ns = out.state
    assert ns.started[0]
    for key, val in zip(
        ("lo_d", "hi_d", "lo_b", "hi_b"),
        (ns.rho_lo_d, ns.rho_hi_d, ns.rho_lo_b, ns.rho_hi_b),
        strict=True,
    ):
        lo, hi = P.intervals()[key]
        assert lo - 1e-12 <= val[0] <= hi + 1e-12, key
    sca = apc_step(
        P, ApcState.initial_scalar(P), ApcInput(d, beta, *(math.inf,) * 4, q), 0.01, SCALAR
    )
    assert sca.u == pytest.approx(float(out.u[0]), rel=1e-12, abs=1e-12)
    assert sca.state.rho_hi_d == pytest.approx(float(ns.rho_hi_d[0]), abs=1e-12)


def test_centred_start_at_d_des_needs_no_motion_and_releases_the_predecessor_fast() -> None:
    """Issue 9 item 12: a follower started at d_des, beta = 0 and held by its own
    follower (q_in = 0) neither backs off nor widens its envelope (u_d = 0, so no
    f_u), so its q rises as soon as the envelope has shrunk (~0.6 s with Study A's
    numbers), whatever the platoon's length; with the printed start the same
    follower keeps q = 0 as long as it is held (the start-up wait then cascades
    down the chain, one robot at a time)."""
    p = P.with_(start_envelope="centred")
    s = ApcState.initial(p, 1)
    q_first = None
    for k in range(100):  # 1 s, held by q_in = 0 throughout
        out = apc_step(p, s, inp(d=1.0, q=0.0), 0.01)
        s = out.state
        assert abs(out.diag["u_d"][0]) < 1e-6 and out.diag["f_u"][0] < 1e-6
        if q_first is None and out.q_out[0] > 0:
            q_first = 0.01 * (k + 1)
    assert q_first is not None and q_first < 1.0
    p = P.with_(start_envelope="printed")
    s = ApcState.initial(p, 1)
    for _ in range(500):  # 5 s
        out = apc_step(p, s, inp(d=1.0, q=0.0), 0.01)
        s = out.state
        assert out.q_out[0] == 0.0 and out.diag["u_d"][0] < 0  # wants to back off


def test_invalid_first_tick_does_not_start_the_envelope() -> None:
    s0 = ApcState.initial(P, 1)
    out = apc_step(P, s0, inp(d=math.nan), 0.01)
    assert not out.state.started[0] and out.q_out[0] == 0.0


def test_bearing_priority_keeps_avoidance_inside_a_share_of_the_fov() -> None:
    """controller.beta_envelope_share (ours): a one-sided obstacle pressing on the
    LOS pushes the bearing envelope, and the bearing the law tracks, to the edge of
    the field of view with the printed sets (share 1); with share 0.6 the envelope
    stops at 0.6 beta_con, and share 1 is the printed law bit for bit."""

    def run(p: ApcParams) -> tuple[float, float]:
        s = ApcState.initial(p, 1)
        hi_max = lo_min = 0.0
        for _ in range(2000):  # 20 s, an obstacle 0.1 m right of the LOS all along
            s = apc_step(p, s, inp(d=1.0, beta=0.0, dr=0.1, dwr=0.35), 0.01).state
            hi_max, lo_min = max(hi_max, float(s.rho_hi_b[0])), min(lo_min, float(s.rho_lo_b[0]))
        return hi_max, lo_min

    bc = P.beta_con
    full = run(P)
    assert max(abs(full[0]), abs(full[1])) > 0.95 * bc  # pushed to the edge
    hi, lo = run(P.with_(beta_share=0.6))
    assert max(abs(hi), abs(lo)) <= 0.6 * bc + 1e-12
    assert run(P.with_(beta_share=1.0)) == full
