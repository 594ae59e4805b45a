"""Faults a scenario can inject (``faults:`` in its YAML, or ``platoon-sim --fault``).

World faults, honoured by both backends (applied in
:meth:`sim_bridge.backends.stepper.WorldStepper.sense` with generators of their own,
seeded from the scenario's seed, so the in-process loop and the bridge see
the same faults and every other noise draw of the run is unchanged):

- ``camera_dropout``: each of the follower's detections is dropped with
  probability ``p``; with ``burst`` (seconds) the drops come in bursts of that
  mean length (a two-state Markov chain, share ``p`` of the time dropped);
- ``lidar_noise``: extra Gaussian range noise of std ``sigma`` (m);
- ``lidar_spurious``: each beam returns, with probability ``p``, a spurious
  short range uniform in [``r_min``, ``r_max``];

link faults on the q robot R sends to its predecessor, both backends (the
receiving side applies :class:`drivers.sim.faults.QFaultFilter`: the batch
loop on its ``q_prev``, an agent on the q its link received, so the same seed
loses the same messages in both):

- ``q_drop``: each q message R sends is lost with probability ``p``;
- ``q_delay``: R's q reaches its predecessor ``delay`` seconds late;
- ``q_cut``: the link between R and its predecessor is cut: no q gets through;

in-process backend only (they act on the batch loop's own variables):

- ``motor_stuck``: the robot's wheels do not move whatever is commanded;
- ``camera_blind``: the follower's camera sees nothing;

process faults, multi-process backend only (the bridge sends the signal to
the robot's agent process when its sim time crosses the fault's times):

- ``agent_kill``: SIGKILL at ``start`` (``end`` is not used);
- ``agent_freeze``: SIGSTOP at ``start``, SIGCONT at ``end``;
- ``agent_restart``: SIGKILL at ``start``; ``platoon-sim`` starts the same
  agent command again at ``end`` (at once without an end) and the bridge
  holds the clock until the new agent answers.

They show the q cascade of eq. (23): a follower that cannot keep up (or
falls silent) makes everyone ahead of it wait, up to the leader, and the
platoon moves on when it clears.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, get_args

import numpy as np

from agent.core.schema import ConfigError, require
from drivers.sim.faults import QFaultFilter, SimFaultsConfig

if TYPE_CHECKING:
    from sim_bridge.scenario import LoadedScenario

Kind = Literal[
    "motor_stuck",
    "camera_blind",
    "camera_dropout",
    "lidar_noise",
    "lidar_spurious",
    "q_drop",
    "q_delay",
    "q_cut",
    "agent_kill",
    "agent_freeze",
    "agent_restart",
]
KINDS: tuple[str, ...] = get_args(Kind)
PROCESS_KINDS = ("agent_kill", "agent_freeze", "agent_restart")
INPROCESS_ONLY = ("motor_stuck", "camera_blind")
Q_KINDS = ("q_drop", "q_delay", "q_cut")
LIDAR_KINDS = ("lidar_noise", "lidar_spurious")
FOLLOWER_ONLY = Q_KINDS + LIDAR_KINDS
"""Kinds that need a follower: the leader sends no q and has no LiDAR driver."""
SPEC_SYNTAX = "kind=K,robot=R,start=S[,end=E][,p=P][,delay=D][,sigma=S][,burst=B][,r_min=A,r_max=B]"
RESPAWN_TAG = "[bridge] respawn "
"""Start of the line on the bridge process's stdout that asks ``platoon-sim``
to start a robot's agent again (``agent_restart``)."""
NUMBER_KEYS = ("start", "end", "p", "delay", "sigma", "burst", "r_min", "r_max")
_USED_BY = {
    "delay": ("q_delay",),
    "sigma": ("lidar_noise",),
    "burst": ("camera_dropout",),
    "r_min": ("lidar_spurious",),
    "r_max": ("lidar_spurious",),
}


