"""Run every shipped course under the literal law (as printed), every q reading
(and both obstacle-term signs for two of them) and the default without the
follower mask, on the in-process backend; write docs/results.json and
docs/results_table.md (the tables of docs/results.md), and the plots of the
default reading on the Study A and narrow-gap courses.

    .venv/bin/python scripts/q_study.py [--jobs 2] [--scenarios a,b]
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from agent.core.files import write_atomic, write_json  # noqa: E402

# (column label, overrides). "literal" is the follower law exactly as printed:
# the printed q (23, 25), the printed sign of the obstacle term in (26, 27) and
# the initial values printed below (29); every other column uses the centred
# start. All columns share the follower mask and the leader's clearance rules.
DEFAULT = {"q_reading": "guarded", "obstacle_sign": "closing"}
VARIANTS: list[tuple[str, dict[str, str]]] = [
    (
        "literal (printed q, printed sign, printed start)",
        {"q_reading": "printed", "obstacle_sign": "printed", "start_envelope": "printed"},
    ),
    ("printed q / closing", {"q_reading": "printed", "obstacle_sign": "closing"}),
    ("excess / closing", {"q_reading": "excess", "obstacle_sign": "closing"}),
    ("width / closing", {"q_reading": "width", "obstacle_sign": "closing"}),
    ("**guarded / closing**", DEFAULT),
    ("width / printed", {"q_reading": "width", "obstacle_sign": "printed"}),
    ("guarded / printed", {"q_reading": "guarded", "obstacle_sign": "printed"}),
    ("guarded / closing, no follower mask", {**DEFAULT, "follower_mask": "none"}),
]
LONG = {"straight_15", "straight_30"}
"""Obstacle-free long platoons: only the literal law, the default and the
default without the follower mask (the other readings differ only by the q
steady state, which the 5-robot straight already shows)."""
LONG_COLUMNS = (0, 4, 7)
ALL = (
    "straight,study_a,corridor,corner,slalom,doorway,ten_robots,narrow_gap,straight_15,straight_30"
)


def slug(ov: dict[str, str]) -> str:
    return "-".join(ov[k] for k in sorted(ov))


def run_one(job: tuple[str, int]) -> dict:
    scen, col = job
    label, ov = VARIANTS[col]
    import numpy as np

    from sim_bridge.backends.inprocess import BatchSim
    from sim_bridge.scenario import load_scenario

    ls = load_scenario(
        REPO / "configs" / "scenarios" / f"{scen}.yaml",
        [f"controller.{k}={v}" for k, v in ov.items()],
    )
    sim = BatchSim(ls)
    s = sim.run()
    out = REPO / "runs" / "q_study" / f"{scen}-{slug(ov)}"
    out.mkdir(parents=True, exist_ok=True)
    sim.trace.save(out / "trace.npz")
    write_json(out / "summary.json", s)
    tr = sim.trace.arrays()
    moved = np.flatnonzero(tr["leader_u"] > 1e-3)
    f_obst = np.maximum(tr["f_l"], tr["f_r"])
    f = s["fleet"]
    return {
        "scenario": scen,
        "column": label,
        **{k: ov.get(k, "") for k in ("q_reading", "obstacle_sign")},
        "start_envelope": ov.get("start_envelope", "centred"),
        "follower_mask": ov.get("follower_mask", "sector"),
        "robots": len(ls.ids),
        "passed": f["passed"],
        "reached_goal": f["reached_goal"],
        "goal_time": f["goal_time"],
        "stall": f["stall"],
        "stall_time": f["stall_time"],
        "violations": f["constraint_violations"],
        "collisions": f["collisions"],
        "visibility_breaks": f["visibility_breaks"],
        "envelope_exits": f["envelope_exits"],
        "sim_time": f["sim_time"],
        "wall_time": f["wall_time"],
        "leader_first_moves": float(tr["t"][moved[0]]) if len(moved) else None,
        "leader_min_clearance": f["leader_min_clearance"],
        "max_f_obstacle": round(float(f_obst.max()), 3),
        "max_f_obstacle_per_follower": [round(float(v), 3) for v in f_obst.max(axis=0)],
        "min_d": min(x["min_d"] for x in s["followers"]),
        "max_d": max(x["max_d"] for x in s["followers"]),
        "max_beta_ratio": max(x["max_beta_ratio"] for x in s["followers"]),
        "q_leader_mean": s["followers"][0]["q_out_mean"],
        "out": str(out.relative_to(REPO)),
    }


def cell(r: dict | None) -> str:
    if r is None:
        return "-"
    if r["violations"] or r["collisions"]:
        kind = "BROKE" if r["violations"] else "COLLIDED"
        return f"{kind} ({r['violations'] or r['collisions']} steps)"
    if r["reached_goal"]:
        return f"done in {r['goal_time']:.0f} s"
    if r["stall"]:
        return f"stall at {r['stall_time']:.0f} s"
    return f"not done in {r['sim_time']:.0f} s"


def _jobs(scens: list[str]) -> list[tuple[str, int]]:
    """(scenario, variant column) pairs to run; the long courses only in
    :data:`LONG_COLUMNS`. The default, the unmasked default and the literal law
    first (the columns read most), then the rest."""
    jobs = [
        (s, c) for s in scens for c in range(len(VARIANTS)) if s not in LONG or c in LONG_COLUMNS
    ]
    jobs.sort(key=lambda j: {4: 0, 7: 1, 0: 2}.get(j[1], 3))
    return jobs


def _rows(args: argparse.Namespace, jobs: list[tuple[str, int]], partial: Path) -> list[dict]:
    """The result rows: read from ``partial`` (--table-only, --resume), then the
    jobs still missing run in parallel (not with --table-only), each row appended
    to ``partial`` as it comes so an interrupted study can resume."""
    if args.table_only or args.resume:
        rows = [json.loads(x) for x in partial.read_text().splitlines() if x.strip()]
        done = {(r["scenario"], r["column"]) for r in rows}
        jobs = [j for j in jobs if (j[0], VARIANTS[j[1]][0]) not in done]
    if args.table_only:
        pass
    else:
        partial.parent.mkdir(parents=True, exist_ok=True)
        if not args.resume:
            partial.write_text("")
            rows = []
        with ProcessPoolExecutor(args.jobs) as ex:
            futures = [ex.submit(run_one, j) for j in jobs]
            for fut in as_completed(futures):  # each row saved as it comes
                row = fut.result()
                rows.append(row)
                with partial.open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
    return rows


def _table(rows: list[dict], scens: list[str]) -> str:
    """The two markdown tables of docs/results_table.md: outcome per course and
    variant, then start-up, clearance and obstacle term."""

    def find(s: str, c: int) -> dict | None:
        label = VARIANTS[c][0]
        return next((x for x in rows if x["scenario"] == s and x["column"] == label), None)

    head = "| course | " + " | ".join(v[0] for v in VARIANTS) + " |"
    lines = [head, "|" + "---|" * (len(VARIANTS) + 1)]
    for s in scens:
        lines.append(
            f"| {s} | " + " | ".join(cell(find(s, c)) for c in range(len(VARIANTS))) + " |"
        )
    lines += [
        "",
        "Start-up (the leader's first motion, sim time), the leader's least clearance"
        " (distance to an obstacle minus its radius) and the largest obstacle term"
        " max(f_l, f_r) of any follower, with and without the follower mask:",
        "",
        "| course | robots | leader moves at, literal / default [s] | leader min clearance,"
        " literal / default [m] | max f, mask / no mask [1/m] |",
        "|---|---|---|---|---|",
    ]

    def num(r: dict | None, key: str, fmt: str) -> str:
        return "-" if r is None or r[key] is None else format(r[key], fmt)

    for s in scens:
        lit, dft, nom = find(s, 0), find(s, 4), find(s, 7)
        n = (dft or lit or {}).get("robots", "-")
        lines.append(
            f"| {s} | {n} | {num(lit, 'leader_first_moves', '.1f')} / "
            f"{num(dft, 'leader_first_moves', '.1f')} | "
            f"{num(lit, 'leader_min_clearance', '.3f')} / "
            f"{num(dft, 'leader_min_clearance', '.3f')} | "
            f"{num(dft, 'max_f_obstacle', '.2f')} / {num(nom, 'max_f_obstacle', '.2f')} |"
        )
    return "\n".join(lines)


def _plots(scens: list[str]) -> None:
    """The default variant's trace plots (docs/img) of the courses the docs show."""
    from sim_bridge.plots import plot_trace
    from sim_bridge.scenario import load_scenario

    for s in ("study_a", "narrow_gap"):
        if s in scens:
            tr = REPO / "runs" / "q_study" / f"{s}-{slug(DEFAULT)}" / "trace.npz"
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--scenarios", default=ALL)
    ap.add_argument(
        "--table-only", action="store_true", help="rebuild the tables from runs/q_study/rows.jsonl"
    )
    ap.add_argument("--resume", action="store_true", help="run only what rows.jsonl lacks")
    args = ap.parse_args()
    scens = args.scenarios.split(",")
    rows = _rows(args, _jobs(scens), REPO / "runs" / "q_study" / "rows.jsonl")
    (REPO / "docs").mkdir(exist_ok=True)
    write_json(REPO / "docs" / "results.json", rows)
    table = _table(rows, scens)
    write_atomic(REPO / "docs" / "results_table.md", table + "\n")
    print(table)
    _plots(scens)


if __name__ == "__main__":
    main()
