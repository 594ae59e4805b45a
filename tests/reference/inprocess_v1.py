# Verbatim copy of BatchSim.step and the helpers it calls from
# sim_bridge/backends/inprocess.py at commit 56316ce (before the single-run step was
# trimmed, issue 13 part 4): the reference tests/unit/test_step_fast.py and
# benchmarks/cases/sim.py compare the current BatchSim against, bit for bit. Only
# this comment, the imports and the class line differ from the original; the
# functions of agent/control it calls are today's (their own references are
# tests/reference/*_v1.py), so the two differ only in the step's own code and,
# through the one added __init__, in the world's sensors (ReferenceWorldStepper,
# tests/reference/sensors_v1.py), and (one added account) in the monitor's fast path
# (tests/reference/monitor_fast_v1.py).
"""BatchSim with the step of commit 56316ce."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from agent.control.apc import ApcInput, apc_step
from agent.control.guard import clamp_command
from agent.control.leader import LeaderOutput, vfo_step  # noqa: F401
from agent.control.perception import (
    compensate_motion,
    drop_isolated,
    obstacle_distances,
    pad_scans,
    range_bearing,
)
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.backends.stepper import Senses
from sim_bridge.faults.spec import active
from sim_bridge.scenario import LoadedScenario
from sim_bridge.world import fastpath
from tests.reference.monitor_fast_v1 import update_fast
from tests.reference.sensors_v1 import ReferenceWorldStepper


def _then(a: np.ndarray, last: float | bool) -> np.ndarray:
    """``np.append(a, last)`` for a 1-D array, without its generic-path overhead
    (about 3 us a call, four calls a step): the same values and dtype."""
    return np.concatenate((a, np.array((last,), dtype=a.dtype)))


def halt_mask(visible: np.ndarray, q_stale: np.ndarray, halt_rx: np.ndarray) -> np.ndarray:
    """(M-1,) followers that send q = 0 with the halt flag, as on board
    (agent.runtime.tick.decide): a lost predecessor, a stale q from the
    follower, or a halt it forwarded (``q_stale``, ``halt_rx``: (M-1,) per
    receiver robot 0..M-2; the last follower has no follower)."""
    return ~visible | _then(q_stale[1:], False) | _then(halt_rx[1:], False)


class ReferenceBatchSim(BatchSim):
    """BatchSim whose step is the copy of commit 56316ce."""

    def __init__(self, ls: LoadedScenario, trace_every: int = 10, ticks_dir: object = None) -> None:
        super().__init__(ls, trace_every, ticks_dir)
        self.world = ReferenceWorldStepper(ls)  # the same seed, nothing drawn yet

    def account(
        self,
        t: float,
        P: np.ndarray,
        sen: Senses,
        diag: dict[str, np.ndarray],
        u: np.ndarray,
        w: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """BatchSim.account with Monitor.update's fast path as of commit 9138402
        (tests/reference/monitor_fast_v1.py; added with the fused monitor)."""
        if fastpath.enabled():
            update_fast(self.monitor, t, P, diag, self.leader.done, sen.los_clearance)
        else:
            self.monitor.update(t, P, diag, self.leader.done, los=sen.los_clearance)
        return self.command_faults(t, u, w)

    def step(self) -> dict[str, np.ndarray]:
        P = self.world.poses
        sen = self.world.sense()
        t = sen.t
        Po = P if sen.odom_poses is None else sen.odom_poses  # what the robots' odometry says
        pts = compensate_motion(pad_scans(sen.scans[1:]), sen.scan_poses[1:], Po[1:])
        if self.scan_filter[1:].any():
            on = (self.scan_filter[1:] > 0)[:, None, None]
            pts = np.where(on, drop_isolated(pts, self.scan_filter[1:]), pts)
        d, beta = range_bearing(sen.rel)
        q_rx, q_stale, halt_rx = self._received_q(sen.step, t)
        # The follower mask only while the follower's q arrives (it is there).
        rear = np.where(_then(q_stale, False), 0.0, self.rear_mask)
        d_l, d_r, d_wl, d_wr = obstacle_distances(pts, sen.rel, self.mask_r, rear[1:])
        # Lost predecessor: stop translating, send q = 0 (docs/safety.md).
        visible = self.visibility(sen)
        d = np.where(visible, d, np.nan)
        q_in = _then(q_rx[1:], 1.0)
        out = apc_step(
            self.params, self.state, ApcInput(d, beta, d_l, d_r, d_wl, d_wr, q_in), self.dt
        )
        halt = halt_mask(visible, q_stale, halt_rx)
        if halt.any():
            q_out = np.where(halt, 0.0, out.q_out)
            out = replace(out, q_out=q_out, diag={**out.diag, "q_out": q_out})
        self.note_lost(t, visible, halt)
        self.state = out.state
        lead = self.leader_step(q_rx, self.leader_points(sen))
        u = np.concatenate([[lead.u], out.u])
        w = np.concatenate([[lead.w], out.w])
        u, w = clamp_command(u, w, self.u_max, self.w_max)
        if self.recorder is not None:
            self.recorder.record(self, sen, visible, q_rx, q_stale, halt_rx, out, lead, u, w, halt)
        self.q_prev = out.q_out
        u, w = self.account(t, P, sen, out.diag, u, w)
        if self.on_step is not None:  # the applied commands, as the agents log theirs
            lead_log = {"u": float(u[0]), "w": float(w[0]), "q_in": float(q_rx[0])}
            self.on_step(t, P, sen, out.diag, lead_log)
        self.world.advance(u, w)
        self.trace_step(t, P, out.diag, u, q_rx)
        return out.diag

    def visibility(self, sen: Senses) -> np.ndarray:
        """(M-1,) predecessor detections the controllers get: the camera's,
        less any ``camera_blind`` fault."""
        faults = self.ls.scenario.faults
        blind = active(faults, "camera_blind", self.ls.ids, sen.t)[1:] if faults else None
        return sen.visible & ~blind if blind is not None else sen.visible

    def note_lost(self, t: float, visible: np.ndarray, halt: np.ndarray) -> None:
        """Remember the halt flags sent and log each newly lost predecessor."""
        self.halt_prev = halt
        for j in np.flatnonzero(~visible & ~self.lost):
            self.monitor.event(t, self.ls.ids[j + 1], "lost_predecessor", "predecessor not seen")
        self.lost = ~visible

    def leader_points(self, sen: Senses) -> np.ndarray | None:
        """The leader's scan in its frame now, if its clearance rules use it:
        compensated with what its odometry says (``realism`` may make that differ
        from the truth), less isolated returns under ``controller.scan_filter``."""
        if not self.ls.configs[0].leader.clearance_check:
            return None
        Po = self.world.poses if sen.odom_poses is None else sen.odom_poses
        pts = compensate_motion(sen.scans[0], sen.scan_poses[0], Po[0])
        if self.scan_filter[0] > 0 and len(pts):
            pts = drop_isolated(pts, self.scan_filter[0])
        return pts

    def _received_q(self, k: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M-1,) q robot j receives from its follower at step k: the follower's
        q of step k-1, through the link faults (a lost or late q ages out after
        the receiver's ``safety.q_timeout``, as on board); and which of them is
        stale, and the halt flag it carries (the agent then sends q = 0, halt)."""
        stale = np.zeros(len(self.q_prev), dtype=bool)
        if not self.q_filters:
            return self.q_prev, stale, self.halt_prev
        q = self.q_prev.copy()
        halt = self.halt_prev.copy()
        off = self.world.clock_offset  # realism.clock: each robot stamps with its own clock
        for j, filt in self.q_filters.items():
            # the stamp the follower (robot j + 1) put on it, and the receiver's clock
            sent = None if k == 0 else (k - 1) * self.dt + off[j + 1]
            now = t + off[j]
            value = (float(self.q_prev[j]), bool(self.halt_prev[j]))
            held = filt.receive(None if sent is None else (sent, value), now)
            if held is None or now - held[0] > self.q_timeout[j] + 1e-9:
                q[j], stale[j] = 0.0, k > 0  # step 0: no earlier step could have sent one
                halt[j] = False
            else:
                q[j], halt[j] = held[1]
        return q, stale, halt
