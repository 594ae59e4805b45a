"""The tick log (agent/replay): its cost in the control loop, its size per
robot-hour and the speed of a replay.

Inputs: one follower of ``configs/study_a.yaml`` at 100 Hz, a detection and an
odometry reading every tick, a 360-beam scan at 10 Hz with noisy float64
ranges (the worst case for size: not float32-exact, hardly compressible),
q from a follower every tick. Records come from the real ``decide()``.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from agent.core.config import load_robot_config
from agent.replay.replay import replay_segments
from agent.replay.ticklog import TickLog, read_segment, segments_of
from agent.runtime.tick import FollowerQ, Policy, TickInputs, TickRecord, TickState, decide
from benchmarks.cases.common import ROOT, Baseline, Ctx, Result, Target, make_result
from drivers.base import Detection, Odometry, Scan

RATE_HZ = 100.0
BEAMS = 360
SCAN_EVERY = 10  # 10 Hz


def _ticks(n: int, seed: int = 0) -> tuple[Policy, list[tuple[TickInputs, TickRecord]]]:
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
        # interleaved, best of 3: decide() alone, then read + replay, same load
        decide_s, replay_s, read_s = math.inf, math.inf, math.inf
        for _ in range(3):
            t_dec = time.perf_counter()
            for x, _r in ticks:
                decide(policy, x)
            decide_s = min(decide_s, time.perf_counter() - t_dec)
            t_read = time.perf_counter()
            seg = read_segment(path)
            rd = time.perf_counter() - t_read
            res = replay_segments(policy, "f1", [seg])
            assert res.identical and res.ticks == n, res.line()
            if rd + res.wall_s < replay_s:
                replay_s, read_s = rd + res.wall_s, rd
    speed = n / RATE_HZ / replay_s
    dec_med = float(np.median(dec_us))
    base = Baseline("decide", "decide() of the same ticks (the tick's own work)", dec_med, "us")
    raw_scan_mb = BEAMS * 16 * (RATE_HZ / SCAN_EVERY) * 3600 / 1e6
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
            title="tick log: size per robot-hour, 100 Hz, 360-beam float64 scan at 10 Hz",
            unit="MB/h",
            samples=[mb_per_hour],
            baseline=Baseline(
                "raw_scan", "the scan's float64 points alone, raw", raw_scan_mb, "MB/h"
            ),
            ratio_meaning="size over the raw float64 scan points",
            target=Target("<", 50.0, "MB/h", stat="value"),
            value=mb_per_hour,
            extra={"bytes": size, "ticks": n, "bytes_per_tick": size / n},
        ),
        make_result(
            name="replay.speed",
            title="replay: read + decide() + compare, times real time per robot",
            unit="x",
            samples=[speed],
            baseline=Baseline(
                "decide",
                "decide() alone over the same ticks (best of 3, interleaved) would allow",
                n / RATE_HZ / decide_s,
                "x",
            ),
            ratio_meaning="replay speed over the bound decide() alone sets",
            target=Target(">=", 100.0, "x", stat="value"),
            value=speed,
            extra={"read_s": read_s, "replay_s": replay_s, "decide_s": decide_s, "ticks": n},
        ),
    ]
