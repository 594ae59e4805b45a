"""The tick log (agent/replay): its cost in the control loop, its size per
robot-hour and the speed of a replay.

Inputs: one follower of ``configs/study_a.yaml`` at 100 Hz, a detection and an
odometry reading every tick, a 360-beam scan at 10 Hz, q from a follower every
tick. Records come from the real ``decide()``. The scan comes two ways: noisy
float64 ranges (the sim's kind of scan; the worst case for size: not
float32-exact, hardly compressible), and the same ranges and angles as an
RPLIDAR delivers them: encoded by ``protocol.encode_node`` into the device's
bytes, parsed by the driver's ``ScanNodeParser`` and turned into points by its
``nodes_to_points`` (q6 angles, q2 distances: what the log stores as integers).

Every figure has a same-process baseline: the record cost against
``decide()``'s median, the size against the version 1 format (JSON ticks) of
the same ticks, the replay speed against the decoder and compare it replaced
(``read_segment(bulk=False)``: a tick at a time, records as dicts), interleaved,
median of 5. The replay speed is measured in CPU time of the replaying thread
(what one idle core gives; on a loaded machine the wall clock mostly measures
the other processes) and in wall time (in ``extra``).
"""

from __future__ import annotations

import math
import struct
import tempfile
import time
import zlib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from agent.core.config import load_robot_config
from agent.replay.replay import replay_segments
from agent.replay.ticklog import Encoder, TickLog, read_segment, segments_of
from agent.runtime.tick import FollowerQ, Policy, TickInputs, TickRecord, TickState, decide
from benchmarks.cases.common import ROOT, Baseline, Ctx, Result, Target, make_result
from drivers.base import Detection, Odometry, Scan
from drivers.rplidar import protocol as proto
from drivers.rplidar.driver import RplidarConfig, nodes_to_points
from tests.reference.decide_v1 import decide as decide_v1

RATE_HZ = 100.0
BEAMS = 360
SCAN_EVERY = 10  # 10 Hz


def rplidar_scan(stamp: float, ranges_m: np.ndarray, angles_rad: np.ndarray) -> Scan:
    """The scan an RPLIDAR at the body origin delivers for these ranges and
    (body-frame) angles: the device's node bytes (``encode_node``: q6 angle,
    q2 distance) through the driver's parser and ``nodes_to_points``."""
    cw_deg = np.degrees(-angles_rad) % 360.0  # the device's angles grow clockwise
    data = b"".join(
        proto.encode_node(i == 0, 47, float(a), float(r) * 1000.0)
        for i, (a, r) in enumerate(zip(cw_deg, ranges_m, strict=True))
    )
    nodes = proto.ScanNodeParser().feed(data)
    return Scan(stamp, nodes_to_points(nodes, RplidarConfig()))


RPLIDAR_LOG_CONFIG = {"drivers": {"lidar": {"type": "rplidar", "mount_x": 0.0, "mount_y": 0.0}}}
"""The header config a robot with that RPLIDAR records (where the log's
encoder finds the driver's formula and mount)."""


def _ticks(
    n: int, seed: int = 0, lidar: str = "float64"
) -> tuple[Policy, list[tuple[TickInputs, TickRecord]]]:
    """``lidar``: "float64" (noisy float ranges) or "rplidar" (the same ranges as
    the RPLIDAR driver delivers them, :func:`rplidar_scan`)."""
    cfg = load_robot_config(ROOT / "configs" / "study_a.yaml", ["loop.rate_hz=100"])
    policy = Policy.from_config(cfg)
    rng = np.random.default_rng(seed)
    state = TickState.initial(policy)
    ang = -math.pi + 2 * math.pi * np.arange(BEAMS) / BEAMS
    out = []
    scan = None
    dt = 1.0 / RATE_HZ
    for k in range(n):
        t = k * dt
        if k % SCAN_EVERY == 0:
            r = 2.0 + 0.5 * np.sin(3 * ang + 0.01 * k) + rng.normal(0, 0.01, BEAMS)
            if lidar == "rplidar":
                scan = rplidar_scan(t, r, ang)
            else:
                scan = Scan(t, np.column_stack([r * np.cos(ang), r * np.sin(ang)]))
        x = TickInputs(
            now=t,
            state=state,
            motor_connected=True,
            odometry=Odometry(t, 0.3 * t, 0.01 * t, 0.001 * k, 0.3, 0.01),
            estop=False,
            q=FollowerQ(float(0.9 + 0.1 * rng.random()), False, dt),
            q_due=k > 0,
            detection=Detection(t, 1.2 + rng.normal(0, 0.01), rng.normal(0, 0.02)),
            scan=scan,
        )
        rec = decide(policy, x)
        state = rec.state
        out.append((x, rec))
    return policy, out


