"""The monitor: checks every step of a simulated run against the paper's
hard constraints (4, 5) and soft constraints (12, 13), from ground truth.

Hard (a break fails the run): collision of a robot with an obstacle
(clearance < r) or with another robot; per follower ``d_col < d < d_con``,
``|beta| < beta_con`` and a clear line of sight (LOS). Soft (reported):
errors outside their adaptive envelopes, LOS clearance below r (eq. 5 asks
``d_l, d_r > r``). Progress: the leader short of its goal and *no robot of
the platoon* moving ``stall_distance`` for ``stall_seconds`` is a stall, and
the run stops instead of waiting it out (a platoon that is still forming up,
its tail closing in while the leader waits, is progressing).

Both backends (in-process and multi-process) feed the same monitor, so their
``summary.json`` files have the same keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sim_bridge.world import fastgeom_jit, fastpath
from sim_bridge.world.world import World

if TYPE_CHECKING:
    from sim_bridge.world.monitor_fast import _Running


def robot_contacts(p: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(M,) True for every robot overlapping another, over all pairs.

    Sort and sweep along x: after sorting, pairs k apart are checked for
    k = 1, 2, ... until no pair k apart is within 2 r_max in x (then none
    further apart can be), so a platoon costs O(M log M), not O(M^2).
    """
    m = len(p)
    hit = np.zeros(m, dtype=bool)
    if m < 2:
        return hit
    order = np.argsort(p[:, 0], kind="stable")
    xs, ys, rs = p[order, 0], p[order, 1], np.asarray(radii, dtype=float)[order]
    reach = 2.0 * float(rs.max())
    for k in range(1, m):
        dx = xs[k:] - xs[:-k]
        near = dx < reach
        if not near.any():
            break
        h = near & (np.hypot(dx, ys[k:] - ys[:-k]) < rs[k:] + rs[:-k])
        hit[k:] |= h
        hit[:-k] |= h
    out = np.zeros(m, dtype=bool)
    out[order] = hit
    return out


@dataclass
class FollowerStats:
    id: str
    min_d: float = math.inf
    max_d: float = 0.0
    max_beta_ratio: float = 0.0
    min_obstacle_clearance: float = math.inf
    min_los_clearance: float = math.inf
    envelope_exits_d: int = 0
    envelope_exits_beta: int = 0
    violations: int = 0
    violation_kinds: dict[str, int] = field(default_factory=dict)
    first_violation_t: float | None = None
    q_out_min: float = 1.0
    q_out_mean: float = 0.0


_FAST: list[Any] = []
"""monitor_fast.update_fast, imported on the first call (it imports this module;
a function-level import costs ~0.5 us a step)."""


def _update_fast() -> Any:
    if not _FAST:
        from sim_bridge.world.monitor_fast import update_fast

        _FAST.append(update_fast)
    return _FAST[0]


