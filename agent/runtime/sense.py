"""The I/O side of a tick: read every device and the link into one :class:`TickInputs`.

Why separate from :func:`agent.runtime.tick.decide`: everything here touches
a clock, a driver or the link (and, in lockstep, waits for the follower's q),
so it is where timing lives; ``decide`` then works on a frozen snapshot.

What the link's faults leave of the follower's q is decided by a
:class:`QLinkFilter` the runtime is given: :class:`PerfectLink` on a robot,
:class:`drivers.sim.faults.QFaultFilter` in a simulation with ``sim_faults``
(docs/safety.md, "Link faults on q"). The reader never branches on which.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from agent.link.wire import QMsg
from agent.runtime.tick import FollowerQ, Teleop, TickInputs, TickState
from drivers.base import Detection, MotorBoard, Pose2D, PredecessorSensor, RangeSensor, Scan

Q_SILENT_GRACE_S = 0.02
"""Lockstep: wall seconds to wait each step for a follower whose q missed a step."""

STAMP_EPS = 1e-9


class ReceivedQ(Protocol):
    """A q as the link latched it (:class:`agent.link.link.Received` of a QMsg)."""

    @property
    def msg(self) -> QMsg: ...
    @property
    def rx_stamp(self) -> float: ...


class FollowerLink(Protocol):
    """What the runtime reads from the link about its follower."""

    def latest_q(self) -> ReceivedQ | None: ...
    def q_as_of(self, stamp: float) -> ReceivedQ | None: ...
    def follower_alive(self) -> bool | None: ...
    def follower_removed(self) -> bool: ...
    def estop_engaged(self) -> bool: ...


class QLinkFilter(Protocol):
    """What the link's faults leave of the follower's q, on the receiving side.

    ``receive((stamp, value) | None, now)`` gets the newest message the link
    holds and returns the one this robot holds once the faults acted (the
    value passes through untouched); ``follower_alive`` likewise for the
    follower's liveliness. ``counters()``: None when nothing is injected.
    """

    clock_skew: float
    """Our clock minus the follower's (s): 0 on a robot; a simulation's
    ``realism.clock`` offsets. The lockstep wait converts by it."""

    def receive(self, msg: tuple[float, Any] | None, now: float) -> tuple[float, Any] | None: ...
    def follower_alive(self, alive: bool | None, now: float) -> bool | None: ...
    def counters(self) -> dict[str, int] | None: ...


class PerfectLink:
    """A robot's link as it is: no injected faults."""

    clock_skew = 0.0

    def receive(self, msg: tuple[float, Any] | None, now: float) -> tuple[float, Any] | None:
        return msg

    def follower_alive(self, alive: bool | None, now: float) -> bool | None:
        return alive

    def counters(self) -> dict[str, int] | None:
        return None


@dataclass(frozen=True)
class QReading:
    q: FollowerQ | None
    waived: bool
    alive: bool | None


class FollowerQReader:
    """The q from our follower, with the lockstep wait for the previous step's q.

    Lockstep: wait (bounded) for the follower's q of the previous step, then
    take exactly that one (the follower may already be a step ahead). Half
    the lockstep timeout: the bridge waits that long for OUR command, which
    must still arrive when the follower is silent. Once a wait missed, the
    follower is silent (frozen, dead): wait only :data:`Q_SILENT_GRACE_S` per
    step until its q catches up, or a frozen follower would cost every step a
    timeout; q then ages out (``safety.q_timeout``).
    """

    def __init__(
        self,
        link: FollowerLink,
        faults: QLinkFilter,
        *,
        age_by_sender_stamp: bool,
        lockstep_wait_s: float,
        stop: threading.Event,
    ) -> None:
        self.link = link
        self.faults = faults
        self.age_by_sender_stamp = age_by_sender_stamp
        """Simulation: every robot stamps with the shared sim time, so the
        sender's stamp compares with ours. Hardware: each robot's monotonic
        clock counts from its own boot, so only our receive time says how old
        a q is (docs/link.md: staleness from Received.rx_stamp)."""
        self.lockstep_wait_s = lockstep_wait_s
        self.stop = stop
        self.q_waits_missed = 0
        self.follower_silent = False
        self.last_wait_s = 0.0
        """The wait budget the last lockstep read was given (the full wait, or the
        grace once the follower is silent): what a test checks, not a stopwatch."""

    def _wait(self, prev_t: float) -> ReceivedQ | None:
        # the follower stamps its q of the previous step on ITS clock: with the
        # simulated clock offsets (realism.clock) that is prev_t - skew, which
        # may lie more than a step behind ours; waiting for our prev_t there
        # would wait for a step the lockstep bridge never sends, and then take
        # whichever q the race left (an idle-vs-loaded CI run differed)
        want = prev_t - self.faults.clock_skew
        rx = self.link.latest_q()
        wait = Q_SILENT_GRACE_S if self.follower_silent else self.lockstep_wait_s
        self.last_wait_s = wait
        deadline = time.monotonic() + wait
        while (rx is None or rx.msg.stamp < want - STAMP_EPS) and time.monotonic() < deadline:
            if self.stop.is_set():
                break
            time.sleep(0.0002)
            rx = self.link.latest_q()
        if rx is None or rx.msg.stamp < want - STAMP_EPS:
            self.q_waits_missed += 1
            self.follower_silent = True
            return rx
        self.follower_silent = False
        return self.link.q_as_of(want) or rx

    def read(self, now: float, prev_t: float | None) -> QReading:
        """``prev_t``: the previous lockstep step's sim time (None: do not wait)."""
        if self.link.follower_removed():
            # an operator removed our dead follower: we run as the last robot
            q = None
            waived = True
        else:
            rx = self.link.latest_q() if prev_t is None else self._wait(prev_t)
            sent = None
            if rx is not None:
                stamp = rx.msg.stamp if self.age_by_sender_stamp else rx.rx_stamp
                sent = (stamp, (float(rx.msg.q), bool(rx.msg.halt)))
            held = self.faults.receive(sent, now)
            q = None if held is None else FollowerQ(held[1][0], held[1][1], now - held[0])
            waived = False
        alive = self.faults.follower_alive(self.link.follower_alive(), now)
        return QReading(q, waived, alive)

    def counters(self) -> dict[str, int] | None:
        return self.faults.counters()


