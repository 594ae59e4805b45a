"""Ball detection per frame (``drivers.camera.detector.detect_ball``) on rendered views.

Frames come from ``drivers.camera.render.render_ball_view`` through the shipped
C270 nominal calibrations (configs/camera/), with sensor noise, desaturated
clutter and a red distractor ball, the predecessor's green ball at 0.6-3.5 m.
Rendering is not timed. OpenCV is limited to one thread while timing (the
target is "on one core"; the robot's other threads need the second core).

Baseline: ``cv2.cvtColor(frame, COLOR_BGR2HSV)`` on the same frame, one
full-frame OpenCV pass (the detector makes about six such passes).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import replace

import cv2
import numpy as np

from benchmarks.cases.common import ROOT, Baseline, Ctx, Result, Target, make_result, paired
from drivers.camera.detector import BallDetectorConfig, CameraCalibration, colour_mask, detect_ball
from drivers.camera.render import GREEN_BGR, RED_BGR, render_ball_view

CALIBS = {
    "640x480": ROOT / "configs" / "camera" / "c270_640x480.yaml",
    "1280x720": ROOT / "configs" / "camera" / "c270_1280x720.yaml",
}


def truth_ranges(count: int) -> np.ndarray:
    """Planar range of the green ball in each frame of :func:`render_frames`."""
    dist = np.linspace(0.6, 3.5, count)
    return np.hypot(dist, 0.25 * dist * np.sin(1.3 * np.arange(count)))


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


def _stage_ms(
    frame: np.ndarray, cfg: BallDetectorConfig, calib: CameraCalibration, rounds: int = 80
) -> dict[str, float | None]:
    """Median ms of the detector's stages on one frame (the OpenCV calls colour_mask
    makes, with the shipped config's kernels; "contour_evaluation" is the rest of
    detect_ball: total - colour_mask - findContours)."""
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
    # Round-robin, so every stage sees the same load; medians per stage.
    for fn in stages.values():
        fn()
    times: dict[str, list[int]] = {k: [] for k in stages}
    for _ in range(rounds):
        for name, fn in stages.items():
            t0 = time.perf_counter_ns()
            fn()
            times[name].append(time.perf_counter_ns() - t0)
    out = {k: float(np.median(v)) / 1e6 for k, v in times.items()}
    rest = out["detect_ball_total"] - out["colour_mask_total"] - out["findContours"]
    # Only meaningful while detect_ball runs colour_mask once on the full frame;
    # since the coarse half-resolution search (commit 2014639) it does not, and
    # the difference goes negative: report None rather than a made-up stage.
    out["contour_evaluation"] = rest if rest >= 0 else None
    return out


def _accuracy(
    frames: list[np.ndarray], cfg: BallDetectorConfig, calib: CameraCalibration
) -> tuple[int, float | None]:
    """(frames with an accepted ball, worst relative range error among them)."""
    truth = truth_ranges(len(frames))
    errs = []
    for f, r in zip(frames, truth, strict=True):
        o = detect_ball(f, cfg, calib)
        if o is not None and o.accepted:
            errs.append(abs(o.range_m - r) / r)
    return len(errs), (max(errs) if errs else None)


def _variant(frames: list[np.ndarray], cfg: BallDetectorConfig, calib: CameraCalibration) -> dict:
    """The same frames with the pre-blur switched off (``blur_kernel_px: 0``, an
    existing config option), timed round-robin against the shipped config: what
    the largest stage costs, and what dropping it does to acceptance and range."""
    off = replace(cfg, blur_kernel_px=0)
    d_on, _ = _cyclers(frames, cfg, calib)
    d_off, _ = _cyclers(frames, off, calib)
    pr = paired(d_on, d_off, samples=15 * len(frames), warmup=len(frames), inner_base=1)
    t_on, t_off = pr.fn_ns, pr.base_ns  # fn = shipped config, baseline slot = blur off
    accepted, err = _accuracy(frames, off, calib)
    return {
        "shipped_ms": float(np.median(t_on)) / 1e6,
        "blur_off_ms": float(np.median(t_off)) / 1e6,
        "blur_off_over_shipped": float(np.median(t_off / t_on)),
        "blur_off_frames_accepted": accepted,
        "blur_off_max_rel_range_error": err,
    }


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
            accepted, range_err = _accuracy(frames, cfg, calib)
            detect, convert = _cyclers(frames, cfg, calib)
            pr = paired(
                detect,
                convert,
                samples=ctx.pick(200, 20) if res_name == "1280x720" else ctx.pick(300, 30),
                warmup=ctx.pick(10, 3),
            )
            extra: dict[str, object] = {
                "frames": len(frames),
                "frames_accepted": accepted,
                "max_rel_range_error": range_err,
                "opencv_threads": cv2.getNumThreads(),
                "baseline_calls_per_sample": pr.inner_base,
            }
            if not ctx.quick:
                extra["stages_ms"] = _stage_ms(frames[len(frames) // 2], cfg, calib)
                extra["variant_blur_off"] = _variant(frames, cfg, calib)
            w, h = res_name.split("x")
            target = Target("<", 5.0, "ms") if res_name == "1280x720" else None
            results.append(
                make_result(
                    name=f"detect_ball.{res_name}",
                    title=f"detect_ball per frame, {res_name}, 1 OpenCV thread",
                    unit="ms",
                    samples=pr.fn_ns / 1e6,
                    baseline=Baseline(
                        "cvtColor_hsv",
                        f"cv2.cvtColor BGR->HSV of the same {w}x{h} frame, 1 thread",
                        float(np.median(pr.base_ns)) / 1e6,
                        "ms",
                    ),
                    ratio_meaning="detect_ball time in full-frame BGR->HSV conversions",
                    target=target,
                    ratio=pr.ratio,
                    extra=extra,
                )
            )
    finally:
        cv2.setNumThreads(prev_threads)
    return results
