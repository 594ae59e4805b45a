"""The on-board fast path of the law (``apc_step_scalar``) against the generic
code it was written out from (``apc_step`` with the SCALAR ops), bit for bit:
the robot's commands must not move by an ulp for the speed."""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control.apc import (
    SCALAR,
    SCALAR_NUMPY_ELEMENTARY,
    ApcInput,
    ApcParams,
    ApcState,
    apc_step,
    apc_step_scalar,
)


def _bits(v: object) -> object:
    """A value as its exact bits (floats), or itself (bools, ints)."""
    if isinstance(v, float):
        return ("f", struct.pack("<d", v))
    return (type(v).__name__, v)


def _same(a: object, b: object) -> bool:
    return _bits(a) == _bits(b)


measured = st.one_of(
    st.floats(-2.0, 6.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300, 1e4]),
)
obstacle = st.one_of(
    st.floats(-0.5, 3.0),
    st.sampled_from([math.inf, math.nan, 0.2, 0.2000000001, 0.0]),
)
bound = st.floats(-3.0, 3.0, allow_nan=False)
params = st.builds(
    ApcParams,
    k_d=st.floats(0.1, 5.0),
    k_beta=st.floats(0.1, 5.0),
    delta=st.floats(0.05, 1.0),
    lam=st.floats(0.1, 3.0),
    min_gap=st.floats(0.01, 0.5),
    q_reading=st.sampled_from(["printed", "excess", "width", "guarded"]),
    obstacle_sign=st.sampled_from(["printed", "closing"]),
    start_envelope=st.sampled_from(["printed", "centred"]),
)
states = st.builds(
    ApcState,
    bound,
    bound,
    bound,
    bound,
    st.integers(0, 5),
    st.integers(0, 5),
    st.booleans(),
)
inputs = st.builds(
    ApcInput,
    measured,
    st.one_of(st.floats(-4.0, 4.0), st.sampled_from([math.nan, math.pi, -math.pi])),
    obstacle,
    obstacle,
    obstacle,
    obstacle,
    st.one_of(st.floats(-0.5, 1.5), st.just(math.nan)),
)


@settings(max_examples=400, deadline=None)
@given(params, states, inputs, st.sampled_from([0.01, 0.02, 0.005]))
def test_the_fast_scalar_step_is_the_generic_one_bit_for_bit(p, s, x, dt) -> None:
    for ops in (SCALAR, SCALAR_NUMPY_ELEMENTARY):
        ref = apc_step(p, s, x, dt, ops)
        got = apc_step_scalar(p, s, x, dt, ops)
        assert _same(got.u, ref.u) and _same(got.w, ref.w) and _same(got.q_out, ref.q_out)
        for f in ("rho_lo_d", "rho_hi_d", "rho_lo_b", "rho_hi_b", "exits_d", "exits_b"):
            assert _same(getattr(got.state, f), getattr(ref.state, f)), f
        assert bool(got.state.started) == bool(ref.state.started)
        assert list(got.diag) == list(ref.diag)
        for k, v in ref.diag.items():
            assert _same(float(got.diag[k]), float(v)), k
