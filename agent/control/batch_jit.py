"""numba kernels for the batch (array) path of the control law (the ``fast`` extra).

Why compiled loops: the batch simulator steps a handful of followers, and the
generic law (:func:`agent.control.apc.apc_step` on arrays) is ~150 numpy calls
of about a microsecond each on arrays of 4 rows. A loop over the rows does the
same arithmetic without the calls or the temporaries.

Identity with the numpy code, bit for bit: each element is the same IEEE
expression in the same order (numba compiles without fast-math: no
reassociation, no fused multiply-add); ``np.maximum``/``np.minimum`` are
mirrored with their NaN propagation and their tie rule (equal operands, as
``0.0`` and ``-0.0``, give the second); and every transcendental (``log``,
``cos``, ``sin``, ``hypot``, ``atan2``, ``mod``) stays in numpy, between the
kernels, so the batch keeps numpy's SIMD elementary functions that the
in-process replay log header records (agent/replay). ``tests/unit/
test_control_fast*.py`` check it with hypothesis against verbatim copies of the
numpy code (tests/reference/*_v1.py).

Without numba :data:`AVAILABLE` is False and :mod:`agent.control.batch` runs
the numpy code instead. numba is imported on first use (:func:`load`), not
with this module.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Callable
from typing import Any

import numpy as np

AVAILABLE = importlib.util.find_spec("numba") is not None
"""numba is installed (the ``fast`` extra); it is imported only by :func:`load`."""

_KERNELS: list[str] = []
_LOADED = [False]


def _jit(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Register ``fn`` to be compiled by :func:`load`; until then it is the
    plain Python function (never called as such: agent.control.batch checks)."""
    _KERNELS.append(fn.__name__)
    return fn


def load() -> None:
    """Import numba and compile (or load from its on-disk cache) every kernel,
    once per process. Not at import: the robot's own process (platoon-agent)
    imports this module through agent.control.perception and must not pay
    numba's import time and memory for paths it never runs."""
    if _LOADED[0]:
        return
    import numba

    g = globals()
    for name in _KERNELS:  # every global a kernel calls is a dispatcher before any compiles
        g[name] = numba.njit(cache=True, nogil=True)(g[name])
    _LOADED[0] = True


def loaded() -> bool:
    """True once :func:`load` has run in this process."""
    return _LOADED[0]


@_jit
def _mx(a: float, b: float) -> float:
    """np.maximum on two floats: NaN if either is (the first), else the larger, b on a tie."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a > b else b


@_jit
def _mn(a: float, b: float) -> float:
    """np.minimum on two floats: NaN if either is, else the smaller, b on a tie."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a < b else b


@_jit
def _clip(x: float, lo: float, hi: float) -> float:
    """agent.control.apc._clip: np.minimum(np.maximum(x, lo), hi)."""
    return _mn(_mx(x, lo), hi)


@_jit
def _isfinite(x: float) -> bool:
    return x == x and x != np.inf and x != -np.inf


# Rows of the prepared parameter array (agent.control.batch.prepared_params).
P_D_DES = 0
P_LO_MIN_D = 1  # -(d_des - d_col)
P_HI_MAX_D = 2  # d_con - d_des
P_BC = 3  # beta_con
P_LO_MIN_B = 4  # -beta_con
P_RINF_D = 5
P_RINF_B = 6
P_HM2_D = 7  # hi_max_d - 2 rho_inf_d
P_LM2_D = 8  # lo_min_d + 2 rho_inf_d
P_HM2_B = 9  # beta_con - 2 rho_inf_b
P_LM2_B = 10  # -beta_con + 2 rho_inf_b
P_ETA = 11
P_ONE_M_ETA = 12
P_K_D = 13
P_K_B = 14
P_U_MAX = 15
P_W_MAX = 16
P_RADIUS = 17
P_DELTA = 18
P_F_MAX = 19
P_LAM = 20  # -lam
P_EPS2 = 21
P_ONE_M_EPS2 = 22
P_IV = 23  # 8 rows: (lo, hi) of the intervals lo_d, hi_d, lo_b, hi_b of eq. (30)
P_GAP = 31
P_GAP_HALF = 32  # 0.5 * min_gap
P_CEIL_GAP_D = 33  # iv hi_d's hi - min_gap
P_CEIL_GAP_B = 34
P_ZETA_D = 35
P_ZETA_B = 36
P_GLIM_D = 37  # d_con - guard_margin_d
P_GM_D = 38
P_GLIM_B = 39  # beta_con - guard_margin_b
P_GM_B = 40
P_ZX_D = 41  # zeta_d - rho_inf_d (the "excess" reading)
P_ZX_B = 42
P_TWO_RINF_D = 43  # 2 * rho_inf_d as q_signal computes it
P_TWO_RINF_B = 44
N_PARAMS = 45

