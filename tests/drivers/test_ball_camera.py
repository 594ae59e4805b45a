"""BallCamera on real files: an image folder and an MJPG video, through its real threads."""

from __future__ import annotations

import math
import threading
import time

import cv2
import numpy as np
import pytest

from drivers.base import DriverConfigError
from drivers.camera.detector import BallDetectorConfig, CameraCalibration
from drivers.camera.driver import BallCamera, BallCameraConfig, list_images, source_kind
from drivers.camera.probe import EXIT_NO_BALL, EXIT_NO_CAMERA, EXIT_OK, probe_camera
from drivers.camera.render import BLUE_BGR, GREEN_BGR, render_ball_view

W, H, F = 640, 480, 710.0
CALIB = CameraCalibration(
    np.array([[F, 0, 319.5], [0, F, 239.5], [0, 0, 1]]), np.array([0.02, -0.05, 0, 0, 0]), W, H
)
MOUNT = (0.12, -0.04, 0.15)  # camera 12 cm ahead, 4 cm right, yawed 0.15 rad left
# Ball positions in the camera frame (x forward, y left); None: no ball in that frame.
TRUTH = [(1.0, 0.0), (1.5, 0.2), None, (2.0, -0.3), (0.8, 0.1), (2.5, 0.25), (1.2, -0.15)]


def _to_robot(x: float, y: float) -> tuple[float, float]:
    mx, my, yaw = MOUNT
    c, s = math.cos(yaw), math.sin(yaw)
    return mx + c * x - s * y, my + s * x + c * y


def _frames(truth=TRUTH, seed=0):
    rng = np.random.default_rng(seed)
    for t in truth:
        balls = [] if t is None else [(t[0], t[1], 0.0, 0.05, GREEN_BGR)]
        yield render_ball_view(CALIB, balls, 3.0, rng, clutter=6)


def _cfg(source: str, **kw) -> BallCameraConfig:
    base = dict(
        source=source,
        width=W,
        height=H,
        fps=100.0,
        mount_x_m=MOUNT[0],
        mount_y_m=MOUNT[1],
        mount_yaw_rad=MOUNT[2],
        replay_lossless=True,
        max_age_s=30.0,
    )
    base.update(kw)
    return BallCameraConfig(**base)


class Recorder:
    def __init__(self) -> None:
        self.items: list = []
        self.lock = threading.Lock()

    def __call__(self, stamp, det, obs) -> None:
        with self.lock:
            self.items.append((stamp, det, obs))


@pytest.fixture(scope="module")
def image_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    for i, img in enumerate(_frames()):
        cv2.imwrite(str(d / f"frame_{i:04d}.png"), img)
    (d / "notes.txt").write_text("not an image")
    return d


@pytest.fixture(scope="module")
def video_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("video") / "run.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    assert vw.isOpened()
    for img in _frames():
        vw.write(img)
    vw.release()
    return path


def _run(cfg: BallCameraConfig, clock=time.monotonic, timeout=10.0):
    rec = Recorder()
    cam = BallCamera(cfg, clock=clock, calibration=CALIB, listener=rec)
    cam.start()
    try:
        assert cam.wait_finished(timeout)
        latest = cam.latest()
        stats = cam.stats()
    finally:
        cam.close()
    return rec.items, latest, stats, cam


def _check_detections(items, range_tol: float) -> None:
    assert len(items) == len(TRUTH)
    for (_, det, obs), truth in zip(items, TRUTH, strict=True):
        if truth is None:
            assert det is None and obs is None
            continue
        assert det is not None, obs
        ex, ey = _to_robot(*truth)
        rng_true = math.hypot(*truth)
        assert math.hypot(det.x - ex, det.y - ey) <= range_tol * rng_true + 0.005
        # The mount offset really is applied: camera-frame numbers would be far off.
        assert math.hypot(det.x - truth[0], det.y - truth[1]) > 0.1
        assert 0.0 < det.confidence <= 1.0


def test_sources_are_classified(image_dir, video_file) -> None:
    assert source_kind("/dev/video0") == "device" and source_kind("2") == "device"
    assert source_kind("/dev/c270") == "device"  # a udev name
    assert source_kind(str(image_dir)) == "images"
    assert source_kind(str(image_dir / "*.png")) == "images"
    assert source_kind(str(video_file)) == "video"
    names = [p.rsplit("/", 1)[1] for p in list_images(str(image_dir))]
    assert names == [f"frame_{i:04d}.png" for i in range(len(TRUTH))]


