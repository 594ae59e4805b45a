"""The tick's decision as it was before the fast path (commit 9230496): the
reference the fast ``agent.runtime.tick.decide`` must match bit for bit
(tests/unit/test_tick_fast.py). Kept verbatim but for the imports; the
generic law (``apc_step`` with SCALAR) and the vectorised perception it
calls are the library's own, unchanged."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from agent.control.apc import SCALAR, ApcInput, apc_step
from agent.control.guard import Guard
from agent.control.leader import vfo_step
from agent.control.perception import compensate_motion, obstacle_distances, range_bearing
from agent.runtime.tick import (
    ODOM_HISTORY,
    STALE_EPS,
    Event,
    Policy,
    TickInputs,
    TickRecord,
    TickState,
    is_stale,
)


def _q_in(policy: Policy, x: TickInputs) -> tuple[float, bool, bool]:
    """(q_in, q stale, halt forwarded by the follower); stale or missing means 0."""
    if x.q_waived:
        return 1.0, False, False
    if x.q is None or x.q.age > policy.q_timeout + STALE_EPS:
        return 0.0, x.q_due, False
    return x.q.q, False, x.q.halt


def _pose_at(odom: tuple[tuple[float, float, float, float], ...], t: float) -> np.ndarray | None:
    """The newest odometry pose taken at or before ``t``."""
    for st, px, py, pth in reversed(odom):
        if st <= t + STALE_EPS:
            return np.array([px, py, pth])
    return None


def decide(policy: Policy, x: TickInputs) -> TickRecord:
    """One tick: staleness, the controller (APC follower or VFO leader), the
    guard, q out. Pure: no clock, no I/O; the same inputs give the same record."""
    st = x.state
    events: list[Event] = []
    stale: list[str] = []
    if not x.motor_connected:
        stale.append("motor")
    odom = st.odom
    if x.odometry is not None:
        o = x.odometry
        odom = (*odom[-(ODOM_HISTORY - 1) :], (o.stamp, o.x, o.y, o.theta))
    q_in, q_stale, q_in_halt = _q_in(policy, x)
    was_alive = st.follower_was_alive
    if policy.has_follower:
        # Report liveliness changes (q staleness, not liveliness, stops us).
        if x.follower_alive is False and was_alive is not False:
            events.append(Event("follower liveliness lost"))
        elif x.follower_alive and was_alive is False:
            events.append(Event("follower liveliness back", level="INFO"))
        was_alive = x.follower_alive
    st = replace(st, odom=odom, follower_was_alive=was_alive)
    q_out: float | None = None
    halt = False
    if policy.role == "leader":
        diag, st = _leader(policy, x, st, q_in, stale, events)
    else:
        diag, st, q_out, halt = _follower(policy, x, st, q_in, q_stale, q_in_halt, stale, events)
    # The only path to the wheels: a fresh guard per tick keeps decide() pure;
    # its counters become this tick's ``zeroed`` reasons.
    guard = Guard(policy.u_max, policy.w_max, estop=x.estop)
    u, w = guard.filter(diag["u"], diag["w"], tuple(stale))
    diag["u"], diag["w"] = u, w
    return TickRecord(
        u=u,
        w=w,
        q_out=q_out,
        halt=halt,
        stale=tuple(stale),
        zeroed=tuple(guard.zeroed),
        diag=diag,
        events=tuple(events),
        state=st,
        q_in=q_in,
        q_stale=q_stale,
    )


def _follower(
    policy: Policy,
    x: TickInputs,
    st: TickState,
    q_in: float,
    q_stale: bool,
    q_in_halt: bool,
    stale: list[str],
    events: list[Event],
) -> tuple[dict[str, float], TickState, float, bool]:
    now = x.now
    det, scan = x.detection, x.scan
    seen = det is not None and not is_stale(det.stamp, policy.detection_timeout, now)
    if is_stale(None if scan is None else scan.stamp, policy.scan_timeout, now):
        stale.append("scan")
    if det is None or not seen:
        if not st.lost:
            events.append(Event("lost predecessor: stop translating, q = 0 to the predecessor"))
        lost = True
        # The controller sees an invalid measurement: zero, q = 0, bounds held.
        d = beta = math.nan
        rel = np.array([math.nan, math.nan])
    else:
        if st.lost:
            events.append(Event("predecessor seen again"))
        lost = False
        rel = np.array([det.x, det.y])
        d, beta = (float(v) for v in range_bearing(rel))
    pts = np.zeros((0, 2)) if scan is None else scan.points
    cur = _pose_at(st.odom, now)
    then = None if scan is None else _pose_at(st.odom, scan.stamp)
    if len(pts) and cur is not None and then is not None:
        pts = compensate_motion(pts, then, cur)
    obstacles: tuple[Any, ...] = (math.inf,) * 4  # no scan points: no obstacle
    if seen and len(pts):
        # The follower mask only while its q arrives: a stale q may mean no follower.
        rear = 0.0 if q_stale else policy.rear_mask
        obstacles = tuple(obstacle_distances(pts, rel, policy.mask_r, rear))
    # The scalar path of the law: ApcInput holds Python floats (SCALAR ops).
    values: Any = [float(v) for v in (d, beta, *obstacles, q_in)]
    inp = ApcInput(*values)
    out = apc_step(policy.apc, st.apc, inp, policy.dt, SCALAR)
    # A fault here or behind us sends q = 0 with the halt flag: a lost
    # predecessor, a stale input, a stale q from our follower (it froze,
    # died, its link is cut), or a halt our follower forwarded. Everyone
    # ahead then stops within a tick each, instead of waiting for its own
    # envelope to widen through eq. (23) (seconds: docs/safety.md, fail-safe table).
    halt = bool(stale) or q_stale or not seen or q_in_halt
    q_out = 0.0 if halt else float(out.q_out)
    if out.diag["exit_d"] or out.diag["exit_b"]:
        events.append(Event("error left its envelope (clamped)", repeat=False))
    diag = {k: float(v) for k, v in out.diag.items()}
    diag["q_out"] = q_out
    diag["halt"] = float(halt)
    return diag, replace(st, apc=out.state, lost=lost), q_out, halt


def _leader(
    policy: Policy,
    x: TickInputs,
    st: TickState,
    q_in: float,
    stale: list[str],
    events: list[Event],
) -> tuple[dict[str, float], TickState]:
    if policy.pose_source == "teleop":
        t = x.teleop
        if t is None or is_stale(t.rx_stamp, policy.teleop_timeout, x.now):
            return {"u": 0.0, "w": 0.0, "q_in": q_in}, st
        return {"u": q_in * t.u, "w": t.omega, "q_in": q_in}, st
    p = x.pose
    if p is None or is_stale(p.stamp, policy.pose_timeout, x.now):
        stale.append("pose")
        return {"u": 0.0, "w": 0.0, "q_in": q_in}, st
    pts = None  # the leader's LiDAR, for its clearance rules (agent/control/leader.py)
    scan = x.scan if policy.clearance_check else None
    if scan is not None and not is_stale(scan.stamp, policy.scan_timeout, x.now):
        pts = scan.points
        cur, then = _pose_at(st.odom, x.now), _pose_at(st.odom, scan.stamp)
        if len(pts) and cur is not None and then is not None:
            pts = compensate_motion(pts, then, cur)
    pose = np.array([p.x, p.y, p.theta])
    out = vfo_step(policy.vfo, st.leader, pose, policy.waypoints, q_in, pts)
    if out.state.done and not st.leader.done:
        events.append(Event("goal reached", level="INFO"))
    diag = {"u": out.u, "w": out.w, "q_in": q_in, "waypoint": float(out.state.waypoint)}
    return diag, replace(st, leader=out.state)
