"""The leader: waypoint following with Vector Field Orientation (VFO).

Michalek & Kozlowski, "Vector-Field-Orientation Feedback Control Method for a
Differentially Driven Vehicle", IEEE TCST 18(1), 2010 (the paper's [39]).

For a static goal the convergence field is ``h = k_p (p_goal - p)``; the
auxiliary orientation ``theta_a = atan2(h_y, h_x)`` is what the heading must
track, with the feed-forward ``theta_a' = (h_x h_y' - h_y h_x') / |h|^2``:

* ``omega = k_a (theta_a - theta) + theta_a'`` (orienting sub-process),
* ``u = h . [cos theta, sin theta]`` (pushing sub-process), which drives only
  as far as the heading agrees with the field and never backwards here.

The command then goes through the same diamond (eq. 22) as the followers and
its linear part is multiplied by the q its follower sends (eq. 23): the leader
halts when its follower asks. Pure: the pose comes in, a command goes out.

The leader's own clearance (the paper assumes a feasible path; a waypoint list
is only a sketch of one). With the leader's LiDAR points (body frame) two
rules keep it ``radius + clearance_margin`` off every obstacle:

* **Waypoint switch with a line check.** Within ``waypoint_tolerance`` of a
  waypoint the leader moves on only if the straight line to the next one is
  clear by ``radius + clearance_margin`` in the scan; otherwise it goes on to
  the waypoint itself (``goal_tolerance``) before it turns, instead of cutting
  the corner.
* **A clearance barrier on u.** The sensor sits at the centre, so turning
  never changes a point's range; driving changes it at ``-u cos b`` (b its
  bearing). Capping ``u cos b <= k_clear (m - clearance_margin)`` for every
  point ahead (``cos b > 0``, ``m`` = range - radius) gives
  ``m' >= -k_clear (m - margin)``: a clearance above the margin never drops
  below it (comparison lemma; in discrete time up to ``u dt``), and the leader
  can always turn away. Points behind need no cap, which is why the follower
  behind never slows the leader.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.control import batch
from agent.control import batch_jit as kj
from agent.control.apc import wrap_angle


@dataclass(frozen=True)
class VfoParams:
    cruise_speed: float = 0.4
    k_p: float = 1.0
    k_a: float = 2.0
    u_max: float = 0.5
    w_max: float = 0.56
    goal_tolerance: float = 0.3
    waypoint_tolerance: float = 0.5
    radius: float = 0.2
    clearance_margin: float = 0.1
    """Least clearance (beyond the radius) the leader keeps from scan points."""
    k_clear: float = 2.0
    """Rate (1/s) of the clearance barrier on u."""


def vfo_params(cfg: Any) -> VfoParams:
    """From a :class:`agent.core.config.RobotConfig` (leader section + input set)."""
    ld, c = cfg.leader, cfg.controller
    return VfoParams(
        cruise_speed=ld.cruise_speed,
        k_p=ld.k_p,
        k_a=ld.k_a,
        u_max=c.u_max,
        w_max=c.w_max,
        goal_tolerance=ld.goal_tolerance,
        waypoint_tolerance=ld.waypoint_tolerance,
        radius=cfg.geometry.radius,
        clearance_margin=getattr(ld, "clearance_margin", 0.1),
        k_clear=getattr(ld, "k_clear", 2.0),
    )


@dataclass(frozen=True)
class LeaderState:
    waypoint: int = 0
    done: bool = False
    prev_u: float = 0.0
    clock: float = 0.0
    """Trace replay (agent/control/trace_leader.py): the trace time reached."""


@dataclass(frozen=True)
class LeaderOutput:
    u: float
    w: float
    state: LeaderState
    target: tuple[float, float] | None


def waypoint_progress(
    p: VfoParams, i: int, x: float, y: float, wps: np.ndarray
) -> tuple[int, bool]:
    """Skip waypoints already reached (the last one needs ``goal_tolerance``);
    returns (current waypoint index, goal reached). Shared with the sim bridge,
    which judges the leader's goal from ground truth with the same rule."""
    while True:
        last = i >= len(wps) - 1
        tol = p.goal_tolerance if last else p.waypoint_tolerance
        if np.hypot(wps[i, 0] - x, wps[i, 1] - y) > tol:
            return i, False
        if last:
            return i, True
        i += 1


def line_clear(points: np.ndarray, goal: np.ndarray, clearance: float) -> bool:
    """True if every point (body frame) is farther than ``clearance`` from the
    segment from the robot (the origin) to ``goal`` (body frame)."""
    if len(points) == 0:
        return True
    gg = max(float(goal @ goal), 1e-12)
    t = np.clip(points @ goal / gg, 0.0, 1.0)
    seg = np.hypot(points[:, 0] - t * goal[0], points[:, 1] - t * goal[1])
    return bool(np.min(seg) > clearance)