def test_image_folder_replay_in_robot_frame(image_dir) -> None:
    items, latest, stats, _ = _run(_cfg(str(image_dir / "*.png")))
    _check_detections(items, range_tol=0.03)
    n_ball = sum(t is not None for t in TRUTH)
    assert (stats.frames, stats.processed, stats.detections) == (len(TRUTH), len(TRUTH), n_ball)
    assert stats.misses == 1 and stats.rejections == 0 and stats.dropped == 0
    assert stats.finished and stats.fault == ""
    # latest() is the newest frame's detection
    assert latest is not None and latest == items[-1][1]
    stamps = [s for s, _, _ in items]
    assert stamps == sorted(stamps)


def test_video_file_replay_in_robot_frame(video_file) -> None:
    items, latest, stats, _ = _run(_cfg(str(video_file)))
    _check_detections(items, range_tol=0.04)  # MJPEG blocking costs about a point
    assert stats.frames == len(TRUTH) and stats.opens == 1
    assert latest == items[-1][1]


def test_latest_is_none_when_newest_frame_has_no_ball(tmp_path) -> None:
    truth = [(1.0, 0.0), (1.5, 0.1), None]
    for i, img in enumerate(_frames(truth)):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), img)
    items, latest, stats, _ = _run(_cfg(str(tmp_path)))
    assert items[1][1] is not None
    assert latest is None and stats.misses == 1 and stats.detections == 2


def test_latest_goes_stale(tmp_path) -> None:
    for i, img in enumerate(_frames([(1.0, 0.0)])):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), img)
    now = [100.0]
    _, latest, _, cam = _run(_cfg(str(tmp_path), max_age_s=0.5), clock=lambda: now[0])
    assert latest is not None and latest.stamp == 100.0
    now[0] = 100.4
    assert cam.latest() is not None
    now[0] = 100.6  # the camera delivered nothing for longer than max_age_s
    assert cam.latest() is None


def test_rejections_are_counted_by_reason(tmp_path) -> None:
    truth = [(1.0, 0.44), (12.0, 0.0), (1.0, 0.0)]  # off the left edge, too small, fine
    for i, img in enumerate(_frames(truth)):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), img)
    items, _, stats, _ = _run(_cfg(str(tmp_path)))
    assert [o.rejection for _, _, o in items] == ["touches_border", "too_small", ""]
    assert stats.rejections == 2 and stats.detections == 1
    assert stats.rejection_reasons == {"touches_border": 1, "too_small": 1}


def test_replay_runs_at_configured_fps(image_dir) -> None:
    cfg = _cfg(str(image_dir), fps=20.0)
    t0 = time.monotonic()
    items, _, _, _ = _run(cfg)
    elapsed = time.monotonic() - t0
    assert len(items) == len(TRUTH)
    assert elapsed >= (len(TRUTH) - 1) / 20.0 * 0.9  # never faster than fps
    stamps = [s for s, _, _ in items]
    assert stamps[-1] - stamps[0] >= (len(TRUTH) - 1) / 20.0 * 0.9
    # (how much slower a loaded machine runs it is not the driver's to promise;
    # its schedule's upper bound is checked on an injected clock below)


class _FakeTime:
    """A clock and a sleep for ``BallCamera._pace``: each sleep overshoots by
    ``late(i)`` seconds (a loaded machine waking the grabber late)."""

    def __init__(self, late) -> None:
        self.t, self.late, self.sleeps = 100.0, late, 0

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s + self.late(self.sleeps)
        self.sleeps += 1


def test_replay_schedule_is_absolute_so_lateness_does_not_accumulate() -> None:
    """Issue 16: the next frame was due one period after the (late) wake-up, so
    every late wake-up moved the whole schedule. Frame k is due at t0 + k/fps."""
    cam = BallCamera(_cfg("/nonexistent/*.png", fps=20.0), calibration=CALIB)
    ft = _FakeTime(lambda i: 0.02)  # 20 ms late each time: less than a frame
    t0 = t_next = ft.t
    for _ in range(100):
        t_next = cam._pace(t_next, ft.now, ft.sleep)
    assert t_next == pytest.approx(t0 + 100 / 20.0)
    assert ft.t <= t0 + 99 / 20.0 + 0.02 + 1e-9  # 100 frames: late by one wake-up only


def test_replay_schedule_restarts_when_more_than_a_frame_behind() -> None:
    """A stall of several frames does not become a burst of catch-up frames."""
    cam = BallCamera(_cfg("/nonexistent/*.png", fps=20.0), calibration=CALIB)
    ft = _FakeTime(lambda i: 0.5 if i == 3 else 0.0)
    t_next = ft.t
    due = []
    for _ in range(6):
        t_next = cam._pace(t_next, ft.now, ft.sleep)
        due.append(t_next)
    gaps = np.diff(due)
    assert gaps[:2] == pytest.approx([0.05, 0.05])
    assert gaps[3] == pytest.approx(0.55)  # restarted one period after the late wake-up
    assert gaps[4] == pytest.approx(0.05)


