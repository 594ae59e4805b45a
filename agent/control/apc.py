"""Adaptive Performance Control of one follower, eqs. (3) and (8)-(30).

Anogiatis, Trakas, Bechlioulis, "Motion Coordination of Multiple Autonomous
Mobile Robots under Hard and Soft Constraints", Electronics 13(11) 2128, 2024.

Pure and deterministic: no I/O, no clock. Every array has a leading robot axis
of length M, so one call steps one follower on board (M = 1) or a thousand in
the batch simulator. Scalars in :class:`ApcParams` broadcast over M.

What the printed equations leave open is decided here and argued in
``docs/control-law.md``:

* Step 2 assumes ``rho_lo < e < rho_hi``. A sampled, noisy system leaves the
  envelope sometimes, so the normalised error is clamped to (eta, 1 - eta)
  before the log; each exit is flagged and counted, never a NaN.
* The sign of the obstacle term in (26, 27) is a named choice
  (``printed``: ``+f_d (f_r + f_l)``; ``closing``: minus, so the distance
  bounds *decrease* and the follower closes in when obstacles crowd the LOS,
  as the text describes).
* The reading of q (23) is a named choice, see :func:`q_signal`.
* The projection (30) uses the standard smooth operator on each interval,
  followed by a hard clip and the invariant ``rho_hi - rho_lo >= min_gap``,
  so no discretisation can cross the bounds.
* Nothing non-finite ever leaves :func:`apc_step`: invalid measurements
  (NaN/inf distance or bearing) give zero command, q = 0 and frozen bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from agent.control.gains import delay_bounded_gain

Array = np.ndarray
Value = np.ndarray | float
"""A state value: an array of shape (M,) with :data:`NUMPY`, a float with :data:`SCALAR`."""

Q_READINGS = ("printed", "excess", "width", "guarded")
OBSTACLE_SIGNS = ("printed", "closing")
START_ENVELOPES = ("printed", "centred")

_COS_MIN = 0.05
"""Floor of cos(beta) in eq. (20): |beta| is kept below pi/2 by the envelope,
but a raw measurement can be anything; 1/0.05 bounds the gain at 20 k_d."""
_D_MIN = 1e-3
"""Floor of d in eq. (21) so the cross term stays finite as d -> 0."""
_D_SANE = 1e3
"""A predecessor range beyond 1 km is not a measurement: treated as invalid."""


@dataclass(frozen=True)
class ApcParams:
    """Controller constants (scalars or arrays broadcastable to (M,))."""

    d_des: Any = 1.0
    d_col: Any = 0.5
    d_con: Any = 4.0
    beta_con: Any = 0.48
    lam: Any = 1.0
    rho_inf_d: Any = 0.1
    rho_inf_b: Any = 0.1
    k_d: Any = 1.0
    k_beta: Any = 1.0
    delta: Any = 0.5
    eps: Any = 0.75
    u_max: Any = 0.5
    w_max: Any = 0.56
    zeta_d: Any = 0.5
    zeta_b: Any = 0.408
    radius: Any = 0.2
    guard_margin_d: Any = 0.5
    guard_margin_b: Any = 0.1
    eta: float = 1e-3
    min_gap: Any = 0.1
    f_max: Any = 50.0
    beta_share: Any = 1.0
    """``controller.beta_envelope_share``: the bearing bounds' projection sets (eq. 30)
    are those of ``beta_share * beta_con``; 1: the printed ones."""
    q_reading: str = "guarded"
    obstacle_sign: str = "closing"
    start_envelope: str = "centred"

    def __post_init__(self) -> None:
        if self.q_reading not in Q_READINGS:
            raise ValueError(f"q_reading: must be one of {Q_READINGS}")
        if self.obstacle_sign not in OBSTACLE_SIGNS:
            raise ValueError(f"obstacle_sign: must be one of {OBSTACLE_SIGNS}")
        if self.start_envelope not in START_ENVELOPES:
            raise ValueError(f"start_envelope: must be one of {START_ENVELOPES}")

    @classmethod
    def from_config(cls, ctrl: Any, radius: float) -> ApcParams:
        """From an :class:`agent.core.config.ControllerConfig`."""
        return cls(
            d_des=ctrl.d_des,
            d_col=ctrl.d_col,
            d_con=ctrl.d_con,
            beta_con=ctrl.beta_con,
            lam=ctrl.lam,
            rho_inf_d=ctrl.rho_inf_d,
            rho_inf_b=ctrl.rho_inf_beta,
            # controller.loop_delay: each gain capped at Remark 4's delay bound
            # (agent/control/gains.py); 0 (the default) keeps the gains as set.
            k_d=delay_bounded_gain(ctrl.k_d, ctrl.rho_inf_d, getattr(ctrl, "loop_delay", 0.0)),
            k_beta=delay_bounded_gain(
                ctrl.k_beta, ctrl.rho_inf_beta, getattr(ctrl, "loop_delay", 0.0)
            ),
            delta=ctrl.delta,
            eps=ctrl.eps,
            u_max=ctrl.u_max,
            w_max=ctrl.w_max,
            zeta_d=ctrl.zeta_d,
            zeta_b=ctrl.zeta_beta,
            radius=radius,
            guard_margin_d=ctrl.guard_margin_d,
            guard_margin_b=ctrl.guard_margin_beta,
            eta=ctrl.envelope_margin,
            min_gap=ctrl.min_gap,
            f_max=ctrl.f_max,
            beta_share=getattr(ctrl, "beta_envelope_share", 1.0),
            q_reading=ctrl.q_reading,
            obstacle_sign=ctrl.obstacle_sign,
            start_envelope=getattr(ctrl, "start_envelope", "centred"),
        )

    def with_(self, **kw: Any) -> ApcParams:
        return replace(self, **kw)

    # Projection intervals of eq. (30) -------------------------------------
    def interval_ends(self) -> tuple[tuple[Any, Any], ...]:
        """The four intervals of eq. (30) as (lo, hi) pairs, in the order
        (lo_d, hi_d, lo_b, hi_b); computed once per parameter set."""
        cached = self.__dict__.get("_ends")
        if cached is None:
            iv = self.intervals()
            cached = tuple(iv[k] for k in ("lo_d", "hi_d", "lo_b", "hi_b"))
            object.__setattr__(self, "_ends", cached)
        return cached

    def intervals(self) -> dict[str, tuple[Any, Any]]:
        """The projection sets of eq. (30) (floats, or arrays for per-robot parameters).

        The bearing sets are those of ``beta_share * beta_con`` (``controller.
        beta_envelope_share``, ours; 1 is the printed law). Below 1 the obstacle terms
        (26-29) can move the bearing envelope, and so the bearing the law tracks, only
        to ``beta_share * beta_con``: the rest of the field of view is kept for what
        the robot does between the law's intent and the camera's next frame (camera
        latency, motor lag), so visibility has priority over avoidance when the two
        compete (the paper's second loss of sight, Sec. 5.3). The hard constraint
        checked stays ``|beta| < beta_con``."""
        lo_d = -(self.d_des - self.d_col)
        hi_d = self.d_con - self.d_des
        bc = self.beta_con * self.beta_share
        return {
            "lo_d": (lo_d, hi_d - 2 * self.rho_inf_d),
            "hi_d": (lo_d + 2 * self.rho_inf_d, hi_d),
            "lo_b": (-bc, bc - 2 * self.rho_inf_b),
            "hi_b": (-bc + 2 * self.rho_inf_b, bc),
        }


@dataclass(frozen=True)
class ApcState:
    """The four adaptive performance functions and the envelope-exit counters.

    ``started`` is False until the first valid measurement when
    ``start_envelope = "centred"``: that tick sets the envelope (see
    :func:`centred_start`). A state built by hand is started.
    """

    rho_lo_d: Value  # (M,) arrays, or floats on the SCALAR path
    rho_hi_d: Value
    rho_lo_b: Value
    rho_hi_b: Value
    exits_d: Value
    exits_b: Value
    started: Value = True

    @classmethod
    def initial_scalar(cls, p: ApcParams) -> ApcState:
        """Initial values below eq. (29) as floats, for the on-board step (``SCALAR``)."""
        return cls(
            rho_lo_d=float(-(p.d_des - p.d_col)),
            rho_hi_d=float(p.d_con - p.d_des),
            rho_lo_b=float(-p.beta_con),
            rho_hi_b=float(p.beta_con),
            exits_d=0,
            exits_b=0,
            started=p.start_envelope == "printed",
        )

    @classmethod
    def initial(cls, p: ApcParams, m: int) -> ApcState:
        """Initial values below eq. (29): the widest envelope the constraints allow
        (with ``start_envelope = "centred"`` re-centred on the first valid tick)."""
        ones = np.ones(m)
        return cls(
            rho_lo_d=-(p.d_des - np.asarray(p.d_col)) * ones,
            rho_hi_d=(np.asarray(p.d_con) - p.d_des) * ones,
            rho_lo_b=-np.asarray(p.beta_con) * ones,
            rho_hi_b=np.asarray(p.beta_con) * ones,
            exits_d=np.zeros(m, dtype=np.int64),
            exits_b=np.zeros(m, dtype=np.int64),
            started=np.full(m, p.start_envelope == "printed"),
        )

    def take(self, idx: Any) -> ApcState:
        def one(v: Any) -> Any:
            a = np.asarray(v)
            return a if a.ndim == 0 else a[idx]

        return ApcState(*(one(getattr(self, f)) for f in self.__dataclass_fields__))


@dataclass(frozen=True)
class ApcInput:
    """Measurements for one tick (arrays of shape (M,)).

    ``d``, ``beta``: predecessor range and bearing, eq. (3).
    ``d_l``, ``d_r``: least distance of obstacles left/right of the LOS to the
    LOS segment; ``d_wl``, ``d_wr``: least distance of obstacles on each side
    to the robot (``inf`` when none). ``q_in``: q received from the follower
    (1 for the last robot).
    """

    d: Any  # (M,) arrays, or floats on the SCALAR path
    beta: Any
    d_l: Any
    d_r: Any
    d_wl: Any
    d_wr: Any
    q_in: Any


@dataclass(frozen=True)
class ApcOutput:
    u: Array
    w: Array
    q_out: Array
    state: ApcState
    diag: dict[str, Array]


class _NumpyOps:
    """Array operations of the law (the batch simulator; M followers)."""

    pi = np.pi
    inf = np.inf
    asarray = staticmethod(lambda x: np.asarray(x, dtype=float))
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    isfinite = staticmethod(np.isfinite)
    isnan = staticmethod(np.isnan)
    log = staticmethod(np.log)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    abs = staticmethod(np.abs)
    mod = staticmethod(np.mod)
    not_ = staticmethod(np.logical_not)
    any = staticmethod(np.any)

    @staticmethod
    def count(x: Any) -> Any:
        return np.asarray(x, dtype=np.int64)


class _ScalarOps:
    """The same operations on Python floats: one follower on board.

    The law below is written once against these two namespaces, so the robot
    runs exactly the code the batch simulator runs, without numpy's per-call
    overhead on length-1 arrays (~150 us per tick -> ~15 us; see
    docs/benchmarks.md). ``tests/unit/test_apc.py`` checks the two agree.
    """

    pi = math.pi
    inf = math.inf
    asarray = staticmethod(float)
    where = staticmethod(lambda c, a, b: a if c else b)
    maximum = staticmethod(lambda a, b: a if a >= b or a != a else b)
    minimum = staticmethod(lambda a, b: a if a <= b or a != a else b)
    isfinite = staticmethod(math.isfinite)
    isnan = staticmethod(math.isnan)
    log: Any = staticmethod(math.log)
    cos: Any = staticmethod(math.cos)
    sin: Any = staticmethod(math.sin)
    abs = staticmethod(abs)
    mod = staticmethod(lambda a, b: a % b)
    not_ = staticmethod(lambda a: not a)
    any = staticmethod(bool)
    count = staticmethod(int)


class _ScalarNumpyElementaryOps(_ScalarOps):
    """:data:`SCALAR` with numpy's ``log``, ``cos`` and ``sin`` (numpy's SIMD
    loops on this CPU, one element at a time): the arithmetic of the batch
    simulator (:data:`NUMPY`) element for element, so a replay of the
    in-process backend's ticks reproduces them bit for bit. libm's ``math.log``
    and numpy's SIMD ``log`` differ by an ulp on ~0.4 % of arguments
    (docs/replay.md); ``+ - * /``, comparisons and ``%`` are IEEE-exact in both."""

    log = staticmethod(lambda v: float(np.log(v)))
    cos = staticmethod(lambda v: float(np.cos(v)))
    sin = staticmethod(lambda v: float(np.sin(v)))


NUMPY: Any = _NumpyOps
SCALAR: Any = _ScalarOps
SCALAR_NUMPY_ELEMENTARY: Any = _ScalarNumpyElementaryOps
"""The scalar path with the batch's elementary functions (replaying in-process logs)."""


