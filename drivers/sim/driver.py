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
from typing import Literal

import zenoh

from drivers.base import (
    Detection,
    MotorBoard,
    MotorStatus,
    Odometry,
    Pose2D,
    PoseSource,
    PredecessorSensor,
    RangeSensor,
    Scan,
)
from drivers.ids import validate_id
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
        if self.type != "sim":
            raise ValueError("type: must be sim")
        try:
            for chunk in self.prefix.split("/"):
                validate_id(chunk, "prefix")
        except (ValueError, AttributeError) as exc:
            raise ValueError(f"prefix: {exc}") from None
        for name in ("connected_timeout_s", "seq_reset_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, float | int) or not math.isfinite(v):
                raise ValueError(f"{name}: must be a finite number")
            if v <= 0:
                raise ValueError(f"{name}: must be > 0")


class SimConnection:
    """Subscribes to ``sim/<fleet>/<robot>/sense`` and publishes ``cmd_vel``.

    Latches the newest sense message (newest by step), and separately the
    newest scan, detection and pose (a step may carry no new scan).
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
        self._sense: SenseMsg | None = None
        self._rx_wall: float | None = None
        self._in_hand: int | None = None
        self._scan: Scan | None = None
        self._detection: Detection | None = None
        self._pose: Pose2D | None = None
        self._odom: Odometry | None = None
        self.counts = {"received": 0, "accepted": 0, "malformed": 0, "out_of_order": 0, "errors": 0}
        self._session = session
        # BLOCK, not Zenoh's default DROP: a lockstep bridge waits for every
        # command, and a command dropped under load stalls the step (measured:
        # one in a few thousand on a loaded 2-core machine).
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
        now = time.monotonic()
        with self._cond:
            last = self._sense
            if (
                last is not None
                and msg.step <= last.step
                and self._rx_wall is not None
                and now - self._rx_wall <= self.cfg.seq_reset_s
            ):
                return "out_of_order"
            self._sense = msg
            self._rx_wall = now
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
        with self._cond:
            return 0.0 if self._sense is None else self._sense.sim_time

    def wait_step(self, after_step: int, timeout: float) -> SenseMsg | None:
        """Block until a sense message with step > ``after_step`` is latched
        (``after_step=-1``: any), at most ``timeout`` wall seconds. Returns it and
        makes its step the one :class:`SimMotorBoard` answers; None on timeout or
        after close."""
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while not self._closed:
                msg = self._sense
                if msg is not None and msg.step > after_step:
                    self._in_hand = msg.step
                    return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return None

    def latest_sense(self) -> SenseMsg | None:
        with self._cond:
            return self._sense

    def step_in_hand(self) -> int | None:
        """The step a command answers: the last one ``wait_step`` returned, or
        the newest received if the loop never waited (free-running)."""
        with self._cond:
            if self._in_hand is not None:
                return self._in_hand
            return None if self._sense is None else self._sense.step

    def bridge_listening(self) -> bool:
        """Whether Zenoh knows the bridge's cmd_vel subscriber (commands put
        before that are lost: wait for it at start-up)."""
        try:
            return bool(self._pub.matching_status.matching)
        except zenoh.ZError:
            return False

    def counters(self) -> dict[str, int]:
        """Sense messages received / accepted / malformed / out_of_order / errors."""
        with self._cond:
            return dict(self.counts)

    def connected(self) -> bool:
        with self._cond:
            rx = self._rx_wall
        return rx is not None and time.monotonic() - rx <= self.cfg.connected_timeout_s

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
        """Publish a command for the step in hand; None if no step yet or closed."""
        step = self.step_in_hand()
        if step is None or self._closed:
            return None
        msg = CmdVelMsg(step, self.sim_time(), u, omega)
        try:
            self._pub.put(msg.encode())
        except zenoh.ZError:
            if self._closed:
                return None
            raise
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
    """Publishes ``cmd_vel`` answering the current step; odometry from the sense message."""

    def __init__(self, conn: SimConnection) -> None:
        self.conn = conn
        self._started = False
        self._closed = False
        self._fault = ""
        self._lock = threading.Lock()

    def start(self) -> None:
        with self._lock:
            self._started = not self._closed

    def command(self, u: float, omega: float) -> None:
        """A bad command (NaN, inf, out of range) is replaced by zero and reported
        as a fault in :meth:`status`; the guard should never send one."""
        with self._lock:
            if self._closed or not self._started:
                return
            u, omega, fault = _clean(u, omega)
            if fault:
                self._fault = fault
        self.conn.publish_cmd_vel(u, omega)

    def stop(self) -> None:
        """Zero at once (the bridge holds the last command until the next one)."""
        self.conn.publish_cmd_vel(0.0, 0.0)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._started = False
        self.conn.publish_cmd_vel(0.0, 0.0)

    def odometry(self) -> Odometry | None:
        return self.conn.odometry()

    def status(self) -> MotorStatus | None:
        connected = self.conn.connected()
        with self._lock:
            fault = self._fault or ("" if connected else "no sense messages")
            enabled = self._started and not self._closed
        return MotorStatus(self.conn.sim_time(), connected, motors_enabled=enabled, fault=fault)


class SimLidar(RangeSensor):
    """The bridge's ray-cast scan (a new one only on steps that carry one)."""

    def __init__(self, conn: SimConnection) -> None:
        self.conn = conn

    def start(self) -> None:
        pass

    def latest(self) -> Scan | None:
        return self.conn.scan()

    def close(self) -> None:
        pass


class SimCamera(PredecessorSensor):
    """The bridge's predecessor detection (FOV, occlusion applied there).

    Returns the last *visible* detection with its sim-time stamp; the agent
    ages it out, as it would a hardware camera's.
    """

    def __init__(self, conn: SimConnection) -> None:
        self.conn = conn

    def start(self) -> None:
        pass

    def latest(self) -> Detection | None:
        return self.conn.detection()

    def close(self) -> None:
        pass


class SimPose(PoseSource):
    """The leader's world pose from the bridge (sent to the leader only)."""

    def __init__(self, conn: SimConnection) -> None:
        self.conn = conn

    def start(self) -> None:
        pass

    def latest(self) -> Pose2D | None:
        return self.conn.pose()

    def close(self) -> None:
        pass