def test_only_the_newest_frame_is_processed(tmp_path) -> None:
    """Detection slower than the source: frames are dropped, never queued."""
    for i, img in enumerate(_frames([(1.0, 0.0)] * 30)):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), img)
    slow = Recorder()

    def listener(stamp, det, obs) -> None:
        time.sleep(0.04)
        slow(stamp, det, obs)

    cfg = _cfg(str(tmp_path), fps=200.0, replay_lossless=False)
    cam = BallCamera(cfg, calibration=CALIB, listener=listener)
    cam.start()
    try:
        assert cam.wait_finished(10.0)
    finally:
        cam.close()
    st = cam.stats()
    assert st.frames == 30
    assert st.dropped > 0 and st.processed + st.dropped == 30
    assert st.processed < 30


def test_missing_device_retries_with_backoff_and_closes_promptly() -> None:
    cfg = _cfg("/dev/video97", reopen_backoff_s=0.05, max_backoff_s=0.2)
    cam = BallCamera(cfg, calibration=CALIB)
    cam.start()
    time.sleep(0.6)
    assert cam.latest() is None
    st = cam.stats()
    assert st.opens >= 3 and "cannot open /dev/video97" in st.fault
    t0 = time.monotonic()
    cam.close()
    assert time.monotonic() - t0 < 1.0
    cam.close()  # twice is fine


def test_frame_size_not_matching_calibration_is_refused(tmp_path) -> None:
    small = cv2.resize(next(_frames([(1.0, 0.0)])), (320, 240))
    cv2.imwrite(str(tmp_path / "a.png"), small)
    _, latest, stats, _ = _run(_cfg(str(tmp_path)))
    assert latest is None and stats.size_mismatches == 1 and stats.detections == 0
    assert "calibration is for 640x480" in stats.fault


def test_config_validation() -> None:
    with pytest.raises(ValueError, match=r"^fourcc"):
        BallCameraConfig(fourcc="MJPEG").validate()
    with pytest.raises(ValueError, match=r"^fps"):
        BallCameraConfig(fps=0).validate()
    with pytest.raises(ValueError, match=r"^mount_yaw_rad"):
        BallCameraConfig(mount_yaw_rad=float("nan")).validate()
    with pytest.raises(ValueError, match=r"^detector\.hsv_ranges"):
        BallCameraConfig(detector=BallDetectorConfig(hsv_ranges=[])).validate()
    with pytest.raises(ValueError, match=r"^calibration_file"):
        BallCamera(BallCameraConfig(calibration_file="/nonexistent/calib.yaml"))
    BallCameraConfig().validate()


def test_default_calibration_file_matches_default_mode(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # the shipped file is found from any working directory
    cfg = BallCameraConfig()
    cam = BallCamera(cfg)
    assert (cam.calibration.width, cam.calibration.height) == (cfg.width, cfg.height)


def test_probe_reports_rate_and_ball(image_dir, tmp_path) -> None:
    lines: list[str] = []
    assert probe_camera(_cfg(str(image_dir)), 5.0, lines.append, calibration=CALIB) == EXIT_OK
    assert any("fps" in s for s in lines)
    assert any(s.startswith("ball: seen") and "range" in s and "bearing" in s for s in lines)

    for i, img in enumerate(_frames([None, None])):
        cv2.imwrite(str(tmp_path / f"{i}.png"), img)
    cv2.imwrite(
        str(tmp_path / "9.png"),
        render_ball_view(CALIB, [(1.0, 0.0, 0.0, 0.05, BLUE_BGR)], 2.0),
    )
    lines.clear()
    assert probe_camera(_cfg(str(tmp_path)), 5.0, lines.append, calibration=CALIB) == EXIT_NO_BALL
    assert lines[-1].startswith("ball: FAIL")

    lines.clear()
    code = probe_camera(_cfg("/dev/video97"), 0.3, lines.append, calibration=CALIB)
    assert code == EXIT_NO_CAMERA
    assert len(lines) == 1 and "cannot open" in lines[0]


def test_config_errors_name_their_field_nested_ones_with_their_section() -> None:
    with pytest.raises(DriverConfigError) as info:
        BallCameraConfig(detector=BallDetectorConfig(max_candidates=0)).validate()
    assert (info.value.field, info.value.reason) == (
        "detector.max_candidates",
        "must be in [1, 20]",
    )
    with pytest.raises(DriverConfigError) as info:
        BallCamera(BallCameraConfig(calibration_file="/nonexistent/calib.yaml"))
    assert info.value.field == "calibration_file"
    assert info.value.reason == "/nonexistent/calib.yaml does not exist"


def test_close_is_final(image_dir) -> None:
    """The base class's contract: after close(), start() does not bring it back."""
    cam = BallCamera(_cfg(str(image_dir)))
    cam.close()
    cam.start()
    assert not cam.started and cam.closed
    time.sleep(0.1)
    assert cam.stats().frames == 0