def _clip(x: Array, lo: Any, hi: Any, xp: Any = NUMPY) -> Array:
    """clip as max-then-min (np.clip's dispatch costs a few us on tiny arrays)."""
    return xp.minimum(xp.maximum(x, lo), hi)


def bump(x: Any, r: Any, xp: Any = NUMPY) -> Any:
    """S(x; r) of eq. (25): 1 - x/r on [0, r], 0 beyond (and 1 below 0)."""
    return _clip(1.0 - x / r, 0.0, 1.0, xp)


def wrap_angle(a: Array, xp: Any = NUMPY) -> Array:
    """Wrap to (-pi, pi]."""
    return xp.pi - xp.mod(xp.pi - a, 2 * xp.pi)


def transformed_error(
    e: Array, lo: Value, hi: Value, eta: float, xp: Any = NUMPY
) -> tuple[Array, Array, Array]:
    """Step 2: eps = ln((e - lo)/(hi - e)), on the clamped normalised error.

    Returns (eps, xi, exited) where xi = (e - lo)/(hi - lo) is the normalised
    error before clamping and ``exited`` flags xi outside (0, 1).
    """
    width = xp.maximum(hi - lo, 1e-12)
    xi = (e - lo) / width
    exited = (xi <= 0.0) | (xi >= 1.0)
    xc = _clip(xi, eta, 1.0 - eta, xp)
    return xp.log(xc / (1.0 - xc)), xi, exited