# Rows of the float output array (the diag values).
F_D, F_BETA, F_E_D, F_EPS_D, F_EPS_B, F_XI_D, F_XI_B = 0, 1, 2, 3, 4, 5, 6
F_LO_D, F_HI_D, F_LO_B, F_HI_B = 7, 8, 9, 10
F_U_D, F_W_D, F_U_S, F_W_S, F_U, F_W, F_Q_IN, F_Q_OUT = 11, 12, 13, 14, 15, 16, 17, 18
F_F_L, F_F_R, F_F_D, F_F_U, F_F_W = 19, 20, 21, 22, 23
F_RATIO_D, F_RATIO_B = 24, 25  # xc/(1 - xc), the arguments of the two logs
F_TMP = 26  # pi - beta before the mod of wrap_angle, then after it
N_FLOAT = 27
# Rows of the bool output array.
B_VALID, B_SAT, B_EXIT_D, B_EXIT_B, B_INIT = 0, 1, 2, 3, 4
N_BOOL = 5


@_jit
def apc_inputs(
    x: np.ndarray,
    p: np.ndarray,
    st: np.ndarray,
    started: np.ndarray,
    f: np.ndarray,
    b: np.ndarray,
    obst: np.ndarray,
    rho: np.ndarray,
) -> None:
    """Top of ``_step``: validity, the substitutions, the clamps, and the
    argument of wrap_angle's mod. ``x``: (7, M) rows d, beta, d_l, d_r, d_wl,
    d_wr, q_in; ``st``: (4, M) rho_lo_d, rho_hi_d, rho_lo_b, rho_hi_b. Writes
    ``obst`` (4, M) the clamped obstacle distances and ``rho`` (4, M) the
    envelope after a centred start (still without e_b: see apc_errors)."""
    m = x.shape[1]
    for i in range(m):
        d = x[0, i]
        br = x[1, i]
        valid = _isfinite(d) and _isfinite(br) and d >= 0 and d < 1e3
        for k in range(4):
            if x[2 + k, i] != x[2 + k, i]:
                valid = False
        d = d if valid else p[P_D_DES, i]
        br = br if valid else 0.0
        f[F_D, i] = d
        f[F_TMP, i] = np.pi - br
        q = x[6, i]
        q = q if _isfinite(q) else 0.0
        f[F_Q_IN, i] = _clip(q, 0.0, 1.0)
        for k in range(4):
            obst[k, i] = _clip(x[2 + k, i], 0.0, 1e3) if valid else 1e3
        b[B_VALID, i] = valid
        b[B_INIT, i] = valid and not started[i]
        for k in range(4):
            rho[k, i] = st[k, i]


@_jit
def apc_errors(p: np.ndarray, f: np.ndarray, b: np.ndarray, rho: np.ndarray) -> None:
    """After numpy's mod: beta (wrap_angle), e_d, the centred start (where it
    applies), the normalised errors of Step 2 and the arguments of the logs."""
    m = f.shape[1]
    for i in range(m):
        beta = np.pi - f[F_TMP, i]
        f[F_BETA, i] = beta
        e_d = f[F_D, i] - p[P_D_DES, i]
        f[F_E_D, i] = e_d
        if b[B_INIT, i]:
            # centred_start, for distance and bearing
            lo_min, hi_max = p[P_LO_MIN_D, i], p[P_HI_MAX_D, i]
            a = _mn(e_d - lo_min, hi_max - e_d)
            if a > 0:
                rho[0, i] = _mn(e_d - a, p[P_HM2_D, i])
                rho[1, i] = _mx(e_d + a, p[P_LM2_D, i])
            else:
                rho[0, i] = lo_min
                rho[1, i] = hi_max
            lo_min, hi_max = p[P_LO_MIN_B, i], p[P_BC, i]
            a = _mn(beta - lo_min, hi_max - beta)
            if a > 0:
                rho[2, i] = _mn(beta - a, p[P_HM2_B, i])
                rho[3, i] = _mx(beta + a, p[P_LM2_B, i])
            else:
                rho[2, i] = lo_min
                rho[3, i] = hi_max
        eta, one_m_eta = p[P_ETA, i], p[P_ONE_M_ETA, i]
        # transformed_error, distance then bearing
        width = _mx(rho[1, i] - rho[0, i], 1e-12)
        xi = (e_d - rho[0, i]) / width
        f[F_XI_D, i] = xi
        b[B_EXIT_D, i] = (xi <= 0.0) or (xi >= 1.0)
        xc = _clip(xi, eta, one_m_eta)
        f[F_RATIO_D, i] = xc / (1.0 - xc)
        width = _mx(rho[3, i] - rho[2, i], 1e-12)
        xi = (beta - rho[2, i]) / width
        f[F_XI_B, i] = xi
        b[B_EXIT_B, i] = (xi <= 0.0) or (xi >= 1.0)
        xc = _clip(xi, eta, one_m_eta)
        f[F_RATIO_B, i] = xc / (1.0 - xc)


