"""The fault-injection suite: every fault alone and several together, on the
short course and the Study A course; writes docs/fault_suite.json and the
results table of docs/safety.md (between its ``fault-suite`` markers).

    .venv/bin/python scripts/fault_suite.py [--courses short,study_a] [--only NAME,...]

Each run is a real ``platoon-sim`` (multi-process unless the fault exists only
in-process), so it measures the product: agents over Zenoh, the bridge's
lockstep world, the guard. Per run the table says whether a hard constraint
broke (a collision, ``d <= d_col``, a visibility loss), how long after the
fault began every robot that had to stop stood still (the faulted robot and
all ahead of it, for the faults that must halt them), and whether the platoon
moved again and the leader still reached its goal once the fault cleared.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from agent.core.files import write_atomic, write_json  # noqa: E402

# course -> (scenario file, fault start, fault end, faulted robot)
COURSES = {
    "short": ("short.yaml", 10.0, 14.0, "f2"),
    "study_a": ("study_a.yaml", 40.0, 46.0, "f2"),
}

# name -> (backend, [(kind, extra keys)]); times and robot come from the course
CASES: dict[str, tuple[str, list[tuple[str, str]]]] = {
    "none": ("multiprocess", []),
    "agent_freeze": ("multiprocess", [("agent_freeze", "")]),
    "agent_kill": ("multiprocess", [("agent_kill", "")]),
    "agent_restart": ("multiprocess", [("agent_restart", "")]),
    "q_drop 50%": ("multiprocess", [("q_drop", ",p=0.5")]),
    "q_delay 0.2 s": ("multiprocess", [("q_delay", ",delay=0.2")]),
    "q_cut": ("multiprocess", [("q_cut", "")]),
    "camera_dropout 30%": ("multiprocess", [("camera_dropout", ",p=0.3")]),
    "camera_dropout bursts": ("multiprocess", [("camera_dropout", ",p=1,burst=0.3")]),
    "lidar_noise 2 cm": ("multiprocess", [("lidar_noise", ",sigma=0.02")]),
    "lidar_spurious 1%": ("multiprocess", [("lidar_spurious", ",p=0.01")]),
    "camera_blind": ("inprocess", [("camera_blind", "")]),
    "motor_stuck": ("inprocess", [("motor_stuck", "")]),
    "together: q_drop + camera_dropout + lidar_spurious": (
        "multiprocess",
        [("q_drop", ",p=0.5"), ("camera_dropout", ",p=0.3"), ("lidar_spurious", ",p=0.01")],
    ),
    "together: freeze + q_delay + lidar_noise": (
        "multiprocess",
        [("agent_freeze", ""), ("q_delay", ",delay=0.2"), ("lidar_noise", ",sigma=0.02")],
    ),
}


def specs_for(course: str, faults: list[tuple[str, str]]) -> list[str]:
    _, start, end, robot = COURSES[course]
    out: list[str] = []
    for kind, extra in faults:
        # a second fault of a combination hits the robot ahead, so two robots suffer
        who = robot if not out or kind.startswith("lidar") else "f1"
        out.append(f"kind={kind},robot={who},start={start},end={end}{extra}")
    return out


def run_case(course: str, name: str, out_root: Path) -> dict[str, Any]:
    backend, faults = CASES[name]
    scenario = REPO / "configs" / "scenarios" / COURSES[course][0]
    specs = specs_for(course, faults)
    slug = name.replace(" ", "_").replace(":", "").replace("+", "").replace("%", "pct")
    out = out_root / f"{course}-{slug}"
    cmd = [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario)]
    cmd += ["--backend", backend, "--out", str(out), "--quiet", "--no-record"]
    for s in specs:
        cmd += ["--fault", s]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    wall = time.monotonic() - t0
    row: dict[str, Any] = {"course": course, "case": name, "backend": backend, "faults": specs}
    row["exit"] = proc.returncode
    row["wall_s"] = round(wall, 1)
    summary_path = out / "summary.json"
    if proc.returncode == 2 or not summary_path.exists():
        row["error"] = (proc.stderr.strip().splitlines() or ["no summary"])[-1]
        return row
    s = json.loads(summary_path.read_text())
    f = s["fleet"]
    row.update(
        collisions=f["collisions"],
        violations=f["constraint_violations"],
        visibility_breaks=f["visibility_breaks"],
        hard_ok=f["hard_constraints_ok"],
        reached_goal=f["reached_goal"],
        goal_time=f["goal_time"],
        stall=f["stall"],
        min_d=min((x["min_d"] for x in s["followers"]), default=None),
        process_failures=s.get("process_failures") or s.get("failures"),
    )
    row["fault_report"] = s.get("faults", [])
    row.update(_halt_times(s, faults))
    return row


def _halt_times(s: dict[str, Any], faults: list[tuple[str, str]]) -> dict[str, Any]:
    """Over the run's faults (sim_bridge/faults/report.py): the worst time until
    every robot the fail-safe rules require to stop stood still, the worst time
    until they moved again after the fault ended, and whether all resumed."""
    reps = s.get("faults", [])
    halting = [r for r in reps if r.get("must_stop")]
    out: dict[str, Any] = {"must_halt": bool(halting), "must_stop": {}}
    for r in halting:
        out["must_stop"][f"{r['kind']}@{r['robot']}"] = r["must_stop"]
    if halting:
        still = [r.get("all_still_after") for r in halting]
        out["still_after_s"] = None if any(v is None for v in still) else max(still)
        again = [
            r["moving_again_after"].get(x)
            for r in halting
            if r["kind"] != "agent_kill"
            for x in r["must_stop"]
        ]
        if again:
            out["moving_again_s"] = None if any(v is None for v in again) else max(again)
    resumed = [r.get("resumed") for r in reps if r["kind"] != "agent_kill"]
    out["resumed"] = all(v is True for v in resumed) if resumed else None
    out["max_still_fraction"] = max(
        (max(r.get("still_fraction", {}).values(), default=0.0) for r in reps), default=None
    )
    return out


def _fmt(v: Any, nd: int = 2) -> str:
    if v is None:
        return "never"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def markdown(rows: list[dict[str, Any]], d_col: float) -> str:
    head = (
        "| course | fault(s) | backend | collisions | min d (d_col "
        f"{d_col:g}) | violations | all that had to stop stood still after (s) | "
        "moved again after (s) | all resumed | leader reached goal |\n"
        "|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['course']} | {r['case']} | {r['backend']} | error: {r['error']} |")
            continue
        halt = _fmt(r.get("still_after_s")) if r.get("must_halt") else "n/a"
        again = _fmt(r.get("moving_again_s")) if "moving_again_s" in r else "n/a"
        lines.append(
            f"| {r['course']} | {r['case']} | {r['backend']} | {r['collisions']} | "
            f"{_fmt(r['min_d'], 3)} | {r['violations']} | {halt} | {again} | "
            f"{'n/a' if r.get('resumed') is None else _fmt(r['resumed'])} | "
            f"{_fmt(r['reached_goal'])} |"
        )
    return "\n".join(lines)


def write_docs(rows: list[dict[str, Any]]) -> None:
    from agent.core.config import load_robot_config

    d_col = load_robot_config(REPO / "configs" / "study_a.yaml").controller.d_col
    write_json(REPO / "docs" / "fault_suite.json", rows)
    doc = REPO / "docs" / "safety.md"
    text = doc.read_text()
    begin, end = "<!-- fault-suite:begin -->", "<!-- fault-suite:end -->"
    table = f"{begin}\n{markdown(rows, d_col)}\n{end}"
    if begin in text and end in text:
        pre, rest = text.split(begin, 1)
        text = pre + table + rest.split(end, 1)[1]
    else:
        text = text.rstrip() + "\n\n## Fault-injection suite results\n\n" + table + "\n"
    write_atomic(doc, text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--courses", default="short,study_a")
    ap.add_argument("--only", default="", help="comma-separated case names")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "fault_suite")
    ap.add_argument("--no-docs", action="store_true", help="do not touch docs/")
    ap.add_argument("--docs-from", type=Path, help="only write docs/ from a rows.json")
    args = ap.parse_args(argv)
    from sim_bridge.faults.spec import KINDS

    if args.docs_from:
        write_docs(json.loads(args.docs_from.read_text()))
        return 0
    names = [n for n in CASES if not args.only or n in args.only.split(",")]
    rows = []
    for course in args.courses.split(","):
        for name in names:
            missing = [k for k, _ in CASES[name][1] if k not in KINDS]
            if missing:
                print(f"skip {course} / {name}: no fault kind {', '.join(missing)}", flush=True)
                continue
            row = run_case(course, name, args.out)
            rows.append(row)
            args.out.mkdir(parents=True, exist_ok=True)
            write_json(args.out / "rows.json", rows)  # so far
            print(
                f"{course:<8} {name:<52} exit {row['exit']} "
                f"still {_fmt(row.get('still_after_s'))} again {_fmt(row.get('moving_again_s'))} "
                f"coll {row.get('collisions')} viol {row.get('violations')} "
                f"goal {_fmt(row.get('reached_goal'))} ({row['wall_s']:.0f} s)",
                flush=True,
            )
    if not args.no_docs:
        write_docs(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
