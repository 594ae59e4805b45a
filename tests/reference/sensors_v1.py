# Verbatim copies, from before the single-run step was trimmed (issue 13 part 4):
# simulate_scan and simulate_detection (sim_bridge/world/sensors.py) and
# WorldStepper.sense (sim_bridge/backends/stepper.py) at commit 56316ce, and
# WorldStepper.advance at commit 55fbfd8 (the same as at 56316ce).
# ReferenceWorldStepper is the world side of tests/reference/inprocess_v1.py's
# ReferenceBatchSim, which tests/unit/test_step_fast.py and benchmarks/cases/sim.py
# compare the current BatchSim against, bit for bit. Only these comments, the
# imports and the class line differ from the originals.
"""WorldStepper with the sensors of commit 56316ce."""

from __future__ import annotations

import numpy as np

from sim_bridge.backends.stepper import _EXACT, Senses, WorldStepper
from sim_bridge.world import fastpath
from sim_bridge.world.fastpath import rows
from sim_bridge.world.kinematics import integrate_unicycle
from sim_bridge.world.sensors import (
    CameraConfig,
    LidarConfig,
    _as_poses,
    _robots_block,
    beam_angles,
)
from sim_bridge.world.world import World


def simulate_scan(
    world: World,
    poses: np.ndarray,
    radii: np.ndarray,
    cfg: LidarConfig,
    rng: np.random.Generator,
) -> list[np.ndarray]:
    """One scan per robot: (K_i, 2) obstacle points in that robot's body frame.

    The other robots are visible as discs of their radii (each robot's own disc is
    excluded). Beams without an echo within ``max_range`` are omitted, as are echoes that
    noise pushes beyond it. Noise is Gaussian on the range (clipped at 0).
    """
    poses = _as_poses(poses, "poses")
    m = len(poses)
    radii = rows(radii, m)
    body = beam_angles(cfg)
    world_angles = poses[:, 2:3] + body[None, :]  # (M, K)
    discs = np.column_stack([poses[:, 0], poses[:, 1], radii])
    ranges = world.raycast(poses[:, :2], world_angles, cfg.max_range, discs, np.arange(m))
    if cfg.range_noise_std > 0:
        ranges = np.maximum(ranges + rng.normal(0.0, cfg.range_noise_std, ranges.shape), 0.0)
    if cfg.spurious_prob > 0:
        ghost = rng.random(ranges.shape) < cfg.spurious_prob
        ranges = np.where(ghost, rng.uniform(0.0, cfg.max_range, ranges.shape), ranges)
    valid = ranges <= cfg.max_range  # inf (no echo) fails too
    cos, sin = np.cos(body), np.sin(body)
    if fastpath.enabled():
        # Every beam's point at once, then one mask per robot (the same products as
        # masking first; missing echoes are zeroed so inf * 0 never warns).
        r = np.where(valid, ranges, 0.0)
        xy = np.stack([r * cos, r * sin], axis=-1)  # (M, K, 2)
        return [xy[i][valid[i]] for i in range(m)]
    return [
        np.column_stack([ranges[i, valid[i]] * cos[valid[i]], ranges[i, valid[i]] * sin[valid[i]]])
        for i in range(m)
    ]


def simulate_detection(
    world: World,
    follower_poses: np.ndarray,
    predecessor_poses: np.ndarray,
    beta_con: float | np.ndarray,
    d_con: float | np.ndarray,
    cfg: CameraConfig,
    rng: np.random.Generator,
    robot_discs: np.ndarray | None = None,
    ignore: np.ndarray | None = None,
    los_clearance: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera detections: ``(rel (M, 2), visible (M,))``.

    ``rel[m]`` is the predecessor's position in follower m's body frame, with noise applied
    in polar form (range + N(0, range_noise_std), bearing + N(0, bearing_noise_std)); rows
    that are not visible are NaN so they cannot be used by mistake. Visibility is decided on
    the true geometry (paper Sec. 3, conditions 1 and 2), then random dropouts remove some.

    With ``cfg.robots_occlude``, ``robot_discs`` (E, 3) ``[x, y, r]`` of all robots must be
    given, and ``ignore`` (M, 2) the indices of follower m's and its predecessor's own rows
    (-1 for none); any other disc touching the LOS hides the predecessor.
    """
    fol = _as_poses(follower_poses, "follower_poses")
    pre = _as_poses(predecessor_poses, "predecessor_poses")
    if fol.shape != pre.shape:
        raise ValueError(f"predecessor_poses: shape {pre.shape} != follower_poses {fol.shape}")
    m = len(fol)
    beta = rows(beta_con, m)
    dcon = rows(d_con, m)
    if not ((beta > 0).all() and (dcon > 0).all()):
        raise ValueError("beta_con, d_con: must be > 0")

    dx = pre[:, 0] - fol[:, 0]
    dy = pre[:, 1] - fol[:, 1]
    c, s = np.cos(fol[:, 2]), np.sin(fol[:, 2])
    bx = c * dx + s * dy  # rotate the world-frame offset by -theta
    by = -s * dx + c * dy
    dist = np.hypot(bx, by)
    bearing = np.arctan2(by, bx)  # eq. (3), already wrapped to (-pi, pi]

    visible = (np.abs(bearing) < beta) & (dist < dcon)
    if los_clearance is None:  # the caller may have it already (the monitor needs it too)
        los_clearance = world.segment_clearance(fol[:, :2], pre[:, :2])
    visible &= np.asarray(los_clearance) > 0
    if cfg.robots_occlude:
        visible &= ~_robots_block(fol[:, :2], pre[:, :2], robot_discs, ignore)

    rng_r = rng.normal(0.0, cfg.range_noise_std, m) if cfg.range_noise_std > 0 else 0.0
    rng_b = rng.normal(0.0, cfg.bearing_noise_std, m) if cfg.bearing_noise_std > 0 else 0.0
    if cfg.dropout_prob > 0:
        visible &= rng.random(m) >= cfg.dropout_prob

    if cfg.range_noise_std > 0 or cfg.bearing_noise_std > 0:
        r_meas = np.maximum(dist + rng_r, 0.0)
        b_meas = bearing + rng_b
        rel = np.column_stack([r_meas * np.cos(b_meas), r_meas * np.sin(b_meas)])
    else:
        rel = np.column_stack([bx, by])  # exact, no polar round trip
    rel[~visible] = np.nan
    return rel, visible


class ReferenceWorldStepper(WorldStepper):
    """WorldStepper whose sense is the copy of commit 56316ce."""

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

    # WorldStepper.advance at commit 55fbfd8 (before the compiled arc, stepper._integrate)
    def advance(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        u, w = np.asarray(u, float), np.asarray(w, float)
        if self.actuation is None:
            return self.moved(integrate_unicycle(self.poses, u, w, self.dt), u, w)
        # the motor board, slip: the ground moves by (ug, wg), odometry by its own
        ug, wg = self.actuation.step(u, w)
        self.true_w = wg
        poses = integrate_unicycle(self.poses, ug, wg, self.dt)
        return self.moved(poses, self.actuation.odom_u, self.actuation.odom_w)