def _f32_scans(ticks: list[tuple[TickInputs, TickRecord]]) -> list[tuple[TickInputs, TickRecord]]:
    """The same ticks with every scan rounded to float32 (the sim's wire packing:
    what the multi-process backend's agents see); records unchanged (size only)."""
    done: dict[int, Scan] = {}
    out = []
    for x, r in ticks:
        s = x.scan
        if s is not None and id(s) not in done:
            done[id(s)] = Scan(s.stamp, s.points.astype(np.float32).astype(float))
        out.append((replace(x, scan=None if s is None else done[id(s)]), r))
    return out


def _log_bytes(
    directory: Path,
    ticks: list[tuple[TickInputs, TickRecord]],
    config: dict[str, Any] | None = None,
    diag_every: int = 1,
) -> int:
    log = TickLog(directory, "f1", config or {}, threaded=False, diag_every=diag_every)
    for x, r in ticks:
        log.record(x, r)
    log.close()
    (path,) = segments_of(directory)
    return path.stat().st_size


def _v1_bytes(ticks: list[tuple[TickInputs, TickRecord]]) -> int:
    """The same ticks in format version 1 (JSON), deflated and flushed per tick."""
    enc, z = Encoder(), zlib.compressobj(6)
    total = 0
    for k, (x, r) in enumerate(ticks):
        payload = enc.tick(k, 0.0, x, r, keyframe=k == 0)
        frame = struct.pack("<II", len(payload), zlib.crc32(payload)) + payload
        total += len(z.compress(frame)) + len(z.flush(zlib.Z_SYNC_FLUSH))
    return total


def _timed(fn: Any, *args: Any) -> tuple[Any, float, float]:
    """``fn(*args)``, its CPU time on this thread and its wall time (s)."""
    c, w = time.thread_time(), time.perf_counter()
    out = fn(*args)
    return out, time.thread_time() - c, time.perf_counter() - w


def _decide_all(fn: Any, policy: Policy, ticks: list[tuple[TickInputs, TickRecord]]) -> None:
    for x, _ in ticks:
        fn(policy, x)


