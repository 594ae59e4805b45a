"""The sensing of many runs' steps in a few array calls (the ensemble's LiDAR and camera).

Why: an ensemble (``sim_bridge/backends/ensemble.py``) steps B small runs
together, but each run's :meth:`~sim_bridge.backends.stepper.WorldStepper.sense`
was still its own ~40 numpy calls on 2-3 rows (camera) and its own ray cast
(LiDAR): about 40 % of an ensemble's time. :class:`BatchSensing` does, for every
run it can:

* the LiDAR: every robot of every run whose scan is due in **one**
  :func:`sim_bridge.world.fastgeom_jit.raycast_runs` call per LiDAR model (beam
  count, range). Runs on different courses share it: the courses' segments are
  concatenated and each robot gets its own course's slice; the discs are each
  run's course discs followed by its own robots, so a robot never sees another
  run's. Then, per run and in its own order, the run's generator draws the range
  noise and ghost echoes of ``simulate_scan`` (same calls, same shapes), and the
  scan points of all runs are formed at once;
* the camera: every follower's predecessor geometry of ``simulate_detection`` in
  one pass over all runs, then per run (after its scan draws, as in ``sense``) its
  camera draws (range, bearing noise, dropout), then the noisy detections of all
  runs at once; world faults (``camera_dropout``, LiDAR faults) then per run,
  by the stepper's own methods.

Identity with each run alone: every float is the same elementwise IEEE
operation on the same operands as in ``simulate_scan`` / ``simulate_detection``
(numpy's elementwise ``+ - * /``, ``hypot``, ``arctan2``, ``cos``/``sin`` do not
depend on where in an array an element sits), and each run's generator makes the
same draws in the same order, so the scans, detections and noise are bit for bit
the run's own (``tests/unit/test_ensemble_sensing.py``). Without numba (or under
:func:`~sim_bridge.world.fastpath.numpy_kernels` / ``reference``) the ray cast is
each run's own ``World.raycast`` call, as ``simulate_scan`` makes it.

Runs it cannot batch keep their own ``sense``: a rendered camera, the
``realism`` timing models, odometry from the wheels, ``camera.robots_occlude``.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise
from typing import Any, overload

import numpy as np

from sim_bridge.backends.stepper import Senses, WorldStepper
from sim_bridge.world import fastgeom_jit, fastpath
from sim_bridge.world.sensors import LidarConfig, beam_angles
from sim_bridge.world.world import World


def batchable(st: WorldStepper) -> bool:
    """True when the run's sensing is the plain ``simulate_scan`` +
    ``simulate_detection`` (+ world faults) that :class:`BatchSensing` does."""
    return (
        st.render is None
        and st.cam_timing is None
        and st.lidar_timing is None
        and st.actuation is None
        and not st.ls.scenario.camera.robots_occlude
    )


def row_slices(at: np.ndarray) -> list[slice]:
    """``slice(at[j], at[j + 1])`` for each j (item j's rows), made once per layout
    rather than each step."""
    return [slice(a, b) for a, b in pairwise(int(a) for a in at)]


class RowSlices(Sequence[np.ndarray]):
    """Item j's rows of one end-to-end array (``whole[slices[j]]``), sliced when
    read: an ensemble's per-run LOS clearances, of which most steps read none
    one by one (a list of views cost a slice per run and step)."""

    def __init__(self, whole: np.ndarray, slices: Sequence[slice]) -> None:
        self.whole = whole
        self.slices = slices

    @overload
    def __getitem__(self, j: int) -> np.ndarray: ...

    @overload
    def __getitem__(self, j: slice) -> list[np.ndarray]: ...

    def __getitem__(self, j: int | slice) -> np.ndarray | list[np.ndarray]:
        if isinstance(j, slice):
            return [self.whole[sl] for sl in self.slices[j]]
        return self.whole[self.slices[j]]

    def __len__(self) -> int:
        return len(self.slices)


def _course_key(world: World) -> tuple[Any, ...]:
    return (
        world.segments.tobytes(),
        world.discs.tobytes(),
        tuple(p.tobytes() for p in world.polygons),
        world.bounds,
    )


class RaycastBatch:
    """One LiDAR model's (beam count, range) ray casts for the robots of several
    runs: ``worlds[j]`` run j's course, ``radii[j]`` its robots' radii. Built
    once per ensemble layout; :meth:`ranges` casts every robot of every run at
    once, each seeing its own course and its own run's robots only."""

    def __init__(
        self, worlds: Sequence[World], radii: Sequence[np.ndarray], lidar: LidarConfig
    ) -> None:
        self.run_worlds = list(worlds)
        self.radii = [np.asarray(r, dtype=float) for r in radii]
        self.max_range = float(lidar.max_range)
        self.body = beam_angles(lidar)
        self.cos_b, self.sin_b = np.cos(self.body), np.sin(self.body)
        sizes = [len(r) for r in self.radii]
        self.at = np.concatenate([[0], np.cumsum(sizes)]).astype(np.intp)
        """Run j: rows at[j]:at[j + 1] of the arrays :meth:`ranges` takes and gives."""
        self.at_list: list[int] = self.at.tolist()
        # Courses: each distinct geometry's segments once, concatenated.
        courses: dict[tuple[Any, ...], int] = {}
        self.worlds: list[World] = []
        course_of = []
        for w in self.run_worlds:
            c = courses.setdefault(_course_key(w), len(courses))
            if c == len(self.worlds):
                self.worlds.append(w)
            course_of.append(c)
        fg = [w._fast for w in self.worlds]
        seg_at = np.concatenate([[0], np.cumsum([g.n_seg for g in fg])]).astype(np.intp)
        self.sx = np.concatenate([g.sx for g in fg])
        self.sy = np.concatenate([g.sy for g in fg])
        self.ex = np.concatenate([g.ex for g in fg])
        self.ey = np.concatenate([g.ey for g in fg])
        self.ee = np.concatenate([g.ee_safe for g in fg])
        n = int(self.at[-1])
        self.seg_lo = np.empty(n, np.intp)
        self.seg_hi = np.empty(n, np.intp)
        # Discs: per run, its course's discs, then its robots (World.raycast's order).
        nd = [len(self.worlds[c].discs) for c in course_of]
        d_at = np.concatenate([[0], np.cumsum([a + b for a, b in zip(nd, sizes, strict=True)])])
        d_at = d_at.astype(np.intp)
        self.dcx = np.empty(int(d_at[-1]))
        self.dcy = np.empty(int(d_at[-1]))
        self.dr = np.empty(int(d_at[-1]))
        self.disc_lo = np.empty(n, np.intp)
        self.disc_hi = np.empty(n, np.intp)
        self.own = np.empty(n, np.intp)
        robot_slots = []
        rows: list[list[np.ndarray]] = [[] for _ in self.worlds]
        for j, c in enumerate(course_of):
            a, b = int(self.at[j]), int(self.at[j + 1])
            self.seg_lo[a:b], self.seg_hi[a:b] = seg_at[c], seg_at[c + 1]
            d0, d1 = int(d_at[j]), int(d_at[j + 1])
            wd = self.worlds[c].discs
            self.dcx[d0 : d0 + nd[j]] = wd[:, 0]
            self.dcy[d0 : d0 + nd[j]] = wd[:, 1]
            self.dr[d0 : d0 + nd[j]] = wd[:, 2]
            self.dr[d0 + nd[j] : d1] = self.radii[j]
            robot_slots.append(np.arange(d0 + nd[j], d1))
            self.disc_lo[a:b], self.disc_hi[a:b] = d0, d1
            self.own[a:b] = nd[j] + np.arange(b - a)
            rows[c].append(np.arange(a, b))
        self.robot_slots = np.concatenate(robot_slots or [np.empty(0, np.intp)])
        self.course_rows = [np.concatenate(r) for r in rows]

    def ranges(self, P: np.ndarray) -> np.ndarray:
        """(R, K) noiseless ranges (``inf``: no echo) of every robot at poses
        ``P`` (R, 3), runs end to end: what each run's ``simulate_scan`` casts
        (``World.raycast`` with its robots as discs, each excluding its own),
        in one compiled call, or, without numba, each run's own call."""
        angles = P[:, 2:3] + self.body[None, :]
        out = np.empty(angles.shape)
        if not fastpath.jit_enabled():
            for j, w in enumerate(self.run_worlds):
                a, b = self.at[j], self.at[j + 1]
                p = P[a:b]
                discs = np.column_stack([p[:, 0], p[:, 1], self.radii[j]])
                out[a:b] = w.raycast(p[:, :2], angles[a:b], self.max_range, discs, np.arange(b - a))
            return out
        ox = np.ascontiguousarray(P[:, 0])
        oy = np.ascontiguousarray(P[:, 1])
        inside = np.empty(len(P), dtype=bool)
        for w, rows in zip(self.worlds, self.course_rows, strict=True):
            inside[rows] = w._fast._inside_jit(ox[rows], oy[rows])
        self.dcx[self.robot_slots] = ox
        self.dcy[self.robot_slots] = oy
        fastgeom_jit.raycast_runs(
            ox, oy, angles, np.cos(angles), np.sin(angles), self.max_range,
            self.sx, self.sy, self.ex, self.ey, self.ee, self.seg_lo, self.seg_hi, inside,
            self.dcx, self.dcy, self.dr, self.disc_lo, self.disc_hi, self.own, out,
        )  # fmt: skip
        return out


class _LidarGroup(RaycastBatch):
    """The batched runs sharing one LiDAR model, and their rows in the ensemble."""

    def __init__(self, steppers: list[WorldStepper], runs: list[int], r_at: np.ndarray) -> None:
        sts = [steppers[k] for k in runs]
        super().__init__(
            [st.world for st in sts], [st.radii for st in sts], sts[0].ls.scenario.lidar
        )
        self.runs = runs
        self.rows = np.concatenate([np.arange(r_at[k], r_at[k + 1]) for k in runs])
        """Run j of the group is these rows of the ensemble's robot arrays."""


class BatchSensing:
    """The sensing of the runs whose steppers are ``steppers`` (the ensemble's
    active runs, in its order), one step at a time via :meth:`sense`."""

    def __init__(self, steppers: Sequence[WorldStepper]) -> None:
        self.steppers = list(steppers)
        sizes = [len(st.poses) for st in self.steppers]
        self.r_at = np.concatenate([[0], np.cumsum(sizes)]).astype(np.intp)
        self.batched = [k for k, st in enumerate(self.steppers) if batchable(st)]
        self.alone = [k for k, st in enumerate(self.steppers) if not batchable(st)]
        by_lidar: dict[tuple[int, float], list[int]] = {}
        for k in self.batched:
            lid = self.steppers[k].ls.scenario.lidar
            by_lidar.setdefault((lid.beams, float(lid.max_range)), []).append(k)
        self.lidar = [_LidarGroup(self.steppers, ks, self.r_at) for ks in by_lidar.values()]
        # The camera: every batched run's followers, in run order.
        b = self.batched
        nf = [sizes[k] - 1 for k in b]
        self.f_at = np.concatenate([[0], np.cumsum(nf)]).astype(np.intp)
        none = [np.empty(0)]
        fol = [np.arange(self.r_at[k] + 1, self.r_at[k + 1]) for k in b]
        self.fol = np.concatenate(fol or none).astype(np.intp)
        self.beta = np.concatenate([self.steppers[k].beta_con for k in b] or none)
        self.dcon = np.concatenate([self.steppers[k].d_con for k in b] or none)
        if not ((self.beta > 0).all() and (self.dcon > 0).all()):
            raise ValueError("beta_con, d_con: must be > 0")
        cams = [self.steppers[k].ls.scenario.camera for k in b]
        self.noisy = [c.range_noise_std > 0 or c.bearing_noise_std > 0 for c in cams]
        self.draws = [j for j, c in enumerate(cams) if self.noisy[j] or c.dropout_prob > 0]
        """The batched runs (by position in ``batched``) whose camera draws noise."""
        self.polar = np.repeat(np.asarray(self.noisy, dtype=bool), nf)
        self.f_sl = row_slices(self.f_at)
        """Batched run j's followers: rows ``f_sl[j]`` of the camera arrays."""
        self.position = {k: j for j, k in enumerate(b)}
        """Run k's position in ``batched``."""
        self.dropping = [(j, k) for j, k in enumerate(b) if self.steppers[k].dropouts]
        """The batched runs with ``camera_dropout`` faults: (position, run)."""
        self._now: tuple[set[int], np.ndarray, np.ndarray, Sequence[np.ndarray], dict[int, Senses]]
        self.detections: tuple[np.ndarray, np.ndarray] | None = None
        """After :meth:`sense`, when every run is batched: every follower's ``rel``
        and ``visible`` end to end (each run's Senses holds its rows), so the
        ensemble need not concatenate them again; else None."""
        self.any_new = False
        """After :meth:`sense`: some run took a new scan this step."""
        shared = {id(self.steppers[k].shared) for k in b}
        one = self.steppers[b[0]].shared if b and len(shared) == 1 else None
        self._shared = one
        """The SharedRows every batched run's stepper reads its step count from, if one."""
        self._k_off = np.array([self.steppers[k].k_offset for k in b], dtype=np.int64)
        self._every = np.array([self.steppers[k].lidar_every for k in b], dtype=np.int64)
        self._scanned = False
        """Every batched run has a scan (then only the cadence makes one due)."""
        self._detached = one.detached if one is not None else 0
        """Detachments from it so far: one more, and a run may no longer read it."""

    def sense(self, P: np.ndarray, los: Sequence[np.ndarray]) -> list[Senses]:
        """Every run's :class:`Senses` of this step, as its ``sense(los=los[k])``
        would give them; ``P`` every run's poses end to end (the steppers' own)."""
        self.sense_rows(P, los)
        return [self.senses(k) for k in range(len(self.steppers))]

    def sense_rows(self, P: np.ndarray, los: Sequence[np.ndarray]) -> None:
        """This step's sensing of every run (its draws, its scans into its
        stepper), the camera's end to end in :attr:`detections`; run k's
        :class:`Senses` then from :meth:`senses`, built only for the runs whose
        own code reads one (an ensemble's runs without faults need none)."""
        st_all = self.steppers
        new = self._due()
        for g in self.lidar:
            if not new.isdisjoint(g.runs):
                self._scan(g, P, new)
        rel, visible = self._detect(P, los)
        for j, k in self.dropping:
            fk = self.f_sl[j]
            rel[fk], visible[fk] = st_all[k]._drop(rel[fk], visible[fk])
        alone = {k: st_all[k].sense(los=los[k]) for k in self.alone}
        self._now = (new, rel, visible, los, alone)
        self.detections = None if self.alone else (rel, visible)
        self.any_new = bool(new) or any(se.new_scan for se in alone.values())

    def _due(self) -> set[int]:
        """The batched runs whose scan is due this step (``k % lidar_every == 0``,
        or none yet). Once every one has scanned and all read one ensemble's
        step count (SharedRows), over all of them at once."""
        st_all = self.steppers
        sh = self._shared
        if sh is not None and self._scanned and sh.detached == self._detached:
            due = (sh.k + self._k_off) % self._every == 0
            return {self.batched[j] for j in np.flatnonzero(due).tolist()}
        new = {
            k
            for k in self.batched
            if st_all[k].k % st_all[k].lidar_every == 0 or st_all[k].scans is None
        }
        self._scanned = all(st_all[k].scans is not None or k in new for k in self.batched)
        return new

    def senses(self, k: int) -> Senses:
        """Run k's :class:`Senses` of the step :meth:`sense_rows` made (its rows
        of the end-to-end camera arrays: the values its own ``sense`` gives)."""
        new, rel, visible, los, alone = self._now
        if k in alone:
            return alone[k]
        st = self.steppers[k]
        fk = self.f_sl[self.position[k]]
        assert st.scans is not None
        return Senses(st.k, st.t, k in new, st.scans, st.scan_poses, rel[fk], visible[fk], los[k])

    def _scan(self, g: _LidarGroup, P: np.ndarray, new: set[int]) -> None:
        """The group's runs' new scans (a run whose scan is not due keeps its
        old one: it is cast with the others, its ranges left unused, no draws).

        Each due run's generator first makes simulate_scan's draws, in its
        order: ``normal(0, std, (M, K))`` (as ``0.0 + std * standard_normal``,
        the expression numpy's ``normal`` evaluates), then the ghost echoes'
        ``random`` and ``uniform``; the arithmetic then runs over all rows."""
        st_all = self.steppers
        ranges = g.ranges(P[g.rows])
        k_beams = ranges.shape[1]
        z, std, ghosts = self._draws(g, new, k_beams)
        if fastpath.jit_enabled():
            kept, ends = self._points_jit(g, ranges, z, std, ghosts)
        else:
            kept, ends = self._points(g, ranges, z, std, ghosts)
        held = P.copy()
        for j, k in enumerate(g.runs):
            if k not in new:
                continue
            st = st_all[k]
            a, b = g.at_list[j], g.at_list[j + 1]
            st.scans = [kept[ends[i] : ends[i + 1]] for i in range(a, b)]
            st.scan_poses = held[self.r_at[k] : self.r_at[k + 1]]
            if st.lidar_faults:
                st._lidar_faults(st.scans)

    @staticmethod
    def _points(
        g: _LidarGroup,
        ranges: np.ndarray,
        z: np.ndarray,
        std: np.ndarray,
        ghosts: list[tuple[int, int, np.ndarray, np.ndarray]],
    ) -> tuple[np.ndarray, list[int]]:
        """simulate_scan's arithmetic on the drawn noise, over every row: the
        kept points of all rows end to end, and where each row's end."""
        n, k_beams = ranges.shape
        noisy = std > 0
        if noisy.all():
            ranges = np.maximum(ranges + (0.0 + std[:, None] * z), 0.0)
        elif noisy.any():
            noise = 0.0 + std[:, None] * z
            ranges = np.where(noisy[:, None], np.maximum(ranges + noise, 0.0), ranges)
        for a, b, ghost, echo in ghosts:
            ranges[a:b] = np.where(ghost, echo, ranges[a:b])
        valid = ranges <= g.max_range  # inf (no echo) fails too
        r = np.where(valid, ranges, 0.0)
        xy = np.empty((n, k_beams, 2))  # simulate_scan's fast form, without the stack's copy
        np.multiply(r, g.cos_b, out=xy[:, :, 0])
        np.multiply(r, g.sin_b, out=xy[:, :, 1])
        # Every row's kept points in one boolean index (row by row, the same
        # values as each row's own ``xy[i][valid[i]]``), each scan a view of its rows.
        kept = xy[valid]
        return kept, np.concatenate([[0], np.cumsum(valid.sum(axis=1))]).tolist()

    @staticmethod
    def _points_jit(
        g: _LidarGroup,
        ranges: np.ndarray,
        z: np.ndarray,
        std: np.ndarray,
        ghosts: list[tuple[int, int, np.ndarray, np.ndarray]],
    ) -> tuple[np.ndarray, list[int]]:
        """:meth:`_points` in one compiled pass (fastgeom_jit.scan_points): the
        same element-wise operations, about a tenth of the time of its numpy
        passes over (N, K) arrays."""
        n, k_beams = ranges.shape
        ghost = np.zeros((n, k_beams), dtype=bool)
        echo = np.zeros((n, k_beams))
        for a, b, gh, ec in ghosts:
            ghost[a:b], echo[a:b] = gh, ec
        kept = np.empty((n * k_beams, 2))
        ends = np.empty(n + 1, dtype=np.intp)
        fastgeom_jit.scan_points(
            ranges, z, std, ghost, echo, g.max_range, g.cos_b, g.sin_b, kept, ends
        )
        return kept, ends.tolist()

    def _draws(
        self, g: _LidarGroup, new: set[int], k_beams: int
    ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, np.ndarray, np.ndarray]]]:
        """The due runs' scan draws, each from its own generator in
        simulate_scan's order: standard normals (and each row's std, 0 for none)
        and the ghost echoes (rows a:b, which beams, their ranges)."""
        n = int(g.at[-1])
        z = np.zeros((n, k_beams))
        std = np.zeros(n)
        ghosts: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        for j, k in enumerate(g.runs):
            if k not in new:
                continue
            st = self.steppers[k]
            lid = st.ls.scenario.lidar
            a, b = g.at_list[j], g.at_list[j + 1]
            if lid.range_noise_std > 0:
                st.rng.standard_normal(out=z[a:b])
                std[a:b] = lid.range_noise_std
            if lid.spurious_prob > 0:
                ghost = st.rng.random((b - a, k_beams)) < lid.spurious_prob
                ghosts.append((a, b, ghost, st.rng.uniform(0.0, lid.max_range, ghost.shape)))
        return z, std, ghosts

    def _detect(self, P: np.ndarray, los: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """simulate_detection over every batched run's followers at once; each
        run's generator draws its own camera noise, in its order."""
        fol = P[self.fol]
        pre = P[self.fol - 1]
        dx = pre[:, 0] - fol[:, 0]
        dy = pre[:, 1] - fol[:, 1]
        c, s = np.cos(fol[:, 2]), np.sin(fol[:, 2])
        bx = c * dx + s * dy  # rotate the world-frame offset by -theta
        by = -s * dx + c * dy
        dist = np.hypot(bx, by)
        bearing = np.arctan2(by, bx)  # eq. (3)
        visible = (np.abs(bearing) < self.beta) & (dist < self.dcon)
        if self.batched:
            if isinstance(los, RowSlices) and not self.alone:  # every run, in run order
                cat = los.whole
            else:
                cat = np.concatenate([los[k] for k in self.batched])
            visible &= cat > 0
        rel = np.column_stack([bx, by])  # exact, no polar round trip
        if self.draws:
            rng_r = np.zeros(len(fol))
            rng_b = np.zeros(len(fol))
            for j in self.draws:
                st = self.steppers[self.batched[j]]
                cfg = st.ls.scenario.camera
                fk = slice(self.f_at[j], self.f_at[j + 1])
                m = fk.stop - fk.start
                if cfg.range_noise_std > 0:
                    rng_r[fk] = st.rng.normal(0.0, cfg.range_noise_std, m)
                if cfg.bearing_noise_std > 0:
                    rng_b[fk] = st.rng.normal(0.0, cfg.bearing_noise_std, m)
                if cfg.dropout_prob > 0:
                    visible[fk] &= st.rng.random(m) >= cfg.dropout_prob
            if self.polar.any():
                r_meas = np.maximum(dist + rng_r, 0.0)
                b_meas = bearing + rng_b
                noisy = np.column_stack([r_meas * np.cos(b_meas), r_meas * np.sin(b_meas)])
                rel = np.where(self.polar[:, None], noisy, rel)
        rel[~visible] = np.nan
        return rel, visible
