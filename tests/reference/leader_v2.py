# Verbatim copy of vfo_step (agent/control/leader.py) at commit 56316ce, before
# it kept Python floats after the waypoint (issue 13 part 4): what
# benchmarks/cases/sim.py puts back for the reference step of its single-run
# comparison (tests/unit/test_control_fast_leader.py holds the current one to
# leader_v1.py, the version before that). Only this comment and the imports
# differ from the original; the helpers it calls are today's, unchanged since.
"""vfo_step of commit 56316ce."""

from __future__ import annotations

import math

import numpy as np

from agent.control import batch
from agent.control import batch_jit as kj
from agent.control.apc import wrap_angle
from agent.control.leader import (
    LeaderOutput,
    LeaderState,
    VfoParams,
    _switch_checked,
    clearance_cap,
    waypoint_progress,
)


def vfo_step(
    p: VfoParams,
    st: LeaderState,
    pose: np.ndarray,
    waypoints: np.ndarray,
    q_in: float,
    scan: np.ndarray | None = None,
) -> LeaderOutput:
    """One tick of the waypoint follower; ``pose`` is (x, y, theta) in the world,
    ``scan`` the leader's obstacle points in its body frame (None: no LiDAR, the
    clearance rules are off)."""
    # Python floats where numpy scalars cost a microsecond a call, with the
    # same IEEE results (np.clip keeps -0.0, so does this; tests/unit/
    # test_control_fast_leader.py checks it against the copy in tests/reference)
    wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    qf = float(q_in)
    q = (0.0 if qf < 0.0 else 1.0 if qf > 1.0 else qf) if math.isfinite(qf) else 0.0
    pv = [float(v) for v in pose]
    if st.done or len(wps) == 0 or not all(math.isfinite(v) for v in pv):
        return LeaderOutput(0.0, 0.0, LeaderState(st.waypoint, st.done or len(wps) == 0), None)
    x, y, th = pv
    pts = None
    if scan is not None:
        pts = np.asarray(scan, dtype=float).reshape(-1, 2)
        if not (kj.rows_finite(pts) if batch.jit_loaded() else np.isfinite(pts).all()):
            pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts is None:
        i, done = waypoint_progress(p, st.waypoint, x, y, wps)
    else:
        i, done = _switch_checked(p, st.waypoint, x, y, th, wps, pts)
    if done:
        return LeaderOutput(0.0, 0.0, LeaderState(i, True), None)
    gx, gy = wps[i]
    ex, ey = gx - x, gy - y
    dist = float(np.hypot(ex, ey))
    # Field magnitude: cruise speed far away, shrinking near the goal only.
    gain = p.k_p if dist * p.k_p < p.cruise_speed else p.cruise_speed / dist
    hx, hy = gain * ex, gain * ey
    theta_a = np.arctan2(hy, hx)
    # d/dt of h for a static goal: h' = -gain * p' (gain treated as locally constant).
    cos_th, sin_th = np.cos(th), np.sin(th)
    hdx = -gain * st.prev_u * cos_th
    hdy = -gain * st.prev_u * sin_th
    hn2 = max(hx * hx + hy * hy, 1e-9)
    theta_a_dot = (hx * hdy - hy * hdx) / hn2
    w = p.k_a * float(wrap_angle(theta_a - th)) + theta_a_dot
    u = max(0.0, hx * cos_th + hy * sin_th)
    if pts is not None:
        u = min(u, clearance_cap(pts, p))
    # saturate_diamond (eq. 22) on the two floats, its operations in its order
    s = abs(u) / p.u_max + abs(w) / p.w_max
    scale = 1.0 / s if s > 1.0 else 1.0
    u_cmd = q * float(u * scale)
    return LeaderOutput(
        u_cmd, float(w * scale), LeaderState(i, False, u_cmd), (float(gx), float(gy))
    )
