"""Monitor.update for the monitors of many runs in one set of array calls.

Why: an ensemble (:mod:`sim_bridge.backends.ensemble`) of B short runs spent
about a fifth of its time in B calls of :func:`sim_bridge.world.monitor_fast.update_fast`
per step, each a few dozen numpy calls on arrays of 2 or 3. Here the running
per-follower statistics of every run live end to end in one array each, and
each run's :class:`~sim_bridge.world.monitor_fast._Running` (and its anchors
and q sum) holds *views* of its rows, so one ``np.fmin`` updates all of them
and each monitor's ``summary`` reads its own rows as before.

The checks are the same hard (4, 5) and soft (12, 13) constraints from the same
ground-truth expressions as :func:`~sim_bridge.world.monitor_fast.update_fast`,
each an element-wise IEEE operation on the same operands (or a comparison of
``hypot`` over all robot pairs *within* one run), so every run's counters,
minima, events and summary are those of the run alone; what stays per run in
Python is what is rare (collisions, violations, events) or a scalar (goal,
stall, the leader's clearance). ``tests/unit/test_ensemble.py`` compares the
summaries and the traces against lone runs.

Use: ``MonitorBatch(monitors)`` after each run's monitor has had its first
update (the anchors exist), rebuilt when the set of runs changes; then
:meth:`MonitorBatch.update` once a step instead of each ``Monitor.update``.
Only on the fast path (:func:`sim_bridge.world.fastpath.enabled`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sim_bridge.world.monitor import Monitor, robot_contacts
from sim_bridge.world.monitor_fast import _KINDS, _PAIRS_UP_TO, _Running, _violations

_ACC = (
    "min_d",
    "max_d",
    "max_beta_ratio",
    "min_obstacle_clearance",
    "min_los_clearance",
    "envelope_exits_d",
    "envelope_exits_beta",
    "q_out_min",
)
"""The running arrays of :class:`_Running` shared end to end."""


def _pairs(sizes: Sequence[int], at: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Robot rows (i, j), i < j, of every pair within each run of at most
    ``_PAIRS_UP_TO`` robots; the runs with more (swept per run)."""
    pi: list[np.ndarray] = []
    pj: list[np.ndarray] = []
    big: list[int] = []
    for k, m in enumerate(sizes):
        if m > _PAIRS_UP_TO:
            big.append(k)
            continue
        i, j = np.triu_indices(m, 1)
        pi.append(i + at[k])
        pj.append(j + at[k])
    cat = (
        np.concatenate(pi) if pi else np.empty(0, int),
        np.concatenate(pj) if pj else np.empty(0, int),
    )
    return cat[0], cat[1], big


