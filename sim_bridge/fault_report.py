"""What each injected fault did to the platoon, measured from the commands.

For every fault the robots that have to stop are the faulted robot and every
robot ahead of it (the q cascade of eq. 23 halts them up to the leader); the
robots behind it follow a predecessor that stands and come to rest on their
own, so every robot is reported. Per robot: how long after the fault's start
it *stood still* (|u| below ``STILL_U`` from then on until the fault ended),
how long after the end it moved again, and ``still_fraction``, the share of
the fault's steps it stood still (for intermittent faults such as a partial
camera dropout). Both backends feed the commanded u of every robot every step.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sim_bridge.faults import FaultSpec

STILL_U = 0.02
"""m/s: below this a robot counts as standing still (the tests' bound for the
halted leader; an exact zero is what the guard gives a stopped follower)."""


class FaultObserver:
    def __init__(self, faults: list[FaultSpec], ids: list[str], dt: float) -> None:
        self.faults = [f for f in faults if f.robot in ids]
        self.ids = ids
        self.dt = dt
        self.rows = []
        for _ in self.faults:
            self.rows.append(
                {
                    "robots": list(ids),
                    "last_moving": {r: None for r in ids},
                    "resumed": {r: None for r in ids},
                    "steps": 0,
                    "still_steps": {r: 0 for r in ids},
                }
            )
        self.signals: list[dict[str, Any]] = []

    def update(self, t: float, u: np.ndarray) -> None:
        for f, row in zip(self.faults, self.rows, strict=True):
            during = f.start <= t < f.end
            row["steps"] += during
            for r in row["robots"]:
                moving = abs(float(u[self.ids.index(r)])) >= STILL_U
                if during:
                    row["still_steps"][r] += not moving
                    if moving:
                        row["last_moving"][r] = t
                elif t >= f.end and moving and row["resumed"][r] is None:
                    row["resumed"][r] = t

    def report(self, t_end: float) -> list[dict[str, Any]]:
        out = []
        for f, row in zip(self.faults, self.rows, strict=True):
            still: dict[str, float | None] = {}
            resumed: dict[str, float | None] = {}
            for r in row["robots"]:
                lm = row["last_moving"][r]
                stopped = lm is None or lm + self.dt < min(f.end, t_end)
                if not stopped:
                    still[r] = None
                else:
                    still[r] = 0.0 if lm is None else round(lm + self.dt - f.start, 3)
                rs = row["resumed"][r]
                resumed[r] = None if rs is None else round(rs - f.end, 3)
            out.append(
                {
                    "kind": f.kind,
                    "robot": f.robot,
                    "start": f.start,
                    "end": None if math.isinf(f.end) else f.end,
                    "p": f.p,
                    "still_after": still,
                    "moving_again_after": resumed,
                    "still_fraction": {
                        r: round(n / max(1, row["steps"]), 3) for r, n in row["still_steps"].items()
                    },
                    "signals": [s for s in self.signals if s["robot"] == f.robot],
                }
            )
        return out