@_jit
def _f_side(p: np.ndarray, i: int, ds: float, dw: float) -> float:
    """One side's f of obstacle_terms."""
    m = _mn(ds, dw) - p[P_RADIUS, i]
    if m != m:
        m = -1.0
    f = _clip(1.0 - m / p[P_DELTA, i], 0.0, 1.0) / m if m > 0 else np.inf
    return _mn(f, p[P_F_MAX, i])


@_jit
def _project(
    r: float, rt: float, lo: float, hi: float, dt: float, eps2: float, one_m_eps2: float
) -> float:
    """projection (eq. 30), the Euler step and the clip to [lo, hi]."""
    span = _mx(hi - lo, 1e-12)
    z = (2.0 * r - (hi + lo)) / span
    w = (z * z - eps2) / one_m_eps2
    if (w > 0) and (rt * z > 0):
        rt = rt * _clip(1.0 - w, 0.0, 1.0)
    return _clip(r + dt * rt, lo, hi)


@_jit
def _bump(x: float, r: float) -> float:
    return _clip(1.0 - x / r, 0.0, 1.0)


@_jit
def apc_rest(
    p: np.ndarray,
    f: np.ndarray,
    b: np.ndarray,
    obst: np.ndarray,
    rho: np.ndarray,
    cs: np.ndarray,
    dt: float,
    sign: float,
    reading: int,
    exits: np.ndarray,
    exits_in: np.ndarray,
) -> None:
    """From eps (numpy's logs in F_EPS_*) and cos/sin(beta) (``cs``, (2, M)) to
    the command, the new envelope, q and the exit counters: Steps 2-4 of ``_step``
    (eqs. 20-30) and q_signal (eqs. 23, 25; ``reading``: index in Q_READINGS)."""
    m = f.shape[1]
    for i in range(m):
        valid = b[B_VALID, i]
        d = f[F_D, i]
        beta = f[F_BETA, i]
        eps_d = f[F_EPS_D, i]
        eps_b = f[F_EPS_B, i]
        u_max = p[P_U_MAX, i]
        # eqs. (20, 21)
        cos_b = _mx(cs[0, i], 0.05)
        u_d = p[P_K_D, i] * eps_d / cos_b
        w_d = _clip(u_d, -u_max, u_max) * cs[1, i] / _mx(d, 1e-3)
        w_d = w_d + p[P_K_B, i] * eps_b
        # eq. (22)
        s = abs(u_d) / u_max + abs(w_d) / p[P_W_MAX, i]
        sat = s > 1.0
        scale = 1.0 / _mx(s, 1.0) if sat else 1.0
        u_s = u_d * scale
        w_s = w_d * scale
        u = f[F_Q_IN, i] * u_s
        w = w_s
        # obstacle terms below eq. (29)
        f_l = _f_side(p, i, obst[0, i], obst[2, i])
        f_r = _f_side(p, i, obst[1, i], obst[3, i])
        f_d = _bump(abs(f_r - f_l), p[P_DELTA, i])
        f_u = abs(u_d - u)
        f_w = abs(w_d - w)
        shift_d = sign * f_d * (f_r + f_l)
        lam = p[P_LAM, i]  # already negated, as -lam in _step
        r0, r1, r2, r3 = rho[0, i], rho[1, i], rho[2, i], rho[3, i]
        rt0 = lam * (r0 + p[P_RINF_D, i]) + shift_d
        rt1 = lam * (r1 - p[P_RINF_D, i]) + shift_d + f_u
        rt2 = lam * (r2 + p[P_RINF_B, i]) - f_r + f_l - f_w
        rt3 = lam * (r3 - p[P_RINF_B, i]) - f_r + f_l + f_w
        eps2, one_m_eps2 = p[P_EPS2, i], p[P_ONE_M_EPS2, i]
        n0 = _project(r0, rt0, p[P_IV, i], p[P_IV + 1, i], dt, eps2, one_m_eps2)
        n1 = _project(r1, rt1, p[P_IV + 2, i], p[P_IV + 3, i], dt, eps2, one_m_eps2)
        n2 = _project(r2, rt2, p[P_IV + 4, i], p[P_IV + 5, i], dt, eps2, one_m_eps2)
        n3 = _project(r3, rt3, p[P_IV + 6, i], p[P_IV + 7, i], dt, eps2, one_m_eps2)
        # _enforce_order
        gap = p[P_GAP, i]
        if n1 - n0 < gap:
            mid = 0.5 * (n0 + n1)
            n0 = _clip(mid - p[P_GAP_HALF, i], p[P_IV, i], p[P_CEIL_GAP_D, i])
            n1 = n0 + gap
        if n3 - n2 < gap:
            mid = 0.5 * (n2 + n3)
            n2 = _clip(mid - p[P_GAP_HALF, i], p[P_IV + 4, i], p[P_CEIL_GAP_B, i])
            n3 = n2 + gap
        if not valid:
            n0, n1, n2, n3 = r0, r1, r2, r3
        ed = b[B_EXIT_D, i] and valid
        eb = b[B_EXIT_B, i] and valid
        b[B_EXIT_D, i] = ed
        b[B_EXIT_B, i] = eb
        exits[0, i] = exits_in[0, i] + (1 if ed else 0)
        exits[1, i] = exits_in[1, i] + (1 if eb else 0)
        # q_signal, eqs. (23, 25)
        if reading == 0:  # printed
            q = _bump(_mx(0.0, n1), p[P_ZETA_D, i]) * _bump(_mx(0.0, n3), p[P_ZETA_B, i])
        elif reading == 1:  # excess
            q = _bump(_mx(0.0, n1 - p[P_RINF_D, i]), p[P_ZX_D, i]) * _bump(
                _mx(0.0, n3 - p[P_RINF_B, i]), p[P_ZX_B, i]
            )
        else:
            q = _bump(_mx(0.0, (n1 - n0) - p[P_TWO_RINF_D, i]), p[P_ZETA_D, i]) * _bump(
                _mx(0.0, (n3 - n2) - p[P_TWO_RINF_B, i]), p[P_ZETA_B, i]
            )
            if reading == 3:  # guarded
                dd = f[F_E_D, i] + p[P_D_DES, i]
                g_d = _bump(_mx(0.0, dd - p[P_GLIM_D, i]), p[P_GM_D, i])
                g_b = _bump(_mx(0.0, abs(beta) - p[P_GLIM_B, i]), p[P_GM_B, i])
                q = q * g_d * g_b
        f[F_LO_D, i] = n0
        f[F_HI_D, i] = n1
        f[F_LO_B, i] = n2
        f[F_HI_B, i] = n3
        f[F_U_D, i] = u_d
        f[F_W_D, i] = w_d
        f[F_U_S, i] = u_s
        f[F_W_S, i] = w_s
        f[F_U, i] = u if valid else 0.0
        f[F_W, i] = w if valid else 0.0
        f[F_Q_OUT, i] = q if valid else 0.0
        f[F_F_L, i] = f_l
        f[F_F_R, i] = f_r
        f[F_F_D, i] = f_d
        f[F_F_U, i] = f_u
        f[F_F_W, i] = f_w
        b[B_SAT, i] = sat


