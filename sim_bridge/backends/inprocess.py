"""The in-process batch simulator: the same controller, perception, leader and
guard as the agents, stepping every robot of a platoon in one numpy loop.

For parameter studies, large fleets and fast tests. The multi-process backend
(``platoon-sim`` default) runs the identical step logic split across processes
over Zenoh; both feed :class:`sim_bridge.world.monitor.Monitor`.

Timing within one step k (shared with the agents' lockstep loop): every
follower measures at t_k, uses the q its follower sent at step k-1 (one step
of link delay, as over a real network), computes its command; the leader
does the same; the world integrates exactly over dt.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from agent.control import batch
from agent.control import batch_jit as kj
from agent.control.apc import ApcInput, ApcParams, ApcState, apc_step
from agent.control.guard import clamp_command
from agent.control.leader import LeaderOutput, LeaderState, vfo_params, vfo_step
from agent.control.perception import (
    compensate_motion,
    drop_isolated,
    obstacle_distances,
    pad_scans,
    range_bearing,
)
from agent.control.trace_leader import trace_step
from agent.core.files import atomic_output
from agent.core.joystick_trace import read_trace
from sim_bridge.backends.runloop import Progress, run_steps, summarise
from sim_bridge.backends.stepper import Senses, WorldStepper
from sim_bridge.faults.report import FaultObserver
from sim_bridge.faults.spec import active, q_filters
from sim_bridge.scenario import LoadedScenario
from sim_bridge.world.monitor import Monitor
from sim_bridge.world.realism import summary_of

StepHook = Callable[[float, np.ndarray, Any, dict[str, np.ndarray], dict[str, float]], None]
"""(t, poses, senses, the followers' diag (M-1,) arrays, the leader's u, w, q_in)"""

TRACE_KEYS = (
    "e_d",
    "e_beta",
    "rho_lo_d",
    "rho_hi_d",
    "rho_lo_b",
    "rho_hi_b",
    "u_d",
    "w_d",
    "u",
    "w",
    "q_in",
    "q_out",
    "f_l",
    "f_r",
    "saturated",
    "valid",
)


def _then(a: np.ndarray, last: float | bool) -> np.ndarray:
    """``np.append(a, last)`` for a 1-D array, without its generic-path overhead
    (about 3 us a call, four calls a step): the same values and dtype."""
    return np.concatenate((a, np.array((last,), dtype=a.dtype)))


def stack_params(configs: list[Any]) -> ApcParams:
    """One ApcParams whose fields are (M,) arrays, from per-follower configs."""
    ps = [ApcParams.from_config(c.controller, c.geometry.radius) for c in configs]
    first = ps[0]
    kw: dict[str, Any] = {}
    for name in first.__dataclass_fields__:
        vals = [getattr(p, name) for p in ps]
        if isinstance(vals[0], str):
            if len(set(vals)) != 1:
                raise ValueError(f"{name}: every follower of one batch must use the same choice")
            kw[name] = vals[0]
        elif name == "eta":
            kw[name] = float(vals[0])
        else:
            arr = np.asarray(vals, dtype=float)
            kw[name] = float(arr[0]) if np.all(arr == arr[0]) else arr
    return ApcParams(**kw)


def halt_mask(visible: np.ndarray, q_stale: np.ndarray, halt_rx: np.ndarray) -> np.ndarray:
    """(M-1,) followers that send q = 0 with the halt flag, as on board
    (agent.runtime.tick.decide): a lost predecessor, a stale q from the
    follower, or a halt it forwarded (``q_stale``, ``halt_rx``: (M-1,) per
    receiver robot 0..M-2; the last follower has no follower)."""
    return ~visible | _then(q_stale[1:], False) | _then(halt_rx[1:], False)


@dataclass(frozen=True)
class TraceSample:
    """One trace sample of an ensemble's runs end to end (their rows as in
    :meth:`Trace.extend_runs`): copies, held until the runs' traces take them."""

    t: float
    poses: np.ndarray
    diag: list[np.ndarray]
    """The :data:`TRACE_KEYS` columns, in that order."""
    lu: np.ndarray
    lq: np.ndarray


