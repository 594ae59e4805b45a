"""Rerun telemetry for the whole platoon: one recording, many writers, bounded size.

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
* Size is bounded by rate limiting per (robot, entity family): poses, camera
  overlays and the follower's time series at most ``rate_hz``, scans at most
  ``scan_rate_hz`` with at most ``max_scan_points`` points. Events (envelope
  exit, stall, e-stop, lost predecessor) are rare and never rate-limited.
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
import queue
import shutil
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from agent.telemetry.config import (
    _URL_RE,
    SIM_TIMELINE,
    WALL_TIMELINE,
    TelemetryConfig,
    new_recording_id,
)

log = logging.getLogger(__name__)

FILE_FLUSH_TICK_S = 5.0
LIVE_SERIES_BATCH_S = 0.5  # grpc/serve: plots trail live by at most this much
QUEUE_ROWS = 4096  # rows waiting for the writer thread; beyond this rows are dropped


def _host_port(url: str) -> tuple[str, int]:
    match = _URL_RE.match(url)
    if match is None:
        raise ValueError(f"url: not a rerun+http://<host>:<port>/proxy url: {url!r}")
    return match.group(1), int(match.group(2))


class _RateGate:
    """Admit at most ``rate_hz`` rows per key on the caller's time axis.

    A schedule of due times rather than "time since last row": with input at
    15 Hz and a 10 Hz limit it still logs 10 Hz on average (a last-row gate
    would settle at 7.5 Hz), and after a gap it restarts from now instead of
    bursting to catch up. Time going backwards (a restarted sim) resets.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self._slack = 1e-6 * self.period + 1e-9  # float noise on t = k * dt
        self._due: dict[tuple[str, str], float] = {}
        self._last: dict[tuple[str, str], float] = {}

    def admit(self, key: tuple[str, str], t: float) -> bool:
        due = self._due.get(key)
        last = self._last.get(key)
        if due is None or (last is not None and t < last):
            self._due[key] = t + self.period
            self._last[key] = t
            return True
        if t + self._slack < due:
            return False
        self._due[key] = due + self.period if t - due < self.period else t + self.period
        self._last[key] = t
        return True


# Colours (RGB). Bounds and error as in the paper's Fig. 5.
BLACK = (0, 0, 0)
RED = (214, 39, 40)
BLUE = (31, 119, 180)
GREY = (127, 127, 127)
ORANGE = (255, 127, 14)
GREEN = (44, 160, 44)
PURPLE = (148, 103, 189)
LEADER_COLOUR = (230, 160, 0)
_FOLLOWER_PALETTE = (
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (23, 190, 207),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (100, 100, 220),
)
OBSTACLE_COLOUR = (90, 90, 90)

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


def robot_colour(robot_id: str, is_leader: bool = False) -> tuple[int, int, int]:
    """Stable across processes (crc32, not ``hash()``), so every writer agrees."""
    if is_leader:
        return LEADER_COLOUR
    return _FOLLOWER_PALETTE[zlib.crc32(robot_id.encode()) % len(_FOLLOWER_PALETTE)]


_F = TypeVar("_F", bound=Callable[..., Any])


def _guarded(fn: _F) -> _F:
    """No-op when inactive; never let an exception reach the control loop."""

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


def _finite_rows(points: Any, width: int) -> np.ndarray:
    """(N, width) float array with the rows holding NaN/inf dropped."""
    arr = np.asarray(points, dtype=np.float64).reshape(-1, width)
    return arr[np.isfinite(arr).all(axis=1)]


def _closed(poly: np.ndarray) -> np.ndarray:
    return np.vstack([poly, poly[:1]]) if len(poly) > 2 else poly


_ABANDONED: list[_Writer] = []  # writers given up on in close(), never finalized


