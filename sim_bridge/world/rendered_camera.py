"""The rendered camera: each follower's view of the ball on its predecessor,
rendered with the configured intrinsics and run through the real detector.

With ``rendered_camera.enabled`` in a scenario, the simulator no longer hands
the controller the exact relative position: at the camera's frame rate it
renders a BGR image of the predecessor's ball (drivers/camera/render.py, exact
perspective and lens distortion, sensor noise) and runs
:func:`drivers.camera.detector.detect_ball` on it, exactly as the robot's
``BallCamera`` driver does. The range and bearing the controller sees are the
detector's, with its errors, its field of view (the image edges, not
``beta_con``) and its rejections; the LOS occlusion by obstacles and the
``d_con`` range still come from the world model. Between frames the last
detection is held, as a 30 fps camera would.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.camera.detector import BallDetectorConfig, CameraCalibration, detect_ball
from drivers.camera.render import GREEN_BGR, render_ball_view


@dataclass
class RenderedCameraConfig:
    enabled: bool = False
    calibration: str = "../camera/c270_640x480.yaml"
    """OpenCV calibration YAML, relative to the scenario file."""
    rate_hz: float = 30.0
    ball_height_m: float = 0.0
    """Height of the ball's centre above the camera's optical axis."""
    noise_std: float = 2.0
    """Sensor noise, grey levels per channel."""
    detector: BallDetectorConfig = field(default_factory=BallDetectorConfig)

    def validate(self) -> None:
        if not 0 < self.rate_hz <= 1000:
            raise ValueError("rate_hz: must be in (0, 1000]")
        if self.noise_std < 0:
            raise ValueError("noise_std: must be >= 0")


class RenderedCamera:
    """Renders and detects for M followers; holds results between frames."""

    def __init__(self, cfg: RenderedCameraConfig, base_dir: Path, m: int, dt: float) -> None:
        self.cfg = cfg
        self.calib = CameraCalibration.load((base_dir / cfg.calibration).resolve())
        self.every = max(1, round(1.0 / (cfg.rate_hz * dt)))
        self.rel = np.full((m, 2), np.nan)
        self.visible = np.zeros(m, dtype=bool)
        self.frames = 0
        self.rejected = 0

    def detect(
        self, k: int, true_rel: np.ndarray, candidate: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """``true_rel`` (M, 2) exact body-frame positions; ``candidate`` (M,) the
        followers whose predecessor is within d_con with a clear line of sight."""
        if k % self.every:
            return self.rel.copy(), self.visible.copy()
        c = self.cfg
        r = c.detector.ball_radius_m
        for j in range(len(true_rel)):
            self.visible[j] = False
            self.rel[j] = np.nan
            x, y = true_rel[j]
            if not candidate[j] or x <= r:
                continue
            img = render_ball_view(
                self.calib, [(float(x), float(y), c.ball_height_m, r, GREEN_BGR)], c.noise_std, rng
            )
            self.frames += 1
            obs = detect_ball(img, c.detector, self.calib)
            if obs is None or not obs.accepted:
                self.rejected += 1
                continue
            self.visible[j] = True
            self.rel[j] = (obs.x_m, obs.y_m)
        return self.rel.copy(), self.visible.copy()
