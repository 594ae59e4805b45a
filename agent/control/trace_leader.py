"""The leader replaying a recorded joystick trace (the paper's lab experiment,
Sec. 5.3, had its leader tele-operated; a shipped trace makes that run
repeatable).

The trace (``agent.core.joystick_trace``: rows of t, u, w, held until the
next row) is replayed on its own clock ``s``, which advances by ``r dt`` per
tick, where ``r`` in [0, 1] is the share of the recorded command this tick
may drive:

* ``r <= q`` (eq. 23: the leader slows when its follower asks),
* ``r u <= `` the leader's clearance barrier (agent/control/leader.py), when
  it has a LiDAR,
* ``r`` keeps ``(r u, r w)`` inside the diamond (eq. 22).

Both u and w are scaled by the same ``r``, so the curvature is the recorded
one and the leader drives the *recorded path*, only slower, whatever q does
(under exact kinematics the path is the trace's, bit for bit in space). A
tele-operated robot whose command were only ``q u`` with ``w`` kept (as the
live ``pose_source: teleop`` does: the operator sees the robot and steers)
would turn on the spot while its follower holds it, and drive another path.
A recorded pause (``u = w = 0``) lasts its recorded time (``r = 1``): a pause
is a pause. After the last row the leader stops and is done.
"""

from __future__ import annotations

import numpy as np

from agent.control.leader import LeaderOutput, LeaderState, VfoParams, clearance_cap


def trace_sample(trace: np.ndarray, s: float) -> tuple[float, float]:
    """The recorded (u, w) held at trace time ``s`` (zero before the first row)."""
    k = int(np.searchsorted(trace[:, 0], s, side="right")) - 1
    if k < 0:
        return 0.0, 0.0
    return float(trace[k, 1]), float(trace[k, 2])


def trace_rate(
    p: VfoParams, u_tr: float, w_tr: float, q_in: float, pts: np.ndarray | None
) -> float:
    """The share r in [0, 1] of the recorded command this tick drives (see module doc)."""
    q = float(np.clip(q_in, 0.0, 1.0)) if np.isfinite(q_in) else 0.0
    r = q
    if pts is not None and u_tr > 0:
        r = min(r, clearance_cap(pts, p) / u_tr)
    s = abs(u_tr) / p.u_max + abs(w_tr) / p.w_max
    if s > 1.0:
        r = min(r, 1.0 / s)
    return max(0.0, r)


def trace_step(
    p: VfoParams,
    st: LeaderState,
    trace: np.ndarray,
    q_in: float,
    dt: float,
    scan: np.ndarray | None = None,
) -> LeaderOutput:
    """One tick of the replay; ``st.clock`` is the trace time ``s``, ``scan`` the
    leader's obstacle points in its body frame (None: no clearance barrier)."""
    s = st.clock
    if st.done or s >= float(trace[-1, 0]):
        return LeaderOutput(0.0, 0.0, LeaderState(done=True, clock=s), None)
    u_tr, w_tr = trace_sample(trace, s)
    if u_tr == 0.0 and w_tr == 0.0:  # a recorded pause: its own time
        return LeaderOutput(0.0, 0.0, LeaderState(clock=s + dt), None)
    pts = None
    if scan is not None:
        pts = np.asarray(scan, dtype=float).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
    r = trace_rate(p, u_tr, w_tr, q_in, pts)
    u, w = r * u_tr, r * w_tr
    return LeaderOutput(u, w, LeaderState(prev_u=u, clock=s + r * dt), None)


def mirror_clock(trace: np.ndarray, s: float, u: float, w: float, dt: float, p: VfoParams) -> float:
    """The trace clock after a tick whose leader command was (u, w): what an
    observer that sees only the commands (the multi-process bridge, judging when
    the replay is over) reconstructs of :func:`trace_step`'s clock."""
    u_tr, w_tr = trace_sample(trace, s)
    if u_tr == 0.0 and w_tr == 0.0:
        return s + dt
    a, b = u_tr / p.u_max, w_tr / p.w_max  # least squares for r in (u, w) = r (u_tr, w_tr)
    r = (u / p.u_max * a + w / p.w_max * b) / (a * a + b * b)
    return s + float(np.clip(r, 0.0, 1.0)) * dt