class _Writer:
    """The one thread that calls into the Rerun SDK, behind a bounded queue.

    Why: the SDK applies back-pressure by *blocking the logging call* once its
    internal channels are full, e.g. a grpc sink whose viewer is not running
    ("re_quota_channel: Sender has been blocked ...", measured: the loop
    stalled for good after ~300 MB). The control loop only ever does a
    ``put_nowait``; when the queue is full the row is dropped and counted.
    """

    def __init__(self, rec: rr.RecordingStream, on_error: Callable[[str, BaseException], None]):
        self.rec = rec
        self._on_error = on_error
        self._queue: queue.Queue[Callable[[rr.RecordingStream], None] | None] = queue.Queue(
            maxsize=QUEUE_ROWS
        )
        self._thread = threading.Thread(target=self._run, name="telemetry-writer", daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[rr.RecordingStream], None]) -> bool:
        try:
            self._queue.put_nowait(job)
        except queue.Full:
            return False
        return True

    def _run(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            try:
                job(self.rec)
            except Exception as exc:
                self._on_error("writer", exc)

    def stop(self, timeout_s: float) -> bool:
        """Write what is queued, flush, disconnect, end the thread; at most ~2 * timeout_s.

        The flush and disconnect run on the writer thread too, so a sink that
        hangs (a grpc sink waits ~5 s for a viewer that is not there) holds
        only this daemon thread. False if the thread did not finish in time.
        """

        def finish(rec: rr.RecordingStream) -> None:
            rec.flush(timeout_sec=timeout_s)
            rec.disconnect()

        try:
            self._queue.put(finish, timeout=timeout_s)
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            return False
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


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
        self._scan_gate = _RateGate(self.config.scan_rate_hz)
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

    # ---------------------------------------------------------------- world

    @_guarded
    def log_world(
        self,
        segments: Any = None,
        discs: Any = None,
        polygons: Sequence[Any] | None = None,
    ) -> bool:
        """Static obstacles: wall segments (S,2,2), discs (D,3) as x, y, r, polygons [(n,2)].

        Logged once, static, under ``world/obstacles/{segments,discs,polygons}``.
        """
        if segments is not None:
            segs = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
            segs = segs[np.isfinite(segs).all(axis=(1, 2))]
            self._log(
                "world/obstacles/segments",
                rr.LineStrips2D(segs, colors=[OBSTACLE_COLOUR], radii=[0.02]),
                static=True,
            )
        if discs is not None:
            d = _finite_rows(discs, 3)
            self._log(
                "world/obstacles/discs",
                rr.Ellipses2D(
                    centers=d[:, :2],
                    half_sizes=np.repeat(d[:, 2:3], 2, axis=1),
                    colors=[OBSTACLE_COLOUR],
                    line_radii=[0.02],
                ),
                static=True,
            )
        if polygons is not None:
            strips = [_closed(_finite_rows(p, 2)) for p in polygons]
            self._log(
                "world/obstacles/polygons",
                rr.LineStrips2D([s for s in strips if len(s) >= 2], colors=[OBSTACLE_COLOUR]),
                static=True,
            )
        return True

    # --------------------------------------------------------------- robots

    @_guarded
    def log_robot_pose(
        self,
        robot_id: str,
        t: float,
        x: float,
        y: float,
        theta: float,
        radius: float,
        is_leader: bool = False,
    ) -> bool:
        """Circle outline and heading arrow under ``world/robots/<id>``."""
        if not all(math.isfinite(v) for v in (x, y, theta, radius)):
            self.stats["non_finite"] += 1
            return False
        if not self._admit(self._gate, robot_id, "pose", t):
            return False
        path = f"world/robots/{self._robot_path(robot_id)}"
        colour = robot_colour(robot_id, is_leader)
        self._style_once(
            path,
            colour,
            rr.Ellipses2D.from_fields(colors=[colour], line_radii=[0.015]),
            # The label sits on the arrow: ellipse labels ignore the map's y-flip in 0.41.
            rr.Arrows2D.from_fields(colors=[colour], radii=[0.015], labels=[str(robot_id)]),
        )
        r = abs(float(radius))
        centre = [[float(x), float(y)]]
        heading = [[1.5 * r * math.cos(theta), 1.5 * r * math.sin(theta)]]
        return self._log(
            path,
            rr.Ellipses2D.from_fields(centers=centre, half_sizes=[[r, r]]),
            rr.Arrows2D.from_fields(origins=centre, vectors=heading),
            t=float(t),
        )

    @_guarded
    def log_camera(
        self,
        robot_id: str,
        t: float,
        sector_polygon: Any,
        los_segment: Any | None = None,
    ) -> bool:
        """Camera field of view (closed outline) and line of sight to the predecessor.

        ``world/robots/<id>/fov`` and ``/los``; no LOS clears the old one so a
        lost predecessor is visible as a missing line.
        """
        if not self._admit(self._gate, robot_id, "camera", t):
            return False
        base = f"world/robots/{self._robot_path(robot_id)}"
        colour = robot_colour(robot_id)
        self._style_once(
            f"{base}/fov", colour, rr.LineStrips2D.from_fields(colors=[colour], radii=[0.01])
        )
        self._style_once(
            f"{base}/los", GREEN, rr.LineStrips2D.from_fields(colors=[GREEN], radii=[0.015])
        )
        sector = _finite_rows(sector_polygon, 2)
        if len(sector) >= 2:
            self._log(f"{base}/fov", rr.LineStrips2D.from_fields(strips=[_closed(sector)]), t=t)
        los = None if los_segment is None else _finite_rows(los_segment, 2)
        if los is not None and len(los) == 2:
            return self._log(f"{base}/los", rr.LineStrips2D.from_fields(strips=[los]), t=t)
        return self._log(f"{base}/los", rr.Clear(recursive=False), t=t)

    @_guarded
    def log_scan(self, robot_id: str, t: float, points_world: Any) -> bool:
        """Range-sensor points in world coordinates under ``world/robots/<id>/scan``.

        At most ``scan_rate_hz`` and ``max_scan_points`` (evenly decimated):
        scans are the heaviest rows by far.
        """
        if not self._admit(self._scan_gate, robot_id, "scan", t):
            return False
        pts = _finite_rows(points_world, 2)
        limit = self.config.max_scan_points
        if len(pts) > limit:
            pts = pts[np.linspace(0, len(pts) - 1, limit).round().astype(np.intp)]
        path = f"world/robots/{self._robot_path(robot_id)}/scan"
        colour = robot_colour(robot_id)
        self._style_once(path, colour, rr.Points2D.from_fields(colors=[colour], radii=[0.02]))
        return self._log(path, rr.Points2D.from_fields(positions=pts.astype(np.float32)), t=t)

    # ------------------------------------------------------------- follower

    def _style_series(self, path: str, colour: tuple[int, int, int], name: str) -> None:
        self._style_once(path, colour, rr.SeriesLines(colors=[colour], names=[name], widths=[1.5]))

    @_guarded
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

    @_guarded
    def log_follower_batch(self, robot_id: str, times: Any, diag: Mapping[str, Any]) -> bool:
        """A whole run of one follower at once (batch backend), via ``send_columns``.

        ``times`` (T,) seconds and ``diag[key]`` (T,) arrays; rows are
        thinned by the same ``rate_hz`` gate as :meth:`log_follower`.
        """
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        keep = np.zeros(len(t), dtype=bool)
        for i, ti in enumerate(t):
            keep[i] = math.isfinite(ti) and self._gate.admit((robot_id, "follower"), float(ti))
        self.stats["rate_limited"] += int((~keep).sum())
        t = t[keep]
        if len(t) == 0:
            return False
        rid = self._robot_path(robot_id)
        for group, key, colour, name in FOLLOWER_SERIES:
            if key not in diag:
                continue
            values = np.asarray(diag[key], dtype=np.float64).reshape(-1)[keep]
            path = f"plots/{rid}/{group}/{key}"
            self._style_series(path, colour, name)
            self._send_series(path, t, values)
        return True

    @_guarded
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

    @_guarded
    def send_blueprint(self, blueprint: rrb.BlueprintLike) -> bool:
        """Send (or replace) the viewer layout for this application id."""
        return self._submit(lambda rec: rec.send_blueprint(blueprint), rows=0)

    @_guarded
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


# ------------------------------------------------------------------ blueprint


def _series_view(origin: str, name: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        origin=origin,
        name=name,
        background=rrb.archetypes.PlotBackground(color=[255, 255, 255], show_grid=True),
    )


def default_blueprint(robot_ids: Iterable[str], follower_ids: Iterable[str]) -> rrb.Blueprint:
    """Map and event log on the left, per follower distance and bearing plots on the right.

    The map view's origin is ``/`` (contents ``world/**``) so the y-flip
    logged on ``world`` applies: the map reads x right, y up.
    """
    robots = [str(r) for r in robot_ids]
    followers = [str(f) for f in follower_ids]
    unknown = [f for f in followers if f not in robots]
    if unknown:
        raise ValueError(f"follower_ids: not in robot_ids: {unknown}")
    esc = rr.escape_entity_path_part
    left = rrb.Vertical(
        rrb.Spatial2DView(origin="/", contents=["+ /world/**"], name="map"),
        rrb.TextLogView(origin="/events", name="events"),
        row_shares=[4, 1],
    )
    columns: list[rrb.Container | rrb.View] = []
    for fid in followers:
        base = f"/plots/{esc(fid)}"
        columns.append(
            rrb.Vertical(
                _series_view(f"{base}/distance", f"{fid} distance"),
                _series_view(f"{base}/bearing", f"{fid} bearing"),
                rrb.Tabs(
                    _series_view(f"{base}/velocity", f"{fid} velocity"),
                    _series_view(f"{base}/q", f"{fid} q"),
                ),
                name=fid,
            )
        )
    if not columns:
        return rrb.Blueprint(left, collapse_panels=True)
    grid = rrb.Grid(*columns, grid_columns=min(len(columns), 3))
    return rrb.Blueprint(rrb.Horizontal(left, grid, column_shares=[2, 3]), collapse_panels=True)


# --------------------------------------------------------------- reading back


def _stores(rrd_path: str | Path) -> list[Any]:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd_path))
    return [(reader, entry) for entry in reader.recordings()]


