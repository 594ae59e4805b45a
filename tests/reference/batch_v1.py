# Verbatim copies of obstacle_distances_batch and _fits (agent/control/batch.py)
# at commit c2f625d (the same as at 56316ce), before the work arrays were kept
# between calls and a state apc_step_batch made was trusted (issue 13 part 4):
# what benchmarks/cases/sim.py puts back for the reference step of its
# single-run comparison. Only this comment and the imports differ from the
# original.
"""obstacle_distances_batch and _fits of commit c2f625d."""

from __future__ import annotations

from typing import Any

import numpy as np

from agent.control import batch_jit as kj
from agent.control.apc import ApcInput, ApcState
from agent.control.batch import rows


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
    offs = np.arange(0, n + 1, k, dtype=np.int64)
    code = np.empty(n, dtype=np.int8)
    amb = np.empty((2, n))
    idx = np.empty(n, dtype=np.int64)
    g = np.empty((2, n))
    g_i = np.empty(n, dtype=np.int64)
    n_amb, n_g = kj.perceive_points(o, offs, rel, mr, code, amb, idx, rm, g, g_i)
    if n_amb:
        h = np.hypot(amb[0, :n_amb], amb[1, :n_amb])
        n_g = kj.perceive_rear(offs, o, code, h, idx, n_amb, mr, rm, g, g_i)
    at = np.arctan2(g[1, :n_g], g[0, :n_g]) if n_g else g[0, :0]
    c = np.empty((2, 2 * n))
    slot = np.empty(2 * n, dtype=np.int64)
    smin = np.empty((m, 4))
    n_c = kj.perceive_sides(offs, o, code, at, g_i, n_g, rel, rm, c, slot, smin)
    hc = np.hypot(c[0, :n_c], c[1, :n_c]) if n_c else c[0, :0]
    out = np.empty((4, m))
    kj.perceive_least(hc, slot, n_c, out)
    return out[0], out[1], out[2], out[3]


def _fits(st: ApcState, x: ApcInput, m: int) -> bool:
    """The kernels take (m,) arrays of the dtypes BatchSim keeps; anything else
    (a hand-built state with scalar fields, say) goes to the numpy code."""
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
