"""The three driver interfaces the agent sees, and the measurements they carry.

Every implementation (hardware or simulated) owns its own I/O thread where it
needs one, time-stamps what it reads with the clock it was given, and never
blocks the control loop: ``latest()`` returns the newest value or ``None``.

Frames: the robot's body frame, x forward, y to the left, angles
counter-clockwise, metres and radians, SI velocities.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

Clock = Callable[[], float]
"""A zero-argument callable returning seconds. Hardware: ``time.monotonic``."""


def monotonic_clock() -> float:
    """Default clock for hardware drivers."""
    return time.monotonic()


@dataclass(frozen=True)
class Odometry:
    """Dead-reckoned pose and measured velocity from the motor board."""

    stamp: float
    x: float
    y: float
    theta: float
    u: float
    omega: float


@dataclass(frozen=True)
class MotorStatus:
    """Health of the motor board. ``connected`` False means: treat as unsafe."""

    stamp: float
    connected: bool
    motors_enabled: bool = False
    estop: bool = False
    battery_v: float = float("nan")
    stall_left: bool = False
    stall_right: bool = False
    fault: str = ""


@dataclass(frozen=True)
class Scan:
    """One full sweep of a range sensor: obstacle points in the body frame.

    ``points`` has shape (N, 2), metres, float64; returns with no echo are
    omitted, so N may be 0.
    """

    stamp: float
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass(frozen=True)
class Detection:
    """The predecessor's position in the follower's body frame.

    ``confidence`` is in [0, 1]; 0 is never produced (no detection is ``None``).
    """

    stamp: float
    x: float
    y: float
    confidence: float = 1.0


@dataclass(frozen=True)
class Pose2D:
    """A pose in the world frame (only the leader may know one)."""

    stamp: float
    x: float
    y: float
    theta: float


class MotorBoard(ABC):
    """A differential-drive base commanded in (u, omega).

    Only the agent's safety guard calls :meth:`command`. :meth:`stop` latches
    zero at once (robots that resume their last setpoint after a watchdog stop
    need the client to hold zero itself); :meth:`close` stops and releases the
    device and must be safe to call twice and from any exit path.
    """

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def command(self, u: float, omega: float) -> None: ...

    @abstractmethod
    def stop(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def odometry(self) -> Odometry | None: ...

    @abstractmethod
    def status(self) -> MotorStatus | None: ...


class RangeSensor(ABC):
    """A 2D range sensor (LiDAR) producing full scans."""

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def latest(self) -> Scan | None: ...

    @abstractmethod
    def close(self) -> None: ...


class PredecessorSensor(ABC):
    """Detects the robot ahead (camera + ball tracker, or the sim)."""

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def latest(self) -> Detection | None: ...

    @abstractmethod
    def close(self) -> None: ...


class PoseSource(ABC):
    """The leader's localisation: odometry, an external system, or the sim."""

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def latest(self) -> Pose2D | None: ...

    @abstractmethod
    def close(self) -> None: ...
