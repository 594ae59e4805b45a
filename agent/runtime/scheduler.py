"""When a tick runs: at ``loop.rate_hz`` on the wall clock, or once per sense
message of the sim bridge (lockstep, so a run is reproducible from scenario
and seed). The tick itself is the caller's: ``tick(prev_t)``, where
``prev_t`` is the previous lockstep step's sim time (None: the first step, or
a periodic loop), whose q the follower's predecessor waits for.

Both loops honour the stop flag within 0.1 s (SIGINT, SIGTERM).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol


class SenseStep(Protocol):
    """A sense message of the sim bridge (:class:`drivers.sim.wire.SenseMsg`)."""

    @property
    def step(self) -> int: ...
    @property
    def sim_time(self) -> float: ...


class SenseSteps(Protocol):
    """The sim connection's lockstep side (:class:`drivers.sim.driver.SimConnection`)."""

    def wait_step(self, after_step: int, timeout: float) -> SenseStep | None: ...


Tick = Callable[[float | None], object]

POLL_S = 0.1
"""Lockstep: the wait for a sense message is sliced so a stop is seen at once."""


class Scheduler(Protocol):
    lockstep: bool
    misses: int

    def run(self, tick: Tick, stop: threading.Event) -> int: ...


class PeriodicScheduler:
    """``rate_hz`` on the monotonic clock; an overrun does not try to catch up."""

    lockstep = False
    misses = 0

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz

    def run(self, tick: Tick, stop: threading.Event) -> int:
        period = self.period
        nxt = time.monotonic()
        while not stop.is_set():
            tick(None)
            nxt += period
            delay = nxt - time.monotonic()
            if delay < -period:  # overrun: do not try to catch up
                nxt = time.monotonic()
            stop.wait(max(0.0, delay))
        return 0


class LockstepScheduler:
    """One tick per sense message from the sim bridge.

    No sense message for ``timeout`` wall seconds after the first tick counts
    a miss and calls ``on_silence`` (the motors to zero: stale means stop).
    """

    lockstep = True

    def __init__(self, conn: SenseSteps, timeout: float, on_silence: Callable[[], None]) -> None:
        self.conn = conn
        self.timeout = timeout
        self.on_silence = on_silence
        self.misses = 0

    def run(self, tick: Tick, stop: threading.Event) -> int:
        step = -1
        prev_t: float | None = None
        waited = 0.0
        ticked = False
        while not stop.is_set():
            msg = self.conn.wait_step(step, timeout=POLL_S)
            if msg is None:
                waited += POLL_S
                if waited >= self.timeout and ticked:
                    waited = 0.0
                    self.misses += 1
                    self.on_silence()
                continue
            waited = 0.0
            step = msg.step
            tick(prev_t)
            ticked = True
            prev_t = msg.sim_time
        return 0
