"""The simulated world's side of a step, shared by both backends.

:class:`WorldStepper` owns the true poses, the random generator and the
LiDAR cadence; :meth:`sense` produces every robot's sensors for the current
step (scans at the LiDAR rate, camera detections every step) and
:meth:`advance` integrates the commands exactly. The in-process backend and
the sim bridge call the same methods in the same order with the same seed,
which is why their runs agree (the bridge packs scans as float32 on the
wire; that is the only difference).

World faults are applied here, after the sensor models, each family with
its own random generator seeded from the scenario's seed (``camera_dropout``,
its bursts, the LiDAR faults), so a run with a fault keeps every other noise
draw of the same run without it, and both backends see the same faults.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sim_bridge.faults.spec import BurstDropout, dropout_p
from sim_bridge.scenario import LoadedScenario
from sim_bridge.world import fastgeom_jit as fj
from sim_bridge.world import fastpath
from sim_bridge.world.kinematics import integrate_unicycle, wrap_angle
from sim_bridge.world.realism import Realism
from sim_bridge.world.sensors import CameraConfig, simulate_detection, simulate_scan

_EXACT = CameraConfig()


def _integrate(poses: np.ndarray, u: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """:func:`integrate_unicycle` for (M,) commands, the same bits: with numba its
    products and sums in two compiled loops (``fastgeom_jit.arc_prepare``,
    ``arc_finish``) and its three numpy calls between them on arrays laid out as
    its own (fresh contiguous (M,) arrays), about 6 calls instead of 25; the
    numpy code itself otherwise (no numba, ``fastpath.numpy_kernels`` or
    ``reference``)."""
    m = len(poses)
    if not (fastpath.jit_enabled() and poses.shape == (m, 3) and u.shape == w.shape == (m,)):
        return integrate_unicycle(poses, u, w, dt)
    half, safe, mid = np.empty(m), np.empty(m), np.empty(m)
    small = np.empty(m, dtype=bool)
    in_range = fj.arc_prepare(poses, u, w, dt, half, safe, mid, small)
    sin_safe = np.sin(safe)
    cos_mid, sin_mid = np.cos(mid), np.sin(mid)
    out = np.empty_like(poses)
    fj.arc_finish(poses, u, w, dt, half, sin_safe, small, cos_mid, sin_mid, out)
    if not in_range:
        out[:, 2] = wrap_angle(out[:, 2].copy())  # th + w dt, as its own array
    return out


@dataclass
class Senses:
    step: int
    t: float
    new_scan: bool
    scans: list[np.ndarray]
    """Per robot (K_i, 2) body-frame points of the newest scan."""
    scan_poses: np.ndarray
    """True poses at which the newest scans were taken (odometry in the sim is exact)."""
    rel: np.ndarray
    """(M-1, 2) predecessor in each follower's body frame; NaN rows when not visible."""
    visible: np.ndarray
    los_clearance: np.ndarray
    """(M-1,) true clearance of each follower's line of sight (for the monitor too)."""
    odom_poses: np.ndarray | None = None
    """(M, 3) world-frame poses dead-reckoned from the wheels (``realism`` with
    actuation); None: odometry is exact, the true poses."""


class SharedRows:
    """An ensemble's end-to-end arrays of its last step (every active run's
    poses and odometry commands) and its step count, which the steppers of its
    runs read their rows of (:meth:`WorldStepper.attach`): one assignment a step
    for all runs, where handing each run views of its rows cost a few
    microseconds a run and a step."""

    __slots__ = ("detached", "k", "poses", "u", "w")

    def __init__(self, poses: np.ndarray, u: np.ndarray, w: np.ndarray, k: int) -> None:
        self.poses, self.u, self.w, self.k = poses, u, w, k
        self.detached = 0
        """How many steppers have stopped reading these arrays."""


