"""The batch (array) path of the control law, fast: what the in-process
simulator calls once a step for all its followers.

Why a second implementation: :func:`agent.control.apc.apc_step` on arrays and
the vectorised perception are ~250 numpy calls a step, each about a
microsecond on arrays of a few rows, so for a platoon of 5 the calls, not the
arithmetic, are the cost. Here the per-run constants are computed once
(:func:`prepared_params`), the arithmetic runs in numba loops
(:mod:`agent.control.batch_jit`, the ``fast`` extra) and only the
transcendentals stay numpy calls, one per function for all rows.

The result is bit for bit the one of the numpy code (tests/unit/
test_control_fast*.py compare with verbatim copies, tests/reference/*_v1.py);
without numba, or inside :func:`numpy_kernels`, that numpy code itself runs.
The robot's scalar step (:func:`agent.control.apc.apc_step_scalar`) is
untouched: the robot never comes here.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from agent.control import batch_jit as kj
from agent.control.apc import NUMPY, Q_READINGS, ApcInput, ApcOutput, ApcParams, ApcState, _step

_JIT = [True]


def jit_enabled() -> bool:
    """True when numba is installed and :func:`numpy_kernels` is not in force;
    compiles the kernels on the first call that says so (``batch_jit.load``)."""
    if not (kj.AVAILABLE and _JIT[0]):
        return False
    kj.load()
    return True


def jit_loaded() -> bool:
    """:func:`jit_enabled` without loading numba: for one robot's paths
    (``compensate_motion`` on (K, 2), the leader), which the robot's own process
    runs and which must not import numba there. In the batch simulator the
    followers' batch calls have loaded it by the time the leader's run."""
    return kj.loaded() and _JIT[0]


@contextmanager
def numpy_kernels() -> Iterator[None]:
    """Run the block on the numpy code (the reference) even with numba installed."""
    prev = _JIT[0]
    _JIT[0] = False
    try:
        yield
    finally:
        _JIT[0] = prev


def prepared_params(p: ApcParams, m: int) -> np.ndarray:
    """The (N_PARAMS, m) array of per-row constants the kernels read, computed
    once per parameter set with the expressions of ``_step`` (so the same bits)
    and kept on ``p``."""
    cache = p.__dict__.setdefault("_batch_rows", {})
    rows = cache.get(m)
    if rows is not None:
        return rows
    lo_min_d = -(p.d_des - np.asarray(p.d_col, dtype=float))
    hi_max_d = np.asarray(p.d_con, dtype=float) - p.d_des
    bc = np.asarray(p.beta_con, dtype=float)
    iv = p.interval_ends()
    vals: dict[int, Any] = {
        kj.P_D_DES: p.d_des,
        kj.P_LO_MIN_D: lo_min_d,
        kj.P_HI_MAX_D: hi_max_d,
        kj.P_BC: bc,
        kj.P_LO_MIN_B: -bc,
        kj.P_RINF_D: p.rho_inf_d,
        kj.P_RINF_B: p.rho_inf_b,
        kj.P_HM2_D: hi_max_d - 2 * np.asarray(p.rho_inf_d, dtype=float),
        kj.P_LM2_D: lo_min_d + 2 * np.asarray(p.rho_inf_d, dtype=float),
        kj.P_HM2_B: bc - 2 * np.asarray(p.rho_inf_b, dtype=float),
        kj.P_LM2_B: -bc + 2 * np.asarray(p.rho_inf_b, dtype=float),
        kj.P_ETA: p.eta,
        kj.P_ONE_M_ETA: 1.0 - p.eta,
        kj.P_K_D: p.k_d,
        kj.P_K_B: p.k_beta,
        kj.P_U_MAX: p.u_max,
        kj.P_W_MAX: p.w_max,
        kj.P_RADIUS: p.radius,
        kj.P_DELTA: p.delta,
        kj.P_F_MAX: p.f_max,
        kj.P_LAM: -np.asarray(p.lam, dtype=float),
        kj.P_EPS2: np.asarray(p.eps, dtype=float) * p.eps,
        kj.P_ONE_M_EPS2: 1.0 - np.asarray(p.eps, dtype=float) * p.eps,
        kj.P_GAP: p.min_gap,
        kj.P_GAP_HALF: 0.5 * np.asarray(p.min_gap, dtype=float),
        kj.P_CEIL_GAP_D: iv[1][1] - np.asarray(p.min_gap, dtype=float),
        kj.P_CEIL_GAP_B: iv[3][1] - np.asarray(p.min_gap, dtype=float),
        kj.P_ZETA_D: p.zeta_d,
        kj.P_ZETA_B: p.zeta_b,
        kj.P_GLIM_D: np.asarray(p.d_con, dtype=float) - p.guard_margin_d,
        kj.P_GM_D: p.guard_margin_d,
        kj.P_GLIM_B: bc - p.guard_margin_b,
        kj.P_GM_B: p.guard_margin_b,
        kj.P_ZX_D: np.asarray(p.zeta_d, dtype=float) - p.rho_inf_d,
        kj.P_ZX_B: np.asarray(p.zeta_b, dtype=float) - p.rho_inf_b,
        kj.P_TWO_RINF_D: 2 * np.asarray(p.rho_inf_d, dtype=float),
        kj.P_TWO_RINF_B: 2 * np.asarray(p.rho_inf_b, dtype=float),
    }
    for j, (lo, hi) in enumerate(iv):
        vals[kj.P_IV + 2 * j] = lo
        vals[kj.P_IV + 2 * j + 1] = hi
    rows = np.empty((kj.N_PARAMS, m))
    for k in range(kj.N_PARAMS):
        rows[k] = np.broadcast_to(np.asarray(vals[k], dtype=float), (m,))
    rows.flags.writeable = False
    cache[m] = rows
    return rows


def _fits(st: ApcState, x: ApcInput, m: int) -> bool:
    """The kernels take (m,) arrays of the dtypes BatchSim keeps; anything else
    (a hand-built state with scalar fields, say) goes to the numpy code. A
    state :func:`apc_step_batch` made for m rows (its ``_packed`` blocks still
    those of its fields) fits by construction and is not checked again."""
    packed = st.__dict__.get("_packed")
    if packed is None or packed[0] is not st.rho_lo_d or packed[1].shape != (4, m):
        for v in (st.rho_lo_d, st.rho_hi_d, st.rho_lo_b, st.rho_hi_b):
            if not (isinstance(v, np.ndarray) and v.shape == (m,) and v.dtype == np.float64):
                return False
        for v in (st.exits_d, st.exits_b):
            if not (isinstance(v, np.ndarray) and v.shape == (m,) and v.dtype == np.int64):
                return False
        s = st.started
        if not (isinstance(s, np.ndarray) and s.shape == (m,) and s.dtype == np.bool_):
            return False
    for v in (x.d, x.beta, x.d_l, x.d_r, x.d_wl, x.d_wr, x.q_in):
        if not (isinstance(v, np.ndarray) and v.shape == (m,)):
            return False
    return True


_TWO_PI = 2 * np.pi


def _modes(p: ApcParams) -> tuple[float, int]:
    """(the obstacle term's sign, the q reading's index) the kernels take, kept
    on ``p`` as :func:`prepared_params` keeps its rows."""
    modes = p.__dict__.get("_batch_modes")
    if modes is None:
        sign = 1.0 if p.obstacle_sign == "printed" else -1.0
        modes = p.__dict__["_batch_modes"] = (sign, Q_READINGS.index(p.q_reading))
    return modes


def apc_step_batch(p: ApcParams, st: ApcState, x: ApcInput, dt: float) -> ApcOutput:
    """:func:`agent.control.apc.apc_step` on (M,) arrays, the same bits
    (eqs. 8-30): numba loops for the arithmetic, numpy for log, cos, sin and
    mod. The diag values and the new state are rows of two arrays made fresh
    each call."""
    xd = x.d
    if type(xd) is np.ndarray:
        m = xd.shape[0] if xd.ndim == 1 else -1
    else:
        m = int(np.shape(xd)[0]) if np.ndim(xd) == 1 else -1
    if not jit_enabled() or m < 1 or not _fits(st, x, m):
        return _step(p, st, x, dt, NUMPY)
    prm = prepared_params(p, m)
    sign, q_reading = _modes(p)
    xin = np.array((x.d, x.beta, x.d_l, x.d_r, x.d_wl, x.d_wr, x.q_in), dtype=float)
    packed = st.__dict__.get("_packed")
    if packed is not None and packed[0] is st.rho_lo_d:
        rho_in, ex_in = packed[1], packed[2]
    else:
        rho_in = np.array((st.rho_lo_d, st.rho_hi_d, st.rho_lo_b, st.rho_hi_b))
        ex_in = np.array((st.exits_d, st.exits_b))
    f = np.empty((kj.N_FLOAT, m))
    b = np.empty((kj.N_BOOL, m), dtype=bool)
    obst = np.empty((4, m))
    rho = np.empty((4, m))
    kj.apc_inputs(xin, prm, rho_in, st.started, f, b, obst, rho)
    tmp = f[kj.F_TMP]
    np.mod(tmp, _TWO_PI, out=tmp)
    kj.apc_errors(prm, f, b, rho)
    np.log(f[kj.F_RATIO_D : kj.F_RATIO_B + 1], out=f[kj.F_EPS_D : kj.F_EPS_B + 1])
    beta = f[kj.F_BETA]
    cs = np.empty((2, m))
    np.cos(beta, out=cs[0])
    np.sin(beta, out=cs[1])
    exits = np.empty((2, m), dtype=np.int64)
    kj.apc_rest(prm, f, b, obst, rho, cs, dt, sign, q_reading, exits, ex_in)
    valid = b[kj.B_VALID]
    # B_INIT is valid & ~started: with none set, started | valid == started, so
    # the or is taken every step (the same values) instead of asking any() first
    started = st.started | valid
    lo_d = f[kj.F_LO_D]
    # ApcState(...) without the frozen __init__'s seven object.__setattr__ calls
    # (a plain frozen dataclass: the same fields, the same object); the next call
    # reads the envelope and the counters from the _packed blocks, unstacked
    new = object.__new__(ApcState)
    new.__dict__.update(
        rho_lo_d=lo_d,
        rho_hi_d=f[kj.F_HI_D],
        rho_lo_b=f[kj.F_LO_B],
        rho_hi_b=f[kj.F_HI_B],
        exits_d=exits[0],
        exits_b=exits[1],
        started=started,
        _packed=(lo_d, f[kj.F_LO_D : kj.F_HI_B + 1], exits),
    )
    diag = {
        "valid": valid,
        "d": f[kj.F_D],
        "beta": beta,
        "e_d": f[kj.F_E_D],
        "e_beta": beta,
        "eps_d": f[kj.F_EPS_D],
        "eps_beta": f[kj.F_EPS_B],
        "xi_d": f[kj.F_XI_D],
        "xi_beta": f[kj.F_XI_B],
        "rho_lo_d": f[kj.F_LO_D],
        "rho_hi_d": f[kj.F_HI_D],
        "rho_lo_b": f[kj.F_LO_B],
        "rho_hi_b": f[kj.F_HI_B],
        "u_d": f[kj.F_U_D],
        "w_d": f[kj.F_W_D],
        "u_s": f[kj.F_U_S],
        "w_s": f[kj.F_W_S],
        "u": f[kj.F_U],
        "w": f[kj.F_W],
        "q_in": f[kj.F_Q_IN],
        "q_out": f[kj.F_Q_OUT],
        "f_l": f[kj.F_F_L],
        "f_r": f[kj.F_F_R],
        "f_d": f[kj.F_F_D],
        "f_u": f[kj.F_F_U],
        "f_w": f[kj.F_F_W],
        "saturated": b[kj.B_SAT],
        "exit_d": b[kj.B_EXIT_D],
        "exit_b": b[kj.B_EXIT_B],
    }
    return ApcOutput(u=f[kj.F_U], w=f[kj.F_W], q_out=f[kj.F_Q_OUT], state=new, diag=diag)


def rows(v: Any, m: int) -> np.ndarray:
    """``v`` (a scalar or an (m,) array) as a contiguous (m,) float array."""
    a = np.asarray(v, dtype=float)
    return a if a.shape == (m,) else np.ascontiguousarray(np.broadcast_to(a.reshape(-1), (m,)))


def compensate_motion_batch(points: np.ndarray, pose_at_scan: Any, pose_now: Any) -> np.ndarray:
    """:func:`agent.control.perception.compensate_motion` on (M, K, 2) points,
    the same bits: numpy's cos/sin of the 2 M headings in two calls, the
    products and sums in one numba loop."""
    pts = np.ascontiguousarray(points, dtype=float)
    m, k = pts.shape[0], pts.shape[1]
    a = np.asarray(pose_at_scan, dtype=float)
    b = np.asarray(pose_now, dtype=float)
    th = np.empty((2, m))
    th[0] = a[:, 2]
    th[1] = b[:, 2]
    trig = np.empty((4, m))
    np.cos(th, out=trig[0::2])
    np.sin(th, out=trig[1::2])
    out = np.empty((m, k, 2))
    kj.compensate_points(pts.reshape(m * k, 2), k, trig, a, b, out.reshape(m * k, 2))
    return out


def compensate_fits(points: Any, pose_at_scan: Any, pose_now: Any) -> bool:
    """Whether :func:`compensate_motion_batch` takes these (else: the numpy code)."""
    if not (isinstance(points, np.ndarray) and points.ndim == 3 and jit_enabled()):
        return False
    m = points.shape[0]
    return (
        points.shape[2] == 2
        and _shape(pose_at_scan) == (m, 3)
        and _shape(pose_now) == (m, 3)
        and points.dtype == np.float64
    )


def _shape(a: Any) -> tuple[int, ...]:
    """``np.shape(a)``, read straight off an ndarray (np.shape's dispatch costs
    ~0.4 us a call, the step makes several)."""
    return a.shape if type(a) is np.ndarray else np.shape(a)


def compensate_fits_one(points: Any, pose_at_scan: Any, pose_now: Any) -> bool:
    """:func:`compensate_fits` for one robot's (K, 2) points and (3,) poses
    (only where the batch path has loaded numba already: :func:`jit_loaded`)."""
    return (
        jit_loaded()
        and isinstance(points, np.ndarray)
        and points.ndim == 2
        and points.shape[1] == 2
        and points.dtype == np.float64
        and isinstance(pose_at_scan, np.ndarray)
        and isinstance(pose_now, np.ndarray)
        and pose_at_scan.shape == (3,)
        and pose_now.shape == (3,)
    )


def obstacle_fits(points: Any, pred: Any) -> bool:
    """Whether :func:`obstacle_distances_batch` takes these (else: the numpy code)."""
    if not (isinstance(points, np.ndarray) and points.ndim == 3 and jit_enabled()):
        return False
    return (
        points.shape[2] == 2
        and points.shape[1] > 0
        and _shape(pred) == (points.shape[0], 2)
        and points.dtype == np.float64
    )


_SCRATCH = threading.local()
"""This thread's work arrays of :func:`obstacle_distances_batch` for the last
(M, K): the kernels write every element they read, so they serve as np.empty's
would, without ten allocations a step (thread-local: a sweep may step runs in
threads)."""


def _scratch(m: int, k: int) -> tuple[np.ndarray, ...]:
    """(offs, code, amb, idx, g, g_i, c, slot, smin) for M rows of K points."""
    held = getattr(_SCRATCH, "held", None)
    if held is None or held[0] != (m, k):
        n = m * k
        held = (
            (m, k),
            np.arange(0, n + 1, k, dtype=np.int64),
            np.empty(n, dtype=np.int8),
            np.empty((2, n)),
            np.empty(n, dtype=np.int64),
            np.empty((2, n)),
            np.empty(n, dtype=np.int64),
            np.empty((2, 2 * n)),
            np.empty(2 * n, dtype=np.int64),
            np.empty((m, 4)),
        )
        _SCRATCH.held = held
    return held[1:]


def obstacle_distances_batch(
    points: np.ndarray, pred: Any, mask_radius: Any, rear_mask: Any = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`agent.control.perception.obstacle_distances` on (M, K, 2) points,
    the same bits: numba passes over the points, numpy's hypot and atan2 only
    where they can change the outcome (see agent.control.batch_jit)."""
    m, k = points.shape[0], points.shape[1]
    n = m * k
    o = np.ascontiguousarray(points).reshape(n, 2)
    rel = np.ascontiguousarray(pred, dtype=float)
    mr = rows(mask_radius, m)
    rm = rows(rear_mask, m)
    offs, code, amb, idx, g, g_i, c, slot, smin = _scratch(m, k)
    n_amb, n_g = kj.perceive_points(o, offs, rel, mr, code, amb, idx, rm, g, g_i)
    if n_amb:
        h = np.hypot(amb[0, :n_amb], amb[1, :n_amb])
        n_g = kj.perceive_rear(offs, o, code, h, idx, n_amb, mr, rm, g, g_i)
    at = np.arctan2(g[1, :n_g], g[0, :n_g]) if n_g else g[0, :0]
    n_c = kj.perceive_sides(offs, o, code, at, g_i, n_g, rel, rm, c, slot, smin)
    hc = np.hypot(c[0, :n_c], c[1, :n_c]) if n_c else c[0, :0]
    out = np.empty((4, m))
    kj.perceive_least(hc, slot, n_c, out)
    return out[0], out[1], out[2], out[3]
