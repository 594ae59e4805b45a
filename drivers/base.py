"""What every driver shares: its life cycle, its errors, and the measurements it carries.

Every implementation (hardware or simulated) owns its own I/O thread where it
needs one, time-stamps what it reads with the clock it was given, and never
blocks the control loop: ``latest()`` returns the newest value or ``None``.

Why one base class: the agent opens every device the same way (``start()``,
or ``with driver:``) and must be able to close any of them from any exit path
(a signal handler, a failed start, a ``finally``) without knowing what it is,
so :meth:`Driver.close` is idempotent once, here, and a driver only supplies
the device-specific :meth:`Driver._open` / :meth:`Driver._shutdown`.

Why one error hierarchy: a caller (the runtime, a probe) reacts to the *kind*
of failure, not to the device: a device that never came up
(:class:`DriverInitError`), one lost while running (:class:`DriverIOError`),
one that did not answer in time (:class:`DriverTimeoutError`), or a bad
configuration field (:class:`DriverConfigError`, which names the field as an
attribute so nobody has to parse it back out of the message).

Frames: the robot's body frame, x forward, y to the left, angles
counter-clockwise, metres and radians, SI velocities.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Generic, Protocol, Self, TypeVar

import numpy as np

Clock = Callable[[], float]
"""A zero-argument callable returning seconds. Hardware: ``time.monotonic``."""


def monotonic_clock() -> float:
    """Default clock for hardware drivers."""
    return time.monotonic()


# ---------------------------------------------------------------------- errors


class DriverError(Exception):
    """Base of every error a driver raises on purpose; the message is one line."""


class DriverInitError(DriverError):
    """The device could not be opened or did not complete its handshake.

    :meth:`Driver.start` raises only this kind (any other driver error during
    start-up is its ``__cause__``); the driver is closed by then.
    """


class DriverIOError(DriverError):
    """The device was working and the link to it was lost (read/write failed, reset)."""


class DriverTimeoutError(DriverError, TimeoutError):
    """The device did not answer within its deadline."""


class DriverConfigError(DriverError, ValueError):
    """A field of a driver's config section is invalid.

    ``field`` is the path inside the section (``port``, ``detector.hsv_ranges``),
    ``reason`` what is wrong with it. A ``ValueError`` too, so code that checks
    configs generically keeps working; ``str()`` is ``"field: reason"``.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")

    def within(self, prefix: str) -> DriverConfigError:
        """The same error, located inside a nested section ``prefix``."""
        return DriverConfigError(f"{prefix}.{self.field}", self.reason)


# ---------------------------------------------------------------------- measurements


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
class Rays:
    """A sweep as the device measured it, for observers (ROS 2 ``LaserScan``): every
    node of the rotation in device order, nothing resampled or dropped.

    ``angles``: radians, counter-clockwise in the sensor's own frame (a clockwise
    device's angles are negated, nothing else); ``ranges``: metres, ``inf`` where
    the node had no echo or the driver filtered it (REP 117); both float32, same
    length. ``mount``: the sensor's (x, y, yaw) in the body frame.
    """

    angles: np.ndarray
    ranges: np.ndarray
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Scan:
    """One full sweep of a range sensor: obstacle points in the body frame.

    ``points`` has shape (N, 2), metres, float64; returns with no echo are
    omitted, so N may be 0. ``rays``: the raw sweep when the driver has one (the
    serial LiDARs, ``ros2_scan``; None in simulation, whose scan is points).
    """

    stamp: float
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    rays: Rays | None = None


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


class Measurement(Protocol):
    """Anything a sensor hands up: it carries the time it was taken."""

    @property
    def stamp(self) -> float: ...


M = TypeVar("M", bound=Measurement, covariant=True)


# ---------------------------------------------------------------------- drivers


class Driver(ABC):
    """Life cycle of every driver: ``start()`` once, ``close()`` once, or ``with``.

    Subclasses implement :meth:`_open` (open the port, handshake, spawn the I/O
    thread) and :meth:`_shutdown` (say goodbye to the device, join threads,
    release it); both default to nothing, for drivers that are views of a
    connection someone else owns. Subclasses need not call ``super().__init__``.

    - :meth:`start` is idempotent and does nothing on a closed driver. If
      :meth:`_open` fails, the driver is closed and :class:`DriverInitError`
      raised (a driver whose start failed is not retried: make a new one).
    - :meth:`close` runs :meth:`_shutdown` exactly once, whoever calls it and
      however often; it takes no lock that a signal handler could wait on.

    ``config_type`` names the config dataclass the driver is built from
    (:mod:`drivers.registry` maps a YAML ``type`` to the driver, and through
    it to this class).
    """

    config_type: ClassVar[type[Any] | None] = None
    _started: bool = False  # class default: subclasses need not call super().__init__
    _close_once: threading.Lock

    def __new__(cls, *args: Any, **kwargs: Any) -> Self:
        self = super().__new__(cls)
        # Acquired (never released) by the first close(): non-blocking, so
        # close() from a signal handler can never deadlock on it.
        self._close_once = threading.Lock()
        return self

    @property
    def started(self) -> bool:
        """True once :meth:`start` succeeded (stays True after close)."""
        return self._started

    @property
    def closed(self) -> bool:
        """True from the first :meth:`close` on (also while it runs)."""
        return self._close_once.locked()

    def start(self) -> None:
        """Open the device. Raises :class:`DriverInitError` (and is then closed)."""
        if self._started or self.closed:
            return
        try:
            self._open()
        except BaseException as exc:
            self.close()
            if isinstance(exc, DriverInitError) or not isinstance(
                exc, DriverError | OSError | ValueError
            ):
                raise
            raise DriverInitError(str(exc)) from exc
        self._started = True

    def close(self) -> None:
        """Stop the device and release it. Idempotent; safe from any exit path."""
        if not self._close_once.acquire(blocking=False):
            return
        self._shutdown()

    def _open(self) -> None:  # noqa: B027 - an optional hook, not an abstract method
        """Open and handshake (the subclass's part of :meth:`start`)."""

    def _shutdown(self) -> None:  # noqa: B027 - an optional hook, not an abstract method
        """Release the device (the subclass's part of :meth:`close`); runs once."""

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class Sensor(Driver, Generic[M]):
    """A driver that produces time-stamped measurements of one kind."""

    @abstractmethod
    def latest(self) -> M | None:
        """The newest measurement (its ``stamp`` says how old), or None; never blocks."""


class MotorBoard(Driver):
    """A differential-drive base commanded in (u, omega).

    Only the agent's safety guard calls :meth:`command`. :meth:`stop` latches
    zero at once (robots that resume their last setpoint after a watchdog stop
    need the client to hold zero itself); :meth:`close` stops and releases the
    device and must be safe to call twice and from any exit path.
    """

    @abstractmethod
    def command(self, u: float, omega: float) -> None: ...

    @abstractmethod
    def stop(self) -> None: ...

    @abstractmethod
    def odometry(self) -> Odometry | None: ...

    @abstractmethod
    def status(self) -> MotorStatus | None: ...


RangeSensor = Sensor[Scan]
"""A 2D range sensor (LiDAR) producing full scans."""

PredecessorSensor = Sensor[Detection]
"""Detects the robot ahead (camera + ball tracker, or the sim)."""

PoseSource = Sensor[Pose2D]
"""The leader's localisation: odometry, an external system, or the sim."""
