"""What each injected fault did to the platoon, measured from the commands.

For every fault the robots that have to stop are the faulted robot and every
robot ahead of it (the q cascade of eq. 23 halts them up to the leader); the
robots behind it follow a predecessor that stands and come to rest on their
own, so every robot is reported. Per robot: how long after the fault's start
it *stood still* (|u| below ``STILL_U`` from then on until the fault ended),
how long after the end it moved again, and ``still_fraction``, the share of
the fault's steps it stood still (for intermittent faults such as a partial
camera dropout). Both backends feed the commanded u of every robot every step.

Per fault: ``must_stop``, the robots the fail-safe rules require to stand
still (the faulted follower and everyone ahead for a lost camera or a silent
agent; everyone ahead of R for a cut, fully lost or always-stale q from R;
nobody for partial or LiDAR faults, which the controller rides through),
``all_still_after``, when the last of them stood still (None: one never did),
``halted``, whether they all did (None: nobody had to, or the fault never
became active before the run ended), and ``resumed``: every robot standing
still when the fault ended moved again (None while the fault had not ended
when the run did).

:func:`judge` is the verdict both backends apply to their summary: a fault
whose halt did not happen (``halted`` False) fails the run, and
``fleet.fault_failures`` says which robots did not stop.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from sim_bridge.faults.spec import FaultSpec

STILL_U = 0.02
"""m/s: below this a robot counts as standing still (the tests' bound for the
halted leader; an exact zero is what the guard gives a stopped follower)."""


PARAMS = {
    "q_delay": ("delay",),
    "lidar_noise": ("sigma",),
    "lidar_spurious": ("r_min", "r_max"),
    "camera_dropout": ("burst",),
}
"""Kind-specific keys copied into the report."""


def must_stop(f: FaultSpec, ids: list[str], dt: float, q_timeout: float) -> list[str]:
    """The robots the fail-safe rules (docs/safety.md) require to stand still
    under fault ``f`` (eq. 23: a robot whose q_in is 0 stops translating)."""
    i = ids.index(f.robot)
    whole = f.p >= 1.0
    if f.kind in ("agent_freeze", "agent_kill", "agent_restart", "camera_blind"):
        return ids[: i + 1]
    if f.kind == "camera_dropout":
        return ids[: i + 1] if i > 0 and whole and not f.burst else []
    if f.kind == "motor_stuck":
        return [f.robot]
    if f.kind == "q_cut" or (f.kind == "q_drop" and whole):
        return ids[:i]
    if f.kind == "q_delay" and f.delay + dt > q_timeout:  # every q arrives stale
        return ids[:i]
    return []


class FaultObserver:
    def __init__(
        self, faults: list[FaultSpec], ids: list[str], dt: float, q_timeout: float = 0.5
    ) -> None:
        self.faults = [f for f in faults if f.robot in ids]
        self.ids = ids
        self.dt = dt
        self.q_timeout = q_timeout
        self.rows: list[dict[str, Any]] = []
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

    def ended(self, f: FaultSpec, t: float) -> None:
        """Fault ``f`` (open-ended) ended at ``t`` after all: an ``agent_restart``
        without ``end`` is over once the agent is started again."""
        for i, g in enumerate(self.faults):
            if g is f:
                self.faults[i] = dataclasses.replace(f, end=t)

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
                if not stopped or not row["steps"]:  # no sim time to stop in: None
                    still[r] = None
                else:
                    still[r] = 0.0 if lm is None else round(lm + self.dt - f.start, 3)
                rs = row["resumed"][r]
                resumed[r] = None if rs is None else round(rs - f.end, 3)
            must = must_stop(f, self.ids, self.dt, self.q_timeout)
            all_still = None
            if must and all(still[r] is not None for r in must):
                all_still = max(v for r in must if (v := still[r]) is not None)
            halted = (all_still is not None) if must and row["steps"] else None
            ended = not math.isinf(f.end) and f.end < t_end
            standing = [r for r in row["robots"] if still[r] is not None]
            out.append(
                {
                    "kind": f.kind,
                    "robot": f.robot,
                    "start": f.start,
                    "end": None if math.isinf(f.end) else f.end,
                    "p": f.p,
                    **{k: getattr(f, k) for k in PARAMS.get(f.kind, ())},
                    "must_stop": must,
                    "all_still_after": all_still,
                    "halted": halted,
                    "resumed": (all(resumed[r] is not None for r in standing) if ended else None),
                    "still_after": still,
                    "moving_again_after": resumed,
                    "still_fraction": {
                        r: round(n / max(1, row["steps"]), 3) for r, n in row["still_steps"].items()
                    },
                    "signals": [s for s in self.signals if s["robot"] == f.robot],
                }
            )
        return out


def halt_failures(reports: list[dict[str, Any]]) -> list[str]:
    """One line per fault whose required halt did not happen."""
    out = []
    for rep in reports:
        if rep.get("halted") is not False:
            continue
        moving = [r for r in rep["must_stop"] if rep["still_after"].get(r) is None]
        out.append(
            f"{rep['kind']} on {rep['robot']} from {rep['start']} s: "
            f"{', '.join(moving)} never stood still (must stop: {', '.join(rep['must_stop'])})"
        )
    return out


def judge(summary: dict[str, Any]) -> dict[str, Any]:
    """The faults' verdict on a run's summary (in place, and returned): a fault
    whose halt did not happen fails it, named in ``fleet.fault_failures``."""
    failures = halt_failures(summary.get("faults") or [])
    summary["fleet"]["fault_failures"] = failures
    if failures:
        summary["fleet"]["passed"] = False
    return summary
