"""Frame timing of the predecessor camera: frame rate, exposure-to-detection latency
and motion-blur dropouts.

The ideal camera hands the controller the predecessor's exact position at every
sim step. A real one (the paper's C270 at 30 fps) exposes a frame every 1/fps s;
the detection of that frame reaches the controller ``latency`` s later (capture,
MJPG decode, the ball detector), and the controller holds it until the next one
arrives. A frame exposed while the follower turns faster than ``blur_yaw_rate``
is smeared so that the ball detector finds nothing: that frame yields no
detection (the paper's follower lost its predecessor in sharp turns).

Times are quantised to the sim step: frames are exposed at steps
``k = 0, n, 2n, ...`` with ``n = round(1 / (fps dt))`` and delivered
``round(latency / dt)`` steps later. The camera runs before the start with the
robots at rest, so at step 0 the controller already holds a detection of the
start (not a lost predecessor while the first frame is in flight). No random
draw, so the model leaves every other noise draw of the run unchanged.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from sim_bridge.world.realism import Realism


def frame_steps(r: Realism, dt: float) -> int:
    """Sim steps between two frames (1: a frame every step, the ideal camera)."""
    return 1 if r.fps <= 0 else max(1, round(1.0 / (r.fps * dt)))


def detection_hold(r: Realism, dt: float) -> float:
    """How long (s) a delivered detection stays the one the controller holds: until
    the next frame's, a frame later. The multi-process agents' ``detection_timeout``
    (the bridge sends each frame's detection once): half a step short of the next
    frame, so a frame with no detection is "not seen" at the very step it lands,
    exactly as the in-process backend holds :attr:`CameraTiming.rel`."""
    return ((frame_steps(r, dt) if r.camera_on else 1) - 0.5) * dt


class CameraTiming:
    """Delays and decimates the (M, 2) detections of M followers."""

    def __init__(self, r: Realism, m: int, dt: float) -> None:
        self.every = frame_steps(r, dt)
        self.delay = max(0, round(r.latency / dt))
        self.blur = r.blur_yaw_rate
        self.pending: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self.rel = np.full((m, 2), np.nan)
        self.visible = np.zeros(m, dtype=bool)
        self.fresh = np.zeros(m, dtype=bool)
        """Followers whose detection was delivered this step (a new frame)."""
        self.frames = 0
        self.blurred = np.zeros(m, dtype=int)
        """Frames lost to motion blur so far, per follower."""

    def apply(
        self, k: int, rel: np.ndarray, visible: np.ndarray, yaw_rate: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The detections the controller holds at step k, given the exact ones of
        step k and the followers' true yaw rates (rad/s) while it was exposed."""
        if k % self.every == 0:
            ok = visible.copy()
            if self.blur > 0:
                smeared = np.abs(yaw_rate) > self.blur
                self.blurred += smeared & ok
                ok &= ~smeared
            frame = np.where(ok[:, None], rel, np.nan)
            self.pending.append((k + self.delay, frame, ok))
            self.frames += 1
        self.fresh = np.zeros_like(self.visible)
        if k == 0:
            # the camera ran before the start, with every robot at rest where it
            # starts: the frames in flight show what this first one shows
            self.rel, self.visible = self.pending[-1][1], self.pending[-1][2]
            self.fresh = np.ones_like(self.visible)
        while self.pending and self.pending[0][0] <= k:
            _, self.rel, self.visible = self.pending.popleft()
            self.fresh = np.ones_like(self.visible)
        return self.rel.copy(), self.visible.copy()
