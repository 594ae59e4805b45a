"""``controller.loop_delay``: the gains capped at Remark 4's delay bound
(agent/control/gains.py), and the realistic Study A's crawl it removes
(docs/results.md, "Realistic profile")."""

from __future__ import annotations

import collections
import math

import numpy as np
import pytest

from agent.control.apc import SCALAR, ApcInput, ApcParams, ApcState, apc_step
from agent.control.gains import delay_bounded_gain, gain_bound
from agent.core.schema import ConfigError
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.paths import SCENARIOS
from sim_bridge.scenario import load_scenario

STUDY_A = SCENARIOS / "study_a.yaml"
REALISTIC_DELAY = 0.217
"""s; Study A's realistic profile: camera latency 0.1 + half a 30 fps frame + tau 0.1."""


def test_the_bound_keeps_45_degrees_of_phase_margin_and_zero_delay_is_no_cap() -> None:
    # crossover 2 k / rho_inf, phase pi/2 + crossover * T: margin pi/4 at the bound
    k = gain_bound(0.1, 0.2)
    assert math.pi / 2 - (2 * k / 0.1) * 0.2 == pytest.approx(math.pi / 4)
    assert gain_bound(0.1, 0.0) == math.inf
    assert delay_bounded_gain(1.0, 0.1, 0.0) == 1.0
    assert delay_bounded_gain(1.0, 0.1, 0.2) == k
    assert delay_bounded_gain(0.05, 0.1, 0.2) == 0.05  # a smaller gain is kept


def test_the_realistic_profile_names_its_loop_delay() -> None:
    r = load_scenario(STUDY_A, ["realism=realistic"]).realism
    assert r.loop_delay == pytest.approx(0.1 + 0.5 / 30 + 0.1)  # latency, half a frame, tau
    assert round(r.loop_delay, 3) == REALISTIC_DELAY
    assert load_scenario(STUDY_A).realism.loop_delay == 0.0


def test_loop_delay_caps_both_gains_and_its_default_keeps_them() -> None:
    plain = load_scenario(STUDY_A).configs[1]
    capped = load_scenario(STUDY_A, [f"controller.loop_delay={REALISTIC_DELAY}"]).configs[1]
    p0 = ApcParams.from_config(plain.controller, plain.geometry.radius)
    p1 = ApcParams.from_config(capped.controller, capped.geometry.radius)
    assert (p0.k_d, p0.k_beta) == (1.0, 1.0)
    c = capped.controller
    assert p1.k_d == gain_bound(c.rho_inf_d, REALISTIC_DELAY) < 1.0
    assert p1.k_beta == gain_bound(c.rho_inf_beta, REALISTIC_DELAY) < 1.0


@pytest.mark.parametrize("value", [-0.1, "slow", 20])
def test_a_wrong_loop_delay_is_named(value: object) -> None:
    with pytest.raises(ConfigError, match="loop_delay"):
        load_scenario(STUDY_A, [f"controller.loop_delay={value}"])


def _delayed_distance_loop(k: float, delay: float = 0.2, dt: float = 0.01) -> tuple[float, float]:
    """One follower behind a predecessor at a steady 0.2 m/s, the law's own step
    (eqs. 20-30, scalar path) seeing the distance ``delay`` s late; returns the
    spread of u and the widest distance envelope over the second half of 40 s."""
    p = ApcParams(k_d=k, k_beta=k)
    st = ApcState.initial_scalar(p)
    d, v_pred = 1.0, 0.2
    seen = collections.deque([d] * round(delay / dt))
    us: list[float] = []
    widths: list[float] = []
    n = round(40.0 / dt)
    for i in range(n):
        out = apc_step(
            p, st, ApcInput(seen[0], 0.0, math.inf, math.inf, math.inf, math.inf, 1.0), dt, SCALAR
        )
        st = out.state
        seen.popleft()
        d += (v_pred - float(out.u)) * dt
        seen.append(d)
        if i >= n // 2:
            us.append(float(out.u))
            widths.append(float(st.rho_hi_d - st.rho_lo_d))
    return max(us) - min(us), max(widths)


def test_above_the_bound_the_delayed_law_stops_and_goes_and_widens_its_envelope() -> None:
    p = ApcParams()
    ringing, wide = _delayed_distance_loop(1.0)
    spread, width = _delayed_distance_loop(gain_bound(p.rho_inf_d, 0.2))
    # k = 1: u swings from reversing to u_max (stop and go), f_u widens the envelope
    assert ringing > 0.5 and wide > 2 * p.rho_inf_d + 0.05
    # at the bound: u settles on the predecessor's speed, the envelope at 2 rho_inf
    assert spread < 0.01 and width == pytest.approx(2 * p.rho_inf_d, abs=1e-6)


@pytest.fixture(scope="module")
def realistic_capped() -> tuple[dict, np.ndarray, np.ndarray]:
    """Study A, realistic profile, gains capped for its loop delay: 45 s of sim."""
    ls = load_scenario(
        STUDY_A,
        ["realism=realistic", "duration=45", f"controller.loop_delay={REALISTIC_DELAY}"],
    )
    sim = BatchSim(ls, trace_every=10)
    s = sim.run()
    tr = sim.trace.arrays()
    return s, tr["t"], tr["q_out"]


def test_realistic_study_a_with_capped_gains_does_not_crawl(
    realistic_capped: tuple[dict, np.ndarray, np.ndarray],
) -> None:
    s, t, q = realistic_capped
    # after the start-up wait (t > 20 s): the crawl of k = 1 keeps the followers'
    # mean q at 0.33-0.53 over this window (docs/results.md); the capped gains near 1
    window = t > 20.0
    assert window.sum() > 100
    assert np.all(q[window].mean(axis=0) > 0.75)
    fleet = s["fleet"]
    assert fleet["collisions"] == 0 and fleet["constraint_violations"] == 0
    assert fleet["visibility_breaks"] == 0 and fleet["hard_constraints_ok"]
