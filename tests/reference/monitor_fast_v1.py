# Verbatim copy of update_fast from sim_bridge/world/monitor_fast.py at commit
# 9138402 (before its array work was fused into fastgeom_jit.monitor_step, issue 13
# part 4): ReferenceBatchSim (tests/reference/inprocess_v1.py) checks its steps
# with it, so tests/unit/test_step_fast.py and benchmarks/cases/sim.py compare the
# fused monitor against it bit for bit. Only this comment and the imports differ.
"""Monitor.update's fast path of commit 9138402."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim_bridge.world import fastgeom_jit, fastpath
from sim_bridge.world.monitor import robot_contacts
from sim_bridge.world.monitor_fast import _PAIRS_UP_TO, _accumulate, _Running, _violations

if TYPE_CHECKING:
    from sim_bridge.world.monitor import Monitor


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
