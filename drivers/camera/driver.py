"""``BallCamera``: a USB webcam (or a recording) plus the ball detector, as a PredecessorSensor.

Two threads, so the control loop never waits and never sees stale frames:

- the *grabber* reads frames as fast as the source delivers them and keeps only
  the newest (the V4L2 driver queues several buffers; reading them in turn would
  add their age to every measurement). On a failed read it releases the device,
  backs off (doubling up to ``max_backoff_s``) and reopens, so an unplugged or
  reset camera comes back on its own.
- the *processor* takes the newest frame, runs :func:`detect_ball`, moves the
  result into the robot frame with the camera's mount offset and publishes it.

Sources: ``/dev/videoN`` or ``N`` (V4L2: MJPG is requested before the size and
rate, since a C270 only does 1280x720 at 30 fps in MJPG); a video file; or an
image-folder glob (``frames/*.png``, or a directory), played in name order. Files
are replayed at ``fps``; ``replay_lossless`` makes the grabber wait until each
frame is processed, for offline evaluation and tests.

``latest()`` is the detection from the newest processed frame: ``None`` when that
frame had no (acceptable) ball, and ``None`` once it is older than ``max_age_s``,
so a camera that stops delivering can never freeze a last good detection.
"""

from __future__ import annotations

import glob
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import Clock, Detection, DriverConfigError, Sensor, monotonic_clock
from drivers.camera.detector import (
    BallDetectorConfig,
    BallObservation,
    CameraCalibration,
    detect_ball,
)
from drivers.extras import require

if TYPE_CHECKING:
    import cv2
else:
    cv2 = require("cv2", "the ball camera")  # the `opencv` extra

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")

FrameListener = Callable[[float, "Detection | None", "BallObservation | None"], None]
FrameHook = Callable[[float, np.ndarray, "BallObservation | None"], None]
"""Called on the processor thread for every processed frame: (stamp, detection, observation)."""


@dataclass
class BallCameraConfig:
    """Where frames come from, how the camera sits on the robot, and what to look for."""

    source: str = "/dev/video0"
    width: int = 1280
    height: int = 720
    fps: float = 30.0
    fourcc: str = "MJPG"
    calibration_file: str = "configs/camera/c270_1280x720.yaml"
    mount_x_m: float = 0.0
    mount_y_m: float = 0.0
    mount_yaw_rad: float = 0.0
    max_age_s: float = 0.5
    reopen_backoff_s: float = 0.25
    max_backoff_s: float = 4.0
    replay_loop: bool = False
    replay_lossless: bool = False
    detector: BallDetectorConfig = field(default_factory=BallDetectorConfig)

    def validate(self) -> None:
        if not self.source:
            raise DriverConfigError(
                "source", "empty (use /dev/video0, a video file or an image glob)"
            )
        if self.width <= 0 or self.height <= 0:
            raise DriverConfigError("width", "frame size must be positive")
        if not (0 < self.fps <= 240):
            raise DriverConfigError("fps", "must be in (0, 240]")
        if len(self.fourcc) != 4:
            raise DriverConfigError("fourcc", "must be four characters, e.g. MJPG or YUYV")
        for name in ("mount_x_m", "mount_y_m", "mount_yaw_rad"):
            if not math.isfinite(getattr(self, name)):
                raise DriverConfigError(name, "must be finite")
        if not self.max_age_s > 0:
            raise DriverConfigError("max_age_s", "must be positive")
        if not (0 < self.reopen_backoff_s <= self.max_backoff_s):
            raise DriverConfigError("reopen_backoff_s", "must be positive and <= max_backoff_s")
        try:
            self.detector.validate()
        except DriverConfigError as exc:
            raise exc.within("detector") from None


def resolve_calibration_path(path: str) -> Path:
    """As given (absolute or relative to the working directory), else relative to the repo.

    The shipped nominal files live in ``configs/camera/`` of the source tree, so a
    robot YAML can name them the same way whatever directory the agent starts in.
    """
    p = Path(path).expanduser()
    if p.is_absolute() or p.exists():
        return p
    repo = Path(__file__).resolve().parents[2] / p
    return repo if repo.exists() else p


