"""The in-process backend's tick log: per robot, the TickInputs an agent would
have gathered and what the batch commanded, in the agents' format
(:mod:`agent.replay.ticklog`), so ``platoon-replay`` checks the batch against
the on-board ``decide()`` bit for bit.

The batch does not go through :class:`agent.runtime.runtime.AgentRuntime`, so
the inputs are built from its per-robot arrays. What differs from an agent's
log (docs/replay.md):

* odometry is the true pose in the world frame (an agent's is in its start
  frame), stamped with the step's time, and the robot's speeds of the last step;
* a detection is the exact predecessor position (no float32 wire packing), a
  scan the exact body-frame points, stamped with the step it was taken at;
* the record holds the batch's command after its clamp, q out, halt, q in and
  the controller's diagnostics; ``stale``, ``zeroed`` and ``events`` are not
  the batch's (it has no per-robot guard counters) and are not compared
  (the header's ``compare`` field says so);
* ``motor_stuck`` zeroes the wheels after the decision: the record is the
  decision, as an agent's is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agent.control.apc import ApcState
from agent.replay.recorder import recorded_config
from agent.replay.ticklog import TickLog, scalar_apc
from agent.runtime.tick import (
    ODOM_HISTORY,
    FollowerQ,
    TickInputs,
    TickRecord,
    TickState,
)
from drivers.base import Detection, Odometry, Pose2D, Scan

COMPARE = ("u", "w", "q_out", "halt", "q_in", "q_stale", "diag")


def ticks_dir(out: Path, record: bool) -> Path | None:
    """``OUT/ticks`` when recording, else None; an earlier run's logs there are
    removed either way (they would be replayed as this run's)."""
    d = Path(out) / "ticks"
    for old in d.glob("*.ticks"):
        old.unlink()
    return d if record else None


class BatchTickRecorder:
    """One :class:`TickLog` per robot of a :class:`~sim_bridge.backends.inprocess.BatchSim`."""

    def __init__(self, sim: Any, directory: str | Path) -> None:
        ls = sim.ls
        self.ids = list(ls.ids)
        self.m = len(self.ids)
        self.logs = [
            TickLog(
                directory,
                rid,
                recorded_config(cfg),
                # the batch's log/cos/sin are numpy's: the replay uses the same
                header_extra={
                    "source": "inprocess",
                    "compare": list(COMPARE),
                    "elementary": "numpy",
                },
            )
            for rid, cfg in zip(self.ids, ls.configs, strict=True)
        ]
        self._apc: ApcState = sim.state
        self._leader = sim.leader
        self._odom: list[tuple[tuple[float, float, float, float], ...]] = [()] * self.m
        self._lost = [False] * self.m
        self._scans: list[Scan | None] = [None] * self.m
        self.dt = sim.dt

    def _state(self, i: int) -> TickState:
        a = self._apc
        if i == 0:
            apc = scalar_apc(0.0, 0.0, 0.0, 0.0, 0, 0)  # the leader runs no APC
            return TickState(apc=apc, leader=self._leader, odom=self._odom[0])
        j = i - 1

        def at(v: Any) -> Any:
            return np.broadcast_to(v, (self.m - 1,))[j]

        apc = scalar_apc(
            float(at(a.rho_lo_d)),
            float(at(a.rho_hi_d)),
            float(at(a.rho_lo_b)),
            float(at(a.rho_hi_b)),
            int(at(a.exits_d)),
            int(at(a.exits_b)),
            bool(at(a.started)),
        )
        return TickState(apc=apc, lost=self._lost[i], odom=self._odom[i])

    def record(
        self,
        sim: Any,
        sen: Any,
        visible: np.ndarray,
        q_rx: np.ndarray,
        q_stale: np.ndarray,
        halt_rx: np.ndarray,
        out: Any,
        lead: Any,
        u: np.ndarray,
        w: np.ndarray,
        halt: np.ndarray,
    ) -> None:
        """Step ``sen.step`` of the batch: build and log every robot's tick."""
        t, k, P = sen.t, sen.step, sim.world.poses
        last_u, last_w = sim.world.last_u, sim.world.last_w
        m = self.m
        for i in range(m):
            st = self._state(i)
            odo = Odometry(
                t,
                float(P[i, 0]),
                float(P[i, 1]),
                float(P[i, 2]),
                float(np.broadcast_to(last_u, (m,))[i]),
                float(np.broadcast_to(last_w, (m,))[i]),
            )
            # q from robot i's follower (robot i+1): the batch's q_rx[i]
            q: FollowerQ | None = None
            waived = i == m - 1
            if not waived and k > 0 and not q_stale[i]:
                q = FollowerQ(float(q_rx[i]), bool(halt_rx[i]), t - (k - 1) * self.dt)
            det = scan = pose = None
            if i == 0:
                pose = Pose2D(t, float(P[0, 0]), float(P[0, 1]), float(P[0, 2]))
                q_in = 1.0 if waived else (float(q_rx[0]) if q is not None else 0.0)
                diag = {
                    "u": float(lead.u),
                    "w": float(lead.w),
                    "q_in": q_in,
                    "waypoint": float(lead.state.waypoint),
                }
                diag["u"], diag["w"] = float(u[0]), float(w[0])
                q_out, h = None, False
            else:
                j = i - 1
                if visible[j]:
                    det = Detection(t, float(sen.rel[j, 0]), float(sen.rel[j, 1]))
                if sen.new_scan or self._scans[i] is None:
                    pts = np.array(sen.scans[i], dtype=float, copy=True)
                    pts.flags.writeable = False
                    self._scans[i] = Scan(t, pts)
                scan = self._scans[i]
                diag = {key: float(np.broadcast_to(v, (m - 1,))[j]) for key, v in out.diag.items()}
                diag["u"], diag["w"] = float(u[i]), float(w[i])
                q_out = float(out.q_out[j])
                h = bool(halt[j])
                diag["q_out"], diag["halt"] = q_out, float(h)
                q_in = diag.get("q_in", 1.0)
            x = TickInputs(
                now=t,
                state=st,
                motor_connected=True,
                odometry=odo,
                estop=False,
                q=q,
                q_waived=waived,
                q_due=k > 0,
                detection=det,
                scan=scan,
                pose=pose,
            )
            r = TickRecord(
                u=float(u[i]),
                w=float(w[i]),
                q_out=q_out,
                halt=h,
                stale=(),
                zeroed=(),
                diag=diag,
                events=(),
                state=st,
                q_in=q_in,
                q_stale=bool(i < m - 1 and k > 0 and q_stale[i]),
            )
            self.logs[i].record(x, r)
            self._odom[i] = (*self._odom[i][-(ODOM_HISTORY - 1) :], (t, odo.x, odo.y, odo.theta))
        self._apc, self._leader = sim.state, sim.leader
        self._lost = [False, *(not v for v in visible)]

    def close(self) -> None:
        for log in self.logs:
            log.close()
