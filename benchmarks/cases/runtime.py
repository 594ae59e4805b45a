"""Runtime benchmarks: the on-board stack as separate OS processes (issue 3).

Slow (each starts real processes); ``--quick`` leaves them out of a full run
and shortens them when named with ``--only``. Every process here is started
with :mod:`subprocess` (never a fork after ``zenoh.open``), ends by itself
(bounded message counts, scenario durations), and is only ever terminated by
its own PID if it overruns its timeout.

* ``runtime_q_latency``: q from one agent process to another (two processes,
  one Zenoh session each, TCP loopback), beside a plain zenoh-python ping of
  the same payload size between the same two processes and sessions, in
  alternating rounds (:mod:`benchmarks.cases.q_peer`).
* ``runtime_tick``: an agent's measurement-to-command time, from the agents'
  ``--stats-out`` (``tick_latency_ms``: from the start of a tick, i.e. right
  after the sense message was taken, to the motor command sent) of a
  ``platoon-sim`` run on ``short.yaml``, without and with telemetry. Baseline:
  the tick's computation alone (perception geometry + the scalar ``apc_step``
  + guard), timed in this process on a 360-beam scan.
* ``runtime_lockstep``: the lockstep multi-process simulator on study_a
  (30 s), and its growth over N = 3..20 robots on straight obstacle-free
  columns. Baseline: the in-process ``BatchSim`` on the same scenario in the
  same run (same world, same law), so the ratio is the price of distribution.
  While it runs, /proc gives each process's CPU time per thread over a window
  of whole progress intervals (:mod:`benchmarks.cases.procwatch`), which
  splits a step's wall time into bridge, agents, Zenoh threads and what the
  other workers on the machine took.
* ``runtime_memory``: each agent process's peak resident set (``VmHWM``)
  during the ``runtime_tick`` runs (shared when both run), without and with
  telemetry. Baseline: a bare Python process that imports numpy and zenoh and
  opens one session.
"""

from __future__ import annotations

import contextlib
import json
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.cases import procwatch
from benchmarks.cases.common import (
    ROOT,
    Baseline,
    Ctx,
    Result,
    Target,
    loadavg,
    make_result,
    time_each,
)

PY = sys.executable
SHORT = ROOT / "configs" / "scenarios" / "short.yaml"
STUDY_A = ROOT / "configs" / "scenarios" / "study_a.yaml"
ROBOT_CONFIG = ROOT / "configs" / "study_a.yaml"
_PROGRESS = re.compile(r"\] t =\s*([0-9.]+) /")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _end(proc: subprocess.Popen, grace: float = 5.0) -> None:
    """End one process WE started, by its own PID, if it is still running."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# -- q from one agent process to another ------------------------------------


def _pct(v: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(v), p))


def _q_rounds(recv: dict, sent: dict, n: int) -> list[dict[str, Any]]:
    """Per round: q and ping one-way latencies (us) and how many arrived."""
    rounds = []
    q_by_seq = {seq: (rx - tx) * 1e6 for seq, tx, rx in recv["q"]}
    for r in sent["rounds"]:
        first = r["q_first_seq"]
        q = [q_by_seq[s] for s in range(first, first + n) if s in q_by_seq]
        ping = [(t - s) * 1e6 for rnd, _i, s, t, _len in recv["ping"] if rnd == r["round"]]
        row: dict[str, Any] = {
            "round": r["round"],
            "q_received": len(q),
            "ping_received": len(ping),
        }
        for name, vals in (("q", q), ("ping", ping)):
            if vals:
                row[f"{name}_p50_us"] = _pct(vals, 50)
                row[f"{name}_p90_us"] = _pct(vals, 90)
                row[f"{name}_p99_us"] = _pct(vals, 99)
        rounds.append(row)
    return rounds


def measure_q_two_processes(rounds: int, n: int, period: float = 0.004) -> dict[str, Any]:
    """Start the receiver and the sender processes; return their merged results."""
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="platoon-qlat-") as tmp:
        r_out, s_out = Path(tmp) / "recv.json", Path(tmp) / "send.json"
        budget = 30.0 + 2 * rounds * n * period * 1.5
        base = [PY, "-m", "benchmarks.cases.q_peer"]
        recv = subprocess.Popen(
            [*base, "recv", "--listen", ep, "--out", str(r_out), "--timeout", str(budget)],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        send = None
        try:
            time.sleep(0.3)  # the receiver listens first (the sender retries anyway)
            send = subprocess.Popen(
                [
                    *base,
                    *("send", "--connect", ep, "--out", str(s_out)),
                    *("--rounds", str(rounds), "--n", str(n), "--period", str(period)),
                ],
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            _, s_err = send.communicate(timeout=budget + 15)
            _, r_err = recv.communicate(timeout=20)
        finally:
            for p in (send, recv):
                if p is not None:
                    _end(p)
        if send.returncode or recv.returncode:
            raise RuntimeError(
                f"q peers failed: send {send.returncode} {s_err[-400:]} / "
                f"recv {recv.returncode} {r_err[-400:]}"
            )
        sent = json.loads(s_out.read_text())
        got = json.loads(r_out.read_text())
    if not sent.get("matched"):
        raise RuntimeError("the two q processes never matched")
    return {"rounds": _q_rounds(got, sent, n), "payload_bytes": sent["q_payload_bytes"]}


def codec_after_sleep_us(samples: int, sleep_s: float = 0.004) -> dict[str, float]:
    """Median us of the work the q path adds over the plain ping before its stamps:
    ``QMsg.encode`` (sender, between send stamp and put) and ``decode_q``
    (receiver, before the receive stamp), each right after a sleep of the
    benchmark's send period (see :func:`after_sleep_ns`) and in a hot loop."""
    from agent.link.wire import QMsg, decode_q

    payload = QMsg("foll", 1, 1.0, 0.5).encode()
    seq = iter(range(1, 10**9))

    def enc() -> object:
        return QMsg("foll", next(seq), 1.0, 0.5).encode()

    def dec() -> object:
        return decode_q(payload)

    out = {}
    for name, fn in (("encode", enc), ("decode", dec)):
        out[f"{name}_after_sleep_us"] = float(np.median(after_sleep_ns(fn, samples, sleep_s))) / 1e3
        out[f"{name}_hot_us"] = float(np.median(time_each(fn, 2000, 100))) / 1e3
    return out