def _strip(path: str) -> str:
    return path[1:] if path.startswith("/") else path


def read_entity_paths(rrd_path: str | Path) -> set[str]:
    """Every entity path in the recordings of an .rrd, without the leading '/'.

    Uses the footer's manifest when present (fast, no chunk data loaded) and
    falls back to streaming chunks for a file whose writer died before
    writing the footer. Recording properties (``__properties``) are left out.
    """
    paths: set[str] = set()
    for reader, entry in _stores(rrd_path):
        try:
            found = reader.store(store=entry).schema().entity_paths()
        except Exception:
            found = {c.entity_path for c in reader.stream(store=entry).to_chunks()}
        paths.update(_strip(p) for p in found if not _strip(p).startswith("__"))
    return paths


def count_rows(rrd_path: str | Path, entity_path: str) -> int:
    """Rows logged at exactly ``entity_path`` (static styling rows excluded)."""
    want = "/" + _strip(entity_path)
    total = 0
    for reader, entry in _stores(rrd_path):
        for chunk in reader.stream(store=entry).to_chunks():
            if chunk.entity_path == want and not chunk.is_static:
                total += chunk.num_rows
    return total


def rerun_cli() -> list[str]:
    """The Rerun CLI of the installed SDK (``rerun`` on PATH, else ``python -m rerun``)."""
    exe = shutil.which("rerun")
    return [exe] if exe else [sys.executable, "-m", "rerun"]


