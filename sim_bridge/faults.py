"""Faults a scenario can inject (``faults:`` in its YAML).

In-process backend: ``motor_stuck`` (the robot's wheels do not move whatever
is commanded, e.g. a stalled motor or a wheel caught on a cable) and
``camera_blind`` (the follower's camera sees nothing). They show the q
cascade of eq. (23): a follower that cannot keep up makes everyone ahead of
it wait, up to the leader, and the platoon moves on when it clears.
The fault-injection suite for the multi-process platoon (drop/delay q, cut
links, kill/freeze agents) is issue 5's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from agent.schema import require


@dataclass
class FaultSpec:
    kind: Literal["motor_stuck", "camera_blind"]
    robot: str
    start: float
    end: float

    def validate(self) -> None:
        require(self.start >= 0, "start", self.start, "must be >= 0")
        require(self.end > self.start, "end", self.end, "must be after start")


def active(faults: list[FaultSpec], kind: str, ids: list[str], t: float) -> np.ndarray:
    """(M,) mask of robots under a fault of ``kind`` at time t."""
    mask = np.zeros(len(ids), dtype=bool)
    for f in faults:
        if f.kind == kind and f.start <= t < f.end and f.robot in ids:
            mask[ids.index(f.robot)] = True
    return mask