@dataclass(frozen=True)
class BallCameraStats:
    """Counters since start (read with :meth:`BallCamera.stats`)."""

    frames: int = 0
    processed: int = 0
    detections: int = 0
    rejections: int = 0
    misses: int = 0
    dropped: int = 0
    read_failures: int = 0
    opens: int = 0
    size_mismatches: int = 0
    fault: str = ""
    finished: bool = False
    mode: str = ""
    rejection_reasons: dict = field(default_factory=dict)


def source_kind(source: str) -> str:
    """``"device"``, ``"images"`` or ``"video"`` for a configured source string.

    Any ``/dev/`` path is a capture device, so a udev name such as
    ``/dev/c270`` works as well as ``/dev/video0``."""
    if source.isdigit() or source.startswith("/dev/"):
        return "device"
    if any(ch in source for ch in "*?[") or Path(source).is_dir():
        return "images"
    return "video"


def list_images(source: str) -> list[str]:
    """Image files of a glob or directory, in name order (the capture order)."""
    pattern = os.path.join(source, "*") if Path(source).is_dir() else source
    return sorted(p for p in glob.glob(pattern) if p.lower().endswith(IMAGE_SUFFIXES))


def open_v4l2(source: str, width: int, height: int, fps: float, fourcc: str) -> cv2.VideoCapture:
    """Open a V4L2 camera in the requested mode (FOURCC first: it decides which sizes exist)."""
    dev: int | str = int(source) if source.isdigit() else source
    cap = cv2.VideoCapture(dev, cv2.CAP_V4L2)
    if cap.isOpened():
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        cap.set(cv2.CAP_PROP_FPS, fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        if hasattr(cv2, "CAP_PROP_READ_TIMEOUT_MSEC"):  # a hung camera fails the read
            cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, 2000)
    return cap


def negotiated_mode(cap: cv2.VideoCapture) -> str:
    """What the driver actually granted, e.g. ``1280x720 MJPG 30.0fps``."""
    code = int(cap.get(cv2.CAP_PROP_FOURCC)) & 0xFFFFFFFF
    fourcc = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)).strip("\x00") or "?"
    w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    return f"{w}x{h} {fourcc} {cap.get(cv2.CAP_PROP_FPS):.1f}fps"