def desired_velocities(
    eps_d: Array, eps_b: Array, d: Array, beta: Array, p: ApcParams, xp: Any = NUMPY
) -> tuple[Array, Array]:
    """Eqs. (20, 21): u_d = k_d eps_d / cos(beta);
    w_d = clip(u_d, +-u_max) sin(beta) / d + k_beta eps_beta."""
    cos_b = xp.maximum(xp.cos(beta), _COS_MIN)
    u_d = p.k_d * eps_d / cos_b
    w_d = _clip(u_d, -p.u_max, p.u_max, xp) * xp.sin(beta) / xp.maximum(d, _D_MIN)
    w_d = w_d + p.k_beta * eps_b
    return u_d, w_d


def saturate_diamond(
    u_d: Array, w_d: Array, u_max: Any, w_max: Any, xp: Any = NUMPY
) -> tuple[Array, Array, Array]:
    """Eq. (22), Fig. 2: radial projection onto |u|/u_max + |w|/w_max <= 1.

    Dividing both components by the same s keeps the direction (the curvature
    w/u), which is what a differential drive's per-wheel limit (eq. 2) needs.
    Returns (u_s, w_s, saturated).
    """
    s = xp.abs(u_d) / u_max + xp.abs(w_d) / w_max
    sat = s > 1.0
    scale = xp.where(sat, 1.0 / xp.maximum(s, 1.0), 1.0)
    return u_d * scale, w_d * scale, sat


