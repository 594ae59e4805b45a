"""Ensembles: B independent in-process runs stepped in one set of arrays.

A study asks how the law behaves across courses, seeds, gains and platoon
lengths: many runs, each small. One :class:`~sim_bridge.backends.inprocess.BatchSim`
step of a 3-robot platoon is mostly per-call overhead (a few hundred numpy
calls on length-2 arrays), so B runs stepped one after another cost B times
that. :class:`EnsembleSim` steps them together instead:

* every run's followers go through **one** :func:`agent.control.apc.apc_step`
  call (eqs. 8-30), their parameters stacked per follower, and one
  perception call (:func:`agent.control.perception.obstacle_distances`,
  :func:`~agent.control.perception.compensate_motion`, for the leaders'
  scans too), one :func:`~agent.control.guard.clamp_command` and one
  :func:`~sim_bridge.world.kinematics.integrate_unicycle`; the q, stale and
  halt flags each follower gets from its own follower are shifted over all
  runs at once;
* runs on the same course share one line-of-sight query
  (:meth:`sim_bridge.world.world.World.segment_clearance`) and one obstacle
  clearance query for the monitors per step;
* every run's leader goes through one
  :func:`agent.control.leader_batch.vfo_step_rows` (bit for bit ``vfo_step``;
  the leaders' states kept as arrays), and every run's monitor through one
  :meth:`sim_bridge.world.monitor_batch.MonitorBatch.update` (from the second
  step on, on the fast path; each monitor holds views of its rows, so its
  summary is read as before; on the reference path, or at the first step, each
  run's own ``Monitor.update`` through :class:`ClearanceCache`);
* every run's sensing through one :class:`~sim_bridge.world.batch_sensing.BatchSensing`:
  the LiDAR ray casts of all runs (all courses) in one compiled call, the
  camera detections of all runs in one pass, each run's own generator making
  its own draws in its own order (so its noise is the run's alone);
* what is per run stays per run and is the very code a single run uses:
  each run is a ``BatchSim`` (its own ``WorldStepper`` with its random
  generators and world faults; its own leader state, q link with its faults,
  monitor state, fault observer and trace), whose per-run pieces
  (``visibility``, ``note_lost``, ``account`` or its fault half
  ``command_faults``, ``summary``) ``BatchSim.step`` calls too; the ones that
  change nothing for a run without faults (its ``_received_q`` without link
  faults, ``visibility``, ``command_faults``) are done for such runs over all
  of them at once, and so are ``trace_step`` (:meth:`Trace.extend_runs`) and
  the world's ``moved`` (each run's stepper reads its rows of the ensemble's
  :class:`~sim_bridge.backends.stepper.SharedRows`);
* nothing per run is rebuilt each step that a layout can hold: the poses
  are carried end to end from the last integration, the row slices made
  once per layout, a run's :class:`Senses` built only where its own code
  reads one, and its q link, halt and lost flags and leader state kept end
  to end, handed to its ``BatchSim`` where its own methods read them
  (:meth:`EnsembleSim._sync`).

Every array operation above is elementwise or reduces within one robot, so
each run's numbers are those of the run alone (``tests/unit/test_ensemble.py``
holds the traces equal to 1e-12; in every comparison made they were
bit-identical). Throughput: docs/benchmarks.md, "Ensembles".

A run that ends (goal and ``settle_seconds``, stall, or its duration) is
summarised at once and dropped from the arrays, so it stops costing.

What one ensemble cannot mix: the law's string choices (``q_reading``,
``obstacle_sign``, ``start_envelope``) and ``dt``: :class:`EnsembleSim`
refuses such a mix with one line naming the field; :func:`run_ensemble`
groups the runs by them and steps each group as its own ensemble. Faults:
every in-process fault is per run already (world faults in the run's
``WorldStepper``, q faults in its link filters, ``camera_blind`` and
``motor_stuck`` by mask); process faults are refused by name, as the
in-process backend refuses them. Not supported: tick recording
(``ticks_dir``) and the per-step hook (``on_step``, the viewer).

``wall_time`` and ``realtime_factor`` in a run's summary are its share of
the ensemble's wall time (each step's time split evenly among the runs it
stepped); every other field is what the run alone gives.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import replace
from typing import Any, cast, overload

import numpy as np

from agent.control.apc import ApcInput, ApcParams, ApcState, apc_step
from agent.control.guard import clamp_command
from agent.control.leader import LeaderState
from agent.control.leader_batch import vfo_batch, vfo_step_rows
from agent.control.perception import compensate_motion, obstacle_distances, range_bearing
from sim_bridge.backends.inprocess import TRACE_KEYS, BatchSim, Trace, TraceSample
from sim_bridge.backends.runloop import settled
from sim_bridge.backends.stepper import SharedRows
from sim_bridge.faults.spec import PROCESS_KINDS
from sim_bridge.scenario import LoadedScenario
from sim_bridge.world import fastpath
from sim_bridge.world.batch_sensing import BatchSensing, RowSlices, row_slices
from sim_bridge.world.kinematics import integrate_unicycle
from sim_bridge.world.monitor_batch import MonitorBatch
from sim_bridge.world.world import World

EnsembleProgress = Callable[[int, int, float], None]
"""``(runs finished, runs in all, sim time of the ensemble stepping now)``:
called when a run finishes and every ``progress_every`` s of sim time."""

NO_TRACE = 2**62
"""A ``trace_every`` no run reaches: no trace samples kept."""

MAX_BATCH = 200
"""run_ensemble's default cap on the runs per ensemble. Measured once (short
runs of 1 s, 1000 of them through run_ensemble, process CPU, load ~3): 9.25 s
in one ensemble, 5.7-6.1 s in ensembles of 50, 100, 200 or 400: past a few
hundred runs a larger ensemble costs more per run-step (a larger working set),
and below that the per-call overhead it saves is already small."""

CHOICES = ("q_reading", "obstacle_sign", "start_envelope")
"""The controller's string choices: one code path per value, so one per ensemble."""