class BallCamera(Sensor[Detection]):
    """Camera + ball detector. ``start()`` spawns the threads; ``close()`` joins them.

    ``start()`` never fails on the device: the grabber thread opens it and
    reopens it with back-off, and ``stats().fault`` says why no frames come.
    """

    config_type = BallCameraConfig

    def __init__(
        self,
        cfg: BallCameraConfig,
        clock: Clock = monotonic_clock,
        calibration: CameraCalibration | None = None,
        listener: FrameListener | None = None,
        frame_hook: FrameHook | None = None,
    ) -> None:
        """``frame_hook(stamp, frame, obs)``: every processed frame with its
        observation, on the detect thread (``platoon-probe camera --viewer``)."""
        cfg.validate()
        self._cfg = cfg
        self._clock = clock
        if calibration is None:
            calibration = CameraCalibration.load(resolve_calibration_path(cfg.calibration_file))
        self._calib = calibration
        self._listener = listener
        self._frame_hook = frame_hook
        c, s = math.cos(cfg.mount_yaw_rad), math.sin(cfg.mount_yaw_rad)
        self._rot = np.array([[c, -s], [s, c]])
        self._offset = np.array([cfg.mount_x_m, cfg.mount_y_m])
        self._lock = threading.Lock()
        self._frame_ready = threading.Condition(self._lock)
        self._frame_consumed = threading.Condition(self._lock)
        self._pending: tuple[float, np.ndarray] | None = None
        self._latest: Detection | None = None
        self._last_obs: BallObservation | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._counts = dict(
            frames=0,
            processed=0,
            detections=0,
            rejections=0,
            misses=0,
            dropped=0,
            read_failures=0,
            opens=0,
            size_mismatches=0,
        )
        self._reasons: dict[str, int] = {}
        self._fault = ""
        self._finished = False
        self._busy = False
        self._mode = ""
        self._lossless = cfg.replay_lossless and source_kind(cfg.source) != "device"

    @property
    def calibration(self) -> CameraCalibration:
        return self._calib

    # -- PredecessorSensor -------------------------------------------------------------

    def _open(self) -> None:
        kind = source_kind(self._cfg.source)
        grab = {
            "device": self._grab_device,
            "video": self._grab_video,
            "images": self._grab_images,
        }[kind]
        self._threads = [
            threading.Thread(target=grab, name="ball-grab", daemon=True),
            threading.Thread(target=self._process, name="ball-detect", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def latest(self) -> Detection | None:
        with self._lock:
            det = self._latest
        if det is None or self._clock() - det.stamp > self._cfg.max_age_s:
            return None
        return det

    def _shutdown(self) -> None:
        self._stop.set()
        with self._lock:
            self._frame_ready.notify_all()
            self._frame_consumed.notify_all()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads = []

    # -- diagnostics -------------------------------------------------------------------

    def last_observation(self) -> BallObservation | None:
        """The detector's verdict on the newest processed frame (accepted or not)."""
        with self._lock:
            return self._last_obs

    def stats(self) -> BallCameraStats:
        with self._lock:
            counts: dict[str, Any] = self._counts  # all ints; the stats also hold a str
            return BallCameraStats(
                **counts,
                fault=self._fault,
                finished=self._finished,
                rejection_reasons=dict(self._reasons),
            )

    def wait_finished(self, timeout: float) -> bool:
        """For replays: wait until the last frame has been processed."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                if self._finished and self._pending is None and not self._busy:
                    return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    # -- frame plumbing ----------------------------------------------------------------

    def _publish_frame(self, frame: np.ndarray) -> None:
        with self._lock:
            if self._lossless:
                while self._pending is not None and not self._stop.is_set():
                    self._frame_consumed.wait(0.1)
            stamp = self._clock()  # when the frame became available to the detector
            if self._pending is not None:
                self._counts["dropped"] += 1
            self._pending = (stamp, frame)
            self._counts["frames"] += 1
            self._frame_ready.notify()

    def _set_fault(self, text: str) -> None:
        with self._lock:
            self._fault = text

    def _finish(self) -> None:
        with self._lock:
            self._finished = True
            self._frame_ready.notify_all()

    def _grab_device(self) -> None:
        cfg = self._cfg
        backoff = cfg.reopen_backoff_s
        while not self._stop.is_set():
            cap = open_v4l2(cfg.source, cfg.width, cfg.height, cfg.fps, cfg.fourcc)
            with self._lock:
                self._counts["opens"] += 1
            if not cap.isOpened():
                cap.release()
                self._set_fault(f"cannot open {cfg.source}")
                self._stop.wait(backoff)
                backoff = min(backoff * 2.0, cfg.max_backoff_s)
                continue
            self._set_fault("")
            with self._lock:
                self._mode = negotiated_mode(cap)
            while not self._stop.is_set():
                ok, frame = cap.read()
                if not ok or frame is None:
                    with self._lock:
                        self._counts["read_failures"] += 1
                    self._set_fault(f"read failed on {cfg.source}; reopening")
                    break
                backoff = cfg.reopen_backoff_s
                self._publish_frame(frame)
            cap.release()
            if not self._stop.is_set():
                self._stop.wait(backoff)
                backoff = min(backoff * 2.0, cfg.max_backoff_s)

    def _pace(
        self,
        t_next: float,
        now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], object] | None = None,
    ) -> float:
        """Sleep until ``t_next`` (wall time: replays run at the configured fps);
        returns the next frame's time. The schedule is absolute (``t_next`` + one
        period), so a late wake-up is made up on the next frame instead of moving
        every later frame; only more than one frame behind does it restart from
        now (no burst of catch-up frames after a stall). ``now``/``sleep`` are
        injectable for tests (default: the monotonic clock, the stop event)."""
        period = 1.0 / self._cfg.fps
        delay = t_next - now()
        if delay > 0:
            (self._stop.wait if sleep is None else sleep)(delay)
        woke = now()
        if woke - t_next > period:
            return woke + period
        return t_next + period

    def _grab_video(self) -> None:
        cfg = self._cfg
        while not self._stop.is_set():
            cap = cv2.VideoCapture(cfg.source)
            with self._lock:
                self._counts["opens"] += 1
            if not cap.isOpened():
                cap.release()
                self._set_fault(f"cannot open video {cfg.source}")
                break
            t_next = time.monotonic()
            while not self._stop.is_set():
                ok, frame = cap.read()
                if not ok or frame is None:
                    break
                t_next = self._pace(t_next)
                self._publish_frame(frame)
            cap.release()
            if not cfg.replay_loop:
                break
        self._finish()

    def _grab_images(self) -> None:
        cfg = self._cfg
        paths = list_images(cfg.source)
        if not paths:
            self._set_fault(f"no images match {cfg.source}")
        while paths and not self._stop.is_set():
            t_next = time.monotonic()
            for p in paths:
                if self._stop.is_set():
                    break
                frame = cv2.imread(p, cv2.IMREAD_COLOR)
                if frame is None:
                    with self._lock:
                        self._counts["read_failures"] += 1
                    continue
                t_next = self._pace(t_next)
                self._publish_frame(frame)
            if not cfg.replay_loop:
                break
        self._finish()

    # -- detection ---------------------------------------------------------------------

    def _process(self) -> None:
        while True:
            with self._lock:
                while self._pending is None and not self._stop.is_set() and not self._finished:
                    self._frame_ready.wait(0.1)
                if self._stop.is_set() or self._pending is None:
                    return
                stamp, frame = self._pending
                self._pending = None
                self._busy = True
                self._frame_consumed.notify_all()
            try:
                det, obs = self._detect(stamp, frame)
                if self._listener is not None:
                    self._listener(stamp, det, obs)
                if self._frame_hook is not None:
                    self._frame_hook(stamp, frame, obs)
            except Exception as exc:  # a bad frame or listener must not kill the thread
                with self._lock:
                    self._fault = f"processing failed: {exc!r}"
                    self._latest = None
            finally:
                with self._lock:
                    self._busy = False

    def _detect(self, stamp: float, frame: np.ndarray):
        h, w = frame.shape[:2]
        obs: BallObservation | None = None
        det: Detection | None = None
        if (w, h) != (self._calib.width, self._calib.height):
            with self._lock:
                self._counts["size_mismatches"] += 1
                self._counts["processed"] += 1
                self._fault = (
                    f"frames are {w}x{h} but the calibration is for "
                    f"{self._calib.width}x{self._calib.height}"
                )
                self._latest = None
                self._last_obs = None
            return None, None
        obs = detect_ball(frame, self._cfg.detector, self._calib)
        if obs is not None and obs.accepted:
            p = self._offset + self._rot @ np.array([obs.x_m, obs.y_m])
            if np.all(np.isfinite(p)):
                det = Detection(
                    stamp=stamp, x=float(p[0]), y=float(p[1]), confidence=obs.confidence
                )
        with self._lock:
            self._counts["processed"] += 1
            if det is not None:
                self._counts["detections"] += 1
            elif obs is not None:
                self._counts["rejections"] += 1
                self._reasons[obs.rejection] = self._reasons.get(obs.rejection, 0) + 1
            else:
                self._counts["misses"] += 1
            self._latest = det
            self._last_obs = obs
        return det, obs