def obstacle_terms(
    d_l: Array, d_r: Array, d_wl: Array, d_wr: Array, p: ApcParams, xp: Any = NUMPY
) -> tuple[Array, Array, Array]:
    """f_l, f_r, f_d below eq. (29).

    ``m = min(d_side - r, d_W_side - r)``; ``f = S(m; delta)/m``, which grows
    without bound as m -> 0; it is capped at ``f_max`` (m <= 0 means the
    clearance is already gone: the cap applies).
    """

    def one(ds: Array, dw: Array) -> Array:
        m = xp.minimum(ds, dw) - p.radius
        m = xp.where(xp.isnan(m), -1.0, m)
        pos = m > 0
        f = xp.where(pos, bump(m, p.delta, xp) / xp.where(pos, m, 1.0), xp.inf)
        return xp.minimum(f, p.f_max)

    f_l, f_r = one(d_l, d_wl), one(d_r, d_wr)
    f_d = bump(xp.abs(f_r - f_l), p.delta, xp)
    return f_l, f_r, f_d


def projection(rate: Array, rho: Value, lo: Any, hi: Any, eps: Any, xp: Any = NUMPY) -> Array:
    """Eq. (30), the smooth projection onto [lo, hi].

    The printed w(rho) is garbled; the standard operator is
    ``z = (2 rho - (hi + lo)) / (hi - lo)``, ``w = (z^2 - eps^2)/(1 - eps^2)``,
    and an outward rate (``rate * z > 0``) is scaled by ``1 - w`` when w > 0:
    full speed inside |z| <= eps, zero at the interval's ends.
    """
    span = xp.maximum(hi - lo, 1e-12)
    z = (2.0 * rho - (hi + lo)) / span
    w = (z * z - eps * eps) / (1.0 - eps * eps)
    outward = (w > 0) & (rate * z > 0)
    return xp.where(outward, rate * _clip(1.0 - w, 0.0, 1.0, xp), rate)


def q_signal(
    reading: str, st: ApcState, e_d: Array, beta: Array, p: ApcParams, xp: Any = NUMPY
) -> Array:
    """The slow-down signal sent to the predecessor, eqs. (23, 25), by reading.

    * ``printed``: ``S(max(0, rho_hi_d); zeta_d) S(max(0, rho_hi_b); zeta_b)``.
      In steady state rho_hi -> rho_inf, so q = (1 - rho_inf/zeta)... = 0.6
      with Study A's numbers: every predecessor runs at 60 % forever.
    * ``excess``: the bump of the excess over the steady-state envelope,
      ``S(max(0, rho_hi - rho_inf); zeta - rho_inf)``: q = 1 in steady state.
    * ``width``: ``S(max(0, (rho_hi - rho_lo) - 2 rho_inf); zeta)``: only the
      saturation terms f_u, f_w widen the envelope (obstacle terms shift both
      bounds together), so an obstacle alone never halts the predecessor.
    * ``guarded`` (ours): ``width`` times a factor that slows the predecessor
      as the *measured* error nears a hard limit it can relieve:
      ``S(max(0, d - (d_con - g_d)); g_d) * S(max(0, |beta| - (beta_con - g_b)); g_b)``.
      It keeps the width reading's freedom from obstacle deadlocks and restores
      the safety net where the envelope alone would let the predecessor run away.
    """
    mx = xp.maximum
    if reading == "printed":
        return bump(mx(0.0, st.rho_hi_d), p.zeta_d, xp) * bump(mx(0.0, st.rho_hi_b), p.zeta_b, xp)
    if reading == "excess":
        return bump(mx(0.0, st.rho_hi_d - p.rho_inf_d), p.zeta_d - p.rho_inf_d, xp) * bump(
            mx(0.0, st.rho_hi_b - p.rho_inf_b), p.zeta_b - p.rho_inf_b, xp
        )
    width = bump(mx(0.0, (st.rho_hi_d - st.rho_lo_d) - 2 * p.rho_inf_d), p.zeta_d, xp) * bump(
        mx(0.0, (st.rho_hi_b - st.rho_lo_b) - 2 * p.rho_inf_b), p.zeta_b, xp
    )
    if reading == "width":
        return width
    d = e_d + p.d_des
    g_d = bump(mx(0.0, d - (p.d_con - p.guard_margin_d)), p.guard_margin_d, xp)
    g_b = bump(mx(0.0, xp.abs(beta) - (p.beta_con - p.guard_margin_b)), p.guard_margin_b, xp)
    return width * g_d * g_b