def merge_recordings(
    inputs: Sequence[str | Path], output: str | Path, timeout_s: float = 300.0
) -> Path:
    """Merge the per-process .rrd files of one run into one compacted file.

    ``rerun rrd optimize a.rrd b.rrd -o run.rrd``: rows of the same recording
    id land in one recording, and small chunks written live are compacted
    (about 2.5x smaller than the sum of the inputs, see docs/telemetry.md).
    Raises ``subprocess.CalledProcessError`` with the CLI's stderr on failure.
    """
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [*rerun_cli(), "rrd", "optimize", *map(str, inputs), "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=timeout_s)
    return out


def spawn_viewer(config: TelemetryConfig) -> subprocess.Popen[bytes] | None:
    """Start a Rerun viewer listening where ``config.url`` points (for ``--viewer``).

    Returns the process (the caller owns it and ends it by pid) or None when
    no viewer executable is available. The viewer keeps at most
    ``config.memory_limit`` and drops the oldest data beyond it.
    """
    match = _URL_RE.match(config.url)
    port = match.group(2) if match else "9876"
    try:
        return subprocess.Popen(
            [*rerun_cli(), "--port", port, "--memory-limit", config.memory_limit],
            stdin=subprocess.DEVNULL,
        )
    except OSError as exc:
        log.warning("cannot start the rerun viewer: %s", exc)
        return None


def _synthetic_run(
    out_dir: Path, seconds: float, followers: int, loop_hz: float, real_time: bool
) -> dict[str, float]:
    """Log a synthetic platoon (bridge + one agent per follower) and measure the files.

    Each agent calls every method at ``loop_hz`` like a control loop would;
    the rate limits decide what is written. ``real_time`` paces the loop on
    the wall clock so the SDK's time-based batching behaves as in a real run.
    """
    rid = new_recording_id()
    ids = ["leader"] + [f"f{i}" for i in range(1, followers + 1)]
    bridge = Telemetry(
        TelemetryConfig(sink="file", path=str(out_dir / "bridge.rrd"), recording_id=rid),
        blueprint=default_blueprint(ids, ids[1:]),
    )
    agents = [
        Telemetry(TelemetryConfig(sink="file", path=str(out_dir / f"{i}.rrd"), recording_id=rid))
        for i in ids[1:]
    ]
    bridge.log_world(
        segments=[[[0, -5], [100, -5]], [[0, 5], [100, 5]]],
        discs=[[20, 1, 0.5], [40, -2, 0.8]],
        polygons=[np.array([[60, 0], [62, 0], [61, 2]])],
    )
    rng = np.random.default_rng(0)
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    dt = 1.0 / loop_hz
    tick_us: list[float] = []
    start = time.monotonic()
    for k in range(int(seconds * loop_hz)):
        t = k * dt
        for j, rid_j in enumerate(ids):
            x, y, th = 0.3 * t - 1.0 * j, 0.2 * math.sin(0.1 * t), 0.02 * math.cos(0.1 * t)
            bridge.log_robot_pose(rid_j, t, x, y, th, 0.2, j == 0)
            if j == 0:
                continue
            agent = agents[j - 1]
            tick_start = time.perf_counter()
            ranges = 3.0 + rng.normal(0.0, 0.05, angles.size)
            agent.log_scan(
                rid_j, t, np.c_[x + ranges * np.cos(angles), y + ranges * np.sin(angles)]
            )
            fan = th + np.linspace(-0.6, 0.6, 12)
            agent.log_camera(
                rid_j,
                t,
                np.vstack([[x, y], np.c_[x + 3 * np.cos(fan), y + 3 * np.sin(fan)]]),
                np.array([[x, y], [x + 1.0, y]]),
            )
            rho = 0.5 * math.exp(-t / 10) + 0.05
            e = rho * 0.5 * math.sin(t)
            agent.log_follower(
                rid_j,
                t,
                {
                    "e_d": e,
                    "e_beta": -e,
                    "rho_lo_d": -rho,
                    "rho_hi_d": rho,
                    "rho_lo_b": -rho,
                    "rho_hi_b": rho,
                    "u_d": 0.3,
                    "u": 0.29,
                    "w_d": 0.0,
                    "w": 0.01,
                    "q_in": 0.1,
                    "q_out": 0.2,
                },
            )
            if k % int(30 * loop_hz) == 0:
                agent.log_event(rid_j, t, "synthetic event", "INFO")
            tick_us.append((time.perf_counter() - tick_start) * 1e6)
        if real_time:
            lag = start + (k + 1) * dt - time.monotonic()
            if lag > 0:
                time.sleep(lag)
    for tel in (bridge, *agents):
        tel.close()
    sizes = {p.name: p.stat().st_size for p in out_dir.glob("*.rrd")}
    total = float(sum(sizes.values()))
    merged = merge_recordings(sorted(out_dir.glob("*.rrd")), out_dir / "merged" / "run.rrd")
    merged_bytes = float(merged.stat().st_size)
    return {
        "agent_tick_us_p50": float(np.percentile(tick_us, 50)),
        "agent_tick_us_p99": float(np.percentile(tick_us, 99)),
        "agent_tick_us_max": float(np.max(tick_us)),
        "dropped": float(sum(tel.stats["dropped"] for tel in (bridge, *agents))),
        "errors": float(sum(tel.stats["errors"] for tel in (bridge, *agents))),
        "merged_bytes_per_hour": merged_bytes * 3600.0 / seconds,
        "seconds": seconds,
        "followers": followers,
        "total_bytes": total,
        "bytes_per_hour": total * 3600.0 / seconds,
        "bytes_per_hour_per_follower": total * 3600.0 / seconds / followers,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agent.telemetry.rrd --measure 60``: measure recording size per hour."""
    import argparse
    import json
    import tempfile

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--measure", type=float, default=60.0, help="seconds to log")
    parser.add_argument("--followers", type=int, default=2)
    parser.add_argument("--loop-hz", type=float, default=50.0)
    parser.add_argument("--fast", action="store_true", help="do not pace on the wall clock")
    parser.add_argument("--out", default="", help="keep the .rrd files in this folder")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        result = _synthetic_run(out, args.measure, args.followers, args.loop_hz, not args.fast)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = [
    "FOLLOWER_SERIES",
    "SIM_TIMELINE",
    "WALL_TIMELINE",
    "Telemetry",
    "TelemetryConfig",
    "count_rows",
    "default_blueprint",
    "merge_recordings",
    "new_recording_id",
    "read_entity_paths",
    "rerun_cli",
    "robot_colour",
    "spawn_viewer",
]