@dataclass
class Trace:
    """Time series of a run (decimated), for plots and tests."""

    every: int
    t: list[float] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    leader_u: list[float] = field(default_factory=list)
    leader_q: list[float] = field(default_factory=list)
    diag: dict[str, list[np.ndarray]] = field(default_factory=lambda: {k: [] for k in TRACE_KEYS})

    def add(
        self, t: float, poses: np.ndarray, diag: dict[str, np.ndarray], lu: float, lq: float
    ) -> None:
        self.t.append(t)
        self.poses.append(poses.copy())
        self.leader_u.append(lu)
        self.leader_q.append(lq)
        for k in TRACE_KEYS:
            self.diag[k].append(np.asarray(diag[k], dtype=float).copy())

    @staticmethod
    def extend_runs(
        traces: Sequence[Trace],
        samples: Sequence[TraceSample],
        robots: Sequence[slice],
        followers: Sequence[slice],
    ) -> None:
        """:meth:`add` of several runs stepped end to end (an ensemble's), for
        each of ``samples`` in order, run r's robots rows ``robots[r]`` of the
        sample's poses, its followers ``followers[r]`` of its diagnostics, its
        leader column r of ``lu`` and ``lq``: the samples stacked once, then
        each run's list extended by views of its rows (the same values its own
        ``add`` copies), where a call per sample and run cost ~15 list appends."""
        if not samples:
            return
        ts = [s.t for s in samples]
        poses = np.stack([s.poses for s in samples])
        cols = [(key, np.stack([s.diag[i] for s in samples])) for i, key in enumerate(TRACE_KEYS)]
        lu = np.stack([s.lu for s in samples]).T.tolist()
        lq = np.stack([s.lq for s in samples]).T.tolist()
        for tr, rk, fk, u0, q0 in zip(traces, robots, followers, lu, lq, strict=True):
            tr.t.extend(ts)
            tr.poses.extend(poses[:, rk])
            tr.leader_u.extend(u0)
            tr.leader_q.extend(q0)
            for key, col in cols:
                tr.diag[key].extend(col[:, fk])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {
            "t": np.asarray(self.t),
            "poses": np.asarray(self.poses),
            "leader_u": np.asarray(self.leader_u),
            "leader_q": np.asarray(self.leader_q),
        }
        out.update({k: np.asarray(v) for k, v in self.diag.items()})
        return out

    def save(self, path: Any) -> None:
        arrays: dict[str, Any] = self.arrays()
        with atomic_output(path) as f:  # a full disk leaves no partial trace
            np.savez_compressed(f, **arrays)