def _enforce_order(
    lo: Array, hi: Array, gap: Any, floor: Any, ceil: Any, xp: Any = NUMPY
) -> tuple[Array, Array]:
    """Keep ``hi - lo >= gap`` (bounds already clipped to their intervals):
    a too-short envelope is re-centred on its midpoint, inside [floor, ceil]."""
    short = hi - lo < gap
    if xp.any(short):
        mid = 0.5 * (lo + hi)
        new_lo = _clip(mid - 0.5 * gap, floor, ceil - gap, xp)
        lo = xp.where(short, new_lo, lo)
        hi = xp.where(short, new_lo + gap, hi)
    return lo, hi


def centred_start(
    e: Array, lo_min: Any, hi_max: Any, rho_inf: Any, xp: Any = NUMPY
) -> tuple[Array, Array]:
    """The widest envelope centred on the first measured error ``e`` that the
    projection sets of eq. (30) allow: half-width ``a = min(e - lo_min, hi_max - e)``,
    each bound then kept inside its own interval. At the first tick eps = 0, so
    u_d = 0: nobody backs off or closes in while the envelopes shrink (26-29),
    and since no follower is then held back by its follower's q, no f_u widens
    an envelope and the start-up wait does not cascade down the chain.
    Theorem 1 needs only ``rho_lo(0) < e(0) < rho_hi(0)`` (eps(0) finite,
    Step 2) and the bounds inside (30); both hold. Where ``e`` is not strictly
    inside ``(lo_min, hi_max)`` (a start that breaks eq. 6) the printed initial
    values are kept."""
    a = xp.minimum(e - lo_min, hi_max - e)
    ok = a > 0
    lo = xp.minimum(e - a, hi_max - 2 * rho_inf)
    hi = xp.maximum(e + a, lo_min + 2 * rho_inf)
    return xp.where(ok, lo, lo_min), xp.where(ok, hi, hi_max)


def apc_step(p: ApcParams, st: ApcState, x: ApcInput, dt: float, xp: Any = None) -> ApcOutput:
    """One control tick of eqs. (8)-(30) for M followers at once.

    ``xp``: :data:`NUMPY` (arrays of shape (M,), the default) or :data:`SCALAR`
    (Python floats, one follower on board); the equations are the same code.
    With numpy, :func:`agent.control.batch.apc_step_batch` gives the same bits
    faster (numba loops) and falls back to :func:`_step` here.
    """
    if xp is None or xp is NUMPY:
        return _batch().apc_step_batch(p, st, x, dt)
    return _step(p, st, x, dt, xp)


def _batch() -> Any:
    """agent.control.batch, imported on first use (it imports this module)."""
    mod = _BATCH[0]
    if mod is None:
        from agent.control import batch as mod

        _BATCH[0] = mod
    return mod


_BATCH: list[Any] = [None]


