"""The batch fast path of the control law (agent/control/batch.py) against
verbatim copies of the numpy code it replaces (tests/reference/*_v1.py), bit
for bit, with numba (when the ``fast`` extra is installed) and without
(``batch.numpy_kernels()``): the in-process simulator's trajectories, and the
replays of its logs, must not move by an ulp for the speed."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.control import batch
from agent.control.apc import ApcInput, ApcParams, ApcState, apc_step
from agent.control.perception import compensate_motion, obstacle_distances, pad_scans
from tests.reference import apc_v1, perception_v1

PATHS: list[Any] = [
    pytest.param(
        contextlib.nullcontext,
        id="numba",
        marks=pytest.mark.skipif(not batch.jit_enabled(), reason="numba not installed"),
    ),
    pytest.param(batch.numpy_kernels, id="numpy"),
]


def same(a: Any, b: Any) -> bool:
    """Equal dtype, shape and bits: 0.0 is not -0.0; a NaN equals a NaN (its
    sign and payload carry nothing any consumer reads)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind != "f":
        return bool(np.array_equal(a, b))
    num = ~np.isnan(a)
    return bool(
        np.array_equal(a, b, equal_nan=True)
        and np.array_equal(np.signbit(a[num]), np.signbit(b[num]))
    )


SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300, 1e4, 0.5, 1.0]
measured = st.one_of(st.floats(-2.0, 6.0), st.sampled_from(SPECIAL))
beta_in = st.one_of(st.floats(-7.0, 7.0), st.sampled_from([*SPECIAL, math.pi, -math.pi]))
obstacle = st.one_of(st.floats(-0.5, 3.0), st.sampled_from([math.inf, math.nan, 0.2, 0.0, -0.0]))
q_in = st.one_of(st.floats(-0.5, 1.5), st.sampled_from([math.nan, math.inf, -0.0, 0.0, 1.0]))
bound = st.floats(-3.0, 3.0, allow_nan=False)


@st.composite
def cases(draw: Any) -> tuple[ApcParams, ApcState, list[ApcInput]]:
    m = draw(st.integers(1, 8))

    def per_row(lo: float, hi: float) -> Any:
        """A scalar, or a per-follower (m,) array (stack_params gives either)."""
        if draw(st.booleans()):
            return draw(st.floats(lo, hi))
        return np.array(draw(st.lists(st.floats(lo, hi), min_size=m, max_size=m)))

    p = ApcParams(
        d_col=per_row(0.3, 0.6),
        k_d=per_row(0.1, 5.0),
        k_beta=per_row(0.1, 5.0),
        delta=per_row(0.05, 1.0),
        lam=per_row(0.1, 3.0),
        rho_inf_d=per_row(0.05, 0.2),
        min_gap=per_row(0.01, 0.5),
        eps=per_row(0.3, 0.9),
        q_reading=draw(st.sampled_from(apc_v1.Q_READINGS)),
        obstacle_sign=draw(st.sampled_from(apc_v1.OBSTACLE_SIGNS)),
        start_envelope=draw(st.sampled_from(apc_v1.START_ENVELOPES)),
    )
    if draw(st.booleans()):
        s0 = ApcState.initial(p, m)
    else:

        def arr(el: Any) -> np.ndarray:
            return np.array(draw(st.lists(el, min_size=m, max_size=m)))

        s0 = ApcState(
            arr(bound), arr(bound), arr(bound), arr(bound),
            arr(st.integers(0, 5)).astype(np.int64), arr(st.integers(0, 5)).astype(np.int64),
            arr(st.booleans()).astype(bool),
        )  # fmt: skip
    steps = []
    for _ in range(draw(st.integers(1, 3))):
        col = [
            np.array(draw(st.lists(el, min_size=m, max_size=m)), dtype=float)
            for el in (measured, beta_in, obstacle, obstacle, obstacle, obstacle, q_in)
        ]
        steps.append(ApcInput(*col))
    return p, s0, steps


