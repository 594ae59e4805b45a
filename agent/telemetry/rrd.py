"""Rerun telemetry of one process: the writer, and the agent's two calls.

An agent logs three things: its follower time series (:meth:`Telemetry.log_follower`),
discrete events (:meth:`Telemetry.log_event`) and, with a ball camera, the camera's
picture at a low rate (:meth:`Telemetry.log_camera_image`, :mod:`agent.telemetry.camera`).
The world, the robots' poses, camera sectors and scans, the batch backend's columns and the viewer
layout are the sim bridge's (:mod:`sim_bridge.telemetry`, a subclass of
:class:`Telemetry`), and reading ``.rrd`` files back is :mod:`agent.telemetry.read`,
so an agent imports neither.

Why it looks like this:

* One ``rr.RecordingStream`` per :class:`Telemetry`, never the SDK's global
  stream, so the bridge and several agents (or several tests) can log side by
  side in one interpreter without stepping on each other.
* Every process of one run uses the same ``application_id`` and
  ``recording_id``. The Rerun viewer pools incoming data by (application id,
  recording id), so the per-process ``.rrd`` files of one run open as a single
  recording (``rerun bridge.rrd r1.rrd r2.rrd``) and ``rerun rrd merge`` joins
  them into one file; with the grpc sink every process streams into the same
  live recording. Verified with rerun-sdk 0.41 (see docs/telemetry.md).
* Time: in simulation every row is stamped on the ``sim_time`` timeline
  (a duration, seconds since the start of the run), so the bridge's world and
  each agent's plots line up no matter how the processes were scheduled. On a
  robot (``clock="wall"``) the caller passes its driver clock
  (``time.monotonic()``, as in ``drivers/base.py``) and rows go on a
  ``wall_time`` timestamp timeline, shifted by the wall/monotonic offset taken
  once at start so a clock step during the run cannot reorder rows.
* Size is bounded by rate limiting per (robot, entity family): the
  follower's time series (and the bridge's poses and camera overlays) at
  most ``rate_hz``. Events (envelope exit, stall, e-stop, lost predecessor)
  are rare and never rate-limited.
  Measured: about 55 MB per follower per hour at the defaults.
* Telemetry must never hurt the control loop: every public method is a no-op
  when disabled, any exception inside is caught, counted in
  :attr:`Telemetry.stats` and reported once through :mod:`logging`, and the
  SDK is only called from a writer thread behind a bounded queue, because
  the SDK blocks the logging call when a sink cannot keep up (:class:`_Writer`).

Plot styling follows Fig. 5 of Anogiatis et al. (2024): the performance
bounds rho_lo (blue) and rho_hi (red) around the error (black), on a white
plot background so the black error stays visible in the viewer's dark theme.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from agent.core.files import require_free_space
from agent.telemetry.config import (
    SIM_TIMELINE,
    WALL_TIMELINE,
    TelemetryConfig,
    new_recording_id,
)
from agent.telemetry.writer import _ABANDONED, QUEUE_ROWS, _host_port, _RateGate, _Writer

__all__ = [
    "FOLLOWER_SERIES",
    "QUEUE_ROWS",
    "SIM_TIMELINE",
    "WALL_TIMELINE",
    "Telemetry",
    "TelemetryConfig",
    "guarded",
    "new_recording_id",
]

log = logging.getLogger(__name__)

FILE_FLUSH_TICK_S = 5.0
MIN_FREE_TO_OPEN = 64 << 10
"""Bytes free a file sink needs to open (else telemetry stays off, said once).