def _step(p: ApcParams, st: ApcState, x: ApcInput, dt: float, xp: Any) -> ApcOutput:
    d = xp.asarray(x.d)
    beta_raw = xp.asarray(x.beta)
    q_in = xp.asarray(x.q_in)
    obst = [xp.asarray(v) for v in (x.d_l, x.d_r, x.d_wl, x.d_wr)]
    valid = xp.isfinite(d) & xp.isfinite(beta_raw) & (d >= 0) & (d < _D_SANE)
    for o in obst:
        valid = valid & xp.not_(xp.isnan(o))
    d = xp.where(valid, d, p.d_des)
    beta = wrap_angle(xp.where(valid, beta_raw, 0.0), xp)
    q_in = _clip(xp.where(xp.isfinite(q_in), q_in, 0.0), 0.0, 1.0, xp)
    # Clamped to [0, 1 km]: a negative distance is contact, beyond 1 km an
    # obstacle is as good as none (and x/delta cannot overflow).
    obst = [xp.where(valid, _clip(o, 0.0, _D_SANE, xp), _D_SANE) for o in obst]

    # Step 1, eqs. (8, 9)
    e_d = d - p.d_des
    e_b = beta
    started = st.started
    init = valid & xp.not_(started)
    if xp.any(init):
        # First valid tick, ``start_envelope = "centred"``: see centred_start.
        lo0, hi0 = centred_start(e_d, -(p.d_des - p.d_col), p.d_con - p.d_des, p.rho_inf_d, xp)
        lb0, hb0 = centred_start(e_b, -p.beta_con, p.beta_con, p.rho_inf_b, xp)
        st = replace(
            st,
            rho_lo_d=xp.where(init, lo0, st.rho_lo_d),
            rho_hi_d=xp.where(init, hi0, st.rho_hi_d),
            rho_lo_b=xp.where(init, lb0, st.rho_lo_b),
            rho_hi_b=xp.where(init, hb0, st.rho_hi_b),
        )
        started = started | valid
    # Step 2, transformed errors and eqs. (20, 21)
    eps_d, xi_d, exit_d = transformed_error(e_d, st.rho_lo_d, st.rho_hi_d, p.eta, xp)
    eps_b, xi_b, exit_b = transformed_error(e_b, st.rho_lo_b, st.rho_hi_b, p.eta, xp)
    u_d, w_d = desired_velocities(eps_d, eps_b, d, beta, p, xp)
    # Step 3, eqs. (22)-(24)
    u_s, w_s, sat = saturate_diamond(u_d, w_d, p.u_max, p.w_max, xp)
    u = q_in * u_s
    w = w_s
    # Step 4, eqs. (26)-(29)
    o_l, o_r, o_wl, o_wr = obst
    f_l, f_r, f_d = obstacle_terms(o_l, o_r, o_wl, o_wr, p, xp)
    f_u = xp.abs(u_d - u)
    f_w = xp.abs(w_d - w)
    sign = 1.0 if p.obstacle_sign == "printed" else -1.0
    shift_d = sign * f_d * (f_r + f_l)
    lam = p.lam
    rates = (
        -lam * (st.rho_lo_d + p.rho_inf_d) + shift_d,
        -lam * (st.rho_hi_d - p.rho_inf_d) + shift_d + f_u,
        -lam * (st.rho_lo_b + p.rho_inf_b) - f_r + f_l - f_w,
        -lam * (st.rho_hi_b - p.rho_inf_b) - f_r + f_l + f_w,
    )
    # Projection, eq. (30), one Euler step, each bound clipped to its interval,
    # then the ordering invariant.
    iv = p.interval_ends()
    rho = (st.rho_lo_d, st.rho_hi_d, st.rho_lo_b, st.rho_hi_b)
    nxt = [
        _clip(r + dt * projection(rt, r, lo, hi, p.eps, xp), lo, hi, xp)
        for r, rt, (lo, hi) in zip(rho, rates, iv, strict=True)
    ]
    lo_d, hi_d = _enforce_order(nxt[0], nxt[1], p.min_gap, iv[0][0], iv[1][1], xp)
    lo_b, hi_b = _enforce_order(nxt[2], nxt[3], p.min_gap, iv[2][0], iv[3][1], xp)
    # Invalid measurement: hold the envelope, command zero, ask for a stop.
    lo_d = xp.where(valid, lo_d, st.rho_lo_d)
    hi_d = xp.where(valid, hi_d, st.rho_hi_d)
    lo_b = xp.where(valid, lo_b, st.rho_lo_b)
    hi_b = xp.where(valid, hi_b, st.rho_hi_b)
    exit_d = exit_d & valid
    exit_b = exit_b & valid
    new = ApcState(
        lo_d,
        hi_d,
        lo_b,
        hi_b,
        st.exits_d + xp.count(exit_d),
        st.exits_b + xp.count(exit_b),
        started,
    )
    q_out = xp.where(valid, q_signal(p.q_reading, new, e_d, beta, p, xp), 0.0)
    u = xp.where(valid, u, 0.0)
    w = xp.where(valid, w, 0.0)
    diag = {
        "valid": valid,
        "d": d,
        "beta": beta,
        "e_d": e_d,
        "e_beta": e_b,
        "eps_d": eps_d,
        "eps_beta": eps_b,
        "xi_d": xi_d,
        "xi_beta": xi_b,
        "rho_lo_d": lo_d,
        "rho_hi_d": hi_d,
        "rho_lo_b": lo_b,
        "rho_hi_b": hi_b,
        "u_d": u_d,
        "w_d": w_d,
        "u_s": u_s,
        "w_s": w_s,
        "u": u,
        "w": w,
        "q_in": q_in,
        "q_out": q_out,
        "f_l": f_l,
        "f_r": f_r,
        "f_d": f_d,
        "f_u": f_u,
        "f_w": f_w,
        "saturated": sat,
        "exit_d": exit_d,
        "exit_b": exit_b,
    }
    return ApcOutput(u=u, w=w, q_out=q_out, state=new, diag=diag)


# -- the on-board fast path ------------------------------------------------------


def _scalar_consts(p: ApcParams) -> tuple[Any, ...]:
    """Sub-expressions of :func:`_step` that depend on the parameters alone,
    computed once per parameter set with the same operations (so the same bits)."""
    cached = p.__dict__.get("_scalar_consts")
    if cached is None:
        cached = (
            1.0 - p.eta,
            -(p.d_des - p.d_col),
            p.d_con - p.d_des,
            -p.beta_con,
            2 * p.rho_inf_d,
            2 * p.rho_inf_b,
            p.eps * p.eps,
            1.0 - p.eps * p.eps,
            1.0 if p.obstacle_sign == "printed" else -1.0,
            2 * math.pi,
            p.d_con - p.guard_margin_d,
            p.beta_con - p.guard_margin_b,
        )
        object.__setattr__(p, "_scalar_consts", cached)
    return cached


def _mx(a: Any, b: Any) -> Any:
    return a if a >= b or a != a else b


def _mn(a: Any, b: Any) -> Any:
    return a if a <= b or a != a else b