@dataclass
class FaultSpec:
    kind: Kind
    robot: str
    start: float
    end: float = math.inf
    """Exclusive end of the fault (sim seconds); ``agent_kill`` ignores it."""
    p: float = 1.0
    """``camera_dropout``: share of detections dropped; ``q_drop``: probability
    that one q message is lost; ``lidar_spurious``: per beam, probability of a
    spurious return."""
    delay: float = 0.0
    """``q_delay``: seconds the q arrives late (> 0)."""
    sigma: float = 0.0
    """``lidar_noise``: std (m) of the extra Gaussian range noise (> 0)."""
    burst: float = 0.0
    """``camera_dropout``: mean length (s) of a burst of drops; 0: each detection
    dropped independently."""
    r_min: float = 0.15
    """``lidar_spurious``: spurious ranges are uniform in [r_min, r_max] (m);
    0.15 m is the RPLIDAR driver's ``min_range`` (shorter echoes never reach the
    agent on hardware)."""
    r_max: float = 1.0

    def validate(self) -> None:
        require(self.kind in KINDS, "kind", self.kind, f"must be one of {', '.join(KINDS)}")
        require(math.isfinite(self.start) and self.start >= 0, "start", self.start, "must be >= 0")
        if self.kind != "agent_kill":
            require(self.end > self.start, "end", self.end, "must be after start")
        require(0.0 <= self.p <= 1.0, "p", self.p, "must be in [0, 1]")
        defaults = FaultSpec(self.kind, self.robot, self.start)
        for key, kinds in _USED_BY.items():
            if self.kind not in kinds:
                v = getattr(self, key)
                require(v == getattr(defaults, key), key, v, f"only {', '.join(kinds)} uses it")
        if self.kind == "q_delay":
            require(self.delay > 0, "delay", self.delay, "q_delay needs delay > 0")
        if self.kind == "lidar_noise":
            require(self.sigma > 0, "sigma", self.sigma, "lidar_noise needs sigma > 0")
        require(self.burst >= 0, "burst", self.burst, "must be >= 0")
        require(self.r_min >= 0.0, "r_min", self.r_min, "must be >= 0")
        require(self.r_max > self.r_min, "r_max", self.r_max, "must be above r_min")


def check_robot(f: FaultSpec, ids: list[str], path: str) -> None:
    """The fault's robot exists and can have this fault (``path``: where to point)."""
    require(f.robot in ids, f"{path}.robot", f.robot, f"no such robot (robots: {', '.join(ids)})")
    if f.kind in FOLLOWER_ONLY:
        require(
            f.robot != ids[0],
            f"{path}.robot",
            f.robot,
            f"{f.kind} needs a follower (the leader sends no q and has no LiDAR)",
        )


def q_faults_of(faults: list[FaultSpec], sender: str) -> list[FaultSpec]:
    """The link faults on the q that ``sender`` sends to its predecessor."""
    return [f for f in faults if f.kind in Q_KINDS and f.robot == sender]


def sim_faults_section(ls: LoadedScenario, receiver: int) -> dict[str, Any] | None:
    """The ``sim_faults:`` section of robot ``receiver``'s config (the faults on
    the q from its follower), or None when there are none. Both backends build
    their :class:`drivers.sim.faults.QFaultFilter` from it."""
    ids = ls.ids
    if receiver + 1 >= len(ids):
        return None
    faults = q_faults_of(ls.scenario.faults, ids[receiver + 1])
    r = ls.realism
    realism = r.link_on
    if not faults and not realism:
        return None
    link = ls.configs[receiver].link
    q = [
        {
            "kind": f.kind,
            "start": float(f.start),
            "end": None if math.isinf(f.end) else float(f.end),
            "p": float(f.p),
            "delay": float(f.delay),
        }
        for f in faults
    ]
    section: dict[str, Any] = {
        "seed": int(ls.scenario.seed),
        "latency": float(ls.scenario.dt),
        "lease": float(link.get("lease_ms", 1000)) / 1000.0,
        "q": q,
    }
    if realism:  # realism.link / realism.clock (sim_bridge/world/realism.py): the whole run
        if r.link_delay > 0 or r.link_jitter > 0:
            q.append(
                {"kind": "q_delay", "start": 0.0, "delay": r.link_delay, "jitter": r.link_jitter}
            )
        if r.clock_offset_max > 0:
            from sim_bridge.world.realism import clock_offsets

            off = clock_offsets(ls)
            section["clock_skew"] = float(off[receiver] - off[receiver + 1])
    return section


