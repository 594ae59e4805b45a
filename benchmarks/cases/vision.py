"""Ball detection per frame (``drivers.ball_detector.detect_ball``) on rendered views.

Frames come from ``drivers.ball_render.render_ball_view`` through the shipped
C270 nominal calibrations (configs/camera/), with sensor noise, desaturated
clutter and a red distractor ball, the predecessor's green ball at 0.6-3.5 m.
Rendering is not timed. OpenCV is limited to one thread while timing (the
target is "on one core"; the robot's other threads need the second core).

Baseline: ``cv2.cvtColor(frame, COLOR_BGR2HSV)`` on the same frame, one
full-frame OpenCV pass (the detector makes about six such passes).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import cv2
import numpy as np

from benchmarks.cases.common import ROOT, Baseline, Ctx, Result, Target, make_result, paired
from drivers.ball_detector import BallDetectorConfig, CameraCalibration, colour_mask, detect_ball
from drivers.ball_render import GREEN_BGR, RED_BGR, render_ball_view

CALIBS = {
    "640x480": ROOT / "configs" / "camera" / "c270_640x480.yaml",
    "1280x720": ROOT / "configs" / "camera" / "c270_1280x720.yaml",
}


def render_frames(calib: CameraCalibration, count: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    frames = []
    for i, dist in enumerate(np.linspace(0.6, 3.5, count)):
        lateral = 0.25 * dist * np.sin(1.3 * i)
        balls = [
            (float(dist), float(lateral), 0.0, 0.05, GREEN_BGR),
            (float(dist) + 1.5, float(-lateral) - 0.4, 0.0, 0.05, RED_BGR),
        ]
        frames.append(render_ball_view(calib, balls, noise_std=3.0, rng=rng, clutter=8))
    return frames


def _stage_ms(frame: np.ndarray, cfg: BallDetectorConfig, calib: CameraCalibration) -> dict:
    """Median ms of the detector's stages on one frame (the calls detect_ball makes)."""
    kb = (cfg.blur_kernel_px,) * 2
    blurred = cv2.GaussianBlur(frame, kb, 0)
    hsv = cv2.cvtColor(blurred, cv2.COLOR_BGR2HSV)
    lo = np.array(cfg.hsv_ranges[0][:3], np.uint8)
    hi = np.array(cfg.hsv_ranges[0][3:], np.uint8)
    raw = cv2.inRange(hsv, lo, hi)
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.morph_kernel_px,) * 2)
    opened = cv2.morphologyEx(raw, cv2.MORPH_OPEN, ker)
    mask = colour_mask(frame, cfg)
    stages = {
        "GaussianBlur": lambda: cv2.GaussianBlur(frame, kb, 0),
        "cvtColor_HSV": lambda: cv2.cvtColor(blurred, cv2.COLOR_BGR2HSV),
        "inRange": lambda: cv2.inRange(hsv, lo, hi),
        "morph_open": lambda: cv2.morphologyEx(raw, cv2.MORPH_OPEN, ker),
        "morph_close": lambda: cv2.morphologyEx(opened, cv2.MORPH_CLOSE, ker),
        "findContours": lambda: cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE),
        "colour_mask_total": lambda: colour_mask(frame, cfg),
        "detect_ball_total": lambda: detect_ball(frame, cfg, calib),
    }
    out = {}
    for name, fn in stages.items():
        t, _ = paired(fn, lambda: None, samples=21, warmup=3)
        out[name] = float(np.median(t)) / 1e6
    out["contour_evaluation"] = out["detect_ball_total"] - out["colour_mask_total"]
    out["contour_evaluation"] -= out["findContours"]
    return out


def _cyclers(
    frames: list[np.ndarray], cfg: BallDetectorConfig, calib: CameraCalibration
) -> tuple[Callable[[], object], Callable[[], object]]:
    """detect_ball and the baseline, each stepping through the frames in turn."""
    cyc_d = itertools.cycle(frames)
    cyc_b = itertools.cycle(frames)

    def detect() -> object:
        return detect_ball(next(cyc_d), cfg, calib)

    def convert() -> object:
        return cv2.cvtColor(next(cyc_b), cv2.COLOR_BGR2HSV)

    return detect, convert


def ball(ctx: Ctx) -> list[Result]:
    """Target: < 5 ms per frame at 1280x720 on one core (640x480 reported too)."""
    results = []
    prev_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for res_name, path in CALIBS.items():
            calib = CameraCalibration.load(path)
            cfg = BallDetectorConfig()
            frames = render_frames(calib, ctx.pick(8, 3))
            accepted = sum(bool((o := detect_ball(f, cfg, calib)) and o.accepted) for f in frames)
            detect, convert = _cyclers(frames, cfg, calib)
            f_ns, b_ns = paired(
                detect,
                convert,
                samples=ctx.pick(200, 20) if res_name == "1280x720" else ctx.pick(300, 30),
                warmup=ctx.pick(10, 3),
            )
            extra = {
                "frames": len(frames),
                "frames_accepted": accepted,
                "opencv_threads": cv2.getNumThreads(),
            }
            if not ctx.quick:
                extra["stages_ms"] = _stage_ms(frames[len(frames) // 2], cfg, calib)
            w, h = res_name.split("x")
            target = Target("<", 5.0, "ms") if res_name == "1280x720" else None
            results.append(
                make_result(
                    name=f"detect_ball.{res_name}",
                    title=f"detect_ball per frame, {res_name}, 1 OpenCV thread",
                    unit="ms",
                    samples=f_ns / 1e6,
                    baseline=Baseline(
                        "cvtColor_hsv",
                        f"cv2.cvtColor BGR->HSV of the same {w}x{h} frame, 1 thread",
                        float(np.median(b_ns)) / 1e6,
                        "ms",
                    ),
                    ratio_meaning="detect_ball time in full-frame BGR->HSV conversions",
                    target=target,
                    extra=extra,
                )
            )
    finally:
        cv2.setNumThreads(prev_threads)
    return results
