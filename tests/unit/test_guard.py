"""The guard: the only path to the wheels."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from agent.control.guard import Guard, clamp_command

anything = st.floats(allow_nan=True, allow_infinity=True)


@given(anything, anything)
def test_guard_output_is_finite_and_inside_the_input_set(u: float, w: float) -> None:
    g = Guard(0.5, 0.56)
    uo, wo = g.filter(u, w)
    assert math.isfinite(uo) and math.isfinite(wo)
    assert abs(uo) / 0.5 + abs(wo) / 0.56 <= 1 + 1e-12
    if not (math.isfinite(u) and math.isfinite(w)):
        assert (uo, wo) == (0.0, 0.0)


@given(anything, anything)
def test_vectorised_clamp_agrees_with_the_guard(u: float, w: float) -> None:
    a = Guard(0.5, 0.56).filter(u, w)
    b = clamp_command(np.array([u]), np.array([w]), 0.5, 0.56)
    assert a == (float(b[0][0]), float(b[1][0]))


def test_stale_input_means_zero_and_is_counted() -> None:
    g = Guard(0.5, 0.56)
    assert g.filter(0.3, 0.1, stale=("scan",)) == (0.0, 0.0)
    assert g.zeroed["stale:scan"] == 1


def test_estop_latches_zero() -> None:
    g = Guard(0.5, 0.56, estop=True)
    assert g.filter(0.3, 0.1) == (0.0, 0.0)
    g.estop = False
    assert g.filter(0.3, 0.1) == (0.3, 0.1)


def test_clamp_keeps_curvature() -> None:
    g = Guard(0.5, 0.56)
    u, w = g.filter(1.0, 1.0)
    assert w / u == 1.0 and g.zeroed["clamped"] == 1