def clearance_cap(points: np.ndarray, p: VfoParams) -> float:
    """Largest u the clearance barrier allows: ``min k (m - margin)/cos b`` over
    the points ahead (``inf`` without any), never below 0."""
    if len(points) == 0:
        return np.inf
    if batch.jit_loaded():  # the lines below in one loop, the same bits
        cap = kj.clearance_min(points, p.radius, p.k_clear, p.clearance_margin)
        return cap if cap == np.inf else float(max(0.0, cap))
    rng = np.hypot(points[:, 0], points[:, 1])
    cos_b = points[:, 0] / np.maximum(rng, 1e-9)
    ahead = cos_b > 1e-6
    if not ahead.any():
        return np.inf
    m = rng[ahead] - p.radius
    return float(max(0.0, np.min(p.k_clear * (m - p.clearance_margin) / cos_b[ahead])))


def _switch_checked(
    p: VfoParams, i: int, x: float, y: float, th: float, wps: np.ndarray, pts: np.ndarray
) -> tuple[int, bool]:
    """:func:`waypoint_progress`, except that an intermediate waypoint is left
    at ``waypoint_tolerance`` only if the line to the next one is clear by
    ``radius + clearance_margin``; otherwise at ``goal_tolerance``."""
    c, s = np.cos(th), np.sin(th)
    while True:
        last = i >= len(wps) - 1
        dist = float(np.hypot(wps[i, 0] - x, wps[i, 1] - y))
        if last:
            return (i, True) if dist <= p.goal_tolerance else (i, False)
        if dist > p.waypoint_tolerance:
            return i, False
        if dist > p.goal_tolerance:
            dx, dy = wps[i + 1, 0] - x, wps[i + 1, 1] - y
            goal = np.array([c * dx + s * dy, -s * dx + c * dy])
            if not line_clear(pts, goal, p.radius + p.clearance_margin):
                return i, False
        i += 1


def _switch_with(
    p: VfoParams,
    i: int,
    x: float,
    y: float,
    c: float,
    s: float,
    wps: np.ndarray,
    pts: np.ndarray,
) -> tuple[int, bool, float]:
    """:func:`_switch_checked` given its ``np.cos(th)``, ``np.sin(th)`` (as floats:
    :func:`vfo_step` needs them too), returning also its distance to waypoint
    ``i`` (the ``np.hypot`` vfo_step would take again on the same values)."""
    while True:
        last = i >= len(wps) - 1
        dist = float(np.hypot(wps[i, 0] - x, wps[i, 1] - y))
        if last:
            return (i, True, dist) if dist <= p.goal_tolerance else (i, False, dist)
        if dist > p.waypoint_tolerance:
            return i, False, dist
        if dist > p.goal_tolerance:
            dx, dy = wps[i + 1, 0] - x, wps[i + 1, 1] - y
            goal = np.array([c * dx + s * dy, -s * dx + c * dy])
            if not line_clear(pts, goal, p.radius + p.clearance_margin):
                return i, False, dist
        i += 1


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
    # ndarray.tolist gives the same Python floats as float() of each element
    if type(pose) is np.ndarray and pose.ndim == 1 and pose.dtype == np.float64:
        pv = pose.tolist()
    else:
        pv = [float(v) for v in pose]
    if st.done or len(wps) == 0 or not all(math.isfinite(v) for v in pv):
        return LeaderOutput(0.0, 0.0, LeaderState(st.waypoint, st.done or len(wps) == 0), None)
    x, y, th = pv
    pts = None
    if scan is not None:
        pts = np.asarray(scan, dtype=float).reshape(-1, 2)
        if not (kj.rows_finite(pts) if batch.jit_loaded() else np.isfinite(pts).all()):
            pts = pts[np.all(np.isfinite(pts), axis=1)]
    # np.cos(th), np.sin(th) and the distance to the waypoint: once each (the
    # waypoint switch with a scan takes them on the same values)
    cos_th = sin_th = dist = math.nan
    if pts is None:
        i, done = waypoint_progress(p, st.waypoint, x, y, wps)
    else:
        cos_th, sin_th = float(np.cos(th)), float(np.sin(th))
        i, done, dist = _switch_with(p, st.waypoint, x, y, cos_th, sin_th, wps, pts)
    if done:
        return LeaderOutput(0.0, 0.0, LeaderState(i, True), None)
    # Python floats from here on (numpy's results converted exactly; theta_a is
    # only wrapped): each operation on a numpy scalar costs several times the
    # float's, the same bits
    gx, gy = float(wps[i, 0]), float(wps[i, 1])
    ex, ey = gx - x, gy - y
    if pts is None:
        dist = float(np.hypot(ex, ey))
        cos_th, sin_th = float(np.cos(th)), float(np.sin(th))
    # Field magnitude: cruise speed far away, shrinking near the goal only.
    gain = p.k_p if dist * p.k_p < p.cruise_speed else p.cruise_speed / dist
    hx, hy = gain * ex, gain * ey
    theta_a = np.arctan2(hy, hx)
    # d/dt of h for a static goal: h' = -gain * p' (gain treated as locally constant).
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
    return LeaderOutput(u_cmd, float(w * scale), LeaderState(i, False, u_cmd), (gx, gy))
