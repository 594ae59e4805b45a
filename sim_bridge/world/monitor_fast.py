"""Monitor.update without the Python pass over followers.

Why: for a platoon of 5 the reference update spends most of its time in a
per-follower loop of ``min``/``max``/``float`` calls on numpy scalars (about
forty per step). Here the running per-follower statistics are arrays updated by
one call each; the per-follower loop runs only on the (rare) steps with a
violation, where it must name the kinds and the first time. The constraints
checked are the same ones, hard (4, 5) and soft (12, 13), from the same
ground-truth expressions as :meth:`Monitor._update_reference`.

Identity with the reference: ``np.fmin``/``np.fmax`` keep the old value when
the new one is NaN or not smaller/larger, as Python's ``min``/``max`` with the
old value first do; the quotients and sums are the same element-wise IEEE
operations. ``tests/unit/test_fast_world.py`` compares the two summaries.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim_bridge.world import fastgeom_jit, fastpath
from sim_bridge.world.monitor import FollowerStats, robot_contacts

if TYPE_CHECKING:
    from sim_bridge.world.monitor import Monitor

_KINDS = ("d<=d_col", "d>=d_con", "|beta|>=beta_con", "los_blocked")
_PAIRS_UP_TO = 64
"""Platoons up to this size test all robot pairs in one compiled loop (M^2/2
hypot calls cost less than the sweep's array calls below this)."""


class _Running:
    """Per-follower running minima, maxima and counts, as (M-1,) arrays."""

    def __init__(self, mon: Monitor) -> None:
        n = len(mon.followers)
        # The limits as contiguous (M-1,) float arrays, for the compiled kernel.
        self.d_col = np.ascontiguousarray(np.broadcast_to(np.asarray(mon.d_col, float), (n,)))
        self.d_con = np.ascontiguousarray(np.broadcast_to(np.asarray(mon.d_con, float), (n,)))
        self.beta_con = np.ascontiguousarray(np.broadcast_to(np.asarray(mon.beta_con, float), (n,)))
        self.min_d = np.full(n, np.inf)
        self.max_d = np.zeros(n)
        self.max_beta_ratio = np.zeros(n)
        self.min_obstacle_clearance = np.full(n, np.inf)
        self.min_los_clearance = np.full(n, np.inf)
        self.envelope_exits_d = np.zeros(n, dtype=np.int64)
        self.envelope_exits_beta = np.zeros(n, dtype=np.int64)
        self.q_out_min = np.ones(n)
        self.bad = np.zeros(n, dtype=bool)
        # fastgeom_jit.monitor_step's packed limits and its (2, M) hit rows
        self.limits = np.array((self.d_col, self.d_con, self.beta_con))
        self.hits = np.zeros((2, n + 1), dtype=bool)

    def copy_into(self, followers: list[FollowerStats]) -> None:
        for j, fs in enumerate(followers):
            fs.min_d = float(self.min_d[j])
            fs.max_d = float(self.max_d[j])
            fs.max_beta_ratio = float(self.max_beta_ratio[j])
            fs.min_obstacle_clearance = float(self.min_obstacle_clearance[j])
            fs.min_los_clearance = float(self.min_los_clearance[j])
            fs.envelope_exits_d = int(self.envelope_exits_d[j])
            fs.envelope_exits_beta = int(self.envelope_exits_beta[j])
            fs.q_out_min = float(self.q_out_min[j])


def update_fast(
    mon: Monitor,
    t: float,
    poses: np.ndarray,
    diag: dict[str, np.ndarray] | None,
    leader_done: bool,
    los: np.ndarray | None,
) -> None:
    """One step of :meth:`Monitor.update`, same checks, arrays instead of a loop."""
    acc = mon._acc
    if acc is None:
        acc = mon._acc = _Running(mon)
    mon.t = t
    mon.steps += 1
    p = poses[:, :2]
    clear = mon.world.clearance(p) - mon.radii
    rel = p[:-1] - p[1:]
    d = np.hypot(rel[:, 0], rel[:, 1])
    beta = np.arctan2(rel[:, 1], rel[:, 0]) - poses[1:, 2]
    beta = np.abs(np.arctan2(np.sin(beta), np.cos(beta)))
    los = mon.world.segment_clearance(p[1:], p[:-1]) if los is None else np.asarray(los)
    jit = fastpath.jit_enabled()
    fused = _fusable(diag) if jit and len(p) <= _PAIRS_UP_TO else None
    if fused is not None:
        _step_fused(mon, acc, t, poses, d, beta, clear, los, *fused)
        mon.progress(t, p, leader_done)
        return
    # Robot-robot collisions (all pairs: eq. 16 is only for neighbours).
    if jit and len(p) <= _PAIRS_UP_TO:
        hit_robot = np.zeros(len(p), dtype=bool)
        fastgeom_jit.robot_contacts_pairs(poses[:, 0], poses[:, 1], mon.radii, hit_robot)
    else:
        hit_robot = robot_contacts(p, mon.radii)
    hit_obst = clear < 0
    if hit_obst.any():
        mon.collisions_obstacle += int(np.sum(hit_obst))
        for i in np.flatnonzero(hit_obst)[:3]:
            mon.event(t, mon.ids[i], "collision", "obstacle collision")
    if hit_robot.any():
        mon.collisions_robot += int(np.sum(hit_robot)) // 2 or 1
    if jit:
        acc.bad[:] = False
        mon.visibility_breaks += fastgeom_jit.monitor_accumulate(
            d, beta, acc.d_col, acc.d_con, acc.beta_con, clear, los, hit_obst, hit_robot,
            acc.min_d, acc.max_d, acc.max_beta_ratio, acc.min_obstacle_clearance,
            acc.min_los_clearance, acc.bad,
        )  # fmt: skip
        bad = acc.bad
    else:
        bad = _accumulate(mon, acc, d, beta, clear, los, hit_obst, hit_robot)
    if bad.any():
        checks = (d <= mon.d_col, d >= mon.d_con, beta >= mon.beta_con, los <= 0.0)
        _violations(mon, t, np.flatnonzero(bad), checks, hit_obst[1:], hit_robot[1:])
    if diag is not None:
        acc.envelope_exits_d += np.asarray(diag["exit_d"]).astype(bool)
        acc.envelope_exits_beta += np.asarray(diag["exit_b"]).astype(bool)
        q = np.asarray(diag["q_out"], dtype=float)
        np.fmin(acc.q_out_min, q, out=acc.q_out_min)
        mon._q_sum += q
    mon.leader_min_clearance = min(mon.leader_min_clearance, float(clear[0]))
    mon.progress(t, p, leader_done)


_F8 = np.dtype(np.float64)
_B1 = np.dtype(np.bool_)


def _fusable(
    diag: dict[str, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``diag``'s exit_d, exit_b and q_out when the fused kernel takes them as
    they are: bool exits (what ``astype(bool)`` leaves unchanged), float q."""
    if diag is None:
        return None
    ed, eb, q = diag["exit_d"], diag["exit_b"], diag["q_out"]
    if not (type(ed) is np.ndarray and type(eb) is np.ndarray and type(q) is np.ndarray):
        return None
    return (ed, eb, q) if ed.dtype == _B1 and eb.dtype == _B1 and q.dtype == _F8 else None


def _step_fused(
    mon: Monitor,
    acc: _Running,
    t: float,
    poses: np.ndarray,
    d: np.ndarray,
    beta: np.ndarray,
    clear: np.ndarray,
    los: np.ndarray,
    exit_d: np.ndarray,
    exit_b: np.ndarray,
    q: np.ndarray,
) -> None:
    """The rest of :func:`update_fast` after the geometry, for a small platoon
    with the batch controller's diag: the contacts, the running statistics, the
    envelope exits and the q sum in one compiled call
    (``fastgeom_jit.monitor_step``), then the same events and counts in the
    same order as the unfused path; the q minimum stays ``np.fmin``."""
    code = fastgeom_jit.monitor_step(
        poses, mon.radii, d, beta, clear, los, acc.limits, acc.min_d, acc.max_d,
        acc.max_beta_ratio, acc.min_obstacle_clearance, acc.min_los_clearance,
        acc.envelope_exits_d, acc.envelope_exits_beta, exit_d, exit_b, q, mon._q_sum,
        acc.hits, acc.bad,
    )  # fmt: skip
    if code & 7:  # a collision or a broken hard constraint: the rare branches
        hit_obst, hit_robot = acc.hits[0], acc.hits[1]
        if code & 1:
            mon.collisions_obstacle += int(np.sum(hit_obst))
            for i in np.flatnonzero(hit_obst)[:3]:
                mon.event(t, mon.ids[i], "collision", "obstacle collision")
        if code & 2:
            mon.collisions_robot += int(np.sum(hit_robot)) // 2 or 1
        if code & 4:
            checks = (d <= mon.d_col, d >= mon.d_con, beta >= mon.beta_con, los <= 0.0)
            _violations(mon, t, np.flatnonzero(acc.bad), checks, hit_obst[1:], hit_robot[1:])
    mon.visibility_breaks += code >> 3
    np.fmin(acc.q_out_min, q, out=acc.q_out_min)
    mon.leader_min_clearance = min(mon.leader_min_clearance, float(clear[0]))


def _accumulate(
    mon: Monitor,
    acc: _Running,
    d: np.ndarray,
    beta: np.ndarray,
    clear: np.ndarray,
    los: np.ndarray,
    hit_obst: np.ndarray,
    hit_robot: np.ndarray,
) -> np.ndarray:
    """The running statistics in numpy (no numba); the followers with a broken
    hard constraint."""
    vis_break = (d >= mon.d_con) | (beta >= mon.beta_con) | (los <= 0.0)
    mon.visibility_breaks += int(np.count_nonzero(vis_break))
    np.fmin(acc.min_d, d, out=acc.min_d)
    np.fmax(acc.max_d, d, out=acc.max_d)
    np.fmax(acc.max_beta_ratio, beta / mon.beta_con, out=acc.max_beta_ratio)
    np.fmin(acc.min_obstacle_clearance, clear[1:], out=acc.min_obstacle_clearance)
    np.fmin(acc.min_los_clearance, los, out=acc.min_los_clearance)
    return np.asarray((d <= mon.d_col) | vis_break | hit_obst[1:] | hit_robot[1:])


def _violations(
    mon: Monitor,
    t: float,
    rows: np.ndarray,
    checks: tuple[np.ndarray, ...],
    hit_obst: np.ndarray,
    hit_robot: np.ndarray,
) -> None:
    """Count and name the broken constraints of the followers in ``rows``."""
    for j in rows:
        fs = mon.followers[j]
        kinds = [k for k, c in zip(_KINDS, checks, strict=True) if c[j]]
        if hit_obst[j]:
            kinds.append("obstacle_collision")
        if hit_robot[j]:
            kinds.append("robot_collision")
        fs.violations += 1
        for k in kinds:
            fs.violation_kinds[k] = fs.violation_kinds.get(k, 0) + 1
        if fs.first_violation_t is None:
            fs.first_violation_t = round(t, 3)
            mon.event(t, fs.id, "violation", ", ".join(kinds))
