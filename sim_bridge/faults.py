"""Faults a scenario can inject (``faults:`` in its YAML, or ``platoon-sim --fault``).

World faults, honoured by both backends:

- ``camera_dropout``: each of the follower's detections is dropped with
  probability ``p`` during [start, end) (applied in
  :meth:`sim_bridge.stepper.WorldStepper.sense`, so the in-process loop and
  the bridge see the same drops for the same seed);

in-process backend only (they act on the batch loop's own variables):

- ``motor_stuck``: the robot's wheels do not move whatever is commanded;
- ``camera_blind``: the follower's camera sees nothing;

process faults, multi-process backend only (the bridge sends the signal to
the robot's agent process when its sim time crosses the fault's times):

- ``agent_kill``: SIGKILL at ``start`` (``end`` is not used);
- ``agent_freeze``: SIGSTOP at ``start``, SIGCONT at ``end``.

They show the q cascade of eq. (23): a follower that cannot keep up (or
falls silent) makes everyone ahead of it wait, up to the leader, and the
platoon moves on when it clears.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from agent.schema import ConfigError, require

KINDS = ("motor_stuck", "camera_blind", "camera_dropout", "agent_kill", "agent_freeze")
PROCESS_KINDS = ("agent_kill", "agent_freeze")
INPROCESS_ONLY = ("motor_stuck", "camera_blind")
SPEC_SYNTAX = "kind=K,robot=R,start=S[,end=E][,p=P]"


@dataclass
class FaultSpec:
    kind: Literal["motor_stuck", "camera_blind", "camera_dropout", "agent_kill", "agent_freeze"]
    robot: str
    start: float
    end: float = math.inf
    """Exclusive end of the fault (sim seconds); ``agent_kill`` ignores it."""
    p: float = 1.0
    """``camera_dropout``: probability that one detection is dropped."""

    def validate(self) -> None:
        require(self.kind in KINDS, "kind", self.kind, f"must be one of {', '.join(KINDS)}")
        require(math.isfinite(self.start) and self.start >= 0, "start", self.start, "must be >= 0")
        if self.kind != "agent_kill":
            require(self.end > self.start, "end", self.end, "must be after start")
        require(0.0 <= self.p <= 1.0, "p", self.p, "must be in [0, 1]")


def active(faults: list[FaultSpec], kind: str, ids: list[str], t: float) -> np.ndarray:
    """(M,) mask of robots under a fault of ``kind`` at time t."""
    mask = np.zeros(len(ids), dtype=bool)
    for f in faults:
        if f.kind == kind and f.start <= t < f.end and f.robot in ids:
            mask[ids.index(f.robot)] = True
    return mask


def dropout_p(faults: list[FaultSpec], ids: list[str], t: float) -> np.ndarray:
    """(M,) probability that each robot's detection is dropped at time t
    (several overlapping dropouts combine as independent drops)."""
    keep = np.ones(len(ids))
    for f in faults:
        if f.kind == "camera_dropout" and f.start <= t < f.end and f.robot in ids:
            keep[ids.index(f.robot)] *= 1.0 - f.p
    return 1.0 - keep


def parse_fault_spec(text: str) -> FaultSpec:
    """``kind=agent_freeze,robot=f2,start=20,end=25`` (``:`` works for ``=``)
    -> a validated :class:`FaultSpec`; raises ConfigError naming the field."""
    from agent.schema import load_dataclass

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
        if key in ("start", "end", "p"):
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
