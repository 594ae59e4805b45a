"""Link faults for the simulated platoon, applied on the receiving side of q.

In the multi-process simulator a follower's q travels agent to agent over
the Zenoh peer mesh, never through the sim bridge, so the bridge cannot lose
or delay it. The receiving agent (the follower's predecessor) passes what its
link received through a :class:`QFaultFilter` instead; the in-process batch
loop passes its ``q_prev`` through the same filter, so both backends lose and
delay the same messages for the same seed.

Why a message's fate is a hash of (seed, sender, its send stamp) and not a
draw from a random generator: the two backends see the messages in the same
order but an agent may see a message twice (a retried lockstep wait) or miss
one; a hash gives every message one fate whatever the call pattern.

Times are the sender's stamps, in sim seconds (the simulation stamps q with
the shared sim clock). A message sent at ``s`` during a fault:

- ``q_drop``: is lost with probability ``p``;
- ``q_cut``: is lost (the link is cut during [start, end));
- ``q_delay``: arrives ``delay`` seconds late, i.e. the receiver holds the
  newest message whose arrival ``s + delay`` has come (a later, undelayed
  message overtakes it once the fault ends).

The receiver keeps the last message that got through: a lost or late q
leaves it with an older stamp, which its ``safety.q_timeout`` turns into
q = 0, exactly as for a real lossy link.

This module is for simulation only: ``sim_faults`` in a robot config is
refused unless all the robot's drivers are ``sim`` (agent.core.sections).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import Any, Literal

from drivers.base import DriverConfigError

_MASK = (1 << 64) - 1
_EPS = 1e-9


@dataclass
class QFault:
    """One link fault on the q this robot receives from its follower."""

    kind: Literal["q_drop", "q_delay", "q_cut"]
    start: float
    end: float | None = None
    """Exclusive end (sender stamp, sim s); None: until the run ends."""
    p: float = 1.0
    """``q_drop``: probability that one message is lost."""
    delay: float = 0.0
    """``q_delay``: seconds late (> 0, or >= 0 with a jitter)."""
    jitter: float = 0.0
    """``q_delay``: plus a uniform [0, jitter) s per message, fixed by (seed,
    sender, stamp) (the scenario's ``realism.link.jitter``)."""

    def validate(self) -> None:
        if not self.start >= 0:
            raise DriverConfigError("start", "must be >= 0")
        if self.end is not None and not self.end > self.start:
            raise DriverConfigError("end", "must be after start")
        if not 0.0 <= self.p <= 1.0:
            raise DriverConfigError("p", "must be in [0, 1]")
        if not (math.isfinite(self.jitter) and self.jitter >= 0):
            raise DriverConfigError("jitter", "must be >= 0")
        if self.kind == "q_delay" and not (self.delay > 0 or (self.delay == 0 and self.jitter > 0)):
            raise DriverConfigError("delay", "q_delay needs delay > 0")
        if self.kind != "q_delay" and (self.delay != 0 or self.jitter != 0):
            raise DriverConfigError("delay", "only q_delay uses delay and jitter")

    def active(self, t: float) -> bool:
        return self.start - _EPS <= t < (math.inf if self.end is None else self.end) - _EPS


@dataclass
class SimFaultsConfig:
    """The ``sim_faults:`` section of a simulated robot's config (written by
    ``platoon-sim``): faults on the q from this robot's follower."""

    seed: int = 0
    """The scenario's seed: with the sender's id it fixes every message's fate."""
    latency: float = 0.0
    """The link's own delay (s): the lockstep simulator's one step, so the
    receiver at time t holds messages sent up to t - latency."""
    lease: float = 1.0
    """Seconds after a cut begins that the receiver sees the follower's
    liveliness as gone (a real cut is noticed when the Zenoh lease expires)."""
    q: list[QFault] = field(default_factory=list)
    clock_skew: float = 0.0
    """The receiver's clock minus the sender's (s; ``realism.clock``): a message
    sent at the sender's stamp s arrives at the receiver's s + delay + skew."""

    def validate(self) -> None:
        if not math.isfinite(self.clock_skew):
            raise DriverConfigError("clock_skew", "must be finite")
        if not (math.isfinite(self.latency) and self.latency >= 0):
            raise DriverConfigError("latency", "must be >= 0")
        if not (math.isfinite(self.lease) and self.lease >= 0):
            raise DriverConfigError("lease", "must be >= 0")


def _unit(seed: int, salt: int, stamp: float) -> float:
    """A uniform number in [0, 1) fixed by (seed, salt, stamp in microseconds):
    the splitmix64 finaliser (Steele, Lea, Flood 2014)."""
    x = (seed * 0x9E3779B97F4A7C15 + salt * 0xD1B54A32D192ED03 + round(stamp * 1e6)) & _MASK
    z = (x + 0x9E3779B97F4A7C15) & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    z ^= z >> 31
    return (z >> 11) / float(1 << 53)


class QFaultFilter:
    """What a receiver holds of one sender's q once the link faults acted."""

    def __init__(self, cfg: SimFaultsConfig, sender: str) -> None:
        self.cfg = cfg
        self.clock_skew = cfg.clock_skew
        """Our clock minus the sender's (s): the lockstep wait converts by it."""
        self.faults = list(cfg.q)
        self._salt = zlib.crc32(sender.encode())
        self._newest: float | None = None
        self._pending: list[tuple[float, float, Any]] = []  # (arrival, stamp, q)
        self._held: tuple[float, Any] | None = None
        self.lost = 0
        self.delayed = 0
        self.passed = 0

    def _fate(self, stamp: float) -> float | None:
        """Arrival time of the message sent at ``stamp``; None: lost."""
        delay = 0.0
        for i, f in enumerate(self.faults):
            if not f.active(stamp):
                continue
            if f.kind == "q_cut":
                return None
            if f.kind == "q_drop" and _unit(self.cfg.seed, self._salt + 7919 * i, stamp) < f.p:
                return None
            if f.kind == "q_delay":
                delay += f.delay
                if f.jitter > 0:
                    delay += f.jitter * _unit(self.cfg.seed, self._salt + 104729 * (i + 1), stamp)
        return stamp + delay + self.cfg.clock_skew

    def receive(self, msg: tuple[float, Any] | None, now: float) -> tuple[float, Any] | None:
        """``msg``: (sender stamp, value) of the newest q the link holds (None:
        none yet; the value is q, or (q, halt), passed through untouched);
        ``now``: the receiver's clock. Returns (stamp, value) of the q the
        receiver holds with the faults applied, or None if none got through."""
        if msg is not None and (self._newest is None or msg[0] > self._newest + _EPS):
            stamp, q = float(msg[0]), msg[1]
            self._newest = stamp
            arrival = self._fate(stamp)
            if arrival is None:
                self.lost += 1
            else:
                self.delayed += arrival > stamp + _EPS
                self.passed += 1
                self._pending.append((arrival, stamp, q))
        ref = now - self.cfg.latency
        if self._newest is not None:
            ref = max(ref, self._newest)
        keep = []
        for arrival, stamp, q in self._pending:
            if arrival <= ref + _EPS:
                if self._held is None or stamp > self._held[0]:
                    self._held = (stamp, q)
            else:
                keep.append((arrival, stamp, q))
        self._pending = keep
        return self._held

    def cut(self, now: float) -> bool:
        """Whether a ``q_cut`` is on at ``now`` (receiver clock)."""
        return any(f.kind == "q_cut" and f.active(now) for f in self.faults)

    def follower_alive(self, alive: bool | None, now: float) -> bool | None:
        """The follower's liveliness as the receiver sees it: gone from
        ``lease`` seconds into a cut until the cut ends, else ``alive``."""
        for f in self.faults:
            if f.kind == "q_cut" and f.active(now) and now >= f.start + self.cfg.lease - _EPS:
                return False
        return alive

    def counters(self) -> dict[str, int]:
        return {"lost": self.lost, "delayed": self.delayed, "passed": self.passed}
