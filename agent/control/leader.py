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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.control.apc import saturate_diamond, wrap_angle


@dataclass(frozen=True)
class VfoParams:
    cruise_speed: float = 0.4
    k_p: float = 1.0
    k_a: float = 2.0
    u_max: float = 0.5
    w_max: float = 0.56
    goal_tolerance: float = 0.3
    waypoint_tolerance: float = 0.5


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
    )


@dataclass(frozen=True)
class LeaderState:
    waypoint: int = 0
    done: bool = False
    prev_u: float = 0.0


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


def vfo_step(
    p: VfoParams, st: LeaderState, pose: np.ndarray, waypoints: np.ndarray, q_in: float
) -> LeaderOutput:
    """One tick of the waypoint follower; ``pose`` is (x, y, theta) in the world."""
    wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    q = float(np.clip(q_in, 0.0, 1.0)) if np.isfinite(q_in) else 0.0
    if st.done or len(wps) == 0 or not np.all(np.isfinite(pose)):
        return LeaderOutput(0.0, 0.0, LeaderState(st.waypoint, st.done or len(wps) == 0), None)
    x, y, th = (float(v) for v in pose)
    i, done = waypoint_progress(p, st.waypoint, x, y, wps)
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
    hdx = -gain * st.prev_u * np.cos(th)
    hdy = -gain * st.prev_u * np.sin(th)
    hn2 = max(hx * hx + hy * hy, 1e-9)
    theta_a_dot = (hx * hdy - hy * hdx) / hn2
    w = p.k_a * float(wrap_angle(theta_a - th)) + theta_a_dot
    u = max(0.0, hx * np.cos(th) + hy * np.sin(th))
    us, ws, _ = saturate_diamond(np.array([u]), np.array([w]), p.u_max, p.w_max)
    u_cmd = q * float(us[0])
    return LeaderOutput(u_cmd, float(ws[0]), LeaderState(i, False, u_cmd), (float(gx), float(gy)))