def runtime_q_latency(ctx: Ctx) -> list[Result]:
    """Target: q latency (median and p99) < 1.5x the plain ping's, across processes."""
    rounds, n = ctx.pick(8, 2), ctx.pick(300, 100)
    la0 = loadavg()
    m = measure_q_two_processes(rounds, n)
    codec = codec_after_sleep_us(ctx.pick(300, 40))
    rows = [r for r in m["rounds"] if "q_p50_us" in r and "ping_p50_us" in r]
    if not rows:
        raise RuntimeError(f"no round delivered both paths: {m['rounds']}")
    results = []
    for stat in ("p50", "p99"):
        ratios = [r[f"q_{stat}_us"] / r[f"ping_{stat}_us"] for r in rows]
        q_med = statistics.median(r[f"q_{stat}_us"] for r in rows)
        p_med = statistics.median(r[f"ping_{stat}_us"] for r in rows)
        res = make_result(
            name=f"runtime.q_latency.{stat}",
            title=(
                f"q one-way latency between two agent processes, {stat} "
                f"(median over {len(rows)} round(s) of {n})"
            ),
            unit="us",
            samples=[q_med],
            baseline=Baseline(
                "zenoh_plain_ping_2proc",
                f"plain zenoh put -> callback between the same two processes and sessions, "
                f"{m['payload_bytes']} B, express, {stat}, alternating rounds",
                p_med,
                "us",
            ),
            ratio_meaning=f"q {stat} over plain-ping {stat}, median of per-round ratios",
            ratio=float(statistics.median(ratios)),
            target=Target("<", 1.5, "x plain ping", stat="ratio"),
            extra={
                "rounds": m["rounds"],
                "per_round_ratio": ratios,
                "ratio_of_round_medians": q_med / p_med,
                "messages_per_round": n,
                "period_ms": 4.0,
                "payload_bytes": m["payload_bytes"],
                "q_received": sum(r["q_received"] for r in m["rounds"]),
                "ping_received": sum(r["ping_received"] for r in m["rounds"]),
                "sent_per_path": rounds * n,
                "loadavg_before": la0,
                "loadavg_after": loadavg(),
                "codec_us": codec,
                "headline": f"{q_med:.0f} vs {p_med:.0f} us (2 processes)",
            },
        )
        if stat == "p50":
            res.p90 = statistics.median(r["q_p90_us"] for r in rows)
            res.p99 = statistics.median(r["q_p99_us"] for r in rows)
        results.append(res)
    return results


