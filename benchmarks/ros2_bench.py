"""Benchmark of platoon-ros2: added latency against a plain relay, CPU per robot at
100 Hz, and what the agent's odom/scan publication costs a tick.

    python -m benchmarks.ros2_bench --seconds 20 --repeat 3 [--robots 1] [--json out.json]

Starts, side by side on loopback, ``platoon-ros2`` (rmw_zenoh) and a *plain relay*
(a zenoh-python process that subscribes to the same status keys and puts each payload,
unchanged, on another key: the floor of two Zenoh hops and a Python callback). This
process plays what robots in simulation send: a sense message per robot at 100 Hz
(odometry every step, a 360-point scan every 10th) and a status at 10 Hz, and receives
both the ROS 2 ``q`` (rmw_zenoh key, attachment) and the relayed status. Both see the
same messages at the same moments on the same loaded machine, so

- latency: status put -> received here, p50 for each; **added** = p50(platoon-ros2) -
  p50(relay), and the ratio of the two p50s;
- CPU: each subprocess' CPU time over the measured window (start-up excluded), as % of
  one core per robot;

each run printed, then the median over ``--repeat`` runs (the spread between runs on a
loaded machine is larger than what platoon-ros2 adds).

Then, in this process (no subprocess), the tick cost of
:class:`agent.link.robot_data.RobotDataPublisher` (odom at 10 Hz, a 360-ray scan at
10 Hz, on a 100 Hz loop, a subscriber matched) against a follower tick's computation
(``benchmarks.cases.runtime._tick_closure``), both timed right after a 10 ms sleep as
an agent's tick is, the publisher on and off in alternating blocks.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

FLEET = "bench"
Q_TAG = 1e-6
"""A status' q_out is its number times this (q stays in [0, 1] for 10^6 messages)."""


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _open(listen: list[str], connect: list[str]) -> Any:
    import zenoh

    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("listen/endpoints", json.dumps(listen))
    zc.insert_json5("connect/endpoints", json.dumps(connect))
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(zc)


def _start_ros2(robots: list[str], ep: str) -> subprocess.Popen[bytes]:
    """``platoon-ros2`` for ``robots`` as a subprocess (its own process group, so
    it can be stopped as a whole), connected to this process' listening session."""
    from sim_bridge.paths import CONFIGS

    tmp = Path(tempfile.mkdtemp(prefix="ros2bench-"))
    cfg = yaml.safe_load((CONFIGS / "study_a.yaml").read_text())
    cfg["robot"].update(fleet=FLEET, id=robots[0])
    cfg["link"] = {"mode": "peer", "listen": [ep]}
    (tmp / "r.yaml").write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-m", "agent.ros2.cli", "--config", str(tmp / "r.yaml")]
    cmd += ["--connect", ep, "--sense", "sim", "--no-teleop"]
    for r in robots:
        cmd += ["--robot", r]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, start_new_session=True)


def _start_relay(robots: list[str], ep: str) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "benchmarks.ros2_bench", "--relay-child", ep, *robots]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, start_new_session=True)


def relay_child(ep: str, robots: list[str]) -> int:
    """The plain relay: ``platoon/<fleet>/<r>/status`` -> ``relay/<fleet>/<r>/status``,
    payload unchanged, until SIGTERM."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = _open([], [ep])
    keep = []
    for r in robots:
        pub = session.declare_publisher(f"relay/{FLEET}/{r}/status")

        def cb(sample: Any, pub: Any = pub) -> None:
            pub.put(sample.payload.to_bytes())

        keep += [pub, session.declare_subscriber(f"platoon/{FLEET}/{r}/status", cb)]
    stop.wait()
    for e in reversed(keep):
        e.undeclare()
    session.close()
    return 0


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
    by its status number, 1, 2, ...), paced from ``t0``. Returns the number of steps."""
    from agent.link.wire import StatusMsg
    from drivers.sim.wire import SenseMsg

    step = 0
    n_status = 0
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
            n_status += 1
            for r in robots:
                # q_out carries the status number, so its ROS 2 q is matched to this put
                q_out = n_status * Q_TAG
                st = StatusMsg(r, n_status, step * 0.01, "follow", 1.0, q_out, 1.0, 0.1, 0.2, 0.0)
                if r == robots[0]:
                    with lock:
                        sent[n_status] = time.perf_counter()
                status[r].put(st.encode())
        time.sleep(max(0.0, t0 + step * 0.01 - time.monotonic()))
    return step