@dataclass
class Monitor:
    world: World
    ids: list[str]
    radii: np.ndarray
    d_col: np.ndarray
    d_con: np.ndarray
    beta_con: np.ndarray
    stall_seconds: float = 30.0
    stall_distance: float = 0.05
    followers: list[FollowerStats] = field(init=False)
    collisions_obstacle: int = 0
    collisions_robot: int = 0
    visibility_breaks: int = 0
    steps: int = 0
    t: float = 0.0
    goal_reached: bool = False
    goal_time: float | None = None
    stalled: bool = False
    stall_time: float | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    _anchor: np.ndarray | None = None
    """(M, 2) where each robot was when it last moved stall_distance."""
    _anchor_t: np.ndarray | None = None
    """(M,) when that was."""
    leader_min_clearance: float = math.inf
    """The leader's least clearance (distance to the nearest obstacle minus its radius)."""
    _q_sum: np.ndarray = field(init=False)
    _acc: _Running | None = field(init=False, default=None)
    """The fast path's running per-follower statistics (copied into
    ``followers`` by :meth:`sync_followers`); None while only the reference
    path has run."""

    def __post_init__(self) -> None:
        self.followers = [FollowerStats(i) for i in self.ids[1:]]
        self._q_sum = np.zeros(len(self.ids) - 1)

    def event(self, t: float, robot: str, kind: str, text: str) -> None:
        if len(self.events) < 1000:
            self.events.append({"t": round(t, 3), "robot": robot, "kind": kind, "text": text})

    def update(
        self,
        t: float,
        poses: np.ndarray,
        diag: dict[str, np.ndarray] | None,
        leader_done: bool,
        los: np.ndarray | None = None,
    ) -> None:
        """Check one step. ``poses`` (M,3) true; ``diag`` the controller's (M-1,)
        at these poses; ``los`` the LOS clearances if the caller has them.

        The fast path (default, :mod:`sim_bridge.world.monitor_fast`) keeps the
        per-follower running minima and maxima as arrays; the reference path
        (:func:`sim_bridge.world.fastpath.reference`) is the loop over followers
        it replaces. Both give the same summary bit for bit. One monitor should
        stay on one path for a whole run."""
        if fastpath.enabled():
            _update_fast()(self, t, poses, diag, leader_done, los)
        else:
            self._update_reference(t, poses, diag, leader_done, los)

    def _update_reference(  # noqa: C901 - left whole while monitor.py is edited on another branch
        self,
        t: float,
        poses: np.ndarray,
        diag: dict[str, np.ndarray] | None,
        leader_done: bool,
        los: np.ndarray | None = None,
    ) -> None:
        """Monitor.update as first written: one Python pass per follower."""
        self.t = t
        self.steps += 1
        p = poses[:, :2]
        clear = self.world.clearance(p) - self.radii
        rel = p[:-1] - p[1:]
        d = np.hypot(rel[:, 0], rel[:, 1])
        beta = np.arctan2(rel[:, 1], rel[:, 0]) - poses[1:, 2]
        beta = np.abs(np.arctan2(np.sin(beta), np.cos(beta)))
        los = self.world.segment_clearance(p[1:], p[:-1]) if los is None else los
        # Robot-robot collisions (all pairs: eq. 16 is only for neighbours).
        hit_robot = robot_contacts(p, self.radii)
        hit_obst = clear < 0
        if np.any(hit_obst):
            self.collisions_obstacle += int(np.sum(hit_obst))
            for i in np.flatnonzero(hit_obst)[:3]:
                self.event(t, self.ids[i], "collision", "obstacle collision")
        if np.any(hit_robot):
            self.collisions_robot += int(np.sum(hit_robot)) // 2 or 1
        too_close = d <= self.d_col
        too_far = d >= self.d_con
        out_fov = beta >= self.beta_con
        blocked = los <= 0.0
        vis_break = too_far | out_fov | blocked
        self.visibility_breaks += int(np.sum(vis_break))
        for j, fs in enumerate(self.followers):
            fs.min_d = min(fs.min_d, float(d[j]))
            fs.max_d = max(fs.max_d, float(d[j]))
            fs.max_beta_ratio = max(fs.max_beta_ratio, float(beta[j] / self.beta_con[j]))
            fs.min_obstacle_clearance = min(fs.min_obstacle_clearance, float(clear[j + 1]))
            fs.min_los_clearance = min(fs.min_los_clearance, float(los[j]))
            kinds = []
            if too_close[j]:
                kinds.append("d<=d_col")
            if too_far[j]:
                kinds.append("d>=d_con")
            if out_fov[j]:
                kinds.append("|beta|>=beta_con")
            if blocked[j]:
                kinds.append("los_blocked")
            if hit_obst[j + 1]:
                kinds.append("obstacle_collision")
            if hit_robot[j + 1]:
                kinds.append("robot_collision")
            if kinds:
                fs.violations += 1
                for k in kinds:
                    fs.violation_kinds[k] = fs.violation_kinds.get(k, 0) + 1
                if fs.first_violation_t is None:
                    fs.first_violation_t = round(t, 3)
                    self.event(t, fs.id, "violation", ", ".join(kinds))
            if diag is not None:
                if bool(diag["exit_d"][j]):
                    fs.envelope_exits_d += 1
                if bool(diag["exit_b"][j]):
                    fs.envelope_exits_beta += 1
                q = float(diag["q_out"][j])
                fs.q_out_min = min(fs.q_out_min, q)
                self._q_sum[j] += q
        self.leader_min_clearance = min(self.leader_min_clearance, float(clear[0]))
        self.progress(t, p, leader_done)

    def progress(self, t: float, p: np.ndarray, leader_done: bool) -> None:
        """The goal and the stall of one step (both paths share it)."""
        # Progress of the whole platoon: each robot's anchor moves when the robot
        # has moved stall_distance from it; a stall is every anchor older than
        # stall_seconds with the leader short of its goal.
        if leader_done and not self.goal_reached:
            self.goal_reached = True
            self.goal_time = round(t, 3)
            self.event(t, self.ids[0], "goal", "leader reached its goal")
        if self._anchor is None or self._anchor_t is None:
            self._anchor = p.copy()
            self._anchor_t = np.full(len(p), t)
            last_move = t
        elif fastpath.jit_enabled() and fastpath.enabled():
            last_move = fastgeom_jit.move_anchors(
                p, self._anchor, self._anchor_t, t, float(self.stall_distance)
            )
        else:
            moved = np.hypot(*(p - self._anchor).T) > self.stall_distance
            self._anchor[moved] = p[moved]
            self._anchor_t[moved] = t
            last_move = float(self._anchor_t.max())
        self.judge(t, last_move)

    def judge(self, t: float, last_move: float) -> None:
        """The stall verdict of one step, from the latest anchor time (split from
        :meth:`progress` so that :mod:`sim_bridge.world.monitor_batch` can move
        the anchors of many runs' monitors in one call)."""
        idle = t - last_move
        if not self.goal_reached and idle > self.stall_seconds and not self.stalled:
            self.stalled = True
            self.stall_time = round(t, 3)
            self.event(
                t,
                self.ids[0],
                "stall",
                f"no robot moved {self.stall_distance} m in {self.stall_seconds} s",
            )

    @property
    def leader_collided(self) -> bool:
        return self.leader_min_clearance < 0

    @property
    def hard_ok(self) -> bool:
        return (
            not self.leader_collided
            and self.collisions_obstacle == 0
            and self.collisions_robot == 0
            and all(f.violations == 0 for f in self.followers)
        )

    def sync_followers(self) -> None:
        """Copy the fast path's running statistics into ``followers``."""
        if self._acc is not None:
            self._acc.copy_into(self.followers)

    def summary(self, wall_time: float, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        self.sync_followers()
        fl = []
        for j, f in enumerate(self.followers):
            row = {k: v for k, v in f.__dict__.items()}
            row["q_out_mean"] = float(self._q_sum[j] / max(self.steps, 1))
            for k, v in row.items():
                if isinstance(v, float):
                    row[k] = round(v, 4) if math.isfinite(v) else None
            fl.append(row)
        fleet = {
            "collisions": self.collisions_obstacle + self.collisions_robot,
            "obstacle_collisions": self.collisions_obstacle,
            "robot_collisions": self.collisions_robot,
            "visibility_breaks": self.visibility_breaks,
            "constraint_violations": int(sum(f.violations for f in self.followers)),
            "envelope_exits": int(
                sum(f.envelope_exits_d + f.envelope_exits_beta for f in self.followers)
            ),
            "reached_goal": self.goal_reached,
            "goal_time": self.goal_time,
            "stall": self.stalled,
            "stall_time": self.stall_time,
            "sim_time": round(self.t, 3),
            "wall_time": round(wall_time, 3),
            "steps": self.steps,
            "leader_min_clearance": (
                round(self.leader_min_clearance, 4)
                if math.isfinite(self.leader_min_clearance)
                else None
            ),
            "leader_collided": self.leader_collided,
            "hard_constraints_ok": self.hard_ok,
            "passed": self.hard_ok and self.goal_reached,
        }
        out = {"fleet": fleet, "followers": fl, "events": self.events}
        if extra:
            out.update(extra)
        return out


def format_table(summary: dict[str, Any]) -> str:
    """A readable table for stdout."""
    hdr = (
        f"{'follower':<10}{'min d':>8}{'max d':>8}{'|b|/bc':>8}{'obst cl':>9}"
        f"{'LOS cl':>8}{'env ex':>8}{'viol':>6}{'q min':>7}{'q mean':>8}"
    )
    lines = [hdr, "-" * len(hdr)]
    for f in summary["followers"]:

        def fmt(v: Any, w: int, p: int = 3) -> str:
            return f"{'-':>{w}}" if v is None else f"{v:>{w}.{p}f}"

        lines.append(
            f"{f['id']:<10}{fmt(f['min_d'], 8)}{fmt(f['max_d'], 8)}"
            f"{fmt(f['max_beta_ratio'], 8)}{fmt(f['min_obstacle_clearance'], 9)}"
            f"{fmt(f['min_los_clearance'], 8)}"
            f"{f['envelope_exits_d'] + f['envelope_exits_beta']:>8}{f['violations']:>6}"
            f"{fmt(f['q_out_min'], 7, 2)}{fmt(f['q_out_mean'], 8, 2)}"
        )
    fl = summary["fleet"]
    lines.append("")
    lines.append(
        f"leader min clearance {fl['leader_min_clearance']} m  "
        f"collisions {fl['collisions']}  visibility breaks {fl['visibility_breaks']}  "
        f"violations {fl['constraint_violations']}  reached goal {fl['reached_goal']}"
        f" (t = {fl['goal_time']})  stall {fl['stall']}  sim {fl['sim_time']} s  "
        f"wall {fl['wall_time']} s  -> {'PASS' if fl['passed'] else 'FAIL'}"
    )
    return "\n".join(lines)