def apc_step_scalar(
    p: ApcParams, st: ApcState, x: ApcInput, dt: float, xp: Any = SCALAR
) -> ApcOutput:
    """:func:`apc_step` with ``xp = SCALAR`` (or :data:`SCALAR_NUMPY_ELEMENTARY`),
    written out for one follower: the same operations in the same order on the
    same Python floats, so the same bits (``tests/unit/test_apc_fast.py``
    checks it with hypothesis against :func:`apc_step`), without the generic
    version's ~150 calls through the ops namespace (~17 us -> ~5 us a tick).
    Equation numbers as in :func:`_step`."""
    log, cos, sin = xp.log, xp.cos, xp.sin
    (
        one_m_eta,
        lo_min_d,
        hi_max_d,
        lo_min_b,
        two_rinf_d,
        two_rinf_b,
        eps2,
        one_m_eps2,
        sign,
        two_pi,
        g_lim_d,
        g_lim_b,
    ) = _scalar_consts(p)
    valid, d, beta, q_in, o_l, o_r, o_wl, o_wr = _inputs_scalar(p, x, two_pi)
    # Step 1, eqs. (8, 9)
    e_d = d - p.d_des
    e_b = beta
    started = st.started
    r_lo_d, r_hi_d, r_lo_b, r_hi_b = st.rho_lo_d, st.rho_hi_d, st.rho_lo_b, st.rho_hi_b
    if valid & (not started):
        # centred_start, eqs. (29, 30)
        r_lo_d, r_hi_d = _centred_scalar(e_d, lo_min_d, hi_max_d, two_rinf_d)
        r_lo_b, r_hi_b = _centred_scalar(e_b, lo_min_b, p.beta_con, two_rinf_b)
        started = started | valid
    # Step 2, transformed errors
    width = _mx(r_hi_d - r_lo_d, 1e-12)
    xi_d = (e_d - r_lo_d) / width
    exit_d = (xi_d <= 0.0) | (xi_d >= 1.0)
    xc = _mn(_mx(xi_d, p.eta), one_m_eta)
    eps_d = log(xc / (1.0 - xc))
    width = _mx(r_hi_b - r_lo_b, 1e-12)
    xi_b = (e_b - r_lo_b) / width
    exit_b = (xi_b <= 0.0) | (xi_b >= 1.0)
    xc = _mn(_mx(xi_b, p.eta), one_m_eta)
    eps_b = log(xc / (1.0 - xc))
    # eqs. (20, 21)
    cos_b = _mx(cos(beta), _COS_MIN)
    u_d = p.k_d * eps_d / cos_b
    w_d = _mn(_mx(u_d, -p.u_max), p.u_max) * sin(beta) / _mx(d, _D_MIN)
    w_d = w_d + p.k_beta * eps_b
    # Step 3, eqs. (22)-(24)
    s = abs(u_d) / p.u_max + abs(w_d) / p.w_max
    sat = s > 1.0
    scale = 1.0 / _mx(s, 1.0) if sat else 1.0
    u_s, w_s = u_d * scale, w_d * scale
    u = q_in * u_s
    w = w_s
    # Step 4, eqs. (25)-(29): obstacle terms
    f_l = _f_side(p, o_l, o_wl)
    f_r = _f_side(p, o_r, o_wr)
    f_d = _mn(_mx(1.0 - abs(f_r - f_l) / p.delta, 0.0), 1.0)
    f_u = abs(u_d - u)
    f_w = abs(w_d - w)
    shift_d = sign * f_d * (f_r + f_l)
    lam = p.lam
    rates = (
        -lam * (r_lo_d + p.rho_inf_d) + shift_d,
        -lam * (r_hi_d - p.rho_inf_d) + shift_d + f_u,
        -lam * (r_lo_b + p.rho_inf_b) - f_r + f_l - f_w,
        -lam * (r_hi_b - p.rho_inf_b) - f_r + f_l + f_w,
    )
    # Projection, eq. (30), one Euler step, clipped, then the ordering invariant
    iv = p.interval_ends()
    rho = (r_lo_d, r_hi_d, r_lo_b, r_hi_b)
    nxt = [
        _project_scalar(r, rt, lo, hi, dt, eps2, one_m_eps2)
        for r, rt, (lo, hi) in zip(rho, rates, iv, strict=True)
    ]
    gap = p.min_gap
    lo_d, hi_d = _order_scalar(nxt[0], nxt[1], gap, iv[0][0], iv[1][1])
    lo_b, hi_b = _order_scalar(nxt[2], nxt[3], gap, iv[2][0], iv[3][1])
    # Invalid measurement: hold the envelope, command zero, ask for a stop.
    if not valid:
        lo_d, hi_d, lo_b, hi_b = r_lo_d, r_hi_d, r_lo_b, r_hi_b
    exit_d = exit_d & valid
    exit_b = exit_b & valid
    new = ApcState(
        lo_d, hi_d, lo_b, hi_b, st.exits_d + int(exit_d), st.exits_b + int(exit_b), started
    )
    if valid:
        q_out = _q_signal_scalar(p, new, e_d, beta, two_rinf_d, two_rinf_b, g_lim_d, g_lim_b)
    else:
        q_out = 0.0
        u = 0.0
        w = 0.0
    diag = {
        "valid": valid,
        "d": d,
        "beta": beta,
        "e_d": e_d,
        "e_beta": e_b,
        "eps_d": eps_d,
        "eps_beta": eps_b,
        "xi_d": xi_d,
        "xi_beta": xi_b,
        "rho_lo_d": lo_d,
        "rho_hi_d": hi_d,
        "rho_lo_b": lo_b,
        "rho_hi_b": hi_b,
        "u_d": u_d,
        "w_d": w_d,
        "u_s": u_s,
        "w_s": w_s,
        "u": u,
        "w": w,
        "q_in": q_in,
        "q_out": q_out,
        "f_l": f_l,
        "f_r": f_r,
        "f_d": f_d,
        "f_u": f_u,
        "f_w": f_w,
        "saturated": sat,
        "exit_d": exit_d,
        "exit_b": exit_b,
    }
    return ApcOutput(u=u, w=w, q_out=q_out, state=new, diag=diag)