def mix_key(ls: LoadedScenario) -> tuple[Any, ...]:
    """What every run of one ensemble must share: ``dt`` and the law's choices."""
    ctrl = ls.configs[-1].controller
    return (ls.scenario.dt, *(getattr(ctrl, c, "centred") for c in CHOICES))


def unsupported_feature(ls: LoadedScenario) -> str | None:
    """The first scenario or config field this run sets that the ensemble's
    shared arrays do not model (the lone BatchSim does): the ``realism``
    imperfections (its actuation and odometry), ``controller.scan_filter`` and a
    joystick-trace leader (``leader.trace``). None: the ensemble steps it."""
    if ls.realism.any:
        return "realism"
    for c in ls.configs:
        if c.controller.scan_filter != "none":
            return "controller.scan_filter"
    if ls.configs[0].leader.trace:
        return "leader.trace"
    return None


def check_mix(scenarios: Sequence[LoadedScenario]) -> None:
    """Raise ValueError (one line, naming the field) if the runs cannot share
    one ensemble, or one of them is not a run an ensemble steps."""
    if not scenarios:
        raise ValueError("scenarios: an ensemble needs at least one run")
    first = mix_key(scenarios[0])
    names = ("dt", *(f"controller.{c}" for c in CHOICES))
    for i, ls in enumerate(scenarios):
        if len(ls.configs) < 2:
            raise ValueError(f"run {i} ({ls.scenario.name}): robots: an ensemble needs followers")
        for name, a, b in zip(names, first, mix_key(ls), strict=True):
            if a != b:
                raise ValueError(
                    f"{name}: run 0 has {a!r}, run {i} ({ls.scenario.name}) {b!r}; one "
                    "ensemble steps one choice (run_ensemble groups runs by it)"
                )
        unsupported = unsupported_feature(ls)
        if unsupported:
            raise ValueError(
                f"{unsupported}: run {i} ({ls.scenario.name}) uses it, which the ensemble "
                "does not step yet (run it alone: platoon-sweep --simulate each)"
            )
        bad = sorted({f.kind for f in ls.scenario.faults if f.kind in PROCESS_KINDS})
        if bad:
            raise ValueError(
                f"faults: run {i} ({ls.scenario.name}) has {', '.join(bad)}, "
                "a multi-process fault; the ensemble is in-process"
            )