Rerun's file sink can block ``set_sinks`` for good on a disk that is already full
(seen by platoon-sim with rerun-sdk 0.46, which refuses below
``agent.core.files.MIN_FREE_FOR_RECORDING``). An agent's own file is small and a
robot short of space should still record what fits, so the floor here is lower:
it only keeps the agent out of that hang (a 400 KiB disk still records, see
tests/unit/test_files.py)."""
LIVE_SERIES_BATCH_S = 0.5  # grpc/serve: plots trail live by at most this much


# Colours (RGB) of the follower's series. Bounds and error as in the paper's Fig. 5.
BLACK = (0, 0, 0)
RED = (214, 39, 40)
BLUE = (31, 119, 180)
GREY = (127, 127, 127)
ORANGE = (255, 127, 14)
GREEN = (44, 160, 44)
PURPLE = (148, 103, 189)
# (group, key, colour, legend name) for log_follower, in plot order.
FOLLOWER_SERIES: tuple[tuple[str, str, tuple[int, int, int], str], ...] = (
    ("distance", "e_d", BLACK, "e_d"),
    ("distance", "rho_lo_d", BLUE, "rho_lo_d"),
    ("distance", "rho_hi_d", RED, "rho_hi_d"),
    ("bearing", "e_beta", BLACK, "e_beta"),
    ("bearing", "rho_lo_b", BLUE, "rho_lo_b"),
    ("bearing", "rho_hi_b", RED, "rho_hi_b"),
    ("velocity", "u_d", GREY, "u_d"),
    ("velocity", "u", ORANGE, "u"),
    ("velocity", "w_d", GREY, "w_d"),
    ("velocity", "w", PURPLE, "w"),
    ("q", "q_in", GREEN, "q_in"),
    ("q", "q_out", PURPLE, "q_out"),
)


_F = TypeVar("_F", bound=Callable[..., Any])


def guarded(fn: _F) -> _F:
    """No-op when inactive; never let an exception reach the control loop.

    For every public logging method, here and in subclasses."""

    @functools.wraps(fn)
    def wrapper(self: Telemetry, *args: Any, **kwargs: Any) -> Any:
        if self._rec is None:
            return False
        try:
            with self._lock:
                return fn(self, *args, **kwargs)
        except Exception as exc:
            self._count_error(fn.__name__, exc)
            return False

    return wrapper  # type: ignore[return-value]


def _log_map_frame(rec: rr.RecordingStream) -> None:
    """Rerun's 2D view draws y downwards (rerun issue #1387, open in 0.41).

    A static mirror on ``world`` (below the map view's origin ``/``) makes the
    map read like the paper's figures: x right, y up, angles counter-clockwise.
    Data stay in true world coordinates; every writer logs the same value.
    """
    rec.log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)


def _send_columns(rec: rr.RecordingStream, path: str, index: Any, columns: Any) -> None:
    rec.send_columns(path, indexes=[index], columns=columns)


class Telemetry:
    """One process's Rerun writer. Methods return True when a row was queued for writing."""

    def __init__(
        self, config: TelemetryConfig | None = None, blueprint: rrb.BlueprintLike | None = None
    ) -> None:
        self.config = config or TelemetryConfig()
        self.config.validate()
        self.stats: dict[str, int] = {
            "rows": 0,
            "rate_limited": 0,
            "dropped": 0,
            "non_finite": 0,
            "errors": 0,
        }
        self.last_error = ""
        self._lock = threading.RLock()
        self._error_lock = threading.Lock()
        self._rec: _Writer | None = None
        self._gate = _RateGate(self.config.rate_hz)
        rate = self.config.image_rate_hz
        self._image_gate = _RateGate(rate) if rate > 0 else None
        self._styled: dict[str, object] = {}
        self._series: dict[str, dict[str, tuple[list[float], list[float]]]] = {}
        self._series_ticks: dict[str, int] = {}
        # One send_columns makes one chunk, and each chunk carries its own
        # schema: for files batch as long as the file batching tick.
        batch_s = FILE_FLUSH_TICK_S if self.config.sink == "file" else LIVE_SERIES_BATCH_S
        self._series_batch = max(1, round(batch_s * self.config.rate_hz))
        self._paths: dict[str, str] = {}
        self._wall_offset = time.time() - time.monotonic()
        self.recording_id = self.config.recording_id or new_recording_id()
        if not self.config.enabled or self.config.sink == "none":
            return
        try:
            self._rec = _Writer(self._open(blueprint), self._count_error)
        except Exception as exc:  # a broken sink must not stop the robot
            self._rec = None
            self._count_error("open", exc)

    # ------------------------------------------------------------------ setup

    def _open(self, blueprint: rrb.BlueprintLike | None) -> rr.RecordingStream:
        cfg = self.config
        # A file does not need the 200 ms default latency; a 5 s batch tick
        # makes fewer, larger chunks (each chunk carries its own Arrow schema).
        batcher = rr.ChunkBatcherConfig.DEFAULT()
        if cfg.sink == "file":
            batcher.flush_tick = FILE_FLUSH_TICK_S
        rec = rr.RecordingStream(
            cfg.application_id,
            recording_id=self.recording_id,
            make_default=False,
            make_thread_default=False,
            batcher_config=batcher,
        )
        # Rows carry our own time; the SDK's implicit log_time/log_tick would
        # only add bytes and a second, misleading time axis.
        rr.set_log_time_enabled(False, recording=rec)
        rr.set_log_tick_enabled(False, recording=rec)
        sinks: list[Any] = []
        if cfg.sink == "grpc":
            sinks.append(rr.GrpcSink(cfg.url))
        if cfg.sink == "serve":
            host, port = _host_port(cfg.url)
            sinks.append(
                rr.GrpcServerSink(bind_ip=host, port=port, server_memory_limit=cfg.memory_limit)
            )
        if cfg.path and cfg.sink in ("file", "grpc", "serve"):
            Path(cfg.path).parent.mkdir(parents=True, exist_ok=True)
            # ENOSPC now, caught by __init__ (telemetry off, one warning), rather than
            # a file sink that can block set_sinks for good on a disk already full
            require_free_space(cfg.path, MIN_FREE_TO_OPEN)
            sinks.append(rr.FileSink(cfg.path))
        rec.set_sinks(*sinks, default_blueprint=blueprint)
        _log_map_frame(rec)
        return rec

    @property
    def active(self) -> bool:
        """True while this instance writes somewhere."""
        return self._rec is not None

    def _count_error(self, where: str, exc: BaseException) -> None:
        with self._error_lock:
            self.stats["errors"] += 1
            self.last_error = f"{where}: {type(exc).__name__}: {exc}"
            first = self.stats["errors"] == 1
        if first:
            log.warning("telemetry %s failed (further errors only counted): %s", where, exc)

    def _robot_path(self, robot_id: str) -> str:
        path = self._paths.get(robot_id)
        if path is None:
            path = rr.escape_entity_path_part(str(robot_id))
            self._paths[robot_id] = path
        return path

    def _stamp(self, rec: rr.RecordingStream, t: float) -> None:
        """Runs on the writer thread: time cursors are per thread in the SDK."""
        if self.config.clock == "sim":
            rec.set_time(SIM_TIMELINE, duration=t)
        else:
            rec.set_time(WALL_TIMELINE, timestamp=t + self._wall_offset)

    def _admit(self, gate: _RateGate, robot_id: str, family: str, t: float) -> bool:
        t = float(t)
        if not math.isfinite(t):
            self.stats["non_finite"] += 1
            return False
        if not gate.admit((robot_id, family), t):
            self.stats["rate_limited"] += 1
            return False
        return True

    def _submit(self, job: Callable[[rr.RecordingStream], None], rows: int = 1) -> bool:
        assert self._rec is not None
        if self._rec.submit(job):
            self.stats["rows"] += rows
            return True
        self.stats["dropped"] += rows
        return False

    def _style_once(self, path: str, key: object, *archetypes: Any) -> None:
        """Log constant styling once, static: per-row colours would double the row size."""
        if self._styled.get(path) != key:
            self._log(path, *archetypes, static=True)
            self._styled[path] = key

    def _log(
        self, path: str, *archetypes: Any, t: float | None = None, static: bool = False
    ) -> bool:
        """Queue one row: static, at time ``t``, or (``t`` None) at the writer's last time."""
        stamp = self._stamp
        t = None if t is None else float(t)

        def job(rec: rr.RecordingStream) -> None:
            if t is not None and not static:
                stamp(rec, t)
            rec.log(path, *archetypes, static=static)

        return self._submit(job)

    # ------------------------------------------------------------- follower

    def _style_series(self, path: str, colour: tuple[int, int, int], name: str) -> None:
        self._style_once(path, colour, rr.SeriesLines(colors=[colour], names=[name], widths=[1.5]))

    @guarded
    def log_follower(self, robot_id: str, t: float, diag: Mapping[str, float]) -> bool:
        """The follower's errors, bounds, velocities and q as time series.

        ``plots/<id>/{distance,bearing,velocity,q}/<key>`` for the keys in
        :data:`FOLLOWER_SERIES`; missing or non-numeric keys are skipped, NaN
        is logged as is (a gap in the plot says "no value").
        """
        if not self._admit(self._gate, robot_id, "follower", t):
            return False
        rid = self._robot_path(robot_id)
        buffers = self._series.setdefault(robot_id, {})
        logged = False
        for group, key, colour, name in FOLLOWER_SERIES:
            if key not in diag:
                continue
            try:
                value = float(diag[key])
            except (TypeError, ValueError):
                self.stats["non_finite"] += 1
                continue
            path = f"plots/{rid}/{group}/{key}"
            self._style_series(path, colour, name)
            times, values = buffers.setdefault(path, ([], []))
            times.append(float(t))
            values.append(value)
            logged = True
        self._series_ticks[robot_id] = self._series_ticks.get(robot_id, 0) + 1
        if self._series_ticks[robot_id] >= self._series_batch:
            self._flush_series(robot_id)
        return logged

    def _flush_series(self, robot_id: str | None = None) -> None:
        """Send buffered time series as columns: one SDK call per series, not per row.

        Why: twelve ``rr.log(Scalars)`` per control tick cost ~0.3 ms of
        Python each time and keep the writer thread (and the GIL) busy; a
        ``send_columns`` per series every few rows costs a fraction of that.
        Batches span ``FILE_FLUSH_TICK_S`` for files (each call is one chunk
        with its own schema: 0.5 s batches made files 2.5x larger) and
        ``LIVE_SERIES_BATCH_S`` for live sinks, by which the plots trail.
        """
        for rid in [robot_id] if robot_id is not None else list(self._series):
            buffers = self._series.pop(rid, {})
            self._series_ticks.pop(rid, None)
            for path, (times, values) in buffers.items():
                self._send_series(path, np.asarray(times), np.asarray(values))

    def _send_series(self, path: str, times: np.ndarray, values: np.ndarray) -> None:
        if len(times) == 0:
            return
        if self.config.clock == "sim":
            index = rr.TimeColumn(SIM_TIMELINE, duration=times)
        else:
            index = rr.TimeColumn(WALL_TIMELINE, timestamp=times + self._wall_offset)
        columns = rr.Scalars.columns(scalars=values)
        self._submit(
            functools.partial(_send_columns, path=path, index=index, columns=columns),
            rows=len(values),
        )

    @guarded
    def log_camera_image(self, robot_id: str, t: float, frame: Any, obs: Any = None) -> bool:
        """The camera's picture with the detector's verdict drawn on it, at most
        ``image_rate_hz`` (0: never). ``frame`` is the BGR image the detector saw,
        ``obs`` its BallObservation (None: no blob). JPEG-encoded on the writer
        thread; rows beyond the rate are skipped without counting as rate-limited."""
        gate = self._image_gate
        t = float(t)
        if gate is None or not math.isfinite(t) or not gate.admit((robot_id, "image"), t):
            return False
        from agent.telemetry.camera import ball_overlay, encode_jpeg, image_path

        frame = np.array(frame, copy=True)  # the camera may reuse its buffer
        path = image_path(self._robot_path(robot_id))
        cfg, stamp = self.config, self._stamp

        def job(rec: rr.RecordingStream) -> None:
            jpeg, scale = encode_jpeg(frame, cfg.image_max_width, cfg.image_quality)
            stamp(rec, t)
            rec.log(path, rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
            rec.log(f"{path}/ball", ball_overlay(rr, obs, scale))

        return self._submit(job, rows=2)

    def camera_frame_hook(self, robot_id: str) -> Callable[[float, Any, Any], None] | None:
        """A ``BallCamera`` ``frame_hook`` that logs its frames (None when pictures are
        off or this telemetry writes nowhere): ``(stamp, frame, obs)`` on the
        camera's detect thread, stamped with the camera's clock."""
        if self._image_gate is None or self._rec is None:
            return None

        def hook(stamp: float, frame: Any, obs: Any) -> None:
            self.log_camera_image(robot_id, stamp, frame, obs)

        return hook

    @guarded
    def log_event(self, robot_id: str, t: float, text: str, level: str = "WARN") -> bool:
        """A discrete event under ``events/<id>``; never rate-limited.

        Level is one of Rerun's TextLogLevel names (CRITICAL, ERROR, WARN,
        INFO, DEBUG, TRACE). A non-finite ``t`` still logs, at the last time set.
        """
        when: float | None = float(t)
        if not math.isfinite(when):  # type: ignore[arg-type]
            self.stats["non_finite"] += 1
            when = None
        return self._log(
            f"events/{self._robot_path(robot_id)}",
            rr.TextLog(str(text), level=str(level).upper()),
            t=when,
        )

    # ------------------------------------------------------------ lifecycle

    @guarded
    def send_blueprint(self, blueprint: rrb.BlueprintLike) -> bool:
        """Send (or replace) the viewer layout for this application id."""
        return self._submit(lambda rec: rec.send_blueprint(blueprint), rows=0)

    @guarded
    def flush(self, timeout_s: float = 5.0) -> bool:
        """Write everything queued so far; waits at most ``timeout_s``.

        Returns False when the writer did not get through in time (e.g. a
        grpc sink without a viewer): the caller's thread is never held longer.
        """
        self._flush_series()
        done = threading.Event()

        def job(rec: rr.RecordingStream) -> None:
            try:
                rec.flush(timeout_sec=timeout_s)
            finally:
                done.set()

        return self._submit(job, rows=0) and done.wait(timeout_s)

    def close(self, timeout_s: float = 5.0) -> None:
        """Drain the queue, flush and disconnect. Idempotent; safe on every exit path.

        Waits at most about ``3 * timeout_s``. If the writer is stuck inside the
        SDK (grpc sink, no viewer) it is abandoned (a daemon thread) and the
        queued rows are lost; that is counted as an error, never raised.
        """
        with self._lock:
            if self._rec is not None:
                try:
                    self._flush_series()
                except Exception as exc:
                    self._count_error("close", exc)
            writer, self._rec = self._rec, None
        if writer is None:
            return
        if not writer.stop(timeout_s):
            # Keep the stream alive for good: were it finalized on the writer
            # thread when that thread finally returns, the SDK's __del__ could
            # deadlock with a RecordingStream being created on another thread
            # (seen in rerun-sdk 0.41: new_recording vs orphan sweep in __del__).
            _ABANDONED.append(writer)
            self._count_error("close", TimeoutError("writer stuck in the Rerun SDK; rows lost"))

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------- reading back