# -- platoon-sim runs ---------------------------------------------------------


@dataclass
class SimRun:
    """One ``platoon-sim`` multi-process run, watched from outside."""

    cmd: list[str]
    summary: dict[str, Any]
    hwm_kb: dict[str, int]
    rss_kb: dict[str, int]
    window: dict[str, Any] | None
    """CPU per process / thread group between the first and last progress line."""
    window_sim_s: float | None
    wall_total_s: float
    loadavg_before: list[float]
    loadavg_after: list[float]
    progress: list[tuple[float, float]] = field(default_factory=list)

    @property
    def agents(self) -> list[str]:
        return [k for k in self.summary.get("robots", []) if k in self.hwm_kb]


def run_sim(
    scenario: Path,
    out: Path,
    record: bool,
    duration: float | None = None,
    timeout: float = 600.0,
) -> SimRun:
    """Run ``platoon-sim`` (multi-process backend) and watch its processes.

    Not ``--quiet``: the bridge's progress lines (one per 5 s of sim time)
    mark a window of whole steps, so start-up (imports, handshake) stays out
    of the CPU profile. The pids come from ``OUT/pids.json``.
    """
    cmd = [PY, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--out", str(out)]
    if not record:
        cmd.append("--no-record")
    if duration is not None:
        cmd += ["--duration", f"{duration:g}"]
    la0 = loadavg()
    t0 = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    err = open(out / "platoon-sim.err", "w")  # noqa: SIM115 (closed below)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
    watcher: procwatch.Watcher | None = None
    marks: list[tuple[float, procwatch.Snapshot]] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            m = _PROGRESS.search(line)
            if m and ready.is_set() and watcher is not None:
                marks.append((float(m.group(1)), watcher.snapshot()))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        pids_file = out / "pids.json"
        deadline = time.monotonic() + 60.0
        while not pids_file.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        with contextlib.suppress(OSError, ValueError):
            time.sleep(0.05)  # written in one call; let it land
            pids = {"sim": proc.pid, **json.loads(pids_file.read_text())}
            watcher = procwatch.Watcher(pids).start()
            ready.set()
        proc.wait(timeout=timeout)
    finally:
        _end(proc)
        err.close()
        reader.join(timeout=5.0)
        if watcher is not None:
            watcher.stop()
    summary_path = out / "summary.json"
    if not summary_path.exists():
        raise RuntimeError(f"platoon-sim wrote no summary (exit {proc.returncode}): {cmd}")
    summary = json.loads(summary_path.read_text())
    window = sim_s = None
    if len(marks) >= 2:
        (t_a, a), (t_b, b) = marks[0], marks[-1]
        window, sim_s = procwatch.cpu_between(a, b), t_b - t_a
    return SimRun(
        cmd=cmd,
        summary=summary,
        hwm_kb=dict(watcher.hwm_kb) if watcher else {},
        rss_kb=dict(watcher.rss_kb) if watcher else {},
        window=window,
        window_sim_s=sim_s,
        wall_total_s=time.monotonic() - t0,
        loadavg_before=la0,
        loadavg_after=loadavg(),
        progress=[(t, s.wall) for t, s in marks],
    )


def step_profile(run: SimRun, dt: float) -> dict[str, Any] | None:
    """Where a lockstep step's wall time goes, from the CPU window of ``run``.

    Per simulated step (ms): wall; CPU of the bridge, of the agents (sum and
    the busiest), of ``platoon-sim`` itself; our total against the 2 cores'
    capacity in the same wall time; and the CPU the machine spent on everything
    else (other workers). Thread groups split each process's CPU into Python's
    main thread (the process name) and Zenoh's runtime threads.
    """
    w = run.window
    if not w or not run.window_sim_s:
        return None
    steps = run.window_sim_s / dt
    per = {k: v / steps * 1e3 for k, v in w["per_process_s"].items()}
    agents = [k for k in per if k not in ("sim", "bridge")]
    ours = sum(per.values())
    machine = w["machine_busy_s"] / steps * 1e3
    capacity = w["machine_capacity_s"] / steps * 1e3
    groups: dict[str, float] = {}
    for label, g in w["per_thread_group_s"].items():
        role = "bridge" if label == "bridge" else ("sim" if label == "sim" else "agent")
        for name, sec in g.items():
            key = f"{role}:{name}"
            groups[key] = groups.get(key, 0.0) + sec / steps * 1e3
    wall = w["wall_s"] / steps * 1e3
    return {
        "window_sim_s": run.window_sim_s,
        "window_steps": round(steps),
        "wall_ms_per_step": wall,
        "bridge_cpu_ms_per_step": per.get("bridge", 0.0),
        "agents_cpu_ms_per_step": sum(per[a] for a in agents),
        "agent_cpu_ms_per_step_max": max((per[a] for a in agents), default=0.0),
        "agent_cpu_ms_per_step_mean": (sum(per[a] for a in agents) / len(agents))
        if agents
        else 0.0,
        "sim_parent_cpu_ms_per_step": per.get("sim", 0.0),
        "ours_cpu_ms_per_step": ours,
        "machine_busy_ms_per_step": machine,
        "machine_capacity_ms_per_step": capacity,
        "others_cpu_ms_per_step": machine - ours,
        "ours_share_of_capacity": ours / capacity if capacity else None,
        "machine_busy_share": machine / capacity if capacity else None,
        "thread_groups_ms_per_step": dict(sorted(groups.items(), key=lambda kv: -kv[1])),
    }


# -- the tick ----------------------------------------------------------------


def _tick_closure():
    """A follower tick's computation without any I/O: range and bearing, motion
    compensation and obstacle distances on a 360-beam scan, the scalar
    ``apc_step``, the diag floats and the guard, as
    ``agent.runtime.tick.decide`` calls them (driver reads, staleness checks
    and the two Zenoh puts left out)."""
    from agent.control.apc import SCALAR, ApcInput, ApcParams, ApcState, apc_step
    from agent.control.guard import Guard
    from agent.control.perception import compensate_motion, obstacle_distances, range_bearing
    from benchmarks.cases.control import synthetic_scan

    pts, pred = synthetic_scan(360)
    pts = pts[np.isfinite(pts[:, 0])]  # a real scan carries only the echoes
    p = ApcParams()
    st = ApcState.initial_scalar(p)
    guard = Guard(0.5, 0.56)
    then, cur = np.array([0.0, 0.0, 0.0]), np.array([0.01, 0.0, 0.005])

    def tick() -> object:
        rel = pred
        d, beta = (float(v) for v in range_bearing(rel))
        q = compensate_motion(pts, then, cur)
        d_l, d_r, d_wl, d_wr = obstacle_distances(q, rel, 0.35)
        x = ApcInput(*(float(v) for v in (d, beta, d_l, d_r, d_wl, d_wr, 0.9)))
        out = apc_step(p, st, x, 0.01, SCALAR)
        diag = {k: float(v) for k, v in out.diag.items()}
        return guard.filter(out.u, out.w, ()), diag

    return tick, f"{len(pts)} echoes"


def after_sleep_ns(fn, samples: int, sleep_s: float) -> np.ndarray:
    """Per-call ns of ``fn`` when each call comes right after a ``sleep_s`` sleep.

    Why: an agent's tick (and each q put) runs right after its thread woke up
    from waiting for the next step. On this loaded VM the first ~0.1 ms of
    Python after a wake-up runs several times slower than the same code in a
    hot loop (measured: the tick's computation 0.10 ms hot, 0.25 ms after a
    1 ms sleep, 0.56 ms after 10 ms; after a 10 ms busy spin 0.15 ms). A hot
    loop would therefore flatter the baseline; this times the same condition
    the agent is in.
    """
    for _ in range(20):
        fn()
    out = np.empty(samples)
    ns = time.perf_counter_ns
    for i in range(samples):
        time.sleep(sleep_s)
        t0 = ns()
        fn()
        out[i] = ns() - t0
    return out


def _tick_result(name: str, label: str, run: SimRun, floor_ms: float, floor_desc: str) -> Result:
    """One row from the agents' stats (they report median and p99 per agent)."""
    agents = run.summary.get("agents", {})
    lat = {k: v["tick_latency_ms"] for k, v in agents.items() if v.get("tick_latency_ms")}
    if not lat:
        raise RuntimeError(f"no agent stats in {run.cmd}")
    med = statistics.median(v["median"] for v in lat.values())
    worst = max(lat, key=lambda k: lat[k]["p99"])
    p99 = lat[worst]["p99"]
    robots = run.summary.get("robots", list(lat))
    last = robots[-1] if robots else None
    res = make_result(
        name=name,
        title=f"agent tick (measurement -> motor command), short.yaml, {label}",
        unit="ms",
        samples=[med],
        baseline=Baseline(
            "tick_compute_after_10ms_sleep",
            "the follower tick's computation alone in this process (perception + scalar "
            f"apc_step + guard, 360-beam scan, {floor_desc}), each call right after a 10 ms "
            "sleep as in a 100 Hz loop, median",
            floor_ms,
            "ms",
        ),
        ratio_meaning=(
            "median over agents of their median tick over the same computation after a "
            "10 ms sleep (1.0: the agent adds nothing to its computation)"
        ),
        target=Target("<", 2.0, "ms", stat="p99"),
        extra={
            "per_agent_ms": lat,
            "worst_p99_agent": worst,
            "last_follower": last,
            "last_follower_p99_ms": lat.get(last, {}).get("p99") if last else None,
            "ticks": {k: v.get("ticks") for k, v in agents.items()},
            "q_waits_missed": {k: v.get("q_waits_missed") for k, v in agents.items()},
            "realtime_factor": run.summary.get("realtime_factor"),
            "sim_time": run.summary["fleet"].get("sim_time"),
            "wall_time": run.summary["fleet"].get("wall_time"),
            "passed": run.summary["fleet"].get("passed"),
            "loadavg_before": run.loadavg_before,
            "loadavg_after": run.loadavg_after,
            "p99_over_floor": p99 / floor_ms,
            "headline": f"p99 {p99:.2f} ms (worst agent {worst})",
        },
    )
    res.p99 = p99
    res.target_stat_value = p99
    return res


_RUNS: dict[tuple[bool, bool], SimRun] = {}
"""The short.yaml runs (record?, quick?), shared by runtime_tick and runtime_memory."""


def short_run(record: bool, quick: bool) -> SimRun:
    key = (record, quick)
    if key not in _RUNS:
        with tempfile.TemporaryDirectory(prefix="platoon-rt-") as tmp:
            _RUNS[key] = run_sim(SHORT, Path(tmp) / "run", record, 8.0 if quick else None)
    return _RUNS[key]


def runtime_tick(ctx: Ctx) -> list[Result]:
    """Target: an agent's measurement-to-command p99 < 2 ms (short.yaml, 3 agents)."""
    tick, desc = _tick_closure()
    hot_ns = time_each(tick, samples=ctx.pick(400, 60), warmup=50)
    cold_ns = after_sleep_ns(tick, ctx.pick(300, 40), 0.01)
    floor_ms = float(np.median(cold_ns)) / 1e6
    floors = {
        "compute_hot_loop_median_ms": float(np.median(hot_ns)) / 1e6,
        "compute_hot_loop_p99_ms": float(np.percentile(hot_ns, 99)) / 1e6,
        "compute_after_10ms_sleep_median_ms": floor_ms,
        "compute_after_10ms_sleep_p99_ms": float(np.percentile(cold_ns, 99)) / 1e6,
    }
    out = []
    for record, label in ((False, "no telemetry (--no-record)"), (True, "telemetry to .rrd")):
        run = short_run(record, ctx.quick)
        name = "runtime.tick." + ("telemetry" if record else "no_telemetry")
        res = _tick_result(name, label, run, floor_ms, desc)
        res.extra.update(floors)
        out.append(res)
    return out


# -- memory ------------------------------------------------------------------

_FLOOR_SCRIPT = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
def hwm():
    for line in open('/proc/self/status'):
        if line.startswith('VmHWM:'):
            return int(line.split()[1])
import numpy, zenoh
from agent.link.link import LinkConfig, make_zenoh_config
s = zenoh.open(make_zenoh_config(LinkConfig(listen=['tcp/127.0.0.1:0'])))
a = hwm()
s.close()
import rerun
print(json.dumps({'numpy_zenoh_session_kb': a, 'plus_rerun_import_kb': hwm()}))
"""


def memory_floor() -> dict[str, int]:
    """VmHWM of a bare Python process with numpy, zenoh and one open session
    (then after importing rerun too): what any agent pays before our code."""
    out = subprocess.run(
        [PY, "-c", _FLOOR_SCRIPT, str(ROOT)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _memory_result(name: str, label: str, run: SimRun, floor: dict[str, int]) -> Result:
    agents = run.agents
    if not agents:
        raise RuntimeError("no agent process was sampled")
    mb = {a: run.hwm_kb[a] / 1024 for a in agents}
    worst = max(mb, key=mb.get)
    base_mb = floor["numpy_zenoh_session_kb"] / 1024
    return make_result(
        name=name,
        title=f"peak resident memory (VmHWM) of one agent process, short.yaml, {label}",
        unit="MB",
        samples=list(mb.values()),
        baseline=Baseline(
            "python_numpy_zenoh_session",
            "VmHWM of a bare Python process: numpy + zenoh imported, one session open",
            base_mb,
            "MB",
        ),
        ratio_meaning="median agent peak over the bare numpy+zenoh process",
        target=Target("<", 180.0, "MB", stat="value"),
        value=mb[worst],
        extra={
            "per_agent_mb": mb,
            "max_agent_mb": mb[worst],
            "max_agent": worst,
            "bridge_mb": run.hwm_kb.get("bridge", 0) / 1024,
            "floor_plus_rerun_import_mb": floor["plus_rerun_import_kb"] / 1024,
            "max_rss_sampled_mb": {a: run.rss_kb.get(a, 0) / 1024 for a in agents},
            "headline": f"max {mb[worst]:.0f} MB ({worst})",
        },
    )


def runtime_memory(ctx: Ctx) -> list[Result]:
    """Target: one agent process < 180 MB peak (VmHWM), max over agents."""
    floor = memory_floor()
    return [
        _memory_result(
            "runtime.memory.no_telemetry", "no telemetry", short_run(False, ctx.quick), floor
        ),
        _memory_result(
            "runtime.memory.telemetry", "telemetry to .rrd", short_run(True, ctx.quick), floor
        ),
    ]


# -- lockstep speed and growth -------------------------------------------------


def column_scenario(n: int, directory: Path, duration: float) -> Path:
    """A straight obstacle-free column of ``n`` robots 1 m apart (the shipped
    study_a robot, d_des = 1 m, so followers start on their set point), the
    leader's waypoint far ahead, so no run ends early."""
    import yaml

    data = {
        "name": f"column_{n}",
        "description": f"benchmark: {n} robots in a straight column, no obstacles",
        "robot_config": str(ROBOT_CONFIG),
        "duration": float(duration),
        "dt": 0.01,
        "seed": 1,
        "world": {},
        "robots": [{"id": f"r{i}", "pose": [-1.0 * i, 0.0, 0.0]} for i in range(n)],
        "leader": {"waypoints": [[n + 200.0, 0.0]]},
    }
    path = directory / f"column_{n}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def batchsim_step_ms(scenario: Path, steps: int) -> float:
    """Median over LiDAR cycles of the in-process BatchSim's time per step
    on the same scenario (the baseline of the lockstep rows)."""
    from sim_bridge.backends.inprocess import BatchSim
    from sim_bridge.scenario import load_scenario

    sim = BatchSim(load_scenario(scenario))
    every = 10
    for _ in range(2 * every):
        sim.step()
    cycles = []
    for _ in range(max(1, steps // every)):
        t0 = time.perf_counter_ns()
        for _ in range(every):
            sim.step()
        cycles.append((time.perf_counter_ns() - t0) / every)
    return float(np.median(cycles)) / 1e6


def _lockstep_extra(run: SimRun, dt: float) -> dict[str, Any]:
    fl = run.summary["fleet"]
    agents = run.summary.get("agents", {})
    return {
        "sim_time": fl.get("sim_time"),
        "wall_time": fl.get("wall_time"),
        "steps": fl.get("steps"),
        "realtime_factor": (fl["sim_time"] / fl["wall_time"]) if fl.get("wall_time") else None,
        "wall_time_total_incl_startup": run.summary.get("wall_time_total"),
        "lockstep_misses": run.summary.get("lockstep_misses"),
        "q_waits_missed": {k: v.get("q_waits_missed") for k, v in agents.items()},
        "tick_latency_ms": {k: v.get("tick_latency_ms") for k, v in agents.items()},
        "agent_peak_mb_max": max(
            (v / 1024 for k, v in run.hwm_kb.items() if k not in ("sim", "bridge")), default=None
        ),
        "profile": step_profile(run, dt),
        "loadavg_before": run.loadavg_before,
        "loadavg_after": run.loadavg_after,
        "passed": fl.get("passed"),
    }


def runtime_lockstep(ctx: Ctx) -> list[Result]:
    """Targets: study_a >= 5x real time; growth 3 -> 20 robots reported."""
    results = []
    dur = 6.0 if ctx.quick else 30.0
    with tempfile.TemporaryDirectory(prefix="platoon-ls-") as tmp:
        tmpd = Path(tmp)
        base_ms = batchsim_step_ms(STUDY_A, ctx.pick(500, 100))
        run = run_sim(STUDY_A, tmpd / "study_a", record=False, duration=dur)
        ex = _lockstep_extra(run, 0.01)
        rtf = ex["realtime_factor"]
        step_ms = ex["wall_time"] / ex["steps"] * 1e3
        ex["headline"] = f"{rtf:.2f}x real time"
        ex["batchsim_realtime_factor"] = 10.0 / base_ms
        results.append(
            make_result(
                name="runtime.lockstep.study_a",
                title=f"lockstep multi-process sim, study_a ({len(run.summary['robots'])} robots), "
                f"{ex['sim_time']:g} s of sim time",
                unit="ms/step",
                samples=[step_ms],
                baseline=Baseline(
                    "batchsim_same_scenario",
                    "in-process BatchSim on the same scenario, same run (median per step "
                    "over LiDAR cycles)",
                    base_ms,
                    "ms/step",
                ),
                ratio_meaning="lockstep wall per step over BatchSim per step (price of processes)",
                target=Target(">=", 5.0, "x real time", stat="value"),
                value=rtf,
                extra=ex,
            )
        )
        sizes = [3, 5] if ctx.quick else [3, 5, 10, 20]
        dur_n = 5.0 if ctx.quick else 12.0
        per_step: dict[int, float] = {}
        for n in sizes:
            sc = column_scenario(n, tmpd, dur_n)
            b_ms = batchsim_step_ms(sc, ctx.pick(200, 50))
            run = run_sim(sc, tmpd / f"col{n}", record=False)
            ex = _lockstep_extra(run, 0.01)
            step_ms = ex["wall_time"] / ex["steps"] * 1e3
            per_step[n] = step_ms
            ex["robots"] = n
            ex["step_ms"] = step_ms
            ex["headline"] = f"{ex['realtime_factor']:.2f}x real time, {step_ms:.1f} ms/step"
            results.append(
                make_result(
                    name=f"runtime.lockstep.n{n}",
                    title=f"lockstep multi-process sim, column of {n}: wall time per robot-step",
                    unit="ms",
                    samples=[step_ms / n],
                    baseline=Baseline(
                        "batchsim_same_scenario",
                        f"in-process BatchSim on the same column of {n}, per robot-step",
                        b_ms / n,
                        "ms",
                    ),
                    ratio_meaning="lockstep over BatchSim, per robot-step",
                    extra=ex,
                )
            )
        ns = sorted(per_step)
        if len(ns) >= 2:
            k = float(np.polyfit(np.log(ns), np.log([per_step[n] for n in ns]), 1)[0])
            lo, hi = ns[0], ns[-1]
            results.append(
                make_result(
                    name="runtime.lockstep.exponent",
                    title=f"lockstep growth: wall per step ~ N^k, fit over N = {ns}",
                    unit="",
                    samples=[k],
                    baseline=Baseline(
                        f"per_robot_step_n{lo}",
                        f"lockstep wall per robot-step at N = {lo}, same run",
                        per_step[lo] / lo,
                        "ms",
                    ),
                    ratio_meaning=f"per-robot-step wall at N = {hi} over N = {lo} (1.0 = linear)",
                    ratio=(per_step[hi] / hi) / (per_step[lo] / lo),
                    value=k,
                    extra={
                        "step_ms": {str(n): per_step[n] for n in ns},
                        "per_robot_step_ms": {str(n): per_step[n] / n for n in ns},
                        "headline": f"k = {k:.2f}",
                    },
                )
            )
    return results