def stack_runs_params(params: Sequence[ApcParams], sizes: Sequence[int]) -> ApcParams:
    """One ApcParams over the followers of several runs (``sizes[r]`` followers
    of run r, whose own params broadcast to them); a field equal everywhere
    stays a scalar, as :func:`sim_bridge.backends.inprocess.stack_params` does."""
    first = params[0]
    kw: dict[str, Any] = {}
    for name in first.__dataclass_fields__:
        vals = [getattr(p, name) for p in params]
        if isinstance(vals[0], str):
            kw[name] = vals[0]  # check_mix: the same in every run
            continue
        arr = np.concatenate(
            [
                np.broadcast_to(np.asarray(v, dtype=float), (n,))
                for v, n in zip(vals, sizes, strict=True)
            ]
        )
        kw[name] = float(arr[0]) if np.all(arr == arr[0]) else arr
    return ApcParams(**kw)


def stack_states(states: Sequence[ApcState], sizes: Sequence[int]) -> ApcState:
    """The followers of several runs' states, end to end."""
    fields = ApcState.__dataclass_fields__

    def cat(name: str) -> np.ndarray:
        return np.concatenate(
            [
                np.broadcast_to(np.asarray(getattr(s, name)), (n,))
                for s, n in zip(states, sizes, strict=True)
            ]
        )

    return ApcState(*(cat(f) for f in fields))


class RunDiag(Mapping[str, np.ndarray]):
    """One run's rows of the ensemble's controller diagnostics, sliced when
    read: a run's own ``account`` (the per-run monitor path) reads 3 of its
    ~30 keys, so slicing them all would be wasted."""

    __slots__ = ("_diag", "_rows")

    def __init__(self, diag: dict[str, np.ndarray], rows: slice) -> None:
        self._diag, self._rows = diag, rows

    def __getitem__(self, key: str) -> np.ndarray:
        return self._diag[key][self._rows]

    def __iter__(self) -> Iterator[str]:
        return iter(self._diag)

    def __len__(self) -> int:
        return len(self._diag)


class LeaderScans(Sequence["np.ndarray | None"]):
    """Each leader's scan in its frame now (None for a leader whose clearance
    rules do not use one), sliced from the padded (L, K, 2) array when read:
    ``vfo_step_batch`` reads only the few leaders that switch waypoint, so
    slicing all B every step would be wasted."""

    __slots__ = ("_len", "_now", "_row")

    def __init__(self, now: np.ndarray, row: list[int | None], lens: list[int]) -> None:
        self._now, self._row, self._len = now, row, lens

    @overload
    def __getitem__(self, k: int) -> np.ndarray | None: ...

    @overload
    def __getitem__(self, k: slice) -> list[np.ndarray | None]: ...

    def __getitem__(self, k: int | slice) -> np.ndarray | list[np.ndarray | None] | None:
        if isinstance(k, slice):
            return [self[i] for i in range(len(self))[k]]
        j = self._row[k]
        return None if j is None else self._now[j, : self._len[k]]

    def __len__(self) -> int:
        return len(self._row)


class ClearanceCache:
    """The world as a run's monitor sees it: ``clearance`` of the points the
    ensemble asked its course about this step (for all runs on it at once)
    comes from that answer; any other query goes to the world itself."""

    def __init__(self, world: World) -> None:
        self.world = world
        self._pts: np.ndarray | None = None
        self._clear: np.ndarray | None = None

    def hold(self, pts: np.ndarray, clear: np.ndarray) -> None:
        self._pts, self._clear = pts, clear

    def clearance(self, points: np.ndarray) -> np.ndarray:
        pts, clear = self._pts, self._clear
        if pts is not None and clear is not None and np.array_equal(points, pts):
            return clear
        return self.world.clearance(points)

    def __getattr__(self, name: str) -> Any:
        if name == "world":  # not set yet (a copy being built): no recursion
            raise AttributeError(name)
        return getattr(self.world, name)


def world_key(world: World) -> tuple[Any, ...]:
    """Runs whose worlds have the same geometry can share its queries."""
    return (
        world.segments.tobytes(),
        world.discs.tobytes(),
        tuple(p.tobytes() for p in world.polygons),
        world.bounds,
    )


