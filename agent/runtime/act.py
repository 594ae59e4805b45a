"""The writing side of a tick: q to the predecessor, the command to the motors,
then the bookkeeping (events, telemetry, counters) off the critical path.

Only what :func:`agent.runtime.tick.decide` returned is written: its command
has passed the guard, so nothing reaches a motor any other way.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from agent.runtime.tick import Event, TickInputs, TickRecord
from drivers.base import MotorBoard, Odometry, Scan

MAX_EVENTS = 200
"""Events kept for the stats file; beyond it the oldest half is dropped."""


class QPublisher(Protocol):
    def publish_q(self, q: float, stamp: float | None = None, halt: bool = False) -> object: ...

    def publish_tick_status(
        self,
        now: float,
        mode: str,
        q_in: float,
        diag: dict[str, float],
        stale: Sequence[str] = (),
        q_stale: bool = False,
    ) -> object: ...


class RobotDataSink(Protocol):
    """Shares the tick's odometry and scan with observers (agent/link/robot_data.py)."""

    def publish(self, now: float, odometry: Odometry | None, scan: Scan | None) -> None: ...


class TelemetrySink(Protocol):
    """The two calls an agent makes (:class:`agent.telemetry.agent.AgentTelemetry`)."""

    def log_follower(self, robot_id: str, t: float, diag: Mapping[str, float]) -> bool: ...
    def log_event(self, robot_id: str, t: float, text: str, level: str = "WARN") -> bool: ...


class TelemetryWriter(TelemetrySink, Protocol):
    """A telemetry the runtime owns: it is closed with the runtime."""

    stats: dict[str, int]

    def close(self, timeout_s: float = 5.0) -> None: ...


class NullTelemetry:
    """Telemetry off (``enabled: false`` or ``sink: none``): every call a no-op,
    and the Rerun SDK (60 MB, a second to import) is never loaded."""

    def __init__(self) -> None:
        self.stats: dict[str, int] = {}

    def log_follower(self, robot_id: str, t: float, diag: Mapping[str, float]) -> bool:
        return False

    def log_event(self, robot_id: str, t: float, text: str, level: str = "WARN") -> bool:
        return False

    def close(self, timeout_s: float = 5.0) -> None:
        return None


@dataclass
class TickCounters:
    """What the stats file reports of the loop (``--stats-out``)."""

    ticks: int = 0
    telemetry_rows: int = 0
    guard_zeroed: dict[str, int] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)
    latency_ns: deque[int] = field(default_factory=lambda: deque(maxlen=10000))
    """Sense start to motor command, per tick (the last 10 000)."""


class Actuator:
    """Writes one :class:`TickRecord`: q, then motors; then logs it."""

    def __init__(
        self,
        robot_id: str,
        motor: MotorBoard,
        link: QPublisher,
        telemetry: TelemetrySink,
        counters: TickCounters,
        mode: str = "follow",
        robot_data: RobotDataSink | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.robot_data = robot_data
        """Odometry and scans for observers (``platoon-ros2``); None: not shared."""
        self.mode = mode
        """``lead`` or ``follow``, as published in ``<robot>/status``."""
        self.motor = motor
        self.link = link
        self.telemetry = telemetry
        self.counters = counters

    def act(self, x: TickInputs, r: TickRecord) -> None:
        """The time-critical writes. q first: in lockstep our predecessor waits for it."""
        if r.q_out is not None:
            self.link.publish_q(r.q_out, stamp=x.now, halt=r.halt)
        self.motor.command(r.u, r.w)

    def report(self, x: TickInputs, r: TickRecord) -> None:
        """Counters, events and the telemetry row (after the command is out)."""
        c = self.counters
        c.ticks += 1
        for reason in r.zeroed:
            c.guard_zeroed[reason] = c.guard_zeroed.get(reason, 0) + 1
        for ev in r.events:
            self.event(x.now, ev)
        c.telemetry_rows += bool(self.telemetry.log_follower(self.robot_id, x.now, r.diag))
        # <robot>/status, rate-limited by the link; never raises into the loop.
        self.link.publish_tick_status(x.now, self.mode, r.q_in, dict(r.diag), r.stale, r.q_stale)
        if self.robot_data is not None:  # rate-limited; never raises
            self.robot_data.publish(x.now, x.odometry, x.scan)

    def event(self, t: float, ev: Event) -> None:
        events = self.counters.events
        if not ev.repeat and events and events[-1].endswith(ev.text):
            return
        events.append(f"{t:.2f} {ev.text}")
        if len(events) > MAX_EVENTS:
            del events[: MAX_EVENTS // 2]
        self.telemetry.log_event(self.robot_id, t, ev.text, ev.level)