# -- perception: compensate_motion + obstacle_distances for all followers -------
#
# The numpy code takes three hypot over every point (the predecessor mask, the
# distance to the LOS segment, the range) and an atan2 (the rear mask). They
# stay numpy calls, but only on the points whose outcome they can change:
# hypot(x, y) is within an ulp of sqrt(x^2 + y^2), so where x^2 + y^2 is
# farther than a relative 1e-9 from the mask radius squared the comparison
# is decided, and only points within 1e-9 of a side's least x^2 + y^2 can be
# that side's least hypot. Anything non-finite, tiny or huge (where the squares
# could underflow or overflow) always goes to numpy. The rear mask needs atan2
# only for points with x <= 0 while its half-angle is below pi/2 (for x > 0,
# |atan2| < pi/2 < pi - half-angle).

_REL = 1e-9
_TINY = 1e-280
_HUGE = 1e280


@_jit
def _decided(s: float) -> bool:
    """x^2 + y^2 is a normal, finite number far from under- and overflow."""
    return s >= _TINY and s <= _HUGE


@_jit
def compensate_points(
    pts: np.ndarray, k: int, trig: np.ndarray, a: np.ndarray, bp: np.ndarray, o: np.ndarray
) -> None:
    """compensate_motion of (N, 2) points, row i's at [i k, (i + 1) k), into
    ``o`` (N, 2); ``trig`` (4, M): cos/sin of the scan's heading, then of the
    current one (numpy's)."""
    m = a.shape[0]
    for i in range(m):
        ca, sa, cb, sb = trig[0, i], trig[1, i], trig[2, i], trig[3, i]
        ax, ay, bx, by = a[i, 0], a[i, 1], bp[i, 0], bp[i, 1]
        for j in range(i * k, (i + 1) * k):
            qx, qy = pts[j, 0], pts[j, 1]
            wx = ax + ca * qx - sa * qy
            wy = ay + sa * qx + ca * qy
            dx, dy = wx - bx, wy - by
            o[j, 0] = cb * dx + sb * dy
            o[j, 1] = -sb * dx + cb * dy