class LastRobot:
    """No follower: q_in is 1, nothing to wait for."""

    q_waits_missed = 0

    def read(self, now: float, prev_t: float | None) -> QReading:
        return QReading(None, True, None)

    def counters(self) -> dict[str, int] | None:
        return None


class QReader(Protocol):
    q_waits_missed: int

    def read(self, now: float, prev_t: float | None) -> QReading: ...
    def counters(self) -> dict[str, int] | None: ...


@dataclass(frozen=True)
class RoleReadings:
    detection: Detection | None = None
    scan: Scan | None = None
    pose: Pose2D | None = None
    teleop: Teleop | None = None


class FollowerDevices:
    """A follower's camera (the predecessor) and range sensor."""

    def __init__(self, camera: PredecessorSensor, lidar: RangeSensor) -> None:
        self.camera = camera
        self.lidar = lidar

    def read(self) -> RoleReadings:
        return RoleReadings(detection=self.camera.latest(), scan=self.lidar.latest())


class LeaderPose:
    """A leader's localisation (``pose_source`` sim, external or odometry), and
    its LiDAR when it has one for its clearance rules (agent/control/leader.py)."""

    def __init__(
        self, latest: Callable[[], Pose2D | None], lidar: RangeSensor | None = None
    ) -> None:
        self.latest = latest
        self.lidar = lidar

    def read(self) -> RoleReadings:
        scan = None if self.lidar is None else self.lidar.latest()
        return RoleReadings(pose=self.latest(), scan=scan)


class LeaderTeleop:
    """A tele-operated leader: the operator's newest command from the link."""

    def __init__(self, latest: Callable[[], Teleop | None]) -> None:
        self.latest = latest

    def read(self) -> RoleReadings:
        return RoleReadings(teleop=self.latest())


class RoleSensors(Protocol):
    def read(self) -> RoleReadings: ...


class Sensors:
    """Reads the motor board, the follower's q, the e-stop and the role's
    devices into one :class:`TickInputs`, in the order the loop always did:
    clock, odometry and motor status, q (the lockstep wait), liveliness,
    e-stop, then the camera and scan (or the leader's pose / teleop)."""

    def __init__(
        self,
        clock: Callable[[], float],
        motor: MotorBoard,
        q: QReader,
        estop_engaged: Callable[[], bool],
        role: RoleSensors,
    ) -> None:
        self.clock = clock
        self.motor = motor
        self.q = q
        self.estop_engaged = estop_engaged
        self.role = role

    def sense(self, state: TickState, prev_t: float | None, q_due: bool) -> TickInputs:
        now = self.clock()
        odo = self.motor.odometry()
        status = self.motor.status()
        q = self.q.read(now, prev_t)
        estop = self.estop_engaged()
        r = self.role.read()
        return TickInputs(
            now=now,
            state=state,
            motor_connected=status is not None and status.connected,
            odometry=odo,
            estop=estop,
            q=q.q,
            q_waived=q.waived,
            q_due=q_due,
            follower_alive=q.alive,
            detection=r.detection,
            scan=r.scan,
            pose=r.pose,
            teleop=r.teleop,
        )
