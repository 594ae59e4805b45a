"""Benchmark runner for platoon: controller, perception, simulator, vision, parsers, link,
and the multi-process runtime (``runtime_*``: q between agent processes, agent
tick, lockstep simulator speed and growth, agent memory).

Usage::

    .venv/bin/python benchmarks/run.py [--quick] [--only NAME,...] [--json OUT]
                                       [--markdown OUT] [--list]

A full run takes several minutes (the ``runtime_*`` cases start real
processes); ``--quick`` leaves those out unless they are named in ``--only``.

Prints a table and writes JSON (default ``benchmarks/results/latest.json``).
Every result carries a baseline measured in the same process, interleaved with
it where possible, and the ratio to it: on a shared, noisy machine the ratio is
the number to compare across runs (see docs/benchmarks.md). Targets from the
brief are shown beside each measurement; nothing here fails on a missed target.

A case that raises is recorded under ``errors`` and the run goes on; the exit
status is 1 if any case failed, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import json
import math
import os
import platform
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from agent.core.files import write_atomic  # noqa: E402
from benchmarks.cases.common import Ctx, Result, loadavg  # noqa: E402

SCHEMA = "platoon-bench/1"
DEFAULT_JSON = ROOT / "benchmarks" / "results" / "latest.json"

CASES: dict[str, tuple[str, str]] = {
    "apc": ("benchmarks.cases.control:apc", "apc_step, 1 follower and a batch of 1000"),
    "perception": ("benchmarks.cases.control:perception", "obstacle_distances, 720 beams"),
    "sim_study_a": ("benchmarks.cases.sim:sim_study_a", "BatchSim on study_a, 100 Hz"),
    "sim_scaling": ("benchmarks.cases.sim:sim_scaling", "BatchSim, column of 5..1000 robots"),
    "sim_ensemble": (
        "benchmarks.cases.ensemble:ensemble",
        "EnsembleSim vs the same runs alone: 200 short runs (3 robots)",
    ),
    "sim_ensemble_study": (
        "benchmarks.cases.ensemble:ensemble_study",
        "run_ensemble: 1000 short runs + 100 Study A runs, wall time (long, ~10 min)",
    ),
    "ball": ("benchmarks.cases.vision:ball", "detect_ball at 640x480 and 1280x720"),
    "sip": ("benchmarks.cases.parsers:sip", "ARCOS SIP receive + parse"),
    "rplidar": ("benchmarks.cases.parsers:rplidar", "RPLIDAR scan-node parser"),
    "rplidar_capsules": (
        "benchmarks.cases.parsers:rplidar_capsules",
        "RPLIDAR express / dense capsule parser",
    ),
    "ldlidar": ("benchmarks.cases.parsers:ldlidar", "LDRobot packet parser (CRC8)"),
    "q_latency": ("benchmarks.cases.link:q_latency", "q over Zenoh vs plain ping"),
    "replay": (
        "benchmarks.cases.replay:replay",
        "tick log: cost per tick, size per robot-hour, replay speed",
    ),
    "runtime_q_latency": (
        "benchmarks.cases.runtime:runtime_q_latency",
        "q between two agent processes vs a plain 2-process ping (slow)",
    ),
    "runtime_tick": (
        "benchmarks.cases.runtime:runtime_tick",
        "agent tick latency from a platoon-sim run, with and without telemetry (slow)",
    ),
    "runtime_lockstep": (
        "benchmarks.cases.runtime:runtime_lockstep",
        "lockstep multi-process sim: study_a speed, growth 3..20 robots (slow)",
    ),
    "runtime_memory": (
        "benchmarks.cases.runtime:runtime_memory",
        "peak memory of one agent process, with and without telemetry (slow)",
    ),
}
"""Case name -> (``module:function``, description). Modules import lazily, so
``--only sip`` does not pay for OpenCV or Zenoh."""


def is_slow(name: str) -> bool:
    """``runtime_*`` cases start real processes and take a minute or more:
    ``--quick`` leaves them out unless named with ``--only`` (then shortened)."""
    return name.startswith("runtime_") or name == "sim_ensemble_study"


CaseFn = Callable[[Ctx], list[Result]]


def resolve(spec: str) -> CaseFn:
    mod, _, fn = spec.partition(":")
    return getattr(importlib.import_module(mod), fn)


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def machine_info() -> dict[str, Any]:
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "hostname": platform.node(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "opencv": _version("opencv-python-headless"),
        "eclipse_zenoh": _version("eclipse-zenoh"),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if dirty is None else bool(dirty),
    }


def run_cases(
    names: list[str], ctx: Ctx, cases: dict[str, CaseFn], log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Run the named cases; return the JSON document (without writing it)."""
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "quick": ctx.quick,
        "cases_run": list(names),
        "machine": machine_info(),
        "loadavg_start": loadavg(),
        "results": [],
        "errors": [],
        "case_runs": [],
    }
    t_all = time.perf_counter()
    for name in names:
        log(f"# {name} ...")
        la0 = loadavg()
        t0 = time.perf_counter()
        try:
            results = cases[name](ctx)
        except Exception as exc:  # record and go on: one broken case must not hide the rest
            doc["errors"].append(
                {"case": name, "error": f"{type(exc).__name__}: {exc}", "traceback": _tb()}
            )
            results = []
        dur = time.perf_counter() - t0
        doc["case_runs"].append(
            {
                "case": name,
                "seconds": round(dur, 2),
                "loadavg_before": la0,
                "loadavg_after": loadavg(),
                "results": len(results),
            }
        )
        for r in results:
            d = r.as_dict()
            d["case"] = name
            doc["results"].append(_clean(d))
        log(f"#   {len(results)} result(s) in {dur:.1f} s")
    doc["duration_s"] = round(time.perf_counter() - t_all, 2)
    doc["loadavg_end"] = loadavg()
    return doc


