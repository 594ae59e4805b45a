"""LiDAR rotation timing: each beam of a scan taken from the pose at its own time.

The ideal scan casts all K beams from one pose. A spinning LiDAR sweeps its beams
over one rotation (1 / ``lidar.rate_hz`` s) while the robot moves and turns, and
the driver delivers the rotation, stamped once, when it is complete. A consumer
that places every point at the stamp's pose sees walls bent and obstacles
shifted by the motion during the rotation, most in fast turns.

Here the rotation ends at the scan's step k and takes ``n = lidar_every`` sim
steps; beam j (body angle ``-pi + 2 pi j / K``, the sweep order) is cast from the
true pose of step ``k - n + 1 + floor(j n / K)`` (times quantised to the sim step),
against the other robots where they were at that step, and reported in the body
frame of that pose. The noise draws are those of
:func:`sim_bridge.world.sensors.simulate_scan`, with the same shapes, so the
rest of the run's random stream is unchanged.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from sim_bridge.world.sensors import LidarConfig, beam_angles
from sim_bridge.world.world import World


class LidarTiming:
    """Keeps the poses of the last rotation and casts timed scans from them."""

    def __init__(self, cfg: LidarConfig, every: int, dt: float, start_poses: np.ndarray) -> None:
        self.cfg = cfg
        self.every = every
        self.dt = dt
        self.history: deque[np.ndarray] = deque(
            [np.asarray(start_poses, float).copy()] * every, maxlen=every
        )
        k = cfg.beams
        self.group = (np.arange(k) * every) // k
        """(K,) index into the rotation's history of each beam's pose."""
        self.beam_times = (self.group - (every - 1)) * dt
        """(K,) each beam's time relative to the scan's stamp (<= 0), s."""

    def record(self, poses: np.ndarray) -> None:
        """The true poses of a new step (called once per step, after the motion)."""
        self.history.append(np.asarray(poses, float).copy())

    def scan(
        self, world: World, poses: np.ndarray, radii: np.ndarray, rng: np.random.Generator
    ) -> list[np.ndarray]:
        """One timed scan per robot: (K_i, 2) body-frame points, ``poses`` the current
        ones (the rotation's last step, the same as the history's newest)."""
        cfg = self.cfg
        hist = list(self.history)
        hist[-1] = np.asarray(poses, float)
        m = len(poses)
        body = beam_angles(cfg)
        ranges = np.empty((m, cfg.beams))
        for g in np.unique(self.group):
            cols = np.flatnonzero(self.group == g)
            P = hist[int(g)]
            discs = np.column_stack([P[:, 0], P[:, 1], radii])
            ranges[:, cols] = world.raycast(
                P[:, :2], P[:, 2:3] + body[None, cols], cfg.max_range, discs, np.arange(m)
            )
        if cfg.range_noise_std > 0:
            ranges = np.maximum(ranges + rng.normal(0.0, cfg.range_noise_std, ranges.shape), 0.0)
        if cfg.spurious_prob > 0:
            ghost = rng.random(ranges.shape) < cfg.spurious_prob
            ranges = np.where(ghost, rng.uniform(0.0, cfg.max_range, ranges.shape), ranges)
        valid = ranges <= cfg.max_range
        cos, sin = np.cos(body), np.sin(body)
        return [
            np.column_stack(
                [ranges[i, valid[i]] * cos[valid[i]], ranges[i, valid[i]] * sin[valid[i]]]
            )
            for i in range(m)
        ]
