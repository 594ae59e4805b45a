"""Sim drivers: the four driver interfaces over the sim bridge's Zenoh topics.

Why one shared :class:`SimConnection`: the bridge sends one sense message per
robot per step carrying every sensor, so one subscriber latches it and the
drivers are thin views (motor board, LiDAR, camera, pose source). The
connection is also the robot's clock in simulation (``sim_time``: the agent
never reads the wall clock there) and its metronome (``wait_step``: one control
step per sense message, so a lockstep run is reproducible from scenario and
seed).

The caller opens the zenoh.Session (drivers/ must not import the agent's link
code) and closes it after :meth:`SimConnection.close`.

Staleness: a latched scan / detection / pose keeps the sim time of the step
it came with; the agent judges age by that stamp. ``connected`` (motor status)
is judged by the wall clock on purpose: if the bridge dies, sim time stops, so
only a wall-clock watchdog can notice.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Literal

import zenoh

from drivers.base import (
    Detection,
    DriverConfigError,
    DriverIOError,
    MotorBoard,
    MotorStatus,
    Odometry,
    Pose2D,
    Scan,
    Sensor,
)
from drivers.ids import id_problem, validate_id
from drivers.latch import Latch
from drivers.sim.wire import (
    DEFAULT_SIM_PREFIX,
    MAX_CMD_OMEGA,
    MAX_CMD_U,
    CmdVelMsg,
    SenseMsg,
    SimKeys,
    decode_sense,
)


@dataclass
class SimDriverConfig:
    """The ``sim`` driver section of a robot YAML (one for all four sim drivers).

    ``connected_timeout_s``: wall seconds without a sense message after which
    the motor board reports ``connected=False`` (the guard then stops).
    ``seq_reset_s``: wall seconds of silence after which a sense message with a
    lower step is accepted (the bridge restarted a run).
    """

    type: Literal["sim"] = "sim"
    prefix: str = DEFAULT_SIM_PREFIX
    connected_timeout_s: float = 1.0
    seq_reset_s: float = 2.0

    def validate(self) -> None:
        """Raises :class:`DriverConfigError` naming the first bad field."""
        if self.type != "sim":
            raise DriverConfigError("type", "must be sim")
        if not isinstance(self.prefix, str):
            raise DriverConfigError("prefix", "must be a string")
        for chunk in self.prefix.split("/"):
            problem = id_problem(chunk)
            if problem:
                raise DriverConfigError("prefix", problem)
        for name in ("connected_timeout_s", "seq_reset_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, float | int) or not math.isfinite(v):
                raise DriverConfigError(name, "must be a finite number")
            if v <= 0:
                raise DriverConfigError(name, "must be > 0")


class SimConnection:
    """Subscribes to ``sim/<fleet>/<robot>/sense`` and publishes ``cmd_vel``.

    Latches the newest sense message (newest by step, :class:`~drivers.latch.Latch`;
    a bridge silent for ``seq_reset_s`` may start again from step 0), and
    separately the newest scan, detection, pose and odometry of the accepted
    messages (a step may carry no new scan).
    """

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        robot_id: str,
        cfg: SimDriverConfig | None = None,
    ) -> None:
        self.cfg = cfg or SimDriverConfig()
        self.cfg.validate()
        self.keys = SimKeys(fleet, self.cfg.prefix)
        self.robot_id = validate_id(robot_id, "robot_id")
        self._cond = threading.Condition()
        self._closed = False
        # Wall-clock receive times on purpose (module docstring: staleness).
        self._sense: Latch[SenseMsg] = Latch(reset_after=self.cfg.seq_reset_s)
        self._in_hand: int | None = None
        self._scan: Scan | None = None
        self._detection: Detection | None = None
        self._pose: Pose2D | None = None
        self._odom: Odometry | None = None
        self.counts = {"received": 0, "accepted": 0, "malformed": 0, "out_of_order": 0, "errors": 0}
        self._session = session
        # BLOCK, not Zenoh's default DROP: a lockstep bridge waits for every
        # command, and a command dropped under load stalls the step (how often:
        # docs/benchmarks.md "Figures behind the tests' bounds").
        self._pub = session.declare_publisher(
            self.keys.cmd_vel(self.robot_id),
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
        )
        try:
            self._sub = session.declare_subscriber(self.keys.sense(self.robot_id), self._on_sense)
        except BaseException:
            self._pub.undeclare()
            raise

    def _on_sense(self, sample: zenoh.Sample) -> None:
        """Zenoh thread: decode, order, latch, notify. Never raises."""
        try:
            outcome = self._latch(sample.payload.to_bytes())
        except Exception:
            outcome = "errors"
        with self._cond:
            self.counts["received"] += 1
            self.counts[outcome] += 1

    def _latch(self, payload: bytes) -> str:
        msg = decode_sense(payload)
        if msg is None:
            return "malformed"
        with self._cond:
            if not self._sense.offer(msg, msg.step):
                return "out_of_order"
            t = msg.sim_time
            if msg.scan is not None:
                self._scan = Scan(t, msg.scan)
            if msg.detection is not None:
                x, y, c = msg.detection
                self._detection = Detection(t, x, y, c)
            if msg.leader_pose is not None:
                self._pose = Pose2D(t, *msg.leader_pose)
            if msg.odom is not None:
                self._odom = Odometry(t, *msg.odom)
            self._cond.notify_all()
        return "accepted"

    # -- clock and lockstep ------------------------------------------------------

    def sim_time(self) -> float:
        """The sim time of the newest sense message (0.0 before the first one)."""
        msg = self._sense.value()
        return 0.0 if msg is None else msg.sim_time

    def wait_step(self, after_step: int, timeout: float) -> SenseMsg | None:
        """Block until a sense message with step > ``after_step`` is latched
        (``after_step=-1``: any), at most ``timeout`` wall seconds. Returns it and
        makes its step the one :class:`SimMotorBoard` answers; None on timeout or
        after close."""
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while not self._closed:
                msg = self._sense.value()
                if msg is not None and msg.step > after_step:
                    self._in_hand = msg.step
                    return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return None

    def latest_sense(self) -> SenseMsg | None:
        return self._sense.value()

    def step_in_hand(self) -> int | None:
        """The step a command answers: the last one ``wait_step`` returned, or
        the newest received if the loop never waited (free-running)."""
        with self._cond:
            if self._in_hand is not None:
                return self._in_hand
            msg = self._sense.value()
            return None if msg is None else msg.step

    def bridge_listening(self) -> bool:
        """Whether Zenoh knows the bridge's cmd_vel subscriber (commands put
        before that are lost: wait for it at start-up)."""
        try:
            # zenoh's stubs call matching_status a bool; it is a MatchingStatus.
            status: Any = self._pub.matching_status
            return bool(status.matching)
        except zenoh.ZError:
            return False

    def counters(self) -> dict[str, int]:
        """Sense messages received / accepted / malformed / out_of_order / errors."""
        with self._cond:
            return dict(self.counts)

    def connected(self) -> bool:
        return self._sense.fresh(self.cfg.connected_timeout_s) is not None

    # -- views for the drivers ---------------------------------------------------

    def scan(self) -> Scan | None:
        with self._cond:
            return self._scan

    def detection(self) -> Detection | None:
        with self._cond:
            return self._detection

    def pose(self) -> Pose2D | None:
        with self._cond:
            return self._pose

    def odometry(self) -> Odometry | None:
        with self._cond:
            return self._odom

    def publish_cmd_vel(self, u: float, omega: float) -> CmdVelMsg | None:
        """Publish a command for the step in hand; None if no step yet or closed.

        Raises :class:`DriverIOError` if the session fails under us (not closed by us).
        """
        step = self.step_in_hand()
        if step is None or self._closed:
            return None
        msg = CmdVelMsg(step, self.sim_time(), u, omega)
        try:
            self._pub.put(msg.encode())
        except zenoh.ZError as exc:
            if self._closed:
                return None
            raise DriverIOError(f"cmd_vel put failed: {exc}") from exc
        return msg

    def close(self) -> None:
        """Undeclare subscriber and publisher (the caller closes the session). Idempotent."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        for entity in (self._sub, self._pub):
            with contextlib.suppress(Exception):  # go on: the session close undeclares too
                entity.undeclare()