def _tb() -> str:
    return traceback.format_exc(limit=8)


def _clean(v: Any) -> Any:
    """JSON-safe: non-finite floats become None, numpy scalars plain numbers."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, str | bytes):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        a = abs(v)
        if a == 0:
            return "0"
        if a >= 1e5 or a < 1e-2:
            return f"{v:.3g}"
        if a >= 100:
            return f"{v:.0f}"
        if a >= 10:
            return f"{v:.1f}"
        return f"{v:.3g}"
    return str(v)


def _met(r: dict[str, Any]) -> str:
    m = r.get("meets_target")
    return "-" if m is None else ("yes" if m else "NO")


def table_rows(doc: dict[str, Any], stages: bool | None = None) -> list[list[str]]:
    """One row per result; ``stages`` True/False keeps only/no ``.stage.`` rows."""
    rows = []
    for r in doc["results"]:
        if stages is not None and (".stage." in r["name"]) != stages:
            continue
        b = r["baseline"]
        rows.append(
            [
                r["name"],
                fmt(r["median"]),
                fmt(r["p90"]),
                fmt(r["p99"]),
                r["unit"],
                f"{fmt(b['median'])} {b['unit']}".strip(),
                fmt(r["ratio"]),
                r["target_text"] or "-",
                _met(r),
                r["extra"].get("headline", ""),
            ]
        )
    return rows


HEADER = ["result", "median", "p90", "p99", "unit", "baseline", "ratio", "target", "met", "note"]


def format_table(doc: dict[str, Any]) -> str:
    rows = [HEADER, *table_rows(doc)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(HEADER))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    la = doc["loadavg_start"], doc["loadavg_end"]
    lines.append(f"load average start {la[0]} end {la[1]}; {doc['duration_s']} s total")
    for e in doc["errors"]:
        lines.append(f"ERROR in {e['case']}: {e['error']}")
    return "\n".join(lines)


def format_markdown(doc: dict[str, Any]) -> str:
    """The results as markdown: the measurements, then the simulator's stage breakdown."""

    def md(rows: list[list[str]], header: list[str]) -> list[str]:
        out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        return out + ["| " + " | ".join(c.replace("|", "/") for c in row) + " |" for row in rows]

    out = md(table_rows(doc, stages=False), HEADER)
    stage_rows = [[r[0], r[1], r[4], r[6]] for r in table_rows(doc, stages=True)]
    if stage_rows:
        out += ["", *md(stage_rows, ["stage", "time", "unit", "share of step"])]
    la = doc["loadavg_start"], doc["loadavg_end"]
    out += ["", f"Load average (1, 5, 15 min) at start {la[0]}, at end {la[1]}."]
    return "\n".join(out) + "\n"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick",
        action="store_true",
        help="few repeats, runtime_* cases left out unless named in --only; whole run < 30 s",
    )
    ap.add_argument("--only", default="", help="comma-separated case names (see --list)")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON, help="output JSON path")
    ap.add_argument("--markdown", type=Path, default=None, help="also write a markdown table")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None, cases: dict[str, CaseFn] | None = None) -> int:
    args = parse_args(argv)
    table = cases if cases is not None else {k: _lazy(spec) for k, (spec, _) in CASES.items()}
    if args.list:
        for k in table:
            print(f"{k:18s} {CASES.get(k, ('', ''))[1]}")
        return 0
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    if not names:
        names = [n for n in table if not (args.quick and is_slow(n))]
    unknown = [n for n in names if n not in table]
    if unknown:
        print(f"unknown case(s): {', '.join(unknown)}; known: {', '.join(table)}", file=sys.stderr)
        return 2
    doc = run_cases(names, Ctx(quick=args.quick), table)
    print(format_table(doc))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.json, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    print(f"wrote {args.json}")
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(args.markdown, format_markdown(doc))
        print(f"wrote {args.markdown}")
    return 1 if doc["errors"] else 0


def _lazy(spec: str) -> CaseFn:
    def call(ctx: Ctx) -> list[Result]:
        return resolve(spec)(ctx)

    return call


if __name__ == "__main__":
    raise SystemExit(main())