class MonitorBatch:
    """The monitors of the runs an ensemble steps now, in its row order (run k's
    robots are rows ``r_at[k]:r_at[k+1]``, its followers ``f_at[k]:f_at[k+1]``)."""

    def __init__(self, monitors: Sequence[Monitor]) -> None:
        self.monitors = list(monitors)
        sizes = [len(m.ids) for m in self.monitors]
        self.r_at = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.f_at = np.concatenate([[0], np.cumsum([s - 1 for s in sizes])]).astype(int)
        lead = self.r_at[:-1]
        self.lead_rows = lead
        self.fol_rows = np.setdiff1d(np.arange(self.r_at[-1]), lead)
        self.radii = np.concatenate(
            [np.broadcast_to(m.radii, (s,)) for m, s in zip(self.monitors, sizes, strict=True)]
        )
        self.stall_distance = np.concatenate(
            [np.full(s, float(m.stall_distance)) for m, s in zip(self.monitors, sizes, strict=True)]
        )
        self.stall_seconds = np.array([float(m.stall_seconds) for m in self.monitors])
        accs = []
        for m in self.monitors:
            if m._acc is None:
                m._acc = _Running(m)
            accs.append(m._acc)
        self.d_col = np.concatenate([a.d_col for a in accs])
        self.d_con = np.concatenate([a.d_con for a in accs])
        self.beta_con = np.concatenate([a.beta_con for a in accs])
        self.acc: dict[str, np.ndarray] = {}
        for name in _ACC:
            big = np.concatenate([getattr(a, name) for a in accs])
            self.acc[name] = big
            for k, a in enumerate(accs):
                setattr(a, name, big[self.f_at[k] : self.f_at[k + 1]])
        self.q_sum = np.concatenate([m._q_sum for m in self.monitors])
        for k, m in enumerate(self.monitors):
            m._q_sum = self.q_sum[self.f_at[k] : self.f_at[k + 1]]
        assert all(m._anchor is not None and m._anchor_t is not None for m in self.monitors)
        self.anchor = np.concatenate([m._anchor for m in self.monitors])
        self.anchor_t = np.concatenate([m._anchor_t for m in self.monitors])
        for k, m in enumerate(self.monitors):
            rk = slice(self.r_at[k], self.r_at[k + 1])
            m._anchor, m._anchor_t = self.anchor[rk], self.anchor_t[rk]
        self.pi, self.pj, self.big = _pairs(sizes, self.r_at)
        # The per-run scalars every step changes, held here and written to the
        # monitors by flush() (before anything reads them: a summary, a new batch).
        self.t = self.monitors[0].t if self.monitors else 0.0
        self.steps0 = [m.steps for m in self.monitors]
        self.n = 0
        """Steps since this batch was made (each monitor's ``steps`` is steps0 + n)."""
        self.lead_min = np.array([m.leader_min_clearance for m in self.monitors], dtype=float)
        self.goal = np.array([m.goal_reached for m in self.monitors], dtype=bool)
        self.goal_time = np.array(
            [m.goal_time if m.goal_reached else np.nan for m in self.monitors], dtype=float
        )
        self.stalled = np.array([m.stalled for m in self.monitors], dtype=bool)

    def flush(self) -> None:
        """Write the per-run scalars held here (t, steps, the leader's least
        clearance) to the monitors: each then holds what its own updates give."""
        for k, (mon, lm) in enumerate(zip(self.monitors, self.lead_min.tolist(), strict=True)):
            mon.t = self.t
            mon.steps = self.steps0[k] + self.n
            mon.leader_min_clearance = lm

    def settled(self, settle_seconds: np.ndarray) -> np.ndarray:
        """(B,) runloop.settled of every run after the last update: stalled, or
        the leader at its goal for ``settle_seconds`` (B,) (the same expression)."""
        with np.errstate(invalid="ignore"):
            return self.stalled | (self.goal & (self.t - self.goal_time >= settle_seconds))

    def _run_of(self, rows: np.ndarray, at: np.ndarray) -> np.ndarray:
        return np.searchsorted(at, rows, side="right") - 1

    def update(
        self,
        t: float,
        poses: np.ndarray,
        clearance: np.ndarray,
        los: np.ndarray,
        diag: dict[str, np.ndarray],
        leader_done: Sequence[bool] | np.ndarray,
    ) -> None:
        """One step of every monitor: ``poses`` (R, 3) every run's true poses end
        to end, ``clearance`` (R,) their obstacle clearance (``World.clearance``,
        before the radius), ``los`` (F,) the followers' LOS clearances, ``diag``
        the controller's (F,) diagnostics, ``leader_done`` per run."""
        mons, fa = self.monitors, self.f_at
        p = poses[:, :2]
        clear = clearance - self.radii
        fr = self.fol_rows
        rel = p[fr - 1] - p[fr]
        d = np.hypot(rel[:, 0], rel[:, 1])
        beta = np.arctan2(rel[:, 1], rel[:, 0]) - poses[fr, 2]
        beta = np.abs(np.arctan2(np.sin(beta), np.cos(beta)))
        hit_robot = self._robot_contacts(p)
        hit_obst = clear < 0
        self._collisions(t, hit_obst, hit_robot)
        acc = self.acc
        too_close, too_far = d <= self.d_col, d >= self.d_con
        out_fov, blocked = beta >= self.beta_con, los <= 0.0
        vis_break = too_far | out_fov | blocked
        if vis_break.any():
            counts = np.add.reduceat(vis_break.astype(np.int64), fa[:-1])
            for k in np.flatnonzero(counts):
                mons[k].visibility_breaks += int(counts[k])
        np.fmin(acc["min_d"], d, out=acc["min_d"])
        np.fmax(acc["max_d"], d, out=acc["max_d"])
        np.fmax(acc["max_beta_ratio"], beta / self.beta_con, out=acc["max_beta_ratio"])
        np.fmin(acc["min_obstacle_clearance"], clear[fr], out=acc["min_obstacle_clearance"])
        np.fmin(acc["min_los_clearance"], los, out=acc["min_los_clearance"])
        bad = too_close | vis_break | hit_obst[fr] | hit_robot[fr]
        if bad.any():
            rows = np.flatnonzero(bad)
            for k in np.unique(self._run_of(rows, fa)):
                fk = slice(fa[k], fa[k + 1])
                checks = (too_close[fk], too_far[fk], out_fov[fk], blocked[fk])
                assert len(checks) == len(_KINDS)
                local = np.flatnonzero(bad[fk])
                _violations(mons[k], t, local, checks, hit_obst[fr][fk], hit_robot[fr][fk])
        acc["envelope_exits_d"] += np.asarray(diag["exit_d"]).astype(bool)
        acc["envelope_exits_beta"] += np.asarray(diag["exit_b"]).astype(bool)
        q = np.asarray(diag["q_out"], dtype=float)
        np.fmin(acc["q_out_min"], q, out=acc["q_out_min"])
        self.q_sum += q
        self._progress(t, p, clear, leader_done)

    def _robot_contacts(self, p: np.ndarray) -> np.ndarray:
        """(R,) robot-robot contacts, over all pairs within each run."""
        ra, mons = self.r_at, self.monitors
        # Robot-robot collisions: all pairs within each run (eq. 16 is only for neighbours).
        hit_robot = np.zeros(len(p), dtype=bool)
        if len(self.pi):
            pi, pj = self.pi, self.pj
            touch = (
                np.hypot(p[pj, 0] - p[pi, 0], p[pj, 1] - p[pi, 1]) < self.radii[pj] + self.radii[pi]
            )
            if touch.any():
                hit_robot[pi[touch]] = True
                hit_robot[pj[touch]] = True
        for k in self.big:
            rk = slice(ra[k], ra[k + 1])
            hit_robot[rk] = robot_contacts(p[rk], mons[k].radii)
        return hit_robot

    def _collisions(self, t: float, hit_obst: np.ndarray, hit_robot: np.ndarray) -> None:
        """Count (and log) the collisions of the runs that had one."""
        ra, mons = self.r_at, self.monitors
        if hit_obst.any():
            for k in np.unique(self._run_of(np.flatnonzero(hit_obst), ra)):
                mon, h = mons[k], hit_obst[ra[k] : ra[k + 1]]
                mon.collisions_obstacle += int(np.sum(h))
                for i in np.flatnonzero(h)[:3]:
                    mon.event(t, mon.ids[i], "collision", "obstacle collision")
        if hit_robot.any():
            for k in np.unique(self._run_of(np.flatnonzero(hit_robot), ra)):
                mons[k].collisions_robot += int(np.sum(hit_robot[ra[k] : ra[k + 1]])) // 2 or 1

    def _progress(
        self, t: float, p: np.ndarray, clear: np.ndarray, leader_done: Sequence[bool] | np.ndarray
    ) -> None:
        """The per-run scalars of the step and Monitor.progress."""
        ra, mons = self.r_at, self.monitors
        # Monitor.progress: the anchors of every robot at once, then per run the
        # goal and the stall (the goal's event before the stall's, as there).
        moved = np.hypot(*(p - self.anchor).T) > self.stall_distance
        self.anchor[moved] = p[moved]
        self.anchor_t[moved] = t
        last = np.maximum.reduceat(self.anchor_t, ra[:-1])
        # Monitor.judge's idle time over every run at once: only a run idle past
        # its stall_seconds can stall, so only those make the call.
        idle = t - last > self.stall_seconds
        self.t = t
        self.n += 1
        lead_clear = clear[self.lead_rows]
        # min(held, new) as Python's: the new value only where it is smaller
        np.copyto(self.lead_min, lead_clear, where=lead_clear < self.lead_min)
        new_goal = np.asarray(leader_done, dtype=bool) & ~self.goal
        for k in np.flatnonzero(new_goal).tolist():
            mon = mons[k]
            mon.goal_reached = True
            mon.goal_time = round(t, 3)
            mon.event(t, mon.ids[0], "goal", "leader reached its goal")
            self.goal[k] = True
            self.goal_time[k] = mon.goal_time
        for k in np.flatnonzero(idle).tolist():
            mons[k].t = t  # what judge's caller has set in Monitor.update
            mons[k].judge(t, float(last[k]))
            self.stalled[k] = mons[k].stalled