def q_filters(ls: LoadedScenario) -> dict[int, QFaultFilter]:
    """Follower index j (robot j + 1) -> the filter its predecessor applies."""
    from agent.core.schema import load_dataclass

    out = {}
    for j in range(len(ls.ids) - 1):
        sec = sim_faults_section(ls, j)
        if sec is not None:
            out[j] = QFaultFilter(load_dataclass(SimFaultsConfig, sec, "sim_faults"), ls.ids[j + 1])
    return out


def active(faults: list[FaultSpec], kind: str, ids: list[str], t: float) -> np.ndarray:
    """(M,) mask of robots under a fault of ``kind`` at time t."""
    mask = np.zeros(len(ids), dtype=bool)
    for f in faults:
        if f.kind == kind and f.start <= t < f.end and f.robot in ids:
            mask[ids.index(f.robot)] = True
    return mask


def dropout_p(faults: list[FaultSpec], ids: list[str], t: float) -> np.ndarray:
    """(M,) probability that each robot's detection is dropped at time t
    (several overlapping dropouts combine as independent drops; dropouts in
    bursts are not included, see :class:`BurstDropout`)."""
    keep = np.ones(len(ids))
    for f in faults:
        if f.kind == "camera_dropout" and not f.burst and f.start <= t < f.end and f.robot in ids:
            keep[ids.index(f.robot)] *= 1.0 - f.p
    return 1.0 - keep


class BurstDropout:
    """``camera_dropout`` with ``burst``: a two-state Markov chain (Gilbert
    1960) stepped every sim step of the fault. In a burst every detection is
    dropped; a burst ends with probability dt/burst per step (mean length
    ``burst`` s) and one starts with probability dt/burst * p/(1-p), so the
    long-run share of dropped steps is ``p`` and the mean gap between bursts is
    ``burst (1-p)/p``. The chain starts in a burst with probability p. Needs
    ``burst`` and the gap above dt for these to hold (the chances are clipped
    at 1); p = 1 is one burst over the whole fault."""

    def __init__(self, f: FaultSpec, follower: int, dt: float) -> None:
        self.f = f
        self.follower = follower
        self.leave = min(1.0, dt / f.burst)
        self.enter = 1.0 if f.p >= 1.0 else min(1.0, self.leave * f.p / (1.0 - f.p))
        self.on: bool | None = None

    def step(self, t: float, rng: np.random.Generator) -> bool:
        """Whether the follower's detection is dropped at t (one draw per call
        inside the fault, so the draws do not depend on what was visible)."""
        if not (self.f.start <= t < self.f.end):
            return False
        u = rng.random()
        if self.on is None:
            self.on = bool(u < self.f.p)
        elif self.on:
            self.on = not (u < self.leave) or self.f.p >= 1.0
        else:
            self.on = bool(u < self.enter)
        return self.on


def parse_fault_spec(text: str) -> FaultSpec:
    """``kind=agent_freeze,robot=f2,start=20,end=25`` (``:`` works for ``=``)
    -> a validated :class:`FaultSpec`; raises ConfigError naming the field."""
    from agent.core.schema import load_dataclass

    data: dict[str, object] = {}
    for part in (s.strip() for s in text.split(",")):
        if not part:
            continue
        i = min((part.find(c) for c in "=:" if c in part), default=-1)
        if i <= 0:
            raise ConfigError("fault", text, f"'{part}' is not key=value")
        key, val = part[:i].strip(), part[i + 1 :].strip()
        if key in data:
            raise ConfigError(f"fault.{key}", val, "given twice")
        if key in NUMBER_KEYS:
            try:
                data[key] = float(val)
            except ValueError:
                raise ConfigError(f"fault.{key}", val, "must be a number") from None
        else:
            data[key] = val
    for need in ("kind", "robot", "start"):
        if need not in data:
            raise ConfigError(f"fault.{need}", None, f"missing (spec: {SPEC_SYNTAX})")
    return load_dataclass(FaultSpec, data, "fault")
