"""One control step as a pure function: ``decide(policy, TickInputs) -> TickRecord``.

Why this shape: the I/O side (:mod:`agent.runtime.sense`) gathers everything a
tick looks at into one frozen :class:`TickInputs`, :func:`decide` turns it
into the command (after the guard), the q for our predecessor, the events and
the controller's next state, and :mod:`agent.runtime.act` does the writing.
``decide`` reads no clock, no driver and no link, so the same inputs give the
same record bit for bit: it is testable without Zenoh, and a recording of
every (TickInputs, TickRecord) pair can be replayed and checked exactly.

:class:`TickInputs` is therefore complete (everything ``decide`` reads,
including the state from the previous tick) and lossless (the drivers'
frozen readings as received, float64 where the controller computes in
float64). What does not change from tick to tick (gains, limits, timeouts,
waypoints) is the :class:`Policy`, built once from the robot's config.

Safety (docs/safety.md): the command of every tick passes
:class:`agent.control.guard.Guard`, inside ``decide``; any stale input or an
engaged e-stop makes it zero, and a follower that is unsure sends q = 0 with
the ``halt`` flag.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from agent.control.apc import SCALAR, ApcInput, ApcParams, ApcState, apc_step_scalar
from agent.control.guard import Guard
from agent.control.leader import LeaderState, VfoParams, vfo_params, vfo_step
from agent.control.perception import (
    compensate_motion,
    compensate_motion_xy,
    drop_isolated,
    obstacle_distances_xy,
)
from agent.control.trace_leader import trace_step
from agent.core.config import RobotConfig
from agent.core.joystick_trace import read_trace
from drivers.base import Detection, Odometry, Pose2D, Scan

ODOM_HISTORY = 64
"""Odometry samples kept to look up the pose at a scan's stamp (a LiDAR runs at
5-10 Hz, the loop at 20-100 Hz: 64 samples cover the oldest scan still fresh)."""

STALE_EPS = 1e-9
"""Slack on every timeout: a reading exactly ``timeout`` old (t = k * dt) is fresh."""

Level = Literal["CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE"]


def is_stale(stamp: float | None, timeout: float, now: float) -> bool:
    """Stale or missing means stop (twist_mux's rule); judged on the robot's clock."""
    return stamp is None or now - stamp > timeout + STALE_EPS


# -- inputs ----------------------------------------------------------------------


@dataclass(frozen=True)
class FollowerQ:
    """The q our follower sent, as this robot holds it (after any simulated
    link faults), with its age on our clock: the sender's stamp in simulation
    (one shared sim clock), our receive time on hardware (robots' clocks are
    not synchronised, docs/link.md)."""

    q: float
    halt: bool
    """The follower (or someone behind it) is unsure: we must send q = 0 too."""
    age: float
    """Seconds, ``now - stamp``."""


@dataclass(frozen=True)
class Teleop:
    """The newest tele-operation command (leader, ``pose_source: teleop``)."""

    rx_stamp: float
    u: float
    omega: float


@dataclass(frozen=True)
class TickState:
    """What the controller carries from one tick to the next. Everything here
    is a function of earlier inputs, so a replay from the initial state and the
    inputs reproduces it; it is part of both :class:`TickInputs` (before) and
    :class:`TickRecord` (after)."""

    apc: ApcState
    leader: LeaderState = field(default_factory=LeaderState)
    lost: bool = False
    """The predecessor was not seen on the last tick (for the lost/seen events)."""
    follower_was_alive: bool | None = None
    odom: tuple[tuple[float, float, float, float], ...] = ()
    """(stamp, x, y, theta) of the last :data:`ODOM_HISTORY` odometry readings, oldest first."""

    @classmethod
    def initial(cls, policy: Policy) -> TickState:
        """A fresh controller: the widest envelope the constraints allow (eq. 29)."""
        return cls(apc=ApcState.initial_scalar(policy.apc))


@dataclass(frozen=True)
class TickInputs:
    """Everything one tick decides on, gathered by the I/O side at one instant."""

    now: float
    """The robot's clock: sim time in simulation, monotonic time on hardware."""
    state: TickState
    """The controller's state before this tick."""
    motor_connected: bool
    """The motor board's status says connected (False also when it said nothing)."""
    odometry: Odometry | None
    estop: bool
    """The fleet e-stop is engaged (latched by the link)."""
    q: FollowerQ | None
    """q from our follower; None: none received, or none left by the link's faults."""
    q_waived: bool = False
    """No follower to wait for (the last robot, or an operator removed our dead
    one): q_in = 1 whatever ``q`` holds."""
    q_due: bool = True
    """A q from the follower is expected by now: False only on the first
    lockstep step, which has no previous step whose q could have come."""
    follower_alive: bool | None = None
    """The follower's liveliness token as this robot sees it (None: not heard yet)."""
    detection: Detection | None = None
    """Follower: the predecessor in the camera, as the driver latched it."""
    scan: Scan | None = None
    """Follower: the newest range scan, as the driver latched it (body frame, float64)."""
    pose: Pose2D | None = None
    """Leader (``pose_source`` sim, external, odometry): its pose in the world frame."""
    teleop: Teleop | None = None
    """Leader (``pose_source: teleop``): the operator's newest command."""


# -- outputs ---------------------------------------------------------------------


@dataclass(frozen=True)
class Event:
    """A discrete event for the log and the recording (rare; never rate-limited)."""

    text: str
    level: Level = "WARN"
    repeat: bool = True
    """False: not logged again while it is the newest event (envelope exits)."""


@dataclass(frozen=True)
class TickRecord:
    """What one tick decided: the command after the guard, q out, diagnostics."""

    u: float
    w: float
    """The command allowed to reach the motors (after the guard)."""
    q_out: float | None
    """q for our predecessor; None: nothing to publish (the leader)."""
    halt: bool
    """Sent with q: we (or someone behind us) are unsure, everyone ahead stops."""
    stale: tuple[str, ...]
    """Inputs out of date this tick (any one makes the command zero)."""
    zeroed: tuple[str, ...]
    """Why the guard zeroed or clamped the command this tick (its counter keys)."""
    diag: Mapping[str, float]
    """The controller's diagnostics (errors, bounds, velocities, q), for telemetry."""
    events: tuple[Event, ...]
    state: TickState
    """The controller's state after this tick (the next tick's ``inputs.state``)."""
    q_in: float = 1.0
    """The follower's q this tick used (1 for the last robot; 0 when stale)."""
    q_stale: bool = False
    """The follower's q was missing or out of date this tick."""


# -- policy ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Policy:
    """The constants of one robot's decision, built once from its config."""

    role: Literal["leader", "follower"]
    has_follower: bool
    apc: ApcParams
    dt: float
    """The controller's nominal step, ``1 / loop.rate_hz``."""
    u_max: float
    w_max: float
    mask_r: float
    """Radius masked around the predecessor in the scan (it is no obstacle)."""
    rear_mask: float
    """Half-angle (rad) of the sector behind us masked while our follower's q
    arrives (``controller.follower_mask``, docs/control-law.md); 0: none."""
    clearance_check: bool
    """The leader's clearance rules read its LiDAR (``leader.clearance_check``)."""
    detection_timeout: float
    scan_timeout: float
    q_timeout: float
    pose_timeout: float
    teleop_timeout: float
    pose_source: Literal["sim", "odometry", "external", "teleop"]
    vfo: VfoParams
    waypoints: np.ndarray
    elementary: Any = SCALAR
    """The law's log, cos and sin: libm's (:data:`~agent.control.apc.SCALAR`,
    the robot) or numpy's (:data:`~agent.control.apc.SCALAR_NUMPY_ELEMENTARY`,
    to replay the in-process backend's ticks bit for bit)."""
    reuse_scans: bool = False
    """Scans are frozen readings nobody else writes (a replay's decoder makes
    them read-only): perception may keep a scan's world-frame points from one
    tick to the next (the same bits, less work). Off on the robot."""
    trace: np.ndarray | None = None
    """Leader: the joystick trace it replays (``leader.trace``), rows (t, u, w)."""
    scan_filter_radius: float = 0.0
    """``controller.scan_filter: isolated``: drop scan returns with no neighbour
    within this radius (perception.drop_isolated); 0: off."""

    @classmethod
    def from_config(cls, cfg: RobotConfig, elementary: Any = SCALAR) -> Policy:
        c = cfg.controller
        s = cfg.safety
        waypoints = np.asarray(cfg.leader.waypoints, dtype=float).reshape(-1, 2)
        waypoints.flags.writeable = False
        trace = None
        if cfg.robot.role == "leader" and cfg.leader.trace is not None:
            trace = read_trace(cfg.leader.trace)  # checked when the config was loaded
            trace.flags.writeable = False
        return cls(
            role="leader" if cfg.robot.role == "leader" else "follower",
            has_follower=cfg.robot.follower is not None,
            apc=ApcParams.from_config(c, cfg.geometry.radius),
            dt=1.0 / cfg.loop.rate_hz,
            u_max=c.u_max,
            w_max=c.w_max,
            mask_r=cfg.geometry.predecessor_radius + c.mask_margin,
            rear_mask=(
                c.follower_mask_angle
                if cfg.robot.follower is not None and c.follower_mask == "sector"
                else 0.0
            ),
            clearance_check=cfg.leader.clearance_check,
            detection_timeout=s.detection_timeout,
            scan_timeout=s.scan_timeout,
            q_timeout=s.q_timeout,
            pose_timeout=s.pose_timeout,
            teleop_timeout=cfg.leader.teleop_timeout,
            pose_source=cfg.leader.pose_source,
            vfo=vfo_params(cfg),
            waypoints=waypoints,
            elementary=elementary,
            trace=trace,
            scan_filter_radius=c.scan_filter_radius if c.scan_filter == "isolated" else 0.0,
        )


# -- the decision ----------------------------------------------------------------


def _q_in(policy: Policy, x: TickInputs) -> tuple[float, bool, bool]:
    """(q_in, q stale, halt forwarded by the follower); stale or missing means 0."""
    if x.q_waived:
        return 1.0, False, False
    if x.q is None or x.q.age > policy.q_timeout + STALE_EPS:
        return 0.0, x.q_due, False
    return x.q.q, False, x.q.halt


def _pose_at(
    odom: tuple[tuple[float, float, float, float], ...], t: float
) -> tuple[float, float, float] | None:
    """The newest odometry pose (x, y, theta) taken at or before ``t``."""
    for st, px, py, pth in reversed(odom):
        if st <= t + STALE_EPS:
            return (px, py, pth)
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
    st = TickState(st.apc, st.leader, st.lost, was_alive, odom)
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
    else:
        if st.lost:
            events.append(Event("predecessor seen again"))
        lost = False
        px, py = float(det.x), float(det.y)
        # eq. (3), range_bearing's ufuncs on the two floats
        d, beta = float(np.hypot(px, py)), float(np.arctan2(py, px))
    obstacles: tuple[Any, ...] = (math.inf,) * 4  # no scan points: no obstacle
    if seen and scan is not None and len(scan.points):
        pts = np.asarray(scan.points, dtype=float)
        cur = _pose_at(st.odom, now)
        then = _pose_at(st.odom, scan.stamp)
        if cur is None or then is None:
            xy = pts.T
        else:
            xy = compensate_motion_xy(pts, then, cur, policy.reuse_scans)
        if policy.scan_filter_radius > 0:  # ghost echoes (perception.drop_isolated)
            xy = drop_isolated(xy.T, policy.scan_filter_radius).T
        # The follower mask only while its q arrives: a stale q may mean no follower.
        rear = 0.0 if q_stale else policy.rear_mask
        obstacles = obstacle_distances_xy(xy, px, py, policy.mask_r, rear)
    # The scalar path of the law: ApcInput holds Python floats (SCALAR ops,
    # written out in apc_step_scalar; policy.elementary picks log, cos, sin).
    values: Any = [float(v) for v in (d, beta, *obstacles, q_in)]
    inp = ApcInput(*values)
    out = apc_step_scalar(policy.apc, st.apc, inp, policy.dt, policy.elementary)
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
    return diag, TickState(out.state, st.leader, lost, st.follower_was_alive, st.odom), q_out, halt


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
    if policy.trace is not None:
        return _trace_leader(policy, x, st, q_in, stale, events)
    p = x.pose
    if p is None or is_stale(p.stamp, policy.pose_timeout, x.now):
        stale.append("pose")
        return {"u": 0.0, "w": 0.0, "q_in": q_in}, st
    pts = _leader_scan(policy, x, st)  # its LiDAR, for its clearance rules (leader.py)
    pose = np.array([p.x, p.y, p.theta])
    out = vfo_step(policy.vfo, st.leader, pose, policy.waypoints, q_in, pts)
    if out.state.done and not st.leader.done:
        events.append(Event("goal reached", level="INFO"))
    diag = {"u": out.u, "w": out.w, "q_in": q_in, "waypoint": float(out.state.waypoint)}
    return diag, replace(st, leader=out.state)


def _leader_scan(policy: Policy, x: TickInputs, st: TickState) -> np.ndarray | None:
    """The leader's fresh LiDAR points, motion-compensated (None: no clearance rules)."""
    scan = x.scan if policy.clearance_check else None
    if scan is None or is_stale(scan.stamp, policy.scan_timeout, x.now):
        return None
    pts = scan.points
    cur, then = _pose_at(st.odom, x.now), _pose_at(st.odom, scan.stamp)
    if len(pts) and cur is not None and then is not None:
        pts = compensate_motion(pts, np.asarray(then), np.asarray(cur))
    if policy.scan_filter_radius > 0 and len(pts):
        pts = drop_isolated(pts, policy.scan_filter_radius)
    return pts


def _trace_leader(
    policy: Policy,
    x: TickInputs,
    st: TickState,
    q_in: float,
    stale: list[str],
    events: list[Event],
) -> tuple[dict[str, float], TickState]:
    """The recorded joystick trace (agent/control/trace_leader.py). Its clock stands
    still while the guard zeroes the wheels anyway (e-stop, a stale motor), so the
    replay resumes where the robot stopped instead of skipping a piece of the path."""
    assert policy.trace is not None
    if x.estop or stale:
        return {"u": 0.0, "w": 0.0, "q_in": q_in, "trace_clock": st.leader.clock}, st
    pts = _leader_scan(policy, x, st)
    out = trace_step(policy.vfo, st.leader, policy.trace, q_in, policy.dt, pts)
    if out.state.done and not st.leader.done:
        events.append(Event("trace replayed to its end", level="INFO"))
    diag = {"u": out.u, "w": out.w, "q_in": q_in, "trace_clock": out.state.clock}
    return diag, replace(st, leader=out.state)