def replay(ctx: Ctx) -> list[Result]:
    n = ctx.pick(3000, 1000)  # 30 s / 10 s of ticks at 100 Hz
    policy, ticks = _ticks(n)
    ns = time.perf_counter_ns
    # the tick's own work (decide alone: a lower bound of sense + decide + act)
    dec = []
    for x, _ in ticks:
        t0 = ns()
        decide(policy, x)
        dec.append(ns() - t0)
    dec_us = np.asarray(dec) / 1e3
    with tempfile.TemporaryDirectory() as d:
        # cost in the control loop: TickLog.record (hand-off to the writer thread)
        log = TickLog(Path(d) / "a", "f1", {}, queue_size=n + 1)
        rec = []
        for x, r in ticks:
            t0 = ns()
            log.record(x, r)
            rec.append(ns() - t0)
            if len(rec) % 50 == 0:
                time.sleep(0.0005)  # let the writer run, as between real ticks
        log.close()
        rec_us = np.asarray(rec) / 1e3
        # the writer thread's work per tick (encode, deflate, write), inline
        log2 = TickLog(Path(d) / "b", "f1", {}, threaded=False)
        wr = []
        for x, r in ticks:
            t0 = ns()
            log2.record(x, r)
            wr.append(ns() - t0)
        log2.close()
        wr_us = np.asarray(wr) / 1e3
        (path,) = segments_of(Path(d) / "b")
        size = path.stat().st_size
        mb_per_hour = size / n * RATE_HZ * 3600 / 1e6
        size_f32 = _log_bytes(Path(d) / "c", _f32_scans(ticks))
        no_scan = _log_bytes(Path(d) / "e", [(replace(x, scan=None), r) for x, r in ticks])
        v1_size = _v1_bytes(ticks)
        no_diag = _log_bytes(
            Path(d) / "g", [(replace(x, scan=None), replace(r, diag={})) for x, r in ticks]
        )
        _, q_ticks = _ticks(n, lidar="rplidar")
        q_size = _log_bytes(Path(d) / "q", q_ticks, RPLIDAR_LOG_CONFIG)
        q_no_scan = _log_bytes(Path(d) / "q0", [(replace(x, scan=None), r) for x, r in q_ticks])
        q_digest = _log_bytes(Path(d) / "qd", q_ticks, RPLIDAR_LOG_CONFIG, diag_every=100)
        (qd_path,) = segments_of(Path(d) / "qd")
        (q_path,) = segments_of(Path(d) / "q")
        # interleaved, median of 5: decide() alone (this one and the one it
        # replaced), then read + replay with the bulk decoder and with the
        # decoder it replaced, in CPU time and wall time
        runs: dict[str, list[tuple[float, float]]] = {}

        def run(name: str, fn: Any, *args: Any) -> Any:
            out, cpu, wall = _timed(fn, *args)
            runs.setdefault(name, []).append((cpu, wall))
            return out

        def read_replay(p: Path, bulk: bool) -> Any:
            seg = read_segment(p, bulk)
            return replay_segments(policy, "f1", [seg], False)  # as the CLI, no --plot

        for _ in range(5):
            run("decide", _decide_all, decide, policy, ticks)
            run("decide_v1", _decide_all, decide_v1, policy, ticks)
            run("read", read_segment, path)
            run("read_old", read_segment, path, False)
            for name, p, bulk in (
                ("replay", path, True),
                ("replay_old", path, False),
                ("replay_rplidar", q_path, True),
                ("replay_rplidar_digest", qd_path, True),
            ):
                res = run(name, read_replay, p, bulk)
                assert res.identical and res.ticks == n, res.line()

        def med(name: str, i: int = 0) -> float:
            return float(np.median([r[i] for r in runs[name]]))

        replay_s, replay_wall = med("replay"), med("replay", 1)
        decide_s, decide_v1_s, read_s = med("decide"), med("decide_v1"), med("read")
    speed = n / RATE_HZ / replay_s
    dec_med = float(np.median(dec_us))
    base = Baseline("decide", "decide() of the same ticks (the tick's own work)", dec_med, "us")
    per_h = RATE_HZ * 3600 / 1e6 / n
    return [
        make_result(
            name="ticklog.record",
            title="tick log: cost in the control loop per tick (record(): queue hand-off)",
            unit="us",
            samples=rec_us,
            baseline=base,
            ratio_meaning="share of decide()'s median (target < 5 % of the tick's median)",
            target=Target("<", 0.05, "", stat="ratio"),
            extra={"ticks": n, "queue_dropped": log.stats.dropped},
        ),
        make_result(
            name="ticklog.writer",
            title="tick log: writer thread's work per tick (encode, deflate, write)",
            unit="us",
            samples=wr_us,
            baseline=base,
            ratio_meaning="share of decide()'s median (CPU on the writer thread, not the loop)",
        ),
        make_result(
            name="ticklog.size",
            title="tick log: size per robot-hour, 100 Hz, 360-beam noisy float64 scan at 10 Hz",
            unit="MB/h",
            samples=[mb_per_hour],
            baseline=Baseline(
                "v1", "the same ticks in format version 1 (JSON ticks)", v1_size * per_h, "MB/h"
            ),
            ratio_meaning="size over format version 1's",
            target=Target("<", 50.0, "MB/h", stat="value"),
            value=mb_per_hour,
            extra={
                "bytes": size,
                "ticks": n,
                "bytes_per_tick": size / n,
                "scan_mb_per_hour": (size - no_scan) * per_h,
                "rest_mb_per_hour": no_scan * per_h,
                "rest_without_diagnostics_mb_per_hour": no_diag * per_h,
                "raw_scan_mb_per_hour": BEAMS * 16 * (RATE_HZ / SCAN_EVERY) * 3600 / 1e6,
            },
        ),
        make_result(
            name="ticklog.size_f32",
            title="tick log: the same with float32-exact scans (the sim's wire packing)",
            unit="MB/h",
            samples=[size_f32 * per_h],
            baseline=Baseline("f64", "the same ticks with the float64 scan", mb_per_hour, "MB/h"),
            ratio_meaning="size over the float64-scan log's",
            target=Target("<", 50.0, "MB/h", stat="value"),
            value=size_f32 * per_h,
            extra={"bytes": size_f32, "ticks": n},
        ),
        make_result(
            name="ticklog.size_rplidar",
            title="tick log: the same with the scan as the RPLIDAR driver delivers it (q6/q2)",
            unit="MB/h",
            samples=[q_size * per_h],
            baseline=Baseline("f64", "the same ticks with the float64 scan", mb_per_hour, "MB/h"),
            ratio_meaning="size over the float64-scan log's",
            target=Target("<", 50.0, "MB/h", stat="value"),
            value=q_size * per_h,
            extra={
                "bytes": q_size,
                "ticks": n,
                "scan_mb_per_hour": (q_size - q_no_scan) * per_h,
                "rest_mb_per_hour": q_no_scan * per_h,
                "bytes_per_scan": (q_size - q_no_scan) / (n / SCAN_EVERY),
            },
        ),
        make_result(
            name="ticklog.size_rplidar_digest",
            title="tick log: RPLIDAR scan, diagnostics in full every 100th tick (diag_every: 100)",
            unit="MB/h",
            samples=[q_digest * per_h],
            baseline=Baseline(
                "rplidar", "the same ticks, diagnostics on every tick", q_size * per_h, "MB/h"
            ),
            ratio_meaning="size over the log with every tick's diagnostics",
            target=Target("<", 50.0, "MB/h", stat="value"),
            value=q_digest * per_h,
            extra={"bytes": q_digest, "ticks": n},
        ),
        make_result(
            name="replay.speed",
            title="replay: read + decide() + compare, times real time per robot (CPU, median of 5)",
            unit="x",
            samples=[n / RATE_HZ / c for c, _ in runs["replay"]],
            baseline=Baseline(
                "old_decoder",
                "the same replay with the decoder and compare it replaced (median of 5, CPU)",
                n / RATE_HZ / med("replay_old"),
                "x",
            ),
            ratio_meaning="replay speed over the replaced decoder's",
            target=Target(">=", 100.0, "x", stat="value"),
            value=speed,
            extra={
                "read_us_per_tick": read_s / n * 1e6,
                "read_old_us_per_tick": med("read_old") / n * 1e6,
                "replay_s": replay_s,
                "decide_s": decide_s,
                "decide_v1_s": decide_v1_s,
                "decide_alone_x": n / RATE_HZ / decide_s,
                "decide_v1_alone_x": n / RATE_HZ / decide_v1_s,
                "wall_x": n / RATE_HZ / replay_wall,
                "old_decoder_wall_x": n / RATE_HZ / med("replay_old", 1),
                "rplidar_log_x": n / RATE_HZ / med("replay_rplidar"),
                "rplidar_log_wall_x": n / RATE_HZ / med("replay_rplidar", 1),
                "rplidar_digest_log_x": n / RATE_HZ / med("replay_rplidar_digest"),
                "ticks": n,
            },
        ),
    ]