@_jit
def perceive_points(
    o: np.ndarray,
    offs: np.ndarray,
    rel: np.ndarray,
    mr: np.ndarray,
    code: np.ndarray,
    amb: np.ndarray,
    amb_i: np.ndarray,
    rm: np.ndarray,
    g: np.ndarray,
    g_i: np.ndarray,
) -> tuple[int, int]:
    """The predecessor mask of obstacle_distances for (N, 2) points ``o``, row
    i's at offs[i]:offs[i + 1]: ``code`` 0 out, 1 in, 2 undecided (its hypot
    arguments go to ``amb`` (2, N), its index to ``amb_i``). Returns the number
    of undecided points and, when there are none (the usual case: one call
    less), the rear mask's atan2 list of :func:`perceive_rear` (else -1)."""
    m = offs.shape[0] - 1
    n_amb = 0
    for i in range(m):
        px, py = rel[i, 0], rel[i, 1]
        r = mr[i]
        r2 = r * r
        r_ok = r > 0 and _decided(r2)
        for j in range(offs[i], offs[i + 1]):
            ox, oy = o[j, 0], o[j, 1]
            if not (_isfinite(ox) and _isfinite(oy)):
                code[j] = 0
                continue
            ex, ey = ox - px, oy - py
            s = ex * ex + ey * ey
            if r_ok and _decided(s) and s > r2 * (1.0 + _REL):
                code[j] = 1
            elif r_ok and _decided(s) and s < r2 * (1.0 - _REL):
                code[j] = 0
            else:
                code[j] = 2
                amb[0, n_amb] = ex
                amb[1, n_amb] = ey
                amb_i[n_amb] = j
                n_amb += 1
    if n_amb:
        return n_amb, -1
    return 0, _rear_list(offs, o, code, rm, g, g_i)


@_jit
def _rear_list(
    offs: np.ndarray,
    o: np.ndarray,
    code: np.ndarray,
    rm: np.ndarray,
    g: np.ndarray,
    g_i: np.ndarray,
) -> int:
    """List in ``g`` (2, N) / ``g_i`` the kept points the rear mask needs atan2
    for; returns their number."""
    m = offs.shape[0] - 1
    n_g = 0
    for i in range(m):
        r = rm[i]
        if not r > 0:
            continue
        need_all = not r < 1.5
        for j in range(offs[i], offs[i + 1]):
            if code[j] == 1 and (need_all or not o[j, 0] > 0):
                g[0, n_g] = o[j, 0]
                g[1, n_g] = o[j, 1]
                g_i[n_g] = j
                n_g += 1
    return n_g


