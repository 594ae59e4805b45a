"""Bench check of the webcam + ball tracker: does it open, how fast, where is the ball?

``probe_camera`` runs a :class:`BallCamera` for a few seconds, then prints the
frame rate it achieved and the ball's range and bearing (camera frame and robot
frame). It returns 0 when frames arrived and a ball was seen, otherwise non-zero
with a one-line reason: the first thing to run on a new robot.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from drivers.base import Detection
from drivers.camera.detector import CameraCalibration
from drivers.camera.driver import BallCamera, BallCameraConfig, BallCameraStats, FrameHook

EXIT_OK = 0
EXIT_NO_CAMERA = 2
EXIT_NO_FRAMES = 3
EXIT_NO_BALL = 4


def _capture(cam: BallCamera, seconds: float) -> float:
    """Run the camera for ``seconds`` (less if its source ends), close it; the time taken."""
    t0 = time.monotonic()
    cam.start()
    try:
        deadline = t0 + seconds
        while time.monotonic() < deadline:
            st = cam.stats()
            if st.finished and cam.wait_finished(0.0):
                break
            time.sleep(0.05)
    finally:
        cam.close()
    return max(time.monotonic() - t0, 1e-6)


def _report_stream(
    cfg: BallCameraConfig, st: BallCameraStats, elapsed: float, out: Callable[[str], None]
) -> None:
    """The frame rate, the mode the device chose and its last fault, if any."""
    out(
        f"camera: {cfg.source} {st.frames} frames in {elapsed:.1f} s = "
        f"{st.frames / elapsed:.1f} fps"
        f" (processed {st.processed}, dropped {st.dropped}, read failures {st.read_failures})"
    )
    if st.mode:
        out(
            f"camera: mode {st.mode} (asked for {cfg.width}x{cfg.height} {cfg.fourcc} {cfg.fps}fps)"
        )
    if st.fault:
        out(f"camera: warning: {st.fault}")


def probe_camera(
    cfg: BallCameraConfig,
    seconds: float = 3.0,
    out: Callable[[str], None] = print,
    calibration: CameraCalibration | None = None,
    frame_hook: FrameHook | None = None,
) -> int:
    dets: list[Detection] = []
    obs_seen: list = []

    def listener(stamp, det, obs) -> None:  # runs on the detect thread
        if det is not None:
            dets.append(det)
        if obs is not None:
            obs_seen.append(obs)

    try:
        cam = BallCamera(cfg, calibration=calibration, listener=listener, frame_hook=frame_hook)
    except ValueError as exc:
        out(f"camera: FAIL {exc}")
        return EXIT_NO_CAMERA
    elapsed = _capture(cam, seconds)
    st = cam.stats()
    if st.frames == 0:
        reason = st.fault or "no frames"
        out(f"camera: FAIL {cfg.source}: {reason}")
        return EXIT_NO_CAMERA if "cannot open" in reason else EXIT_NO_FRAMES
    _report_stream(cfg, st, elapsed, out)
    if not dets:
        why = ", ".join(f"{k} x{v}" for k, v in sorted(st.rejection_reasons.items()))
        out(
            f"ball: FAIL not seen in {st.processed} frames" + (f" (rejected: {why})" if why else "")
        )
        return EXIT_NO_BALL
    last_obs = next((o for o in reversed(obs_seen) if o.accepted), None)
    assert last_obs is not None  # a detection is made only from an accepted observation
    d = dets[-1]
    out(
        f"ball: seen in {st.detections}/{st.processed} frames; camera frame range "
        f"{last_obs.range_m:.3f} m bearing {math.degrees(last_obs.bearing_rad):+.1f} deg "
        f"(r={last_obs.radius_px:.1f} px, confidence {last_obs.confidence:.2f}); robot frame "
        f"x={d.x:.3f} y={d.y:.3f} m, range {math.hypot(d.x, d.y):.3f} m bearing "
        f"{math.degrees(math.atan2(d.y, d.x)):+.1f} deg"
    )
    return EXIT_OK