class BatchSim:
    """Step a whole platoon in one process."""

    def __init__(self, ls: LoadedScenario, trace_every: int = 10, ticks_dir: Any = None) -> None:
        self.ls = ls
        sc = ls.scenario
        self.dt = sc.dt
        self.world = WorldStepper(ls)
        self.m = len(ls.configs)
        fcfg = ls.configs[1:]
        self.params = stack_params(fcfg)
        self.state = ApcState.initial(self.params, self.m - 1)
        self.mask_r = np.array(
            [c.geometry.predecessor_radius + c.controller.mask_margin for c in fcfg]
        )
        # Half-angle of each robot's follower mask (0: none, or no follower).
        self.rear_mask = np.array(
            [
                c.controller.follower_mask_angle
                if c.controller.follower_mask == "sector" and i + 1 < self.m
                else 0.0
                for i, c in enumerate(ls.configs)
            ]
        )
        # controller.scan_filter: isolated (perception.drop_isolated); 0: off
        self.scan_filter = np.array(
            [
                c.controller.scan_filter_radius if c.controller.scan_filter == "isolated" else 0.0
                for c in ls.configs
            ]
        )
        self.vfo = vfo_params(ls.configs[0])
        self.waypoints = np.asarray(ls.configs[0].leader.waypoints, dtype=float)
        self.leader = LeaderState()
        self.joystick = None  # leader.trace: the recorded joystick trace it replays
        if ls.configs[0].leader.trace is not None:
            self.joystick = read_trace(ls.configs[0].leader.trace)
        # (M,) contiguous floats: what clamp_command's batch.rows makes of them
        self.u_max = np.array([c.controller.u_max for c in ls.configs], dtype=float)
        self.w_max = np.array([c.controller.w_max for c in ls.configs], dtype=float)
        self.q_prev = np.zeros(self.m - 1)  # q sent by follower j to its predecessor, last step
        self.halt_prev = np.zeros(self.m - 1, dtype=bool)  # ... and its halt flag
        # q_drop / q_delay / q_cut: what each predecessor receives of q_prev (docs/safety.md)
        self.q_filters = q_filters(ls)
        self.q_timeout = np.array([c.safety.q_timeout for c in ls.configs[:-1]])
        self.monitor = Monitor(
            ls.world,
            ls.ids,
            self.world.radii,
            np.array([c.controller.d_col for c in fcfg]),
            self.world.d_con,
            self.world.beta_con,
            sc.monitor.stall_seconds,
            sc.monitor.stall_distance,
        )
        self.trace = Trace(trace_every)
        self.lost = np.zeros(self.m - 1, dtype=bool)
        self.observer = FaultObserver(
            sc.faults, ls.ids, self.dt, float(min(c.safety.q_timeout for c in ls.configs))
        )
        # Per-run constants of the step, hoisted (tests/reference/inprocess_v1.py
        # is the step before; tests/unit/test_step_fast.py holds the two equal).
        self._filter_any = bool(self.scan_filter[1:].any())
        self._filter_on = (self.scan_filter[1:] > 0)[:, None, None]
        self._rear_f = self.rear_mask[1:]
        self._halt_clear: np.ndarray | None = None
        """The all-False halt flags the step made last (``halt_prev`` is it until a
        halt is sent): the step then knows no halt arrives without looking."""
        self._no_stale = np.zeros(self.m - 1, dtype=bool)
        self._no_stale.flags.writeable = False  # _received_q's q_stale without link faults
        self._padded: tuple[list[np.ndarray], tuple[np.ndarray, ...], np.ndarray, int] | None = None
        """The scans stacked by ``pad_scans`` (the scans list, its arrays, the stack,
        the first robot in it): a scan lasts ``lidar_every`` steps, the stack is
        reused until then."""
        # The leader's scan goes through the followers' compensate_motion when its
        # clearance rules use it, no scan filter is on (drop_isolated looks at the
        # padding) and the batch kernels run (the numpy code keeps its two calls).
        self._fuse_leader = bool(
            ls.configs[0].leader.clearance_check and not self.scan_filter.any()
        )
        self.on_step: StepHook | None = None
        """Called each step with (t, poses, senses, diag, leader) before the world moves
        (platoon-sim's recording / --viewer: sim_bridge/backends/inprocess_telemetry.py)."""
        self.recorder: Any = None
        """Every robot's ticks for platoon-replay (sim_bridge/backends/inprocess_record.py)."""
        if ticks_dir is not None:
            from sim_bridge.backends.inprocess_record import BatchTickRecorder

            self.recorder = BatchTickRecorder(self, ticks_dir)

    @property
    def poses(self) -> np.ndarray:
        return self.world.poses

    def step(self) -> dict[str, np.ndarray]:
        """One step of the whole platoon (timing: the module's docstring).

        The same operations on the same values as the step of
        tests/reference/inprocess_v1.py, less the work whose result that step
        threw away: the scans are stacked once per LiDAR cycle, the follower mask,
        the NaN for unseen predecessors and the halt flags are computed only when
        something calls for them (a stale q, a lost predecessor, a forwarded halt)."""
        P = self.world.poses
        sen = self.world.sense()
        t = sen.t
        Po = P if sen.odom_poses is None else sen.odom_poses  # what the robots' odometry says
        if self._fuse_leader and batch.jit_enabled():
            # the leader's scan compensated in the followers' call (one more row:
            # the same element-wise arithmetic, numpy's cos/sin of its headings)
            every = compensate_motion(self._stacked_scans(sen.scans, 0), sen.scan_poses, Po)
            pts = every[1:]
            lead_pts: np.ndarray | None = every[0, : len(sen.scans[0])]
        else:
            pts = compensate_motion(self._stacked_scans(sen.scans), sen.scan_poses[1:], Po[1:])
            lead_pts = self.leader_points(sen)
        if self._filter_any:
            pts = np.where(self._filter_on, drop_isolated(pts, self.scan_filter[1:]), pts)
        d, beta = range_bearing(sen.rel)
        clean_q, q_rx, q_stale, halt_rx, rear = self._q_now(sen.step, t)
        d_l, d_r, d_wl, d_wr = obstacle_distances(pts, sen.rel, self.mask_r, rear)
        # Lost predecessor: stop translating, send q = 0 (docs/safety.md).
        visible = self.visibility(sen)
        seen_all = all(visible.tolist())  # bool(visible.all()), without its wrapper
        if not seen_all:
            d = np.where(visible, d, np.nan)
        q_in = np.empty(self.m - 1, dtype=q_rx.dtype)  # _then(q_rx[1:], 1.0), in place
        q_in[:-1] = q_rx[1:]
        q_in[-1] = 1.0
        out = apc_step(
            self.params, self.state, ApcInput(d, beta, d_l, d_r, d_wl, d_wr, q_in), self.dt
        )
        if seen_all and (clean_q or not (q_stale[1:].any() or halt_rx[1:].any())):
            halt = np.zeros(self.m - 1, dtype=bool)  # what halt_mask gives then
            self._halt_clear = halt
        else:
            halt = halt_mask(visible, q_stale, halt_rx)
            if halt.any():
                q_out = np.where(halt, 0.0, out.q_out)
                out = replace(out, q_out=q_out, diag={**out.diag, "q_out": q_out})
        if seen_all:  # note_lost's work when every predecessor is seen
            self.halt_prev = halt
            self.lost = ~visible
        else:
            self.note_lost(t, visible, halt)
        self.state = out.state
        lead = self.leader_step(q_rx, lead_pts)
        u = np.empty(self.m)
        w = np.empty(self.m)
        u[0], w[0] = lead.u, lead.w
        u[1:], w[1:] = out.u, out.w
        if batch.jit_loaded():  # clamp_command's own kernel on these (M,) float rows
            uw = np.empty((2, self.m))
            kj.clamp_rows(u, w, self.u_max, self.w_max, uw)
            u, w = uw[0], uw[1]
        else:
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

    def _q_now(
        self, k: int, t: float
    ) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(clean, q_rx, q_stale, halt_rx, the follower mask half-angles) of step k:
        ``clean`` when no link fault is set and no halt was sent last step, so
        every q arrives, none is stale and none carries a halt (what
        :meth:`_received_q` and the any() calls on its flags would say then)."""
        if not self.q_filters and self.halt_prev is self._halt_clear:
            return True, self.q_prev, self._no_stale, self.halt_prev, self._rear_f
        q_rx, q_stale, halt_rx = self._received_q(k, t)
        # The follower mask only while the follower's q arrives (it is there).
        if q_stale.any():
            rear = np.where(_then(q_stale, False), 0.0, self.rear_mask)[1:]
        else:
            rear = self._rear_f
        return False, q_rx, q_stale, halt_rx, rear

    def _stacked_scans(self, scans: list[np.ndarray], first: int = 1) -> np.ndarray:
        """``pad_scans(scans[first:])``, made once per scan: the same list holding
        the same arrays (read only here) stacks to the same values."""
        held = self._padded
        if (
            held is not None
            and held[0] is scans
            and held[3] == first
            and len(held[1]) == len(scans)
            and all(a is b for a, b in zip(held[1], scans, strict=True))
        ):
            return held[2]
        stack = pad_scans(scans[first:])
        self._padded = (scans, tuple(scans), stack, first)
        return stack

    def trace_step(
        self, t: float, P: np.ndarray, diag: dict[str, np.ndarray], u: np.ndarray, q_rx: np.ndarray
    ) -> None:
        """After the world moved: every ``trace.every`` steps, one sample."""
        if self.world.k % self.trace.every == 0:
            # the leader's own q_in (from f1); q_in[0] is f1's, from f2
            self.trace.add(t, P, diag, float(u[0]), float(q_rx[0]))

    def visibility(self, sen: Senses) -> np.ndarray:
        """(M-1,) predecessor detections the controllers get: the camera's,
        less any ``camera_blind`` fault."""
        faults = self.ls.scenario.faults
        blind = active(faults, "camera_blind", self.ls.ids, sen.t)[1:] if faults else None
        return sen.visible & ~blind if blind is not None else sen.visible

    def note_lost(self, t: float, visible: np.ndarray, halt: np.ndarray) -> None:
        """Remember the halt flags sent and log each newly lost predecessor."""
        self.halt_prev = halt
        if not visible.all():  # else no predecessor is newly lost
            for j in np.flatnonzero(~visible & ~self.lost):
                rid = self.ls.ids[j + 1]
                self.monitor.event(t, rid, "lost_predecessor", "predecessor not seen")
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

    def leader_step(self, q_rx: np.ndarray, lead_pts: np.ndarray | None) -> LeaderOutput:
        """The leader's tick (its own q_in is ``q_rx[0]``, from f1): VFO to its
        waypoints from its true pose, or the joystick trace it replays."""
        q_in = float(q_rx[0])
        if self.joystick is not None:
            lead = trace_step(self.vfo, self.leader, self.joystick, q_in, self.dt, lead_pts)
        else:
            P = self.world.poses
            lead = vfo_step(self.vfo, self.leader, P[0], self.waypoints, q_in, lead_pts)
        self.leader = lead.state
        return lead

    def account(
        self,
        t: float,
        P: np.ndarray,
        sen: Senses,
        diag: dict[str, np.ndarray],
        u: np.ndarray,
        w: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The monitor's check of this step, then the command faults
        (``motor_stuck``) and what the fault observer sees: the (u, w) to apply."""
        self.monitor.update(t, P, diag, self.leader.done, los=sen.los_clearance)
        return self.command_faults(t, u, w)

    def command_faults(
        self, t: float, u: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``motor_stuck`` faults on (u, w), and what the fault observer sees
        (the ensemble calls this alone: its MonitorBatch did the monitor's part)."""
        faults = self.ls.scenario.faults
        if faults:
            stuck = active(faults, "motor_stuck", self.ls.ids, t)
            u, w = np.where(stuck, 0.0, u), np.where(stuck, 0.0, w)
            self.observer.update(t, u)
        return u, w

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

    def run(self, progress: Progress | None = None, progress_every: float = 5.0) -> dict[str, Any]:
        def step() -> bool:
            self.step()
            return True

        def info() -> dict[str, Any]:
            return {
                "leader_done": self.leader.done,
                "waypoint": self.leader.waypoint,
                "q_leader": float(self.q_prev[0]),
            }

        wall, _ = run_steps(self.ls, self.monitor, step, info, progress, progress_every)
        return self.summary(wall)

    def summary(self, wall: float) -> dict[str, Any]:
        """``summary.json`` of the run so far (``wall``: the seconds it cost)."""
        extra: dict[str, Any] = {}
        if self.ls.scenario.faults:
            extra["faults"] = self.observer.report(self.monitor.t)
            extra["detections_dropped"] = {
                r: int(n) for r, n in zip(self.ls.ids[1:], self.world.dropped, strict=True)
            }
            extra["spurious_returns"] = {
                r: int(n) for r, n in zip(self.ls.ids[1:], self.world.spurious, strict=True)
            }
            extra["q_faults"] = {
                self.ls.ids[j + 1]: f.counters() for j, f in self.q_filters.items()
            }
        extra.update(summary_of(self.ls, self.world))
        return summarise(self.ls, self.monitor, wall, "inprocess", **extra)