class EnsembleSim:
    """Step the runs of ``scenarios`` together; ``summaries[i]`` is run i's
    summary once it has ended, ``sims[i]`` its ``BatchSim`` (trace, monitor)."""

    def __init__(self, scenarios: Sequence[LoadedScenario], trace_every: int = 10) -> None:
        check_mix(scenarios)
        self.sims = [BatchSim(ls, trace_every) for ls in scenarios]
        self.dt = self.sims[0].dt
        self.summaries: list[dict[str, Any] | None] = [None] * len(self.sims)
        self.k = 0
        """Steps done: every active run's (the runs start together and step together)."""
        self.n_steps = [round(ls.scenario.duration / ls.scenario.dt) for ls in scenarios]
        self.walls = np.zeros(len(self.sims))
        self.active = list(range(len(self.sims)))
        keys: dict[tuple[Any, ...], int] = {}
        self.world_of = [keys.setdefault(world_key(ls.world), len(keys)) for ls in scenarios]
        self._samples: list[TraceSample] = []
        """Trace samples of the active runs since the last layout (_finish hands them on)."""
        self._cached = [ClearanceCache(s.monitor.world) for s in self.sims]
        for s, c in zip(self.sims, self._cached, strict=True):
            s.monitor.world = cast(World, c)
        self._arrange(self.active, None)

    # ------------------------------------------------------------- layout

    def _arrange(self, active: list[int], keep: np.ndarray | None) -> None:
        """Lay out the arrays of the ``active`` runs (``keep``: which followers
        of the previous layout carry on, None at the start)."""
        sims = [self.sims[i] for i in active]
        nf = [s.m - 1 for s in sims]
        self.active = active
        self.f_at = np.concatenate([[0], np.cumsum(nf)]).astype(int)
        """Run k's followers are rows f_at[k]:f_at[k + 1] of the follower arrays."""
        m = [s.m for s in sims]
        self.r_at = np.concatenate([[0], np.cumsum(m)]).astype(int)
        """... and its robots rows r_at[k]:r_at[k + 1] of the robot arrays."""
        self.r_sl, self.f_sl = row_slices(self.r_at), row_slices(self.f_at)
        """Run k's robot rows and follower rows, as slices made once per layout."""
        self._P = np.concatenate([s.world.poses for s in sims])
        """Every active run's poses end to end: the last step's integration (each
        run's ``world.poses`` is a view of its rows), concatenated on a new layout."""
        self.lead_rows = self.r_at[:-1]
        self.fol_rows = np.setdiff1d(np.arange(self.r_at[-1]), self.lead_rows)
        self.params = stack_runs_params([s.params for s in sims], nf)
        if keep is None:
            self.state = stack_states([s.state for s in sims], nf)
        else:
            self.state = self.state.take(keep)
        self.mask_r = np.concatenate([s.mask_r for s in sims])
        self.rear_mask = np.concatenate([s.rear_mask[1:] for s in sims])
        self.u_max = np.concatenate([s.u_max for s in sims])
        self.w_max = np.concatenate([s.w_max for s in sims])
        groups: dict[int, list[int]] = {}
        for k, i in enumerate(active):
            groups.setdefault(self.world_of[i], []).append(k)
        self.groups = [(self.sims[active[ks[0]]].ls.world, ks) for ks in groups.values()]
        self.group_rows = [
            np.concatenate([np.arange(self.r_at[k], self.r_at[k + 1]) for k in ks])
            for ks in groups.values()
        ]
        """Each course's robot rows, its runs' in ``groups`` order."""
        self.pred_rows = self.fol_rows - 1
        self.group_fols = [
            (
                np.concatenate([np.arange(self.r_at[k] + 1, self.r_at[k + 1]) for k in ks]),
                np.concatenate([np.arange(self.f_at[k], self.f_at[k + 1]) for k in ks]),
            )
            for ks in groups.values()
        ]
        """... and its followers' robot rows and their follower positions."""
        self._monitors: MonitorBatch | None = None  # rebuilt at the next step
        self.steps_of = np.array([self.n_steps[i] for i in active])
        self.settle_of = np.array([s.ls.scenario.monitor.settle_seconds for s in sims], dtype=float)
        """Each active run's step count and settle_seconds (the runs' ends, at once)."""
        self.leaders = vfo_batch([s.vfo for s in sims], [s.waypoints for s in sims])
        self._scans: np.ndarray | None = None  # padded follower scans, rebuilt on a new scan
        self._scan_poses: np.ndarray | None = None
        self.clearance_leaders = [
            k for k, s in enumerate(sims) if s.ls.configs[0].leader.clearance_check
        ]
        self._lead_scans: np.ndarray | None = None  # ... and the leaders' (those that use it)
        self._lead_row: list[int | None] = [None] * len(sims)
        """Leader k's row in the leaders' padded scans (None: it uses none)."""
        for j, k in enumerate(self.clearance_leaders):
            self._lead_row[k] = j
        self._lead_lens = [0] * len(sims)  # each leader's scan length, set with the scans
        self._lead_has_scan = np.array([j is not None for j in self._lead_row], dtype=bool)
        self._lead_scan_poses: np.ndarray | None = None
        self.cache = [self._cached[i] for i in active]
        self._steppers = [s.world for s in sims]
        self.timed = [k for k, st in enumerate(self._steppers) if st.lidar_timing is not None]
        self._rows = SharedRows(
            self._P,
            np.concatenate([st.last_u for st in self._steppers]),
            np.concatenate([st.last_w for st in self._steppers]),
            self.k,
        )
        for k, st in enumerate(self._steppers):
            if st.lidar_timing is None:
                st.attach(self._rows, self.r_sl[k])
        self.sensing = BatchSensing(self._steppers)
        self._sims = sims
        self.faulty = [bool(s.ls.scenario.faults) for s in sims]
        self.faulty_runs = [k for k, f in enumerate(self.faulty) if f]
        self.q_filtered = [k for k, s in enumerate(sims) if s.q_filters]
        # Each run's q link state end to end (its own arrays: _sync).
        self.q_prev_all = np.concatenate([s.q_prev for s in sims])
        self.halt_prev_all = np.concatenate([s.halt_prev for s in sims])
        self.lost_all = np.concatenate([s.lost for s in sims])
        # Each run's leader state (waypoint, done, prev_u; no clock: no trace
        # replay), the ensemble's, written to its BatchSim by _sync.
        self.lead_wp = np.array([s.leader.waypoint for s in sims], dtype=int)
        self.lead_done = np.array([s.leader.done for s in sims], dtype=bool)
        self.lead_prev_u = np.array([s.leader.prev_u for s in sims], dtype=float)

    def _sync(self, k: int) -> None:
        """Hand active run k's BatchSim its q link, halt and lost flags and leader
        state, which the ensemble keeps end to end: each step for a run whose own
        methods read them then (``_received_q`` with link faults, ``note_lost``,
        ``account``), else once when runs end (its summary, a new layout)."""
        s, fk = self._sims[k], self.f_sl[k]
        s.q_prev, s.halt_prev, s.lost = (
            self.q_prev_all[fk],
            self.halt_prev_all[fk],
            self.lost_all[fk],
        )
        s.leader = LeaderState(
            int(self.lead_wp[k]), bool(self.lead_done[k]), float(self.lead_prev_u[k])
        )

    def _shift(self, cat: np.ndarray, last: Any) -> np.ndarray:
        """(F,) per follower: what it gets from its own follower, from the
        (F,) array of what each robot 0..M-2 of each run receives (``q``, stale,
        halt); ``last`` for each run's last follower, which has none (the
        ``np.append(x[1:], last)`` of BatchSim.step, over every run at once)."""
        out = np.empty_like(cat)
        out[:-1] = cat[1:]
        out[self.f_at[1:] - 1] = last
        return out

    def _received_q(self, sims: list[BatchSim]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``BatchSim._received_q`` of every run, end to end: a run without q
        faults receives its followers' last q and halt flags as sent (what its
        own call returns), so only the runs with link faults make the call."""
        q, halt = self.q_prev_all, self.halt_prev_all
        stale = np.zeros(len(q), dtype=bool)
        if self.q_filtered:
            q, halt = q.copy(), halt.copy()
            for k in self.q_filtered:
                fk = slice(self.f_at[k], self.f_at[k + 1])
                st = sims[k].world
                q[fk], stale[fk], halt[fk] = sims[k]._received_q(st.k, st.t)
        return q, stale, halt

    def _los(self, P: np.ndarray) -> tuple[RowSlices, np.ndarray]:
        """Each active run's (M-1,) LOS clearances, one query per course; and
        all of them end to end in follower row order (the monitors' input)."""
        if len(self.groups) == 1:
            los_all = self.groups[0][0].segment_clearance(
                P[self.fol_rows, :2], P[self.pred_rows, :2]
            )
        else:
            los_all = np.empty(len(self.fol_rows))
            for (world, _), (rows, at) in zip(self.groups, self.group_fols, strict=True):
                los_all[at] = world.segment_clearance(P[rows, :2], P[rows - 1, :2])
        return RowSlices(los_all, self.f_sl), los_all

    def _follower_scans(self) -> tuple[np.ndarray, np.ndarray]:
        """Every follower's newest scan, NaN-padded to one length (padding is
        masked out by obstacle_distances, as pad_scans' is), and its pose."""
        if self._scans is None or self.sensing.any_new:
            scans = [sc for st in self._steppers for sc in (st.scans or [])[1:]]
            k = max(max((len(sc) for sc in scans), default=0), 1)
            pts = np.full((len(scans), k, 2), np.nan)
            for i, sc in enumerate(scans):
                pts[i, : len(sc)] = sc
            self._scans = pts
            self._scan_poses = np.concatenate([st.scan_poses[1:] for st in self._steppers])
        assert self._scan_poses is not None
        return self._scans, self._scan_poses

    def _obstacle_distances(
        self, pts: np.ndarray, rel: np.ndarray, rear: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """obstacle_distances over every follower of every run in one call (the
        compiled perception finds each point's row by binary search; a walk from
        row 0 once made this cost the square of the rows, and it ran in blocks)."""
        return obstacle_distances(pts, rel, self.mask_r, rear)

    def _leader_points(self, P: np.ndarray) -> tuple[LeaderScans, np.ndarray | None]:
        """Each leader's scan in its frame now (BatchSim.leader_points), in one
        compensate_motion call over the NaN-padded scans; None where unused.
        And all of them as one (B, K, 2) array, NaN past each scan's end and
        for the leaders without one (None if no leader uses one)."""
        rows = self.clearance_leaders
        if not rows:
            return LeaderScans(np.empty((0, 0, 2)), self._lead_row, self._lead_lens), None
        if self._lead_scans is None or self.sensing.any_new:
            scans = [(self._steppers[k].scans or [])[0] for k in rows]
            n = max(max(len(sc) for sc in scans), 1)
            pts = np.full((len(rows), n, 2), np.nan)
            for j, sc in enumerate(scans):
                pts[j, : len(sc)] = sc
            self._lead_scans = pts
            self._lead_scan_poses = np.stack([self._steppers[k].scan_poses[0] for k in rows])
            self._lead_lens = [0] * len(self._steppers)
            for k, sc in zip(rows, scans, strict=True):
                self._lead_lens[k] = len(sc)
        assert self._lead_scan_poses is not None
        now = compensate_motion(self._lead_scans, self._lead_scan_poses, P[self.r_at[rows]])
        if len(rows) == len(self._steppers):
            return LeaderScans(now, self._lead_row, self._lead_lens), now
        padded = np.full((len(self._steppers), *now.shape[1:]), np.nan)
        padded[rows] = now
        return LeaderScans(now, self._lead_row, self._lead_lens), padded

    def _clearances(self, P: np.ndarray, hold: bool) -> np.ndarray:
        """Every robot's obstacle clearance for the monitors, one query per
        course, in robot row order; ``hold``: also hand each run's rows to its
        monitor's :class:`ClearanceCache` (for a per-run ``Monitor.update``)."""
        clear = np.empty(len(P))
        for (world, ks), rows in zip(self.groups, self.group_rows, strict=True):
            pts = P[rows, :2]
            clear[rows] = world.clearance(pts)
            if hold:
                for k in ks:
                    rk = slice(self.r_at[k], self.r_at[k + 1])
                    self.cache[k].hold(P[rk, :2], clear[rk])
        return clear

    def _monitor_batch(self, sims: list[BatchSim]) -> MonitorBatch | None:
        """The active runs' monitors as one :class:`MonitorBatch` once each has
        had its first (per-run) update, on the fast path only; else None."""
        if self._monitors is None and fastpath.enabled():
            mons = [s.monitor for s in sims]
            if all(m._anchor is not None and m._acc is not None for m in mons):
                self._monitors = MonitorBatch(mons)
        return self._monitors

    # --------------------------------------------------------------- step

    def step(self) -> list[int]:
        """One step of every active run; returns the runs that ended with it."""
        sims = self._sims
        fa, f_sl, r_sl = self.f_at, self.f_sl, self.r_sl
        P = self._P
        los_runs, los_all = self._los(P)
        self.sensing.sense_rows(P, los_runs)
        t = sims[0].world.t
        rel, visible = self._detections()
        q_recv, stale_recv, halt_recv = self._received_q(sims)
        Pf = P[self.fol_rows]
        scans, scan_poses = self._follower_scans()
        pts = compensate_motion(scans, scan_poses, Pf)
        d, beta = range_bearing(rel)
        q_rx = self._shift(q_recv, 1.0)
        stale = self._shift(stale_recv, False)
        # The follower mask only while the follower's q arrives (it is there).
        rear = np.where(stale, 0.0, self.rear_mask)
        d_l, d_r, d_wl, d_wr = self._obstacle_distances(pts, rel, rear)
        d = np.where(visible, d, np.nan)
        out = apc_step(
            self.params, self.state, ApcInput(d, beta, d_l, d_r, d_wl, d_wr, q_rx), self.dt
        )
        # halt_mask, over every run at once
        halt = ~visible | stale | self._shift(halt_recv, False)
        if halt.any():
            q_out = np.where(halt, 0.0, out.q_out)
            out = replace(out, q_out=q_out, diag={**out.diag, "q_out": q_out})
        lost = ~visible
        newly_lost = lost & ~self.lost_all
        if newly_lost.any():
            for k in np.unique(np.searchsorted(fa, np.flatnonzero(newly_lost), side="right") - 1):
                self._sync(int(k))  # its lost flags of the last step, then its events
                sims[k].note_lost(t, visible[f_sl[k]], halt[f_sl[k]])
        self.state = out.state
        lead_pts, lead_padded = self._leader_points(P)
        lead = vfo_step_rows(
            self.leaders, self.lead_wp, self.lead_done, self.lead_prev_u, P[self.lead_rows],
            q_recv[fa[:-1]], lead_pts, lead_padded, self._lead_has_scan,
        )  # fmt: skip
        # BatchSim.leader_step's state, batched
        self.lead_wp, self.lead_done, self.lead_prev_u = lead.waypoint, lead.done, lead.prev_u
        monitors = self._monitor_batch(sims)
        clear = self._clearances(P, hold=monitors is None)
        u = np.empty(len(P))
        w = np.empty(len(P))
        u[self.fol_rows], w[self.fol_rows] = out.u, out.w
        u[self.lead_rows], w[self.lead_rows] = lead.u, lead.w
        self.lost_all, self.halt_prev_all, self.q_prev_all = lost, halt, out.q_out
        for k in self.q_filtered:  # their _received_q reads them next step
            self._sync(k)
        u, w = clamp_command(u, w, self.u_max, self.w_max)
        if monitors is not None:
            monitors.update(t, P, clear, los_all, out.diag, lead.done)
            for k in self.faulty_runs:  # the others' command_faults change nothing
                rk = r_sl[k]
                u[rk], w[rk] = sims[k].command_faults(t, u[rk], w[rk])
        else:
            for k, s in enumerate(sims):
                rk = r_sl[k]
                self._sync(k)
                diag = cast(dict[str, np.ndarray], RunDiag(out.diag, f_sl[k]))
                sen = self.sensing.senses(k)
                u[rk], w[rk] = s.account(t, P[rk], sen, diag, u[rk], w[rk])
        moved = integrate_unicycle(P, u, w, self.dt)
        for k in self.timed:  # a run that times its LiDAR's rotation records each pose
            self._steppers[k].moved(moved[r_sl[k]], u[r_sl[k]], w[r_sl[k]])
        rows = self._rows
        rows.poses, rows.u, rows.w = moved, u, w  # the others' moved, at once
        rows.k += 1
        self._P = moved
        self.k += 1
        if self.k % sims[0].trace.every == 0:  # BatchSim.trace_step's test, for every run
            cols = [np.array(out.diag[key], dtype=float) for key in TRACE_KEYS]
            sample = TraceSample(t, P.copy(), cols, u[self.lead_rows], q_recv[fa[:-1]].copy())
            self._samples.append(sample)  # the runs' traces take them in _finish
        return self._ended(sims, monitors)

    def _ended(self, sims: list[BatchSim], monitors: MonitorBatch | None) -> list[int]:
        """The runs whose last step this was: their steps done, or settled."""
        k = self.k
        if monitors is not None:  # every run's settled() at once
            done = (k >= self.steps_of) | monitors.settled(self.settle_of)
            return [self.active[j] for j in np.flatnonzero(done).tolist()]
        return [
            i
            for i, s in zip(self.active, sims, strict=True)
            if k >= self.n_steps[i] or settled(s.ls, s.monitor)
        ]

    def _detections(self) -> tuple[np.ndarray, np.ndarray]:
        """Every follower's camera ``rel`` and ``visible`` end to end, the latter
        with each faulty run's own ``visibility`` (its ``camera_blind``)."""
        got = self.sensing.detections
        if got is None:
            sens = [self.sensing.senses(k) for k in range(len(self._sims))]
            rel = np.concatenate([se.rel for se in sens])
            visible = np.concatenate([se.visible for se in sens])
        else:
            rel, visible = got
        if self.faulty_runs:
            visible = visible.copy()
            for k in self.faulty_runs:
                visible[self.f_sl[k]] = self._sims[k].visibility(self.sensing.senses(k))
        return rel, visible

    def _finish(self, ended: list[int]) -> None:
        """Summarise the runs that ended and take them out of the arrays."""
        Trace.extend_runs([s.trace for s in self._sims], self._samples, self.r_sl, self.f_sl)
        self._samples = []
        if self._monitors is not None:
            self._monitors.flush()  # the scalars it holds, for the summaries and a new batch
        for k in range(len(self.active)):
            self._sync(k)
            self._steppers[k].detach()  # its own arrays again, for its summary or a new layout
        for i in ended:
            self.summaries[i] = self.sims[i].summary(float(self.walls[i]))
        gone = set(ended)
        keep = [
            np.arange(self.f_at[k], self.f_at[k + 1])
            for k, i in enumerate(self.active)
            if i not in gone
        ]
        active = [i for i in self.active if i not in gone]
        if active:
            self._arrange(active, np.concatenate(keep))
        else:
            self.active = []

    def run(
        self, progress: EnsembleProgress | None = None, progress_every: float = 5.0
    ) -> list[dict[str, Any]]:
        """Step until every run has ended; the summaries in input order."""
        import time

        total = len(self.sims)
        next_report = progress_every
        while self.active:
            t0 = time.perf_counter()
            active = self.active
            ended = self.step()
            share = (time.perf_counter() - t0) / len(active)
            self.walls[active] += share
            t = self.k * self.dt
            if ended:
                self._finish(ended)
            if progress is not None and (ended or t >= next_report):
                if t >= next_report:
                    next_report += progress_every
                progress(total - len(self.active), total, t)
        out = [s for s in self.summaries if s is not None]
        assert len(out) == total
        return out


def run_ensemble(
    scenarios: Sequence[LoadedScenario],
    progress: EnsembleProgress | None = None,
    max_batch: int | None = MAX_BATCH,
    trace_every: int | None = None,
) -> list[dict[str, Any]]:
    """Run every scenario (loaded, overrides applied) in-process; return their
    ``summary.json`` dicts in input order, each as ``BatchSim(ls).run()`` gives
    it (but for the wall-time fields, the run's share).

    Runs that differ in ``dt`` or the law's string choices go into separate
    ensembles (see :func:`mix_key`), stepped one after another; ``max_batch``
    caps the runs per ensemble (None: no cap; the default, :data:`MAX_BATCH`,
    is where one ensemble stops getting cheaper per run). ``progress(done, total, t)``
    counts finished runs over all ensembles. ``trace_every``: None keeps no
    trace (a sweep reads only the summaries; a Study A run's trace at every
    10 steps is about 1 MB, so 1000 runs would hold a gigabyte).
    """
    every = NO_TRACE if trace_every is None else trace_every
    if not scenarios:
        return []
    if max_batch is not None and max_batch < 1:
        raise ValueError(f"max_batch: must be >= 1, got {max_batch!r}")
    by_key: dict[tuple[Any, ...], list[int]] = {}
    for i, ls in enumerate(scenarios):
        by_key.setdefault(mix_key(ls), []).append(i)
    batches: list[list[int]] = []
    cap = max_batch or len(scenarios)
    for idx in by_key.values():
        batches += [idx[j : j + cap] for j in range(0, len(idx), cap)]
    total = len(scenarios)
    out: list[dict[str, Any] | None] = [None] * total
    done = 0
    for idx in batches:
        report = None
        if progress is not None:
            base = done

            def report(n: int, _total: int, t: float, base: int = base) -> None:
                progress(base + n, total, t)

        sums = EnsembleSim([scenarios[i] for i in idx], every).run(report)
        for i, s in zip(idx, sums, strict=True):
            out[i] = s
        done += len(idx)
    return [s for s in out if s is not None]
