"""One robot's process, assembled: sense -> decide -> act, on a scheduler.

Every tick (docs/architecture.md, docs/safety.md):

1. :class:`agent.runtime.sense.Sensors` reads the robot's clock, odometry,
   motor status, the follower's q (in lockstep: the previous step's, waited
   for), the e-stop and the camera and scan (the leader: its pose or the
   operator's command) into one frozen :class:`~agent.runtime.tick.TickInputs`;
2. :func:`agent.runtime.tick.decide` (pure) judges staleness, runs the APC
   follower or the VFO leader and the guard, and returns a
   :class:`~agent.runtime.tick.TickRecord`;
3. :class:`agent.runtime.act.Actuator` publishes q to the predecessor and
   sends the guarded command to the motors, then logs.

:mod:`agent.runtime.scheduler` runs ticks at ``loop.rate_hz`` or, in a
lockstep simulation, once per sense message of the sim bridge.

Resources (the Zenoh session, the sim connection, each driver, the link,
telemetry) are opened into one :class:`contextlib.ExitStack`, each registered
for closing as soon as it exists: a failure half-way through start-up closes
what was opened, nothing is Optional, and :meth:`AgentRuntime.close` is one
call that stops the motors first and then closes everything in reverse.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agent.core.config import RobotConfig
from agent.core.sections import build_section, driver_class, load_driver_config
from agent.core.stop_signals import set_on_signals
from agent.replay.recorder import open_recorder
from agent.runtime.act import Actuator, NullTelemetry, TelemetryWriter, TickCounters
from agent.runtime.scheduler import LockstepScheduler, PeriodicScheduler, Scheduler
from agent.runtime.sense import (
    FollowerDevices,
    FollowerQReader,
    LastRobot,
    LeaderPose,
    LeaderTeleop,
    PerfectLink,
    QLinkFilter,
    QReader,
    RoleSensors,
    Sensors,
)
from agent.runtime.tick import Policy, Teleop, TickRecord, TickState, decide
from drivers.base import MotorBoard, Pose2D

log = logging.getLogger(__name__)


def _quietly(what: str, fn: Callable[[], object]) -> Callable[[], None]:
    """A close step that never raises: one device failing to close must not keep
    the others (or the session) open, nor hide the exception that ended the run."""

    def run() -> None:
        try:
            fn()
        except Exception as exc:
            log.warning("close %s: %r", what, exc)

    return run


class AgentRuntime:
    """Owns a robot's session, link, drivers, telemetry and controller state."""

    def __init__(
        self, cfg: RobotConfig, stats_path: str | None = None, stop: threading.Event | None = None
    ) -> None:
        self.cfg = cfg
        self.stats_path = stats_path
        self._stop = stop if stop is not None else threading.Event()
        self.policy = Policy.from_config(cfg)
        self.state = TickState.initial(self.policy)
        self.counters = TickCounters()
        self._built = False
        with contextlib.ExitStack() as stack:
            self._open(stack)
            self._built = True
            self._resources = stack.pop_all()

    # -- construction ------------------------------------------------------

    def _open(self, stack: contextlib.ExitStack) -> None:
        """Open every resource in order; ``stack`` closes them in reverse."""
        import zenoh

        from agent.link.link import Link, make_zenoh_config

        cfg = self.cfg
        rid = cfg.robot.id
        link_cfg = build_section(cfg, "link")
        session = zenoh.open(make_zenoh_config(link_cfg))
        stack.callback(_quietly("session", session.close))
        # After the telemetry's close: the recording's counts are final only then.
        stack.callback(_quietly("stats", self._write_stats_if_built))
        self.telemetry = self._open_telemetry()
        stack.callback(_quietly("telemetry", self.telemetry.close))
        self.recorder = open_recorder(cfg)
        stack.callback(_quietly("recorder", self.recorder.close))

        need = self._needed_drivers()
        drivers = cfg.drivers
        sim = [s for s in need if drivers[s].get("type") == "sim"]
        conn = None
        if sim:
            from drivers.sim.driver import SimConnection

            sim_cfg = load_driver_config(sim[0], drivers[sim[0]], f"drivers.{sim[0]}")
            conn = SimConnection(session, cfg.robot.fleet, rid, sim_cfg)
            stack.callback(_quietly("sim connection", conn.close))
        self.clock: Callable[[], float] = conn.sim_time if conn is not None else time.monotonic
        """Sim time in simulation (an agent never reads the wall clock there)."""
        self._sense_counters: Callable[[], dict[str, int]] = (
            conn.counters if conn is not None else dict
        )

        devices: dict[str, Any] = {}
        # The motor board opens last, so it is the first device closed (zeroed
        # before anything else) when a later step of the start-up fails.
        for section in sorted(need, key=lambda s: s == "motor"):
            kind = drivers[section]["type"]
            cls = driver_class(section, kind)
            if kind == "sim":
                dev = cls(conn)
            else:
                dcfg = load_driver_config(section, drivers[section], f"drivers.{section}")
                dev = cls(dcfg, **self._camera_picture(section, kind))
            # Registered before start(): a driver that fails half-way through
            # its start (a port opened, the motor board synced) is closed too.
            stack.callback(_quietly(f"drivers.{section}", dev.close))
            dev.start()
            devices[section] = dev
            if section == "motor":  # a failed start: zero the wheels first
                stack.callback(_quietly("motor stop", dev.stop))
        motor: MotorBoard = devices["motor"]

        link = Link(
            link_cfg,
            cfg.robot.fleet,
            rid,
            cfg.robot.follower,
            clock=self.clock,
            session=session,
            teleop=cfg.leader.pose_source == "teleop",
            pose_ext=cfg.leader.pose_source == "external",
        )
        stack.callback(_quietly("link", link.close))
        self.link = link
        from agent.link.robot_data import RobotDataPublisher

        self.robot_data = RobotDataPublisher(
            session, link.keys, rid, link_cfg.odom_hz, link_cfg.scan_hz
        )
        stack.callback(_quietly("robot data", self.robot_data.close))

        q: QReader = LastRobot()
        if cfg.robot.follower is not None:
            q = FollowerQReader(
                link,
                self._q_link_filter(),
                age_by_sender_stamp=conn is not None,
                lockstep_wait_s=0.5 * cfg.loop.lockstep_timeout,
                stop=self._stop,
            )
        self.q = q
        self.sensors = Sensors(self.clock, motor, q, link.estop_engaged, self._role(devices))
        mode = "lead" if self.policy.role == "leader" else "follow"
        self.actuator = Actuator(
            rid, motor, link, self.telemetry, self.counters, mode, self.robot_data
        )
        self.scheduler: Scheduler = (
            LockstepScheduler(conn, cfg.loop.lockstep_timeout, motor.stop)
            if conn is not None and cfg.loop.lockstep
            else PeriodicScheduler(cfg.loop.rate_hz)
        )
        stack.callback(_quietly("stats", self._write_stats_if_built))
        stack.callback(_quietly("motor stop", motor.stop))  # first of all on close

    def _camera_picture(self, section: str, kind: str) -> dict[str, Any]:
        """The ball camera's processed frames into the telemetry, at its
        ``image_rate_hz`` (agent.telemetry.camera); nothing for other drivers."""
        hook_for = getattr(self.telemetry, "camera_frame_hook", None)  # NullTelemetry: none
        if section != "camera" or kind != "ball" or hook_for is None:
            return {}
        hook = hook_for(self.cfg.robot.id)
        return {} if hook is None else {"frame_hook": hook}

    def _needed_drivers(self) -> list[str]:
        cfg = self.cfg
        if cfg.robot.role != "leader":
            need = ["motor", "lidar", "camera"]
        elif cfg.leader.pose_source == "sim":
            need = ["motor", "pose"]
        else:
            need = ["motor"]
        if cfg.robot.role == "leader" and cfg.leader.clearance_check and "lidar" in cfg.drivers:
            need.append("lidar")  # optional: the leader's clearance rules use it
        for section in need:
            if section not in cfg.drivers:
                raise RuntimeError(f"drivers.{section}: missing (needed by a {cfg.robot.role})")
        return need

    def _q_link_filter(self) -> QLinkFilter:
        """The link's faults on our follower's q: none on a robot; in a simulation
        with ``sim_faults`` (refused with hardware drivers) the simulator's filter."""
        if not self.cfg.sim_faults or self.cfg.robot.follower is None:
            return PerfectLink()
        from drivers.sim.faults import QFaultFilter

        return QFaultFilter(build_section(self.cfg, "sim_faults"), self.cfg.robot.follower)

    def _role(self, devices: dict[str, Any]) -> RoleSensors:
        """What the robot's role reads besides the motor board and q."""
        if self.cfg.robot.role != "leader":
            return FollowerDevices(devices["camera"], devices["lidar"])
        source = self.cfg.leader.pose_source
        link = self.link
        if source == "teleop":

            def teleop() -> Teleop | None:
                rx = link.latest_teleop()
                return None if rx is None else Teleop(rx.rx_stamp, rx.msg.u, rx.msg.omega)

            return LeaderTeleop(teleop)
        if source == "sim":
            return LeaderPose(devices["pose"].latest, devices.get("lidar"))
        if source == "external":

            def external() -> Pose2D | None:
                rx = link.latest_pose_ext()
                if rx is None:
                    return None
                return Pose2D(rx.rx_stamp, rx.msg.x, rx.msg.y, rx.msg.theta)

            return LeaderPose(external, devices.get("lidar"))
        motor: MotorBoard = devices["motor"]

        def odometry() -> Pose2D | None:
            o = motor.odometry()
            return None if o is None else Pose2D(o.stamp, o.x, o.y, o.theta)

        return LeaderPose(odometry, devices.get("lidar"))

    def _open_telemetry(self) -> TelemetryWriter:
        if self.cfg.telemetry:
            tcfg = build_section(self.cfg, "telemetry")
            if tcfg.enabled and tcfg.sink != "none":
                from agent.telemetry.rrd import Telemetry

                return Telemetry(tcfg)
        return NullTelemetry()  # and Rerun is never imported

    # -- one tick ----------------------------------------------------------

    def tick(self, prev_t: float | None = None) -> TickRecord:
        """One control step: sense, decide, act; returns what was decided."""
        t_start = time.perf_counter_ns()
        # The first lockstep step has no previous step whose q could have come.
        q_due = not (self.scheduler.lockstep and prev_t is None)
        x = self.sensors.sense(self.state, prev_t, q_due)
        r = decide(self.policy, x)
        self.actuator.act(x, r)
        self.recorder.record(x, r)
        self.counters.latency_ns.append(time.perf_counter_ns() - t_start)
        self.state = r.state
        self.actuator.report(x, r)
        return r

    # -- loops ---------------------------------------------------------------

    def request_stop(self, *_: Any) -> None:
        self._stop.set()

    def run(self) -> int:
        return self.scheduler.run(self.tick, self._stop)

    # -- shutdown ------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """What ``--stats-out`` holds (``platoon-sim`` merges it into its summary)."""
        c = self.counters
        lat = np.array(c.latency_ns, dtype=float) / 1e6
        tel = self.telemetry
        return {
            "robot": self.cfg.robot.id,
            "ticks": c.ticks,
            "envelope_exits_d": int(self.state.apc.exits_d),
            "envelope_exits_beta": int(self.state.apc.exits_b),
            "q_waits_missed": self.q.q_waits_missed,
            "lockstep_misses": self.scheduler.misses,
            "guard_zeroed": dict(c.guard_zeroed),
            "link_counters": self.link.counters(),
            "robot_data": self.robot_data.counters(),
            # rows handed to the recording (the soak benchmark reads the .rrd back
            # and checks that every one of them is there)
            "telemetry": (
                {**tel.stats, "follower_rows": c.telemetry_rows}
                if not isinstance(tel, NullTelemetry)
                else {}
            ),
            "sense_counters": self._sense_counters(),
            "recorder": self.recorder.counters(),
            "q_faults": self.q.counters(),
            "tick_latency_ms": {
                "median": float(np.median(lat)) if len(lat) else None,
                "p99": float(np.percentile(lat, 99)) if len(lat) else None,
            },
            "events": c.events[-50:],
        }

    def write_stats(self) -> None:
        if not self.stats_path:
            return
        from agent.core.files import write_atomic

        try:  # atomically: a full disk leaves no empty stats file
            write_atomic(Path(self.stats_path), json.dumps(self.stats(), indent=2))
        except OSError as exc:
            with contextlib.suppress(OSError):
                print(f"platoon-agent: {self.stats_path}: {exc.strerror}", file=sys.stderr)

    def _write_stats_if_built(self) -> None:
        if self._built:
            self.write_stats()

    def close(self) -> None:
        """Motors to zero, stats, then link, drivers, telemetry, stats again,
        session. Idempotent; never raises."""
        self._resources.close()


def run_agent(cfg: RobotConfig, stats_path: str | None = None) -> int:
    """Entry point of ``platoon-agent``: run until SIGINT/SIGTERM; 0 on a clean stop.

    The signal handlers are installed before any device is opened, so a signal
    during start-up (a LiDAR spinning up, a motor board syncing) still ends in
    the orderly close: motors zeroed, STOP/CLOSE sent, session closed.
    """
    stop = threading.Event()
    set_on_signals(stop)  # SIGTERM, SIGINT; a handler that takes no lock (see there)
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