def _clean(u: float, omega: float) -> tuple[float, float, str]:
    """Nothing non-finite or out of the wire's range reaches the (sim) motor."""
    try:
        u, omega = float(u), float(omega)
    except (TypeError, ValueError):
        return 0.0, 0.0, "non-numeric command"
    if not (math.isfinite(u) and math.isfinite(omega)):
        return 0.0, 0.0, "non-finite command"
    if abs(u) > MAX_CMD_U or abs(omega) > MAX_CMD_OMEGA:
        return 0.0, 0.0, "command out of range"
    return u, omega, ""


class SimMotorBoard(MotorBoard):
    """Publishes ``cmd_vel`` answering the current step; odometry from the sense message.

    Commands count only between :meth:`start` and :meth:`close`; closing sends zero.
    """

    config_type = SimDriverConfig

    def __init__(self, conn: SimConnection) -> None:
        self.conn = conn
        self._fault = ""
        self._lock = threading.Lock()

    def command(self, u: float, omega: float) -> None:
        """A bad command (NaN, inf, out of range) is replaced by zero and reported
        as a fault in :meth:`status`; the guard should never send one."""
        with self._lock:
            if self.closed or not self.started:
                return
            u, omega, fault = _clean(u, omega)
            if fault:
                self._fault = fault
        self.conn.publish_cmd_vel(u, omega)

    def stop(self) -> None:
        """Zero at once (the bridge holds the last command until the next one)."""
        self.conn.publish_cmd_vel(0.0, 0.0)

    def _shutdown(self) -> None:
        self.conn.publish_cmd_vel(0.0, 0.0)

    def odometry(self) -> Odometry | None:
        return self.conn.odometry()

    def status(self) -> MotorStatus | None:
        connected = self.conn.connected()
        with self._lock:
            fault = self._fault or ("" if connected else "no sense messages")
            enabled = self.started and not self.closed
        return MotorStatus(self.conn.sim_time(), connected, motors_enabled=enabled, fault=fault)


class SimLidar(Sensor[Scan]):
    """The bridge's ray-cast scan (a new one only on steps that carry one)."""

    config_type = SimDriverConfig

    def __init__(self, conn: SimConnection) -> None:
        self.conn = conn

    def latest(self) -> Scan | None:
        return self.conn.scan()


class SimCamera(Sensor[Detection]):
    """The bridge's predecessor detection (FOV, occlusion applied there).

    Returns the last *visible* detection with its sim-time stamp; the agent
    ages it out, as it would a hardware camera's.
    """

    config_type = SimDriverConfig

    def __init__(self, conn: SimConnection) -> None:
        self.conn = conn

    def latest(self) -> Detection | None:
        return self.conn.detection()


class SimPose(Sensor[Pose2D]):
    """The leader's world pose from the bridge (sent to the leader only)."""

    config_type = SimDriverConfig

    def __init__(self, conn: SimConnection) -> None:
        self.conn = conn

    def latest(self) -> Pose2D | None:
        return self.conn.pose()
