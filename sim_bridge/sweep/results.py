"""A sweep's table: one row per run, ``D/results.csv`` (and ``D/results.parquet`` when
pyarrow is installed), rewritten atomically after every batch, read back to resume.

Every value is kept as the text the CSV holds (``format_value``), so a row computed
now and a row read back from an earlier, interrupted sweep are the same strings, and
a resumed sweep writes the same table as an uninterrupted one. Rows hold no wall
time: whichever engine or machine ran a run, its row is the same.

The outcome columns come from the summary BatchSim.run returns (its Monitor's
verdict, sim_bridge/world/monitor.py): ``passed`` (no hard constraint broke and the
leader reached its goal), ``goal_time``, ``min_d`` (smallest follower distance,
m), ``max_beta_ratio`` (largest |beta|/beta_con of any follower, eq. 6 holds while
< 1), ``envelope_exits`` (the prescribed-performance envelopes, eq. 9-10),
``violations`` (hard constraints), ``stall``, and ``leader_q_mean`` (the mean q the
leader received from f1, eq. 23-25: 1 = never slowed down).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from agent.core.files import atomic_output, write_atomic
from sim_bridge.scenario import LoadedScenario
from sim_bridge.sweep.spec import RunSpec

Row = dict[str, str]

HEAD = ("run_id", "scenario", "robots", "seed")
OUTCOMES = (
    "passed",
    "reached_goal",
    "goal_time",
    "min_d",
    "max_beta_ratio",
    "envelope_exits",
    "violations",
    "collisions",
    "stall",
    "stall_time",
    "leader_q_mean",
    "sim_time",
    "steps",
)


def format_value(v: Any) -> str:
    """The CSV text of a value: '' for None, true/false, floats that read back exactly."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    if isinstance(v, int | str):
        return str(v)
    return json.dumps(v)


def _extreme(values: list[Any], pick: Any) -> Any:
    vals = [v for v in values if v is not None]
    return pick(vals) if vals else None


def row_from_summary(spec: RunSpec, ls: LoadedScenario, summary: dict[str, Any]) -> Row:
    """The run's row: its identity, every swept value, and its outcome."""
    fleet, fol = summary["fleet"], summary["followers"]
    row: dict[str, Any] = {
        "run_id": spec.run_id,
        "scenario": spec.scenario.label,
        "robots": len(ls.ids),
        "seed": ls.scenario.seed,
    }
    for k, v in spec.scenario.course:
        if k in spec.scenario.shown:
            row[f"course.{k}"] = v
    for k, v in spec.values:
        row[k] = v
    row.update(
        {
            "passed": fleet["passed"],
            "reached_goal": fleet["reached_goal"],
            "goal_time": fleet["goal_time"],
            "min_d": _extreme([f["min_d"] for f in fol], min),
            "max_beta_ratio": _extreme([f["max_beta_ratio"] for f in fol], max),
            "envelope_exits": fleet["envelope_exits"],
            "violations": fleet["constraint_violations"],
            "collisions": fleet["collisions"],
            "stall": fleet["stall"],
            "stall_time": fleet["stall_time"],
            # what f1 sent the leader: the q the leader slowed down by
            "leader_q_mean": fol[0]["q_out_mean"] if fol else None,
            "sim_time": fleet["sim_time"],
            "steps": fleet["steps"],
        }
    )
    return {k: format_value(v) for k, v in row.items()}


def columns_for(rows: list[Row], swept: list[str]) -> list[str]:
    """The header: identity, course parameters, swept values, outcomes; then anything else."""
    seen: list[str] = []
    for r in rows:
        seen.extend(k for k in r if k not in seen)
    course = sorted(k for k in seen if k.startswith("course."))
    cols = [*HEAD, *course, *[s for s in swept if s in seen]]
    cols += [c for c in OUTCOMES if c in seen]
    return cols + [c for c in seen if c not in cols]


def read_rows(path: Path) -> list[Row]:
    """The rows of an earlier results.csv ([] when there is none)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    return [dict(r) for r in csv.DictReader(io.StringIO(text))]


def csv_text(rows: list[Row], columns: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, restval="", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_results(out: Path, rows: list[Row], swept: list[str]) -> list[str]:
    """``out/results.csv`` (atomically: a reader never sees half a table, an interrupted
    write leaves the previous one), and results.parquet when pyarrow is installed.
    Returns the names of the files written."""
    columns = columns_for(rows, swept)
    text = csv_text(rows, columns)
    write_atomic(out / "results.csv", text)
    written = ["results.csv"]
    try:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq
    except ImportError:
        return written
    table = pacsv.read_csv(io.BytesIO(text.encode()))
    with atomic_output(out / "results.parquet") as f:
        pq.write_table(table, f)
    written.append("results.parquet")
    return written