@pytest.mark.parametrize("path", PATHS)
def test_apc_step_is_the_numpy_law_bit_for_bit(path: Callable[[], Any]) -> None:
    @settings(max_examples=150, deadline=None)
    @given(cases(), st.sampled_from([0.01, 0.05]))
    def check(case: tuple[ApcParams, ApcState, list[ApcInput]], dt: float) -> None:
        p, s_new, steps = case
        s_ref: Any = s_new
        ref_step: Any = apc_v1._step  # the copy's own classes, duck-typed
        for x in steps:  # a few steps: the state the fast path hands itself back
            ref = ref_step(p, s_ref, x, dt, apc_v1.NUMPY)
            with path():
                new = apc_step(p, s_new, x, dt)
            assert list(new.diag) == list(ref.diag)
            for k in ref.diag:
                assert same(new.diag[k], ref.diag[k]), k
            for name in ("u", "w", "q_out"):
                assert same(getattr(new, name), getattr(ref, name)), name
            for f in ref.state.__dataclass_fields__:
                assert same(getattr(new.state, f), getattr(ref.state, f)), f
            s_ref, s_new = ref.state, new.state

    check()


@st.composite
def scenes(draw: Any) -> tuple[Any, ...]:
    m = draw(st.integers(1, 8))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    pred = rng.uniform(-2.0, 2.0, (m, 2))
    if draw(st.booleans()):
        pred[rng.integers(0, m)] = draw(st.sampled_from([math.nan, math.inf, 0.0]))
    mr = rng.uniform(0.0, 0.6, m)
    if draw(st.booleans()):
        mr[rng.integers(0, m)] = draw(st.sampled_from([0.0, -0.1, math.nan]))
    rear = np.where(rng.random(m) < 0.5, rng.uniform(0.0, 2.5, m), 0.0)
    scans = []
    k_all = draw(st.sampled_from([None, 360]))  # one length for all: nothing to pad
    for i in range(m):
        k = draw(st.sampled_from([0, 1, 7, 360])) if k_all is None else k_all
        s = rng.uniform(-4.0, 4.0, (k, 2))
        if k > 3:
            s[rng.integers(0, k, 2)] = np.nan
            # points on the mask circle, on the LOS and at the origin: the undecided ones
            a = rng.uniform(-math.pi, math.pi)
            s[0] = pred[i] + mr[i] * np.array([math.cos(a), math.sin(a)])
            s[1] = 0.5 * pred[i]
            s[2] = (0.0, -0.0)
        scans.append(s)
    sp = rng.uniform(-3.0, 3.0, (m, 3))
    now = sp + rng.normal(0.0, 0.05, (m, 3)) * draw(st.sampled_from([0.0, 1.0]))
    return scans, sp, now, pred, mr, rear


@pytest.mark.parametrize("path", PATHS)
def test_perception_is_the_numpy_code_bit_for_bit(path: Callable[[], Any]) -> None:
    @settings(max_examples=120, deadline=None)
    @given(scenes())
    def check(scene: tuple[Any, ...]) -> None:
        scans, sp, now, pred, mr, rear = scene
        ref_pts = perception_v1.compensate_motion(perception_v1.pad_scans(scans), sp, now)
        ref = perception_v1.obstacle_distances(ref_pts, pred, mr, rear)
        with path():
            pts = compensate_motion(pad_scans(scans), sp, now)
            new = obstacle_distances(pts, pred, mr, rear)
        assert same(pts, ref_pts)
        assert same(pad_scans(scans), perception_v1.pad_scans(scans))
        for a, b in zip(new, ref, strict=True):
            assert same(a, b)

    check()


def test_the_switch_restores_the_fast_path() -> None:
    before = batch.jit_enabled()
    with batch.numpy_kernels():
        assert not batch.jit_enabled()
    assert batch.jit_enabled() == before


def test_a_narrowed_bearing_envelope_takes_the_law_with_its_own_sets() -> None:
    """``controller.beta_envelope_share`` < 1 narrows eq. (30)'s bearing sets
    (ApcParams.interval_ends) while the centred start keeps the printed ones: the
    compiled batch path must give the numpy law's bits for such a run too (the
    share and the kernels were written on two branches at once)."""
    from agent.control.apc import NUMPY, _step

    m = 3
    p = ApcParams(beta_share=0.7)
    s_fast = s_ref = ApcState.initial(p, m)
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = ApcInput(
            rng.uniform(0.8, 1.6, m), rng.uniform(-0.45, 0.45, m),
            *(rng.uniform(0.2, 3.0, m) for _ in range(4)), np.ones(m),
        )  # fmt: skip
        fast, ref = apc_step(p, s_fast, x, 0.01), _step(p, s_ref, x, 0.01, NUMPY)
        for k in ref.diag:
            assert same(fast.diag[k], ref.diag[k]), k
        s_fast, s_ref = fast.state, ref.state
    assert np.all(np.abs(ref.state.rho_hi_b) <= 0.7 * p.beta_con + 1e-12)