class WorldStepper:
    _shared: SharedRows | None = None
    """While attached to an ensemble: its arrays, of which this run's are ``_rows``."""

    def __init__(self, ls: LoadedScenario) -> None:
        sc = ls.scenario
        self.ls = ls
        self.world = ls.world
        self.dt = sc.dt
        self.rng = np.random.default_rng(sc.seed)
        self.fault_rng = np.random.default_rng([sc.seed, 0xFA])
        self.dropouts = [f for f in sc.faults if f.kind == "camera_dropout"]
        self.dropped = np.zeros(len(ls.configs) - 1, dtype=int)
        """Detections removed by ``camera_dropout`` so far, per follower."""
        self.bursts = [
            BurstDropout(f, ls.ids.index(f.robot) - 1, self.dt)
            for f in self.dropouts
            if f.burst > 0 and f.robot != ls.ids[0]
        ]
        self.burst_rng = np.random.default_rng([sc.seed, 0xB5])
        self.lidar_faults = [f for f in sc.faults if f.kind in ("lidar_noise", "lidar_spurious")]
        self.lidar_rng = np.random.default_rng([sc.seed, 0x1D])
        self.spurious = np.zeros(len(ls.configs) - 1, dtype=int)
        """Spurious LiDAR returns injected by ``lidar_spurious`` so far, per follower."""
        self.poses = ls.start_poses()
        self.start = self.poses.copy()
        self.radii = np.array([c.geometry.radius for c in ls.configs])
        self.beta_con = np.array([c.controller.beta_con for c in ls.configs[1:]])
        self.d_con = np.array([c.controller.d_con for c in ls.configs[1:]])
        self.lidar_every = max(1, round(1.0 / (sc.lidar.rate_hz * self.dt)))
        self.k = 0
        self.scans: list[np.ndarray] | None = None
        self.scan_poses = self.poses.copy()
        self.last_u = np.zeros(len(self.poses))
        self.last_w = np.zeros(len(self.poses))
        self._true_w: np.ndarray | None = None
        self.render = None
        if sc.rendered_camera.enabled:
            from sim_bridge.world.rendered_camera import RenderedCamera

            self.render = RenderedCamera(
                sc.rendered_camera, ls.path.parent, len(self.poses) - 1, self.dt
            )
        self.actuation: Any = None
        self.cam_timing: Any = None
        self.lidar_timing: Any = None
        self.clock_offset = np.zeros(len(self.poses))
        """Each robot's clock minus the simulation's, s (``realism.clock``)."""
        if ls.realism.any:
            self._realism(ls.realism)

    def _realism(self, r: Realism) -> None:
        """The models of ``realism:`` (sim_bridge/world/realism.py), each with its
        own generator so switching one on leaves every other draw of the run as is."""
        sc, m = self.ls.scenario, len(self.poses)
        if r.actuation_on:
            from sim_bridge.world.actuation import Actuation

            hw = np.array([c.geometry.half_wheelbase for c in self.ls.configs])
            rng = np.random.default_rng([sc.seed, 0xAC])
            self.actuation = Actuation(r, hw, self.dt, rng, self.poses)
        if r.camera_on:
            from sim_bridge.world.camera_timing import CameraTiming

            self.cam_timing = CameraTiming(r, m - 1, self.dt)
        if r.rotation_timing:
            from sim_bridge.world.lidar_timing import LidarTiming

            self.lidar_timing = LidarTiming(sc.lidar, self.lidar_every, self.dt, self.poses)
        if r.clock_offset_max > 0:
            from sim_bridge.world.realism import clock_offsets

            self.clock_offset = clock_offsets(self.ls)

    @property
    def t(self) -> float:
        return self.k * self.dt

    def sense(self, los: np.ndarray | None = None) -> Senses:
        """``los``: each follower's LOS clearance at these poses, if the caller
        has it already (the ensemble asks one world for several runs at once)."""
        sc = self.ls.scenario
        P = self.poses
        new_scan = self.k % self.lidar_every == 0 or self.scans is None
        if new_scan:
            if self.lidar_timing is None:
                self.scans = simulate_scan(self.world, P, self.radii, sc.lidar, self.rng)
            else:
                self.scans = self.lidar_timing.scan(self.world, P, self.radii, self.rng)
            act = self.actuation
            self.scan_poses = P.copy() if act is None else act.odom_poses.copy()
            if self.lidar_faults:
                self._lidar_faults(self.scans)
        if los is None:
            los = self.world.segment_clearance(P[1:, :2], P[:-1, :2])
        rel, visible = simulate_detection(
            self.world,
            P[1:],
            P[:-1],
            self.beta_con,
            self.d_con,
            sc.camera,
            self.rng,
            los_clearance=los,
        )
        if self.render is not None:
            exact, _ = simulate_detection(
                self.world,
                P[1:],
                P[:-1],
                np.full(len(P) - 1, np.pi),
                self.d_con,
                _EXACT,
                self.rng,
                los_clearance=los,
            )
            rel, visible = self.render.detect(self.k, exact, np.isfinite(exact[:, 0]), self.rng)
        if self.cam_timing is not None:
            rel, visible = self.cam_timing.apply(self.k, rel, visible, self.true_w[1:])
        if self.dropouts:
            rel, visible = self._drop(rel, visible)
        assert self.scans is not None
        odom = None if self.actuation is None else self.actuation.odom_poses.copy()
        return Senses(
            self.k, self.t, new_scan, self.scans, self.scan_poses, rel, visible, los, odom
        )

    def _drop(self, rel: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = dropout_p(self.dropouts, self.ls.ids, self.t)[1:]
        burst = np.zeros(len(p), dtype=bool)
        for b in self.bursts:
            burst[b.follower] |= b.step(self.t, self.burst_rng)
        if not p.any() and not burst.any():
            return rel, visible
        indep = self.fault_rng.random(len(p)) < p if p.any() else np.zeros(len(p), dtype=bool)
        drop = visible & (burst | indep)
        self.dropped += drop
        rel = np.where(drop[:, None], np.nan, rel)
        return rel, visible & ~drop

    def _lidar_faults(self, scans: list[np.ndarray]) -> None:
        """``lidar_noise``: range + N(0, sigma) along each beam (clipped at 0);
        ``lidar_spurious``: each of the ``beams`` beams (echo or not) returns,
        with probability p, a range uniform in [r_min, r_max]. Draw shapes are
        fixed by the fault and the beam count, never by what was hit."""
        lid = self.ls.scenario.lidar
        t = self.t
        for f in self.lidar_faults:
            if not (f.start <= t < f.end):
                continue
            i = self.ls.ids.index(f.robot)
            pts = scans[i]
            r = np.hypot(pts[:, 0], pts[:, 1])
            ang = np.arctan2(pts[:, 1], pts[:, 0])
            if f.kind == "lidar_noise":
                noisy = np.maximum(r + self.lidar_rng.normal(0.0, f.sigma, len(r)), 0.0)
                keep = noisy <= lid.max_range
                r, ang = noisy[keep], ang[keep]
            else:
                ghost = self.lidar_rng.random(lid.beams) < f.p
                g_r = self.lidar_rng.uniform(f.r_min, f.r_max, lid.beams)
                full = np.full(lid.beams, np.inf)
                k = np.round((ang + np.pi) * lid.beams / (2 * np.pi)).astype(int) % lid.beams
                full[k] = r
                full = np.where(ghost, g_r, full)
                self.spurious[i - 1] += int(ghost.sum())
                keep = np.isfinite(full)
                body = -np.pi + 2.0 * np.pi * np.arange(lid.beams) / lid.beams
                r, ang = full[keep], body[keep]
            scans[i] = np.column_stack([r * np.cos(ang), r * np.sin(ang)])

    def odometry(self) -> np.ndarray:
        """(M, 5) x, y, theta, u, omega in each robot's start frame (exact, or
        dead-reckoned from the wheels with ``realism`` actuation)."""
        s = self.start
        act = self.actuation
        P = self.poses if act is None else act.odom_poses
        dx, dy = P[:, 0] - s[:, 0], P[:, 1] - s[:, 1]
        c, sn = np.cos(s[:, 2]), np.sin(s[:, 2])
        th = np.arctan2(np.sin(P[:, 2] - s[:, 2]), np.cos(P[:, 2] - s[:, 2]))
        return np.column_stack([c * dx + sn * dy, -sn * dx + c * dy, th, self.last_u, self.last_w])

    def advance(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        u, w = np.asarray(u, float), np.asarray(w, float)
        if self.actuation is None:
            return self.moved(_integrate(self.poses, u, w, self.dt), u, w)
        # the motor board, slip: the ground moves by (ug, wg), odometry by its own
        ug, wg = self.actuation.step(u, w)
        self.true_w = wg
        poses = integrate_unicycle(self.poses, ug, wg, self.dt)
        return self.moved(poses, self.actuation.odom_u, self.actuation.odom_w)

    def moved(self, poses: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """End the step at ``poses``, integrated over dt by the caller (the
        ensemble integrates every run's robots in one call); (u, w): what the
        robots' odometry reports for the step."""
        self.poses = poses
        self.last_u, self.last_w = np.asarray(u, float), np.asarray(w, float)
        if self.lidar_timing is not None:
            self.lidar_timing.record(self.poses)
        self.k += 1
        return self.poses

    # -- the state an ensemble shares (poses, last_u, last_w, k) ---------------
    #
    # Alone, these are the stepper's own attributes. Attached to an ensemble's
    # SharedRows, each reads its rows of the ensemble's arrays of the last step:
    # the views ``moved`` would hold, and the step count (runs start and step
    # together). Setting any of them detaches the stepper first.

    def attach(self, shared: SharedRows, rows: slice) -> None:
        """Read poses, last_u, last_w and k from ``shared`` (rows ``rows``),
        which must hold this stepper's current values there."""
        self._k_off = self.k - shared.k
        self._rows = rows
        self._shared = shared

    def detach(self) -> None:
        """Hold the values read from the ensemble as the stepper's own again."""
        sh = self._shared
        if sh is None:
            return
        r = self._rows
        self._shared = None
        sh.detached += 1
        self.poses, self.last_u, self.last_w = sh.poses[r], sh.u[r], sh.w[r]
        self.k = sh.k + self._k_off

    @property
    def shared(self) -> SharedRows | None:
        """The ensemble's arrays this stepper reads (None: its own)."""
        return self._shared

    @property
    def k_offset(self) -> int:
        """While attached: ``k`` less the ensemble's step count (else 0)."""
        return self._k_off if self._shared is not None else 0

    @property
    def poses(self) -> np.ndarray:
        """(M, 3) the true poses."""
        sh = self._shared
        return self._poses if sh is None else sh.poses[self._rows]

    @poses.setter
    def poses(self, value: np.ndarray) -> None:
        self.detach()
        self._poses = value

    @property
    def last_u(self) -> np.ndarray:
        """(M,) the odometry's u of the last step."""
        sh = self._shared
        return self._last_u if sh is None else sh.u[self._rows]

    @last_u.setter
    def last_u(self, value: np.ndarray) -> None:
        self.detach()
        self._last_u = value

    @property
    def last_w(self) -> np.ndarray:
        """(M,) the odometry's w of the last step."""
        sh = self._shared
        return self._last_w if sh is None else sh.w[self._rows]

    @last_w.setter
    def last_w(self, value: np.ndarray) -> None:
        self.detach()
        self._last_w = value

    @property
    def k(self) -> int:
        """Steps done."""
        sh = self._shared
        return self._k if sh is None else sh.k + self._k_off

    @k.setter
    def k(self, value: int) -> None:
        self.detach()
        self._k = value

    @property
    def true_w(self) -> np.ndarray:
        """(M,) the yaw rates the robots had over the last step (camera blur)."""
        return self._true_w if self._true_w is not None else self.last_w

    @true_w.setter
    def true_w(self, value: np.ndarray) -> None:
        self._true_w = value
