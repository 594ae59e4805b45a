# Verbatim copy of apc_step_batch from agent/control/batch.py at commit 9138402
# (before the speed4 trim: the row count, the cached modes, started | valid, the
# state without the frozen __init__): benchmarks/cases/sim.py puts it back for the
# reference step of sim.study_a.cpu_step_fast. Only this comment and the imports
# differ; its _fits is the one before speed3 (tests/reference/batch_v1.py), as the
# benchmark's reference puts back too.
"""apc_step_batch of commit 9138402."""

from __future__ import annotations

import numpy as np

from agent.control import batch_jit as kj
from agent.control.apc import NUMPY, Q_READINGS, ApcInput, ApcOutput, ApcParams, ApcState, _step
from agent.control.batch import _TWO_PI, jit_enabled, prepared_params
from tests.reference.batch_v1 import _fits


def apc_step_batch(p: ApcParams, st: ApcState, x: ApcInput, dt: float) -> ApcOutput:
    """:func:`agent.control.apc.apc_step` on (M,) arrays, the same bits
    (eqs. 8-30): numba loops for the arithmetic, numpy for log, cos, sin and
    mod. The diag values and the new state are rows of two arrays made fresh
    each call."""
    m = int(np.shape(x.d)[0]) if np.ndim(x.d) == 1 else -1
    if not jit_enabled() or m < 1 or not _fits(st, x, m):
        return _step(p, st, x, dt, NUMPY)
    prm = prepared_params(p, m)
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
    sign = 1.0 if p.obstacle_sign == "printed" else -1.0
    kj.apc_rest(prm, f, b, obst, rho, cs, dt, sign, Q_READINGS.index(p.q_reading), exits, ex_in)
    valid = b[kj.B_VALID]
    started = st.started | valid if b[kj.B_INIT].any() else st.started
    lo_d = f[kj.F_LO_D]
    new = ApcState(lo_d, f[kj.F_HI_D], f[kj.F_LO_B], f[kj.F_HI_B], exits[0], exits[1], started)
    # the next call reads the envelope and the counters from these blocks, unstacked
    object.__setattr__(new, "_packed", (lo_d, f[kj.F_LO_D : kj.F_HI_B + 1], exits))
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
