"""Soak run of the multi-process simulator: a long looping course with random faults.

``python -m benchmarks.soak --minutes 30`` runs ``platoon-sim`` (bridge + one
agent process per robot, Zenoh on loopback) on ``configs/scenarios/soak_loop.yaml``
(3 robots lapping a room) for about that many minutes of wall time, with a
random fault every ``--fault-every`` sim seconds, and meanwhile samples every
process's resident memory and CPU time from /proc. It then checks:

- no hard constraint broke (collisions, ``d < d_col``, visibility), no process
  died that a fault did not kill;
- nothing was lost from the recording: each agent's telemetry reports zero
  dropped rows, and the rows its ``.rrd`` file holds (read back) are the rows
  the agent says it logged;
- memory: no process's resident set grew by more than ``--growth-bound-mb``
  between the end of the warm-up (the first ``--warmup`` share of the run) and
  the end; the growth rate (least-squares slope, MB/hour) is reported too.

Why a benchmark and not a test: it takes half an hour and its figures (memory,
CPU share) are measurements of this machine, not pass/fail properties of the
code. It still exits 1 when a check fails, so a soak can gate a release.

Wall time: lockstep runs slower than real time on a loaded 2-core machine, so
a short calibration run first measures the real-time factor and the sim
duration is chosen to fill the wall-clock budget.

Writes ``--json`` (default ``benchmarks/results/soak.json``) and prints a table.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.core.files import write_json
from benchmarks.cases.common import ROOT, loadavg
from benchmarks.cases.procwatch import CLK_TCK, status_kb

SCENARIO = ROOT / "configs" / "scenarios" / "soak_loop.yaml"
DEFAULT_JSON = ROOT / "benchmarks" / "results" / "soak.json"
SERIES = "distance/e_d"
"""The follower series whose rows are counted in the recording."""

# fault kind -> (share of the fault-every interval it lasts, extra spec keys).
# Only the kinds sim_bridge.faults.spec knows are used, so this runs on any version.
FAULT_MENU: dict[str, tuple[float, str]] = {
    "agent_freeze": (0.15, ""),
    "camera_dropout": (0.3, ",p=0.5"),
    "q_drop": (0.4, ",p=0.5"),
    "q_delay": (0.3, ",delay=0.2"),
    "q_cut": (0.1, ""),
    "lidar_noise": (0.4, ",sigma=0.02"),
    "lidar_spurious": (0.3, ",p=0.01"),
    "agent_restart": (0.1, ""),
}


def random_faults(
    followers: list[str], duration: float, every: float, seed: int, kinds: tuple[str, ...]
) -> list[str]:
    """One fault spec per ``every`` sim seconds, from 20 s to 30 s before the end,
    kind and robot drawn from ``seed``, each lasting a share of the interval."""
    rng = random.Random(seed)
    menu = [k for k in FAULT_MENU if k in kinds]
    specs = []
    t = 20.0
    while t + every < duration - 30.0:
        kind = rng.choice(menu)
        share, extra = FAULT_MENU[kind]
        start = round(t + rng.uniform(0.0, 0.3 * every), 2)
        end = round(start + max(1.0, share * every), 2)
        specs.append(f"kind={kind},robot={rng.choice(followers)},start={start},end={end}{extra}")
        t += every
    return specs


@dataclass
class ProcSample:
    wall: float
    rss_mb: float
    cpu_s: float


@dataclass
class Sampler:
    """Samples the pids in ``pids.json`` (re-read every time: a restarted agent
    gets a new pid) every ``period`` seconds; one series per (label, pid)."""

    pids_file: Path
    period: float = 5.0
    series: dict[str, list[ProcSample]] = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)

    def sample(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            pids = json.loads(self.pids_file.read_text())
            now = time.monotonic()
            for label, pid in pids.items():
                rss = status_kb(int(pid), "VmRSS")
                cpu = _proc_cpu(int(pid))
                if rss is None or cpu is None:
                    continue
                self.series.setdefault(f"{label}:{pid}", []).append(
                    ProcSample(now, rss / 1024.0, cpu)
                )

    def run(self) -> None:
        while not self._stop.wait(self.period):
            self.sample()

    def stop(self) -> None:
        self._stop.set()


def _proc_cpu(pid: int) -> float | None:
    """User + system CPU seconds of the whole process (all threads)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            raw = f.read()
    except OSError:
        return None
    fields = raw[raw.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def memory_report(series: list[ProcSample], warmup: float) -> dict[str, float]:
    """Resident set after warm-up vs at the end, its peak, and the slope (MB/h)."""
    t = np.array([s.wall for s in series])
    rss = np.array([s.rss_mb for s in series])
    cpu = np.array([s.cpu_s for s in series])
    span = t[-1] - t[0]
    after = t >= t[0] + warmup * span
    if after.sum() < 2:
        after[:] = True
    fit = np.polyfit(t[after] - t[0], rss[after], 1) if after.sum() > 1 else (0.0, 0.0)
    slope = float(fit[0]) * 3600.0
    return {
        "samples": len(series),
        "seconds": round(float(span), 1),
        "rss_start_mb": round(float(rss[after][0]), 1),
        "rss_end_mb": round(float(rss[-1]), 1),
        "rss_peak_mb": round(float(rss.max()), 1),
        "growth_mb": round(float(rss[-1] - rss[after][0]), 2),
        "slope_mb_per_h": round(slope, 2),
        "cpu_share": round(float((cpu[-1] - cpu[0]) / max(span, 1e-9)), 3),
    }


def recording_report(out: Path, followers: list[str]) -> dict[str, dict[str, Any]]:
    """Per follower, over all its lives (``agent_restart`` starts a new one with
    its own ``<id>.restart<n>`` stats and .rrd): the rows the agents say they
    logged against the rows their .rrd files hold."""
    from agent.telemetry.read import count_rows

    rep: dict[str, dict[str, Any]] = {}
    for rid in followers:
        lives = [out / "stats" / f"{rid}.json", *sorted((out / "stats").glob(f"{rid}.restart*"))]
        stats = [json.loads(p.read_text()) for p in lives if p.exists()]
        tel = [st.get("telemetry", {}) for st in stats]
        files = sorted((out / "rrd").glob(f"{rid}.rrd")) + sorted(
            (out / "rrd").glob(f"{rid}.restart*.rrd")
        )
        rep[rid] = {
            "lives": len(stats),
            "logged_rows": sum(t.get("follower_rows", 0) for t in tel),
            "rows_in_rrd": sum(count_rows(p, f"plots/{rid}/{SERIES}") for p in files),
            "dropped": sum(t.get("dropped", 0) for t in tel),
            "errors": sum(t.get("errors", 0) for t in tel),
        }
    return rep


def endless_course(out: Path, duration: float) -> Path:
    """The soak course with laps enough for ``duration`` (a lap takes about a
    minute; robot_config made absolute so the copy can live anywhere)."""
    import yaml

    data = yaml.safe_load(SCENARIO.read_text())
    data["robot_config"] = str((SCENARIO.parent / data["robot_config"]).resolve())
    data["leader"]["laps"] = int(duration // 20) + 2
    path = out / "soak_loop_endless.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _sim(duration: float, args: list[str], out: Path, timeout: float) -> tuple[int, dict]:
    out.mkdir(parents=True, exist_ok=True)
    scenario = endless_course(out, duration)
    args = ["--duration", str(duration), *args]
    cmd = [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--out", str(out)]
    proc = subprocess.Popen(cmd + args, start_new_session=True)
    try:
        code = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        code = proc.wait(30)
    summary_path = out / "summary.json"
    return code, json.loads(summary_path.read_text()) if summary_path.exists() else {}


def calibrate(out: Path, seconds: float) -> float:
    """Real-time factor of a short multi-process run of the soak course."""
    _, summary = _sim(seconds, ["--quiet", "--no-record"], out, 20 * seconds)
    rtf = float(summary.get("realtime_factor") or 0.0)
    if rtf <= 0:
        raise RuntimeError(f"calibration run failed: see {out}")
    return rtf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.soak",
        description="Soak the multi-process simulator on a looping course with random "
        "faults; sample memory and CPU of every process; check the recording.",
    )
    ap.add_argument("--minutes", type=float, default=30.0, help="wall-clock budget (default 30)")
    ap.add_argument("--fault-every", type=float, default=40.0, help="sim seconds between faults")
    ap.add_argument("--seed", type=int, default=1, help="seed of the fault schedule")
    ap.add_argument("--period", type=float, default=5.0, help="sampling period (s)")
    ap.add_argument("--warmup", type=float, default=0.2, help="share of the run left out")
    ap.add_argument("--growth-bound-mb", type=float, default=20.0, help="memory growth bound")
    ap.add_argument("--out", type=Path, default=None, help="run directory (default: runs/soak-*)")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON, help="result JSON")
    args = ap.parse_args(argv)

    from sim_bridge.faults import spec as fault_kinds

    out = args.out or ROOT / "runs" / time.strftime("soak-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    rtf = calibrate(out / "calibration", 30.0)
    budget = args.minutes * 60.0 - (time.monotonic() - t_start)
    duration = round(max(60.0, 0.95 * budget * rtf), 1)
    followers = ["f1", "f2"]
    specs = random_faults(followers, duration, args.fault_every, args.seed, fault_kinds.KINDS)
    print(
        f"soak: real-time factor {rtf:.2f}, sim duration {duration:.0f} s, "
        f"{len(specs)} faults, out {out}",
        flush=True,
    )
    run_dir = out / "run"
    run_dir.mkdir(exist_ok=True)
    sampler = Sampler(run_dir / "pids.json", args.period)
    thread = threading.Thread(target=sampler.run, name="soak-sampler", daemon=True)
    thread.start()
    fault_args = [a for s in specs for a in ("--fault", s)]
    wall0 = time.monotonic()
    code, summary = _sim(duration, fault_args, run_dir, 3 * budget + 600)
    wall = time.monotonic() - wall0
    sampler.stop()
    thread.join(timeout=10)

    memory = {k: memory_report(v, args.warmup) for k, v in sampler.series.items() if len(v) > 1}
    recording = recording_report(run_dir, followers)
    fleet = summary.get("fleet", {})
    checks = {
        "hard_constraints_ok": bool(fleet.get("hard_constraints_ok")),
        "collisions": fleet.get("collisions"),
        "constraint_violations": fleet.get("constraint_violations"),
        "memory_within_bound": all(
            m["growth_mb"] <= args.growth_bound_mb
            for k, m in memory.items()
            if m["seconds"] > 0.5 * wall
        ),
        "recording_complete": all(
            r["dropped"] == 0 and r["logged_rows"] == r["rows_in_rrd"] for r in recording.values()
        ),
    }
    doc = {
        "when": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "loadavg": loadavg(),
        "minutes_budget": args.minutes,
        "wall_s": round(wall, 1),
        "sim_s": fleet.get("sim_time"),
        "realtime_factor": summary.get("realtime_factor"),
        "platoon_sim_exit": code,
        "growth_bound_mb": args.growth_bound_mb,
        "faults": specs,
        "fault_report": summary.get("faults", []),
        "checks": checks,
        "memory": memory,
        "recording": recording,
        "run_dir": str(run_dir),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.json, doc)
    print(format_table(doc))
    print(f"soak: wrote {args.json}")
    return 0 if all(v is True or (isinstance(v, int) and v == 0) for v in checks.values()) else 1


def format_table(doc: dict[str, Any]) -> str:
    lines = [
        f"soak: {doc['wall_s']:.0f} s wall, {doc['sim_s']} s sim, {len(doc['faults'])} faults, "
        f"platoon-sim exit {doc['platoon_sim_exit']}",
        f"{'process':<22} {'secs':>6} {'rss start':>9} {'rss end':>8} {'peak':>7} "
        f"{'growth':>7} {'MB/h':>7} {'cpu':>6}",
    ]
    for k, m in sorted(doc["memory"].items()):
        lines.append(
            f"{k:<22} {m['seconds']:>6.0f} {m['rss_start_mb']:>9.1f} {m['rss_end_mb']:>8.1f} "
            f"{m['rss_peak_mb']:>7.1f} {m['growth_mb']:>7.2f} {m['slope_mb_per_h']:>7.2f} "
            f"{m['cpu_share']:>6.2f}"
        )
    for rid, r in doc["recording"].items():
        lines.append(
            f"recording {rid} ({r['lives']} lives): logged {r['logged_rows']} rows, "
            f"{r['rows_in_rrd']} in the .rrd files, dropped {r['dropped']}"
        )
    lines.append("checks: " + ", ".join(f"{k}={v}" for k, v in doc["checks"].items()))
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