def _inputs_scalar(p: ApcParams, x: ApcInput, two_pi: float) -> tuple[Any, ...]:
    """The validity test and the clamps at the top of :func:`_step`."""
    d = float(x.d)
    beta_raw = float(x.beta)
    q_in = float(x.q_in)
    o_l, o_r, o_wl, o_wr = float(x.d_l), float(x.d_r), float(x.d_wl), float(x.d_wr)
    isnan = math.isnan
    valid = math.isfinite(d) & math.isfinite(beta_raw) & (d >= 0) & (d < _D_SANE)
    valid = valid & (not isnan(o_l)) & (not isnan(o_r)) & (not isnan(o_wl)) & (not isnan(o_wr))
    if not valid:
        d = p.d_des
        beta_raw = 0.0
    beta = math.pi - (math.pi - beta_raw) % two_pi  # wrap_angle
    q_in = q_in if math.isfinite(q_in) else 0.0
    q_in = _mn(_mx(q_in, 0.0), 1.0)
    if not valid:
        return valid, d, beta, q_in, _D_SANE, _D_SANE, _D_SANE, _D_SANE
    o_l = _mn(_mx(o_l, 0.0), _D_SANE)
    o_r = _mn(_mx(o_r, 0.0), _D_SANE)
    o_wl = _mn(_mx(o_wl, 0.0), _D_SANE)
    o_wr = _mn(_mx(o_wr, 0.0), _D_SANE)
    return valid, d, beta, q_in, o_l, o_r, o_wl, o_wr


def _centred_scalar(e: Any, lo_min: Any, hi_max: Any, two_rinf: Any) -> tuple[Any, Any]:
    """:func:`centred_start` on floats."""
    a = _mn(e - lo_min, hi_max - e)
    if a > 0:
        return _mn(e - a, hi_max - two_rinf), _mx(e + a, lo_min + two_rinf)
    return lo_min, hi_max


def _f_side(p: ApcParams, ds: Any, dw: Any) -> Any:
    """One side's f of :func:`obstacle_terms` on floats."""
    m = _mn(ds, dw) - p.radius
    if math.isnan(m):
        m = -1.0
    f = _mn(_mx(1.0 - m / p.delta, 0.0), 1.0) / m if m > 0 else math.inf
    return _mn(f, p.f_max)


def _project_scalar(
    r: Any, rt: Any, lo: Any, hi: Any, dt: float, eps2: Any, one_m_eps2: Any
) -> Any:
    """:func:`projection` (eq. 30), the Euler step and the clip, on floats."""
    span = _mx(hi - lo, 1e-12)
    z = (2.0 * r - (hi + lo)) / span
    wz = (z * z - eps2) / one_m_eps2
    if (wz > 0) & (rt * z > 0):
        rt = rt * _mn(_mx(1.0 - wz, 0.0), 1.0)
    return _mn(_mx(r + dt * rt, lo), hi)


def _order_scalar(lo: Any, hi: Any, gap: Any, floor: Any, ceil: Any) -> tuple[Any, Any]:
    """:func:`_enforce_order` on floats."""
    if hi - lo < gap:
        mid = 0.5 * (lo + hi)
        lo = _mn(_mx(mid - 0.5 * gap, floor), ceil - gap)
        return lo, lo + gap
    return lo, hi


def _bump_s(x: Any, r: Any) -> Any:
    return _mn(_mx(1.0 - x / r, 0.0), 1.0)


def _q_signal_scalar(
    p: ApcParams,
    st: ApcState,
    e_d: float,
    beta: float,
    two_rinf_d: Any,
    two_rinf_b: Any,
    g_lim_d: Any,
    g_lim_b: Any,
) -> Any:
    """:func:`q_signal` on floats (eqs. 23, 25), the same operations in the same order."""
    reading = p.q_reading
    if reading == "printed":
        return _bump_s(_mx(0.0, st.rho_hi_d), p.zeta_d) * _bump_s(_mx(0.0, st.rho_hi_b), p.zeta_b)
    if reading == "excess":
        return _bump_s(_mx(0.0, st.rho_hi_d - p.rho_inf_d), p.zeta_d - p.rho_inf_d) * _bump_s(
            _mx(0.0, st.rho_hi_b - p.rho_inf_b), p.zeta_b - p.rho_inf_b
        )
    width = _bump_s(_mx(0.0, (st.rho_hi_d - st.rho_lo_d) - two_rinf_d), p.zeta_d) * _bump_s(
        _mx(0.0, (st.rho_hi_b - st.rho_lo_b) - two_rinf_b), p.zeta_b
    )
    if reading == "width":
        return width
    d = e_d + p.d_des
    g_d = _bump_s(_mx(0.0, d - g_lim_d), p.guard_margin_d)
    g_b = _bump_s(_mx(0.0, abs(beta) - g_lim_b), p.guard_margin_b)
    return width * g_d * g_b