def _measure(
    session: Any, procs: dict[str, subprocess.Popen[bytes]], robots: list[str], seconds: float
) -> dict[str, Any]:
    """Wait until both subprocesses listen, then play and measure."""
    from agent.link.wire import StatusMsg, decode_status
    from drivers.ros2.rmw import data_key
    from drivers.sim.wire import SimKeys

    lat: dict[str, list[float]] = {"ros2": [], "relay": []}
    sent: dict[int, float] = {}
    lock = threading.Lock()
    sim = SimKeys(FLEET)
    sense = {r: session.declare_publisher(sim.sense(r)) for r in robots}
    status = {r: session.declare_publisher(f"platoon/{FLEET}/{r}/status") for r in robots}
    q_key = data_key("rmw_zenoh", f"/{FLEET}/{robots[0]}/q", "std_msgs/msg/Float64")
    seen: dict[str, int] = {"ros2": 0, "relay": 0}

    def record(kind: str, n: int) -> None:
        t = time.perf_counter()
        with lock:
            seen[kind] += 1
            if n in sent:
                lat[kind].append(t - sent[n])

    def on_q(sample: Any) -> None:
        (q,) = struct.unpack_from("<d", sample.payload.to_bytes(), 4)  # CDR header, f64
        record("ros2", round(q / Q_TAG))

    def on_relay(sample: Any) -> None:
        msg = decode_status(sample.payload.to_bytes())
        if msg is not None:
            record("relay", msg.seq)

    subs = [
        session.declare_subscriber(q_key, on_q),
        session.declare_subscriber(f"relay/{FLEET}/{robots[0]}/status", on_relay),
    ]
    deadline = time.monotonic() + 30
    warm = StatusMsg(robots[0], 1, 0.0, "follow", 1.0, 1.0, 1.0, 0.0, 0.0, 0.0).encode()
    while time.monotonic() < deadline and not (seen["ros2"] and seen["relay"]):
        status[robots[0]].put(warm)  # until both have subscribed and answer
        time.sleep(0.2)
    time.sleep(1.0)
    with lock:
        sent.clear()
        for v in lat.values():
            v.clear()
    pts = np.random.default_rng(0).uniform(-5, 5, (360, 2))
    cpu0 = {k: _cpu_s(p.pid) for k, p in procs.items()}
    t0 = time.monotonic()
    step = _play(sense, status, robots, pts, t0, seconds, sent, lock)
    wall = time.monotonic() - t0
    time.sleep(0.2)  # the last answers
    cpu = {k: _cpu_s(p.pid) - cpu0[k] for k, p in procs.items()}
    for s in subs:
        s.undeclare()
    for p in [*sense.values(), *status.values()]:
        p.undeclare()
    with lock:
        return {"steps": step, "wall_s": wall, "cpu_s": cpu, "lat_s": dict(lat)}


def _pcts(v: list[float]) -> dict[str, float]:
    if not v:
        return {"n": 0, "p50_ms": math.nan, "p90_ms": math.nan}
    p90 = statistics.quantiles(v, n=10)[-1] if len(v) > 10 else math.nan
    return {"n": len(v), "p50_ms": statistics.median(v) * 1e3, "p90_ms": p90 * 1e3}


