"""Motor-board response, wheel slip and odometry: the wheels between a command and the ground.

The paper's unicycle (eq. 1) takes (u, w) as the velocities the robot has. A real
differential drive turns (u, w) into two wheel-speed commands
``v_l,r = u -+ b w`` (b = half the wheel track), and its motor board follows them
with its own dynamics; the ground then takes a little less than the wheels turn.
Per wheel and step of dt, in this order:

1. quantisation: the command is rounded to the board's unit (``wheel_quantum``,
   ARCOS VEL2's 20 mm/s, VEL's 1 mm/s);
2. first-order lag (time constant ``tau``), discretised exactly:
   ``v += (v_cmd - v) (1 - exp(-dt / tau))``, so a step command reaches
   1 - 1/e = 63.2 % at t = tau;
3. acceleration limit: the change of 2. clipped to ``accel_limit * dt``;
4. slip: the ground speed is ``v (1 - share - n)``, n ~ N(0, noise_std) per wheel
   and step (the factor clipped to [0, 1]).

Odometry counts the wheels' turns (the speed of 3., before slip) and dead-reckons
its own pose from them with the same exact arc integration, so it drifts from the
true pose by the slip share. The robot's motion compensation of LiDAR scans then
uses that odometry, as on board.
"""

from __future__ import annotations

import math

import numpy as np

from sim_bridge.world.kinematics import integrate_unicycle
from sim_bridge.world.realism import Realism


class Actuation:
    """Wheel states of M robots; :meth:`step` returns the ground (u, w) for a command."""

    def __init__(
        self,
        r: Realism,
        half_wheelbase: np.ndarray,
        dt: float,
        rng: np.random.Generator,
        start_poses: np.ndarray,
    ) -> None:
        self.r = r
        self.b = np.asarray(half_wheelbase, dtype=float)
        self.dt = dt
        self.rng = rng
        m = len(self.b)
        self.wheels = np.zeros((m, 2))
        """(M, 2) left, right wheel speeds the encoders see, m/s."""
        self.alpha = 1.0 if r.tau <= 0 else 1.0 - math.exp(-dt / r.tau)
        self.odom_poses = np.asarray(start_poses, dtype=float).copy()
        """(M, 3) world-frame poses dead-reckoned from the encoders."""
        self.odom_u = np.zeros(m)
        self.odom_w = np.zeros(m)

    def wheel_command(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(M, 2) left, right wheel-speed commands for (u, w), quantised (step 1)."""
        bw = self.b * np.asarray(w, dtype=float)
        u = np.asarray(u, dtype=float)
        cmd = np.column_stack([u - bw, u + bw])
        q = self.r.wheel_quantum
        return np.round(cmd / q) * q if q > 0 else cmd

    def respond(self, cmd: np.ndarray) -> np.ndarray:
        """Steps 2 and 3: the wheels' speeds one dt after ``cmd`` (M, 2)."""
        dv = (cmd - self.wheels) * self.alpha
        if self.r.accel_limit > 0:
            lim = self.r.accel_limit * self.dt
            dv = np.clip(dv, -lim, lim)
        self.wheels = self.wheels + dv
        return self.wheels

    def step(self, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground (u, w) of every robot over the next dt for the command (u, w);
        the encoders' (u, w) and the odometry pose are updated on the way."""
        wheels = self.respond(self.wheel_command(u, w))
        two_b = 2.0 * self.b
        self.odom_u = wheels.mean(axis=1)
        self.odom_w = (wheels[:, 1] - wheels[:, 0]) / two_b
        self.odom_poses = integrate_unicycle(self.odom_poses, self.odom_u, self.odom_w, self.dt)
        ground = wheels
        if self.r.slip_share > 0 or self.r.slip_noise_std > 0:
            lost = self.r.slip_share + self.rng.normal(0.0, self.r.slip_noise_std, wheels.shape)
            ground = wheels * np.clip(1.0 - lost, 0.0, 1.0)
        return ground.mean(axis=1), (ground[:, 1] - ground[:, 0]) / two_b