@_jit
def _row_of(offs: np.ndarray, j: int) -> int:
    """The row whose points ``offs[row] <= j < offs[row + 1]`` hold point j (the
    last such row where rows are empty): a binary search, where a walk from row 0
    cost the square of the rows in an ensemble of hundreds of followers."""
    lo, hi = 0, offs.shape[0] - 1  # offs[lo] <= j < offs[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if offs[mid] <= j:
            lo = mid
        else:
            hi = mid
    return lo


@_jit
def perceive_rear(
    offs: np.ndarray,
    o: np.ndarray,
    code: np.ndarray,
    amb_h: np.ndarray,
    amb_i: np.ndarray,
    n_amb: int,
    mr: np.ndarray,
    rm: np.ndarray,
    g: np.ndarray,
    g_i: np.ndarray,
) -> int:
    """Settle the undecided mask points with numpy's hypot (``amb_h``); then
    :func:`_rear_list`."""
    for k in range(n_amb):
        j = amb_i[k]
        row = _row_of(offs, j)
        code[j] = 1 if amb_h[k] > mr[row] else 0
    return _rear_list(offs, o, code, rm, g, g_i)


@_jit
def _np_clip(x: float, lo: float, hi: float) -> float:
    """np.clip on a float: NaN stays, the argument itself on a tie."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@_jit
def perceive_sides(
    offs: np.ndarray,
    o: np.ndarray,
    code: np.ndarray,
    g_at: np.ndarray,
    g_i: np.ndarray,
    n_g: int,
    rel: np.ndarray,
    rm: np.ndarray,
    c: np.ndarray,
    c_slot: np.ndarray,
    smin: np.ndarray,
) -> int:
    """The rear mask (numpy's atan2 in ``g_at``), the side of the LOS, and the
    candidates for each (row, side) least distance: their hypot arguments in
    ``c`` (2, 2N), their slot (4 row + 0 d_l, 1 d_r, 2 d_wl, 3 d_wr) in ``c_slot``.
    ``smin`` (M, 4) is scratch. Returns the number of candidates."""
    m = offs.shape[0] - 1
    row = 0
    for k in range(n_g):
        j = g_i[k]
        # _rear_list lists the points in row order: the row is found by walking
        # on from the last one (the row _row_of finds, in one pass for all points)
        while offs[row + 1] <= j:
            row += 1
        if abs(g_at[k]) >= np.pi - rm[row]:
            code[j] = 0
    n_c = 0
    k_max = 0
    for i in range(m):
        k_max = max(k_max, offs[i + 1] - offs[i])
    sq = np.empty((2, k_max))  # one row's squares, pass 1 to pass 2
    for i in range(m):
        px, py = rel[i, 0], rel[i, 1]
        pp = _mx(px * px + py * py, 1e-12)
        _least_squares(offs[i], offs[i + 1], o, code, px, py, pp, smin[i], sq)
        n_c = _candidates(
            offs[i], offs[i + 1], 4 * i, o, code, px, py, pp, smin[i], sq, c, c_slot, n_c
        )
    return n_c


@_jit
def _least_squares(
    j0: int,
    j1: int,
    o: np.ndarray,
    code: np.ndarray,
    px: float,
    py: float,
    pp: float,
    smin: np.ndarray,
    sq: np.ndarray,
) -> None:
    """Pass 1 over one row's points kept so far: the side of the LOS (``code``
    3 left, 4 right, 0 neither: a NaN cross product) and, per slot, the least
    decided x^2 + y^2 into ``smin`` (4,); each sided point's two squares (to
    the LOS, to the origin) into ``sq[:, j - j0]`` for pass 2."""
    for k in range(4):
        smin[k] = np.inf
    for j in range(j0, j1):
        if code[j] != 1:
            continue
        ox, oy = o[j, 0], o[j, 1]
        cross = px * oy - py * ox
        if cross >= 0:
            side = 0
        elif cross < 0:
            side = 1
        else:
            code[j] = 0
            continue
        code[j] = 3 + side
        t = _np_clip((ox * px + oy * py) / pp, 0.0, 1.0)
        sx, sy = ox - t * px, oy - t * py
        s = sx * sx + sy * sy
        sq[0, j - j0] = s
        if _decided(s) and s < smin[side]:
            smin[side] = s
        s = ox * ox + oy * oy
        sq[1, j - j0] = s
        if _decided(s) and s < smin[2 + side]:
            smin[2 + side] = s


@_jit
def _candidates(
    j0: int,
    j1: int,
    slot0: int,
    o: np.ndarray,
    code: np.ndarray,
    px: float,
    py: float,
    pp: float,
    smin: np.ndarray,
    sq: np.ndarray,
    c: np.ndarray,
    c_slot: np.ndarray,
    n_c: int,
) -> int:
    """Pass 2 over one row: the points that may hold a slot's least hypot
    (within 1e-9 of its least square, or undecided), appended to ``c``/``c_slot``.
    The squares are pass 1's (``sq``); only a candidate's offset to the LOS is
    computed again, by the same expressions."""
    for j in range(j0, j1):
        if code[j] < 3:
            continue
        side = code[j] - 3
        ox, oy = o[j, 0], o[j, 1]
        s = sq[0, j - j0]
        if not _decided(s) or s <= smin[side] * (1.0 + _REL):
            t = _np_clip((ox * px + oy * py) / pp, 0.0, 1.0)
            c[0, n_c] = ox - t * px
            c[1, n_c] = oy - t * py
            c_slot[n_c] = slot0 + side
            n_c += 1
        s = sq[1, j - j0]
        if not _decided(s) or s <= smin[2 + side] * (1.0 + _REL):
            c[0, n_c] = ox
            c[1, n_c] = oy
            c_slot[n_c] = slot0 + 2 + side
            n_c += 1
    return n_c


@_jit
def perceive_least(h: np.ndarray, c_slot: np.ndarray, n_c: int, out: np.ndarray) -> None:
    """Each slot's least hypot (NaN if any is, as ndarray.min), ``inf`` if none;
    ``out`` (4, M)."""
    m = out.shape[1]
    for i in range(m):
        for k in range(4):
            out[k, i] = np.inf
    for n in range(n_c):
        s = c_slot[n]
        i, k = s // 4, s % 4
        out[k, i] = _mn(out[k, i], h[n])


@_jit
def clearance_min(points: np.ndarray, radius: float, k_clear: float, margin: float) -> float:
    """The least ``k_clear (m - margin) / cos b`` of agent.control.leader.clearance_cap
    over the points ahead (``m`` the point's range less ``radius``); ``inf`` if none.

    The range is numpy's hypot (math.hypot is the same libm call), taken only
    for points with x > 0: for any other (x <= 0 or NaN) ``cos b = x / max(r,
    1e-9)`` is not > 1e-6, so the point is not ahead whatever its range (half
    the points of a scan, and hypot is most of the loop's cost)."""
    best = np.inf
    for j in range(points.shape[0]):
        x = points[j, 0]
        if not x > 0:
            continue
        r = math.hypot(x, points[j, 1])
        cos_b = x / _mx(r, 1e-9)
        if cos_b > 1e-6:
            best = _mn(best, k_clear * (r - radius - margin) / cos_b)
    return best


@_jit
def clearance_min_rows(
    points: np.ndarray,
    radius: np.ndarray,
    k_clear: np.ndarray,
    margin: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`clearance_min` of each of B leaders' (K, 2) points (``points`` (B, K, 2),
    the parameters (B,)) into ``out`` (B,), clipped below at 0 as
    clearance_cap's ``max(0.0, cap)`` (NaN too) but ``inf`` kept: one call for an
    ensemble's leaders instead of one each (agent.control.leader_batch)."""
    for b in range(points.shape[0]):
        c = clearance_min(points[b], radius[b], k_clear[b], margin[b])
        out[b] = c if c > 0.0 else 0.0


@_jit
def clamp_rows(
    u: np.ndarray, w: np.ndarray, u_max: np.ndarray, w_max: np.ndarray, out: np.ndarray
) -> None:
    """agent.control.guard.clamp_command on (M,) rows into ``out`` (2, M)."""
    for i in range(u.shape[0]):
        a, b = u[i], w[i]
        if not (_isfinite(a) and _isfinite(b)):
            a, b = 0.0, 0.0
        s = abs(a) / u_max[i] + abs(b) / w_max[i]
        scale = 1.0 / _mx(s, 1.0) if s > 1.0 else 1.0
        out[0, i] = a * scale
        out[1, i] = b * scale


@_jit
def rows_finite(pts: np.ndarray) -> bool:
    """``np.isfinite(pts).all()`` for (K, 2) points, in one pass."""
    ok = True
    for j in range(pts.shape[0]):
        ok = ok and _isfinite(pts[j, 0]) and _isfinite(pts[j, 1])
    return ok
