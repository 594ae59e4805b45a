"""Run every shipped scenario under every q reading (and both obstacle-term
signs for the default reading) on the in-process backend; write
docs/results.json and the table of docs/results.md, and the plots of the
default reading on the Study A course.

    .venv/bin/python scripts/q_study.py [--jobs 2] [--scenarios a,b]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from agent.core.files import write_atomic, write_json  # noqa: E402

VARIANTS = [
    ("printed", "closing"),
    ("excess", "closing"),
    ("width", "closing"),
    ("guarded", "closing"),
    ("width", "printed"),
    ("guarded", "printed"),
]


def run_one(job: tuple[str, str, str]) -> dict:
    scen, reading, sign = job
    from sim_bridge.backends.inprocess import BatchSim
    from sim_bridge.scenario import load_scenario

    ls = load_scenario(
        REPO / "configs" / "scenarios" / f"{scen}.yaml",
        [f"controller.q_reading={reading}", f"controller.obstacle_sign={sign}"],
    )
    sim = BatchSim(ls)
    s = sim.run()
    out = REPO / "runs" / "q_study" / f"{scen}-{reading}-{sign}"
    out.mkdir(parents=True, exist_ok=True)
    sim.trace.save(out / "trace.npz")
    write_json(out / "summary.json", s)
    f = s["fleet"]
    return {
        "scenario": scen,
        "q_reading": reading,
        "obstacle_sign": sign,
        "passed": f["passed"],
        "reached_goal": f["reached_goal"],
        "goal_time": f["goal_time"],
        "stall": f["stall"],
        "violations": f["constraint_violations"],
        "collisions": f["collisions"],
        "visibility_breaks": f["visibility_breaks"],
        "envelope_exits": f["envelope_exits"],
        "sim_time": f["sim_time"],
        "min_d": min(x["min_d"] for x in s["followers"]),
        "max_d": max(x["max_d"] for x in s["followers"]),
        "max_beta_ratio": max(x["max_beta_ratio"] for x in s["followers"]),
        "q_leader_mean": s["followers"][0]["q_out_mean"],
        "out": str(out),
    }


def cell(r: dict) -> str:
    if r["violations"] or r["collisions"]:
        kind = "BROKE" if r["violations"] else "COLLIDED"
        return f"{kind} ({r['violations']} steps)"
    if r["reached_goal"]:
        return f"done in {r['goal_time']:.0f} s"
    if r["stall"]:
        return "stall (deadlock)"
    return f"not done in {r['sim_time']:.0f} s"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument(
        "--scenarios", default="straight,study_a,corridor,slalom,doorway,ten_robots,narrow_gap"
    )
    args = ap.parse_args()
    scens = args.scenarios.split(",")
    jobs = [(s, r, g) for s in scens for r, g in VARIANTS]
    with ProcessPoolExecutor(args.jobs) as ex:
        rows = list(ex.map(run_one, jobs))
    (REPO / "docs").mkdir(exist_ok=True)
    write_json(REPO / "docs" / "results.json", rows)
    head = "| course | " + " | ".join(f"{r} / {g}" for r, g in VARIANTS) + " |"
    lines = [head, "|" + "---|" * (len(VARIANTS) + 1)]
    for s in scens:
        cells = [
            cell(
                next(
                    x
                    for x in rows
                    if x["scenario"] == s and x["q_reading"] == r and x["obstacle_sign"] == g
                )
            )
            for r, g in VARIANTS
        ]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    write_atomic(REPO / "docs" / "results_table.md", table + "\n")
    print(table)
    from sim_bridge.plots import plot_trace
    from sim_bridge.scenario import load_scenario

    for s in ("study_a", "narrow_gap"):
        if s in scens:
            tr = REPO / "runs" / "q_study" / f"{s}-guarded-closing" / "trace.npz"
            ls = load_scenario(REPO / "configs" / "scenarios" / f"{s}.yaml")
            c = ls.configs[1]
            plot_trace(
                tr,
                REPO / "docs" / "img" / s,
                title=f"{s} (guarded, closing)",
                ids=ls.ids[1:],
                world=ls.world,
                beta_con=c.controller.beta_con,
                d_con=c.controller.d_con,
                radius=c.geometry.radius,
            )


if __name__ == "__main__":
    main()
