"""Benchmark of platoon-ros2: CPU per robot at 100 Hz and the added latency.

    python -m benchmarks.ros2_bench [--seconds 5] [--robots 1]

Starts ``platoon-ros2`` (rmw_zenoh) as a subprocess on loopback and plays, from this
process, what a robot in simulation sends: a sense message per robot at 100 Hz (odometry
every step, a 360-point scan every 10th), a status at 10 Hz. It prints the subprocess'
CPU time over the measured window (start-up excluded) as a percentage of one core per
robot, and the latency from a status put on the platoon key to its ``q`` on the
rmw_zenoh key (receive stamp in this process, so both hops are included).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _start_ros2(robots: list[str], ep: str) -> subprocess.Popen[bytes]:
    """``platoon-ros2`` for ``robots`` as a subprocess (its own process group, so
    it can be stopped as a whole), connected to this process' listening session."""
    from sim_bridge.paths import CONFIGS

    tmp = Path(tempfile.mkdtemp(prefix="ros2bench-"))
    cfg = yaml.safe_load((CONFIGS / "study_a.yaml").read_text())
    cfg["robot"].update(fleet="bench", id=robots[0])
    cfg["link"] = {"mode": "peer", "listen": [ep]}
    (tmp / "r.yaml").write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-m", "agent.ros2.cli", "--config", str(tmp / "r.yaml")]
    cmd += ["--connect", ep, "--sense", "sim", "--no-teleop"]
    for r in robots:
        cmd += ["--robot", r]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, start_new_session=True)


def _play(
    sense: dict[str, Any],
    status: dict[str, Any],
    robots: list[str],
    pts: np.ndarray,
    t0: float,
    seconds: float,
    sent: dict[int, float],
    lock: threading.Lock,
) -> int:
    """Send what robots in simulation send, for ``seconds``: sense at 100 Hz (a scan
    every 10th step), status at 10 Hz (the first robot's put time kept in ``sent``
    by sequence number), paced from ``t0``. Returns the number of steps."""
    from agent.link.wire import StatusMsg
    from drivers.sim.wire import SenseMsg

    step = 0
    q_seq = 0
    while time.monotonic() - t0 < seconds:
        step += 1
        for r in robots:
            msg = SenseMsg(
                step,
                step * 0.01,
                odom=(0.01 * step, 0.0, 0.0, 0.2, 0.0),
                scan=pts if step % 10 == 0 else None,
            )
            sense[r].put(msg.encode())
        if step % 10 == 0:
            q_seq += 1
            for r in robots:
                st = StatusMsg(r, step, step * 0.01, "follow", 1.0, 0.9, 1.0, 0.1, 0.2, 0.0)
                if r == robots[0]:
                    with lock:
                        sent[q_seq] = time.perf_counter()
                status[r].put(st.encode())
        time.sleep(max(0.0, t0 + step * 0.01 - time.monotonic()))
    return step


def _measure(
    session: Any, proc: subprocess.Popen[bytes], robots: list[str], seconds: float
) -> tuple[int, float, float, list[float]]:
    """Wait until platoon-ros2 listens, then play and measure: (steps, wall s,
    its CPU s over the window, status -> q latencies in s)."""
    from drivers.ros2.rmw import data_key
    from drivers.sim.wire import SimKeys

    lat: list[float] = []
    sent: dict[int, float] = {}
    lock = threading.Lock()
    sim = SimKeys("bench")
    sense = {r: session.declare_publisher(sim.sense(r)) for r in robots}
    status = {r: session.declare_publisher(f"platoon/bench/{r}/status") for r in robots}
    q_key = data_key("rmw_zenoh", f"/bench/{robots[0]}/q", "std_msgs/msg/Float64")

    def on_q(sample) -> None:
        t = time.perf_counter()
        seq = int.from_bytes(sample.attachment.to_bytes()[:8], "little")
        with lock:
            if seq in sent:
                lat.append(t - sent.pop(seq))

    sub = session.declare_subscriber(q_key, on_q)
    deadline = time.monotonic() + 20
    while not sub_matched(status[robots[0]]) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    pts = np.random.default_rng(0).uniform(-5, 5, (360, 2))
    cpu0, t0 = _cpu_s(proc.pid), time.monotonic()
    step = _play(sense, status, robots, pts, t0, seconds, sent, lock)
    wall = time.monotonic() - t0
    cpu = _cpu_s(proc.pid) - cpu0
    sub.undeclare()
    for p in [*sense.values(), *status.values()]:
        p.undeclare()
    return step, wall, cpu, lat


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.ros2_bench")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--robots", type=int, default=1)
    args = ap.parse_args(argv)
    import zenoh

    from sim_bridge.backends.multiproc import free_port

    robots = [f"r{i}" for i in range(args.robots)]
    ep = f"tcp/127.0.0.1:{free_port()}"
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("listen/endpoints", json.dumps([ep]))
    zc.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(zc)
    proc = _start_ros2(robots, ep)
    try:
        step, wall, cpu, lat = _measure(session, proc, robots, args.seconds)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(10)
        session.close()
    rate = step / wall
    per_robot = 100.0 * cpu / wall / len(robots)
    p50 = statistics.median(lat) * 1e3 if lat else math.nan
    p90 = statistics.quantiles(lat, n=10)[-1] * 1e3 if len(lat) > 10 else math.nan
    print(
        f"platoon-ros2, {len(robots)} robot(s), sense at {rate:.0f} Hz for {wall:.1f} s: "
        f"CPU {per_robot:.1f} % of a core per robot; status -> q latency "
        f"p50 {p50:.3f} ms, p90 {p90:.3f} ms ({len(lat)} samples)"
    )
    return 0


def sub_matched(pub) -> bool:
    return bool(pub.matching_status.matching)


if __name__ == "__main__":
    sys.exit(main())
