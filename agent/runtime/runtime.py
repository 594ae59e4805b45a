"""One robot's process: drivers -> perception -> controller -> guard -> motor.

The loop runs at ``loop.rate_hz`` on the freshest measurements, or, in a
lockstep simulation, once per sense message from the sim bridge (so a run is
reproducible from scenario and seed). Every tick:

1. read the newest detection, scan, odometry (and, for the leader, its pose);
2. judge staleness by the robot's clock (sim time in simulation, monotonic
   time on hardware) against ``safety.*_timeout``;
3. follower: perception geometry and one :func:`agent.control.apc.apc_step`;
   leader: one :func:`agent.control.leader.vfo_step` (or tele-operation);
4. the guard: finite, inside the diamond, zero when anything is stale or the
   fleet e-stop is latched; then the motor board;
5. publish q to the predecessor (q = 0 whenever the follower is unsure).

Every exit path (return, exception, SIGINT, SIGTERM) stops the motors, closes
the drivers, the link and the Zenoh session: see :meth:`AgentRuntime.close`.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from agent.control.apc import SCALAR, ApcInput, ApcParams, ApcState, apc_step
from agent.control.guard import Guard
from agent.control.leader import LeaderState, vfo_params, vfo_step
from agent.control.perception import compensate_motion, obstacle_distances, range_bearing
from agent.core.config import RobotConfig
from agent.runtime.drivers_factory import build_section, driver_class, load_driver_config

Q_SILENT_GRACE_S = 0.02
"""Lockstep: wall seconds to wait each step for a follower whose q missed a step."""


class AgentRuntime:
    """Owns a robot's session, link, drivers, controller state and guard."""

    def __init__(
        self, cfg: RobotConfig, stats_path: str | None = None, stop: threading.Event | None = None
    ) -> None:
        import zenoh

        from agent.link.link import Link, make_zenoh_config

        self.cfg = cfg
        self.stats_path = stats_path
        self.is_leader = cfg.robot.role == "leader"
        self.link_cfg = build_section(cfg, "link")
        self.session = None
        self.link = None
        self.telemetry = None
        self.conn = None
        self.motor = self.lidar = self.camera = self.pose_src = None
        self._closed = False
        self._stop = stop if stop is not None else threading.Event()
        self.ticks = 0
        self.telemetry_rows = 0
        self.q_in_halt = False
        """The fresh q from our follower carries a halt (a fault behind it)."""
        self.q_waits_missed = 0
        self.follower_silent = False
        self.lockstep_misses = 0
        self.events: list[str] = []
        self.latency_ns: deque[int] = deque(maxlen=10000)
        try:
            self.session = zenoh.open(make_zenoh_config(self.link_cfg))
            self._open_drivers()
            self.link = Link(
                self.link_cfg,
                cfg.robot.fleet,
                cfg.robot.id,
                cfg.robot.follower,
                clock=self.clock,
                session=self.session,
                teleop=cfg.leader.pose_source == "teleop",
                pose_ext=cfg.leader.pose_source == "external",
            )
            self._open_telemetry()
        except BaseException:
            self.close()
            raise
        c = cfg.controller
        self.params = ApcParams.from_config(c, cfg.geometry.radius)
        self.state = ApcState.initial_scalar(self.params)
        self.guard = Guard(c.u_max, c.w_max)
        self.leader_state = LeaderState()
        self.vfo = vfo_params(cfg)
        self.waypoints = np.asarray(cfg.leader.waypoints, dtype=float).reshape(-1, 2)
        self.mask_r = cfg.geometry.predecessor_radius + c.mask_margin
        # follower mask (docs/control-law.md): only with a follower, while its q arrives
        has_follower = cfg.robot.follower is not None and c.follower_mask == "sector"
        self.rear_mask = c.follower_mask_angle if has_follower else 0.0
        self.odom_hist: deque[tuple[float, np.ndarray]] = deque(maxlen=64)
        self.lost = False
        self.last_q_out = 0.0
        self._follower_was_alive: bool | None = None
        self.q_faults = None
        if cfg.sim_faults and cfg.robot.follower is not None:
            from drivers.sim.faults import QFaultFilter

            # simulation only (refused with hardware drivers): docs/safety.md
            self.q_faults = QFaultFilter(build_section(cfg, "sim_faults"), cfg.robot.follower)

    # -- construction ------------------------------------------------------

    def _open_drivers(self) -> None:
        d = self.cfg.drivers
        need = ["motor", "pose"] if self.is_leader else ["motor", "lidar", "camera"]
        if self.is_leader and self.cfg.leader.pose_source != "sim":
            need = ["motor"]
        if self.is_leader and self.cfg.leader.clearance_check and "lidar" in d:
            need.append("lidar")  # optional: the leader's clearance rules use it
        for section in need:
            if section not in d:
                raise RuntimeError(
                    f"drivers.{section}: missing (needed by a {self.cfg.robot.role})"
                )
        sim_sections = [s for s in need if d[s].get("type") == "sim"]
        if sim_sections:
            from drivers.sim.driver import SimConnection

            sim_cfg = load_driver_config(
                sim_sections[0], d[sim_sections[0]], f"drivers.{sim_sections[0]}"
            )
            self.conn = SimConnection(
                self.session, self.cfg.robot.fleet, self.cfg.robot.id, sim_cfg
            )
        for section in need:
            kind = d[section]["type"]
            cls = driver_class(section, kind)
            if kind == "sim":
                dev = cls(self.conn)
            else:
                dev = cls(load_driver_config(section, d[section], f"drivers.{section}"))
            dev.start()
            setattr(
                self,
                {"motor": "motor", "lidar": "lidar", "camera": "camera", "pose": "pose_src"}[
                    section
                ],
                dev,
            )

    def _open_telemetry(self) -> None:
        if not self.cfg.telemetry:
            return
        tcfg = build_section(self.cfg, "telemetry")
        if not tcfg.enabled or tcfg.sink == "none":
            return  # and Rerun is never imported
        from agent.telemetry.rrd import Telemetry

        self.telemetry = Telemetry(tcfg)

    # -- clock -------------------------------------------------------------

    def clock(self) -> float:
        """Sim time in simulation (an agent never reads the wall clock there)."""
        if self.conn is not None:
            return self.conn.sim_time()
        return time.monotonic()

    # -- one tick ----------------------------------------------------------

    def _stale(self, stamp: float | None, timeout: float, now: float) -> bool:
        return stamp is None or now - stamp > timeout + 1e-9

    def _q_in(self, now: float, prev_t: float | None) -> tuple[float, bool]:
        """q from the follower (1 for the last robot); stale or missing means 0."""
        if self.cfg.robot.follower is None or self.link.follower_removed():
            return 1.0, False  # last robot, or an operator removed our dead follower
        rx = self.link.latest_q()
        if prev_t is not None and self.cfg.loop.lockstep:
            # Lockstep: wait (bounded) for the follower's q of the previous step,
            # then take exactly that one (the follower may already be a step ahead).
            # Half the lockstep timeout: the bridge waits that long for OUR
            # command, which must still arrive when the follower is silent. Once
            # a wait missed, the follower is silent (frozen, dead): wait only a
            # grace per step until its q catches up, or a frozen follower would
            # cost every step a timeout; q then ages out (safety.q_timeout).
            wait = (
                Q_SILENT_GRACE_S if self.follower_silent else 0.5 * self.cfg.loop.lockstep_timeout
            )
            deadline = time.monotonic() + wait
            while (rx is None or rx.msg.stamp < prev_t - 1e-9) and time.monotonic() < deadline:
                if self._stop.is_set():
                    break
                time.sleep(0.0002)
                rx = self.link.latest_q()
            if rx is None or rx.msg.stamp < prev_t - 1e-9:
                self.q_waits_missed += 1
                self.follower_silent = True
            else:
                self.follower_silent = False
                rx = self.link.q_as_of(prev_t) or rx
        self.q_in_halt = False
        if self.q_faults is not None:  # injected link faults (simulation only)
            sent = None if rx is None else (rx.msg.stamp, (rx.msg.q, rx.msg.halt))
            held = self.q_faults.receive(sent, now)
            if held is None or self._stale(held[0], self.cfg.safety.q_timeout, now):
                return 0.0, True
            q, self.q_in_halt = held[1]
            return q, False
        if rx is None:
            return 0.0, True
        # Age on OUR clock. In simulation the follower stamps with the shared sim
        # time, so its stamp compares with ours; on hardware each robot's monotonic
        # clock counts from its own boot, so only our receive time says how old a q
        # is (docs/link.md: staleness from Received.rx_stamp).
        stamp = rx.msg.stamp if self.conn is not None else rx.rx_stamp
        if self._stale(stamp, self.cfg.safety.q_timeout, now):
            return 0.0, True
        self.q_in_halt = rx.msg.halt
        return float(rx.msg.q), False

    def follower_alive(self) -> bool | None:
        """The follower's liveliness token as this robot sees it (None: nothing
        heard yet). A simulated ``q_cut`` hides it from ``sim_faults.lease``
        seconds into the cut, as a real cut would once the Zenoh lease expired."""
        alive = self.link.follower_alive()
        if self.q_faults is not None:
            alive = self.q_faults.follower_alive(alive, self.clock())
        return alive

    def _watch_follower(self, now: float) -> None:
        """Report liveliness changes (q staleness, not liveliness, stops us)."""
        alive = self.follower_alive()
        if alive is False and self._follower_was_alive is not False:
            self._event(now, "follower liveliness lost")
        elif alive and self._follower_was_alive is False:
            self._event(now, "follower liveliness back", level="INFO")
        self._follower_was_alive = alive

    def tick(self, prev_t: float | None = None) -> dict[str, Any]:
        """One control step; returns its diagnostics (also logged)."""
        t_start = time.perf_counter_ns()
        now = self.clock()
        stale: list[str] = []
        odo = self.motor.odometry()
        status = self.motor.status()
        if status is None or not status.connected:
            stale.append("motor")
        if odo is not None:
            self.odom_hist.append((odo.stamp, np.array([odo.x, odo.y, odo.theta])))
        q_in, q_stale = self._q_in(now, prev_t)
        # The first lockstep step has no previous step whose q could have come.
        q_stale = q_stale and not (self.cfg.loop.lockstep and prev_t is None)
        if self.cfg.robot.follower is not None:
            self._watch_follower(now)
        if self.link.estop_engaged():
            self.guard.estop = True
        else:
            self.guard.estop = False
        if self.is_leader:
            diag = self._leader_tick(now, q_in, stale)
        else:
            diag = self._follower_tick(now, q_in, stale, q_stale)
        u, w = self.guard.filter(diag["u"], diag["w"], tuple(stale))
        self.motor.command(u, w)
        diag["u"], diag["w"] = u, w
        self.latency_ns.append(time.perf_counter_ns() - t_start)
        self.ticks += 1
        if self.telemetry is not None:
            self.telemetry_rows += bool(self.telemetry.log_follower(self.cfg.robot.id, now, diag))
        return diag

    def _pose_at(self, stamp: float) -> np.ndarray | None:
        for st, pose in reversed(self.odom_hist):
            if st <= stamp + 1e-9:
                return pose
        return None

    def _follower_tick(
        self, now: float, q_in: float, stale: list[str], q_stale: bool = False
    ) -> dict[str, Any]:
        s = self.cfg.safety
        det = self.camera.latest()
        scan = self.lidar.latest()
        seen = det is not None and not self._stale(det.stamp, s.detection_timeout, now)
        if self._stale(None if scan is None else scan.stamp, s.scan_timeout, now):
            stale.append("scan")
        if not seen:
            if not self.lost:
                self._event(now, "lost predecessor: stop translating, q = 0 to the predecessor")
            self.lost = True
            # The controller sees an invalid measurement: zero, q = 0, bounds held.
            d = beta = math.nan
            rel = np.array([math.nan, math.nan])
        else:
            if self.lost:
                self._event(now, "predecessor seen again")
            self.lost = False
            rel = np.array([det.x, det.y])
            d, beta = (float(v) for v in range_bearing(rel))
        pts = np.zeros((0, 2)) if scan is None else scan.points
        cur = self._pose_at(now)
        then = None if scan is None else self._pose_at(scan.stamp)
        if len(pts) and cur is not None and then is not None:
            pts = compensate_motion(pts, then, cur)
        d_l = d_r = d_wl = d_wr = math.inf  # no scan points: no obstacle
        if seen and len(pts):
            d_l, d_r, d_wl, d_wr = obstacle_distances(
                pts, rel, self.mask_r, 0.0 if q_stale else self.rear_mask
            )
        x = ApcInput(*(float(v) for v in (d, beta, d_l, d_r, d_wl, d_wr, q_in)))
        out = apc_step(self.params, self.state, x, 1.0 / self.cfg.loop.rate_hz, SCALAR)
        self.state = out.state
        # A fault here or behind us sends q = 0 with the halt flag: a lost
        # predecessor, a stale input, a stale q from our follower (it froze,
        # died, its link is cut), or a halt our follower forwarded. Everyone
        # ahead then stops within a tick each, instead of waiting for its own
        # envelope to widen through eq. (23) (that took 2.7 s to the leader of
        # 3 robots, 5.1 s of 5).
        halt = bool(stale) or q_stale or not seen or self.q_in_halt
        q_out = 0.0 if halt else float(out.q_out)
        if out.diag["exit_d"] or out.diag["exit_b"]:
            self._event(now, "error left its envelope (clamped)", level="WARN", limit=True)
        self.link.publish_q(q_out, stamp=now, halt=halt)
        self.last_q_out = q_out
        diag = {k: float(v) for k, v in out.diag.items()}
        diag["q_out"] = q_out
        diag["halt"] = float(halt)
        return diag

    def _leader_tick(self, now: float, q_in: float, stale: list[str]) -> dict[str, Any]:
        s = self.cfg.safety
        ld = self.cfg.leader
        if ld.pose_source == "teleop":
            rx = self.link.latest_teleop()
            if rx is None or self._stale(rx.rx_stamp, ld.teleop_timeout, now):
                return {"u": 0.0, "w": 0.0, "q_in": q_in}
            return {"u": q_in * rx.msg.u, "w": rx.msg.omega, "q_in": q_in}
        if ld.pose_source == "sim":
            pose = self.pose_src.latest()
            p = None if pose is None else (pose.stamp, pose.x, pose.y, pose.theta)
        elif ld.pose_source == "external":
            rx = self.link.latest_pose_ext()
            p = None if rx is None else (rx.rx_stamp, rx.msg.x, rx.msg.y, rx.msg.theta)
        else:  # odometry
            o = self.motor.odometry()
            p = None if o is None else (o.stamp, o.x, o.y, o.theta)
        if p is None or self._stale(p[0], s.pose_timeout, now):
            stale.append("pose")
            return {"u": 0.0, "w": 0.0, "q_in": q_in}
        was_done = self.leader_state.done
        pts = None  # the leader's LiDAR, for its clearance rules (agent/control/leader.py)
        scan = self.lidar.latest() if ld.clearance_check and self.lidar is not None else None
        if scan is not None and not self._stale(scan.stamp, s.scan_timeout, now):
            cur, then = self._pose_at(now), self._pose_at(scan.stamp)
            pts = scan.points
            if len(pts) and cur is not None and then is not None:
                pts = compensate_motion(pts, then, cur)
        out = vfo_step(self.vfo, self.leader_state, np.array(p[1:]), self.waypoints, q_in, pts)
        self.leader_state = out.state
        if out.state.done and not was_done:
            self._event(now, "goal reached", level="INFO")
        return {"u": out.u, "w": out.w, "q_in": q_in, "waypoint": float(out.state.waypoint)}

    def _event(self, t: float, text: str, level: str = "WARN", limit: bool = False) -> None:
        if limit and self.events and self.events[-1].endswith(text):
            return
        self.events.append(f"{t:.2f} {text}")
        if len(self.events) > 200:
            del self.events[:100]
        if self.telemetry is not None:
            self.telemetry.log_event(self.cfg.robot.id, t, text, level)

    # -- loops ---------------------------------------------------------------

    def request_stop(self, *_: Any) -> None:
        self._stop.set()

    def run(self) -> int:
        if self.conn is not None and self.cfg.loop.lockstep:
            return self._run_lockstep()
        period = 1.0 / self.cfg.loop.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            self.tick()
            nxt += period
            delay = nxt - time.monotonic()
            if delay < -period:  # overrun: do not try to catch up
                nxt = time.monotonic()
            self._stop.wait(max(0.0, delay))
        return 0

    def _run_lockstep(self) -> int:
        step = -1
        prev_t: float | None = None
        waited = 0.0
        while not self._stop.is_set():
            # Short slices so SIGTERM/SIGINT are honoured at once.
            msg = self.conn.wait_step(step, timeout=0.1)
            if msg is None:
                waited += 0.1
                if waited >= self.cfg.loop.lockstep_timeout and self.ticks:
                    waited = 0.0
                    self.lockstep_misses += 1
                    self.motor.stop()  # no sense from the bridge: stale means zero
                continue
            waited = 0.0
            step = msg.step
            self.tick(prev_t)
            prev_t = msg.sim_time
        return 0

    # -- shutdown ------------------------------------------------------------

    def write_stats(self) -> None:
        if not self.stats_path:
            return
        lat = np.array(self.latency_ns, dtype=float) / 1e6
        stats = {
            "robot": self.cfg.robot.id,
            "ticks": self.ticks,
            "envelope_exits_d": int(self.state.exits_d),
            "envelope_exits_beta": int(self.state.exits_b),
            "q_waits_missed": self.q_waits_missed,
            "lockstep_misses": self.lockstep_misses,
            "guard_zeroed": dict(self.guard.zeroed),
            "link_counters": self.link.counters() if self.link is not None else {},
            # rows handed to the recording (the soak benchmark reads the .rrd back
            # and checks that every one of them is there)
            "telemetry": (
                {**self.telemetry.stats, "follower_rows": self.telemetry_rows}
                if self.telemetry is not None
                else {}
            ),
            "sense_counters": self.conn.counters() if self.conn is not None else {},
            "q_faults": self.q_faults.counters() if self.q_faults is not None else None,
            "tick_latency_ms": {
                "median": float(np.median(lat)) if len(lat) else None,
                "p99": float(np.percentile(lat, 99)) if len(lat) else None,
            },
            "events": self.events[-50:],
        }
        with contextlib.suppress(OSError):
            Path(self.stats_path).write_text(json.dumps(stats, indent=2))

    def close(self) -> None:
        """Motors to zero, then drivers, link, telemetry, session. Idempotent."""
        if self._closed:
            return
        self._closed = True
        for dev in (self.motor,):
            if dev is not None:
                with contextlib.suppress(Exception):
                    dev.stop()
        with contextlib.suppress(Exception):
            self.write_stats()
        for dev in (self.motor, self.lidar, self.camera, self.pose_src):
            if dev is not None:
                with contextlib.suppress(Exception):
                    dev.close()
        if self.link is not None:
            with contextlib.suppress(Exception):
                self.link.close()
        if self.conn is not None:
            with contextlib.suppress(Exception):
                self.conn.close()
        if self.telemetry is not None:
            with contextlib.suppress(Exception):
                self.telemetry.close()
            with contextlib.suppress(Exception):
                self.write_stats()  # again: the recording's counts are final only now
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()


def run_agent(cfg: RobotConfig, stats_path: str | None = None) -> int:
    """Entry point of ``platoon-agent``: run until SIGINT/SIGTERM; 0 on a clean stop.

    The signal handlers are installed before any device is opened, so a signal
    during start-up (a LiDAR spinning up, a motor board syncing) still ends in
    the orderly close: motors zeroed, STOP/CLOSE sent, session closed.
    """
    stop = threading.Event()

    def on_signal(*_: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        rt = AgentRuntime(cfg, stats_path, stop)
    except Exception as exc:
        print(f"platoon-agent: {cfg.robot.id}: cannot start: {exc}", file=sys.stderr)
        return 1
    code = 0
    try:
        code = rt.run()
    except Exception as exc:
        print(f"platoon-agent: {cfg.robot.id}: fault: {exc!r}; motors stopped", file=sys.stderr)
        code = 1
    finally:
        rt.close()
    return code