def tick_cost(block: int = 300, blocks: int = 4) -> dict[str, float]:
    """What the agent's odom/scan publication costs a 100 Hz loop (odom and a 360-ray
    scan at 10 Hz each, subscribers matched): ``publish()`` itself per tick, and the
    follower tick's computation with the publisher on against off (its sender thread
    runs between ticks; does it slow the next tick?), in alternating blocks, each
    call right after a 10 ms sleep as an agent's tick is."""
    from agent.core.keys import FleetKeys
    from agent.link.robot_data import RobotDataPublisher
    from benchmarks.cases.runtime import _tick_closure
    from drivers.base import Odometry, Rays, Scan
    from sim_bridge.backends.multiproc import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    a, b = _open([ep], []), _open([], [ep])
    keys = FleetKeys(FLEET)
    subs = [b.declare_subscriber(keys.odom("r0"), lambda s: None)]
    subs.append(b.declare_subscriber(keys.scan("r0"), lambda s: None))
    pubs = {
        "on": RobotDataPublisher(a, keys, "r0", 10.0, 10.0),
        "off": RobotDataPublisher(a, keys, "r1", 0.0, 0.0),
    }
    tick, _ = _tick_closure()
    ang = np.linspace(0, -2 * math.pi, 360, endpoint=False, dtype=np.float32)
    rays = Rays(ang, np.full(360, 3.0, dtype=np.float32), (0.0, 0.0, 0.0))
    ns = time.perf_counter_ns
    t_pub: dict[str, list[int]] = {"on": [], "off": []}
    t_tick: dict[str, list[int]] = {"on": [], "off": []}
    due: list[bool] = []
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not all(
            bool(p.matching_status.matching) for p in pubs["on"]._pubs
        ):
            time.sleep(0.05)
        i = 0
        for k in range(blocks):
            mode = "off" if k % 2 == 0 else "on"
            pub = pubs[mode]
            for _ in range(block):
                i += 1
                now = i * 0.01
                scan = Scan(0.1 * (i // 10), np.zeros((0, 2)), rays)
                odo = Odometry(now, now, 0.0, 0.0, 0.2, 0.0)
                time.sleep(0.01)
                t = ns()
                tick()
                t_tick[mode].append(ns() - t)
                t = ns()
                pub.publish(now, odo, scan)
                t_pub[mode].append(ns() - t)
                if mode == "on":
                    due.append(i % 10 == 0)
        sent = pubs["on"].counters()
    finally:
        for p in pubs.values():
            p.close()
        for s in subs:
            s.undeclare()
        b.close()
        a.close()
    arr, d = np.array(t_pub["on"]) / 1e3, np.array(due)
    tick_off = float(np.median(t_tick["off"])) / 1e3
    tick_on = float(np.median(t_tick["on"])) / 1e3
    return {
        "tick_median_us_publisher_off": tick_off,
        "tick_median_us_publisher_on": tick_on,
        "tick_on_over_off": tick_on / tick_off,
        "publish_median_us": float(np.median(arr)),
        "publish_mean_us": float(arr.mean()),
        "publish_p99_us": float(np.percentile(arr, 99)),
        "publish_median_us_when_due": float(np.median(arr[d])) if d.any() else math.nan,
        "publish_mean_over_tick": float(arr.mean()) / tick_off,
        "sent_odom": sent["odom"],
        "sent_scan": sent["scan"],
        "superseded": sent["superseded"],
    }


def one_run(robots: list[str], seconds: float) -> dict[str, Any]:
    """One measured window: platoon-ros2 and the relay started, measured, stopped."""
    from sim_bridge.backends.multiproc import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    session = _open([ep], [])
    procs = {"ros2": _start_ros2(robots, ep), "relay": _start_relay(robots, ep)}
    try:
        m = _measure(session, procs, robots, seconds)
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(10)
        session.close()
    ros2, relay = _pcts(m["lat_s"]["ros2"]), _pcts(m["lat_s"]["relay"])
    return {
        "load": os.getloadavg()[0],
        "rate_hz": m["steps"] / m["wall_s"],
        "wall_s": m["wall_s"],
        "ros2": ros2,
        "relay": relay,
        "added_p50_ms": ros2["p50_ms"] - relay["p50_ms"],
        "ratio": ros2["p50_ms"] / relay["p50_ms"] if relay["p50_ms"] else math.nan,
        "cpu_pct_per_robot": {
            k: 100.0 * v / m["wall_s"] / len(robots) for k, v in m["cpu_s"].items()
        },
    }


def _print_run(k: int, r: dict[str, Any], n_robots: int) -> None:
    ros2, relay, cpu = r["ros2"], r["relay"], r["cpu_pct_per_robot"]
    print(
        f"run {k}: {n_robots} robot(s), sense at {r['rate_hz']:.0f} Hz for "
        f"{r['wall_s']:.1f} s, load {r['load']:.1f}:\n"
        f"  status -> ROS 2 q  p50 {ros2['p50_ms']:.3f} ms  p90 {ros2['p90_ms']:.3f} ms"
        f"  (n={ros2['n']})\n"
        f"  plain relay        p50 {relay['p50_ms']:.3f} ms  p90 {relay['p90_ms']:.3f} ms"
        f"  (n={relay['n']})\n"
        f"  added p50 {r['added_p50_ms']:.3f} ms, ratio {r['ratio']:.2f}\n"
        f"  CPU per robot: platoon-ros2 {cpu['ros2']:.1f} %, relay {cpu['relay']:.1f} % "
        "of a core",
        flush=True,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.ros2_bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--seconds", type=float, default=5.0, help="measured window per run (s)")
    ap.add_argument("--robots", type=int, default=1)
    ap.add_argument(
        "--repeat", type=int, default=1, help="runs; the summary is the median over them"
    )
    ap.add_argument("--no-tick-cost", action="store_true", help="skip the in-process tick part")
    ap.add_argument("--json", default=None, help="write the figures here (atomically)")
    ap.add_argument("--relay-child", nargs="+", metavar="ARG", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.relay_child:
        return relay_child(args.relay_child[0], args.relay_child[1:])
    if args.seconds <= 0 or args.robots < 1 or args.repeat < 1:
        print("ros2_bench: --seconds, --robots and --repeat must be positive", file=sys.stderr)
        return 2
    robots = [f"r{i}" for i in range(args.robots)]
    runs = []
    for k in range(1, args.repeat + 1):
        print(f"[ros2_bench] run {k}/{args.repeat}: {args.seconds:.0f} s, {len(robots)} robot(s)")
        runs.append(one_run(robots, args.seconds))
        _print_run(k, runs[-1], len(robots))
    med = {
        "added_p50_ms": statistics.median(r["added_p50_ms"] for r in runs),
        "ratio": statistics.median(r["ratio"] for r in runs),
        "cpu_pct_per_robot": statistics.median(r["cpu_pct_per_robot"]["ros2"] for r in runs),
    }
    print(
        f"median over {len(runs)} run(s): added p50 {med['added_p50_ms']:.3f} ms "
        f"(target < 1 ms), ratio to the relay {med['ratio']:.2f}, CPU "
        f"{med['cpu_pct_per_robot']:.1f} % of a core per robot"
    )
    tc = None
    if not args.no_tick_cost:
        print("[ros2_bench] tick cost of the agent's odom/scan publication ...")
        tc = tick_cost()
        print(
            f"  RobotDataPublisher.publish: median {tc['publish_median_us']:.1f} us/tick, "
            f"{tc['publish_median_us_when_due']:.1f} us when due (hand-off), p99 "
            f"{tc['publish_p99_us']:.1f} us, mean {tc['publish_mean_us']:.1f} us = "
            f"{100 * tc['publish_mean_over_tick']:.1f} % of a follower tick's computation; "
            f"that tick with the publisher on / off: {tc['tick_median_us_publisher_on']:.0f}"
            f" / {tc['tick_median_us_publisher_off']:.0f} us ({tc['tick_on_over_off']:.2f}); "
            f"sent {tc['sent_odom']} odom, {tc['sent_scan']} scans"
        )
    if args.json:
        from agent.core.files import write_json

        write_json(
            args.json,
            {"robots": len(robots), "runs": runs, "median": med, "tick_cost": tc},
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
