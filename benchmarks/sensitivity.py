"""How much of each imperfection the default controller survives (issue 17, part 4).

For each course and each imperfection of ``realism:`` (docs/realism.md), raise its
level, alone (every other one ideal), until the default reading (the robot
config's controller, ``q_reading`` and all, unchanged) first

* **loses** the predecessor: a follower's camera does not see it (a
  ``lost_predecessor`` event after the start) or the monitor counts a visibility
  break (out of the field of view, or the line of sight blocked);
* **breaks** a hard constraint: a collision, or a distance / bearing bound of
  eq. (5) violated;
* **stalls**: the monitor's stall (no robot moved for ``monitor.stall_seconds``);
* or is too **slow**: no stall, but the leader short of its goal when the
  scenario's duration ends (the platoon crawls: q small, stop-and-go).

The level before the first failure is what the hardware must do at least as well
as. Each run is the in-process batch simulator (the same models as the
multi-process backend, sim_bridge/backends/stepper.py); a failing run stops at
its first failure. Usage::

    .venv/bin/python benchmarks/sensitivity.py [--scenario NAME ...] [--only KNOB,...]
        [--seed N] [--json OUT] [--doc docs/realism.md] [--quiet]

Writes the table (markdown) into ``--doc`` between the sensitivity markers, and
every run's verdict as JSON, both atomically. Exit 0, or 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

BEGIN = "<!-- sensitivity:begin (benchmarks/sensitivity.py writes this section) -->"
END = "<!-- sensitivity:end -->"


@dataclass(frozen=True)
class Knob:
    name: str
    """What the table calls it."""
    sets: tuple[str, ...]
    """``--set`` templates, ``{v}`` replaced by the level."""
    levels: tuple[float, ...]
    """From mild to severe (the order the runs take)."""
    unit: str


KNOBS = (
    Knob("motor lag tau", ("realism.motor.tau={v}",), (0.05, 0.1, 0.2, 0.4, 0.8, 1.6), "s"),
    Knob(
        "wheel quantum",
        ("realism.motor.wheel_quantum={v}",),
        (0.005, 0.01, 0.02, 0.05, 0.1, 0.2),
        "m/s",
    ),
    Knob(
        "accel limit",
        ("realism.motor.accel_limit={v}",),
        (2.0, 1.0, 0.5, 0.25, 0.12, 0.06),
        "m/s^2",
    ),
    Knob(
        "wheel slip share",
        ("realism.slip.share={v}", "realism.slip.noise_std=0.01"),
        (0.02, 0.05, 0.1, 0.2, 0.4, 0.8),
        "",
    ),
    Knob("camera fps", ("realism.camera.fps={v}",), (30.0, 15.0, 10.0, 5.0, 2.0, 1.0), "Hz"),
    Knob("camera latency", ("realism.camera.latency={v}",), (0.05, 0.1, 0.2, 0.4, 0.8, 1.6), "s"),
    Knob(
        "blur yaw rate",
        ("realism.camera.blur_yaw_rate={v}",),
        (2.0, 1.0, 0.5, 0.3, 0.2, 0.1),
        "rad/s",
    ),
    Knob(
        "LiDAR rotation (timed)",
        ("realism.lidar.rotation_timing=true", "lidar.rate_hz={v}"),
        (10.0, 5.0, 2.0, 1.0),
        "Hz",
    ),
    Knob("clock offset max", ("realism.clock.offset_max={v}",), (0.05, 0.2, 0.5, 1.0, 2.0), "s"),
    Knob("q link delay", ("realism.link.delay={v}",), (0.05, 0.1, 0.2, 0.4, 0.8), "s"),
    Knob("q link jitter", ("realism.link.jitter={v}",), (0.05, 0.1, 0.2, 0.4, 0.8), "s"),
)

CHECK_EVERY = 20
"""Steps between the early-stop checks of a run."""


def judge(sim: Any) -> str | None:
    """The first failure of the run so far: ``lost``, ``broken``, ``stall``, or None
    (``slow`` is decided at the end of the run)."""
    mon = sim.monitor
    if not mon.hard_ok:
        return "broken"
    if mon.visibility_breaks > 0 or any(
        e["kind"] == "lost_predecessor" and e["t"] > 0 for e in mon.events
    ):
        return "lost"
    if mon.stalled:
        return "stall"
    return None


def run_once(scenario: Path, sets: list[str], seed: int | None) -> dict[str, Any]:
    """One in-process run, stopped at its first failure: its verdict."""
    from sim_bridge.backends.inprocess import BatchSim
    from sim_bridge.scenario import load_scenario

    extra = [] if seed is None else [f"seed={seed}"]
    ls = load_scenario(scenario, [*sets, *extra])
    sim = BatchSim(ls, trace_every=10**9)
    sc = ls.scenario
    t0 = time.perf_counter()
    failure = None
    for k in range(round(sc.duration / sc.dt)):
        sim.step()
        mon = sim.monitor
        if k % CHECK_EVERY == 0 and (failure := judge(sim)) is not None:
            break
        goal = mon.goal_time if mon.goal_reached else None
        if goal is not None and mon.t - goal >= sc.monitor.settle_seconds:
            break
    else:
        failure = judge(sim)
    failure = failure or judge(sim)
    if failure is None and not sim.monitor.goal_reached:
        failure = "slow"  # no stall, but the goal not reached in the scenario's duration
    return {
        "failure": failure,
        "sim_time": round(sim.monitor.t, 2),
        "wall": round(time.perf_counter() - t0, 2),
        "envelope_exits": sum(
            f.envelope_exits_d + f.envelope_exits_beta for f in sim.monitor.followers
        ),
    }


def _fmt(v: float, unit: str) -> str:
    return f"{v:g} {unit}".strip()


def search(path: Path, knob: Knob, seed: int | None, quiet: bool) -> dict[str, Any]:
    """The first failing level of ``knob`` on ``path`` by bisection over its levels
    (assuming a failure at one level means a failure at every more severe one):
    about log2(levels) + 1 runs instead of one per level."""
    runs: dict[float, dict[str, Any]] = {}
    lo, hi = 0, len(knob.levels)  # the first failing index is in [lo, hi]; hi = none fails
    while lo < hi:
        mid = (lo + hi) // 2
        v = knob.levels[mid]
        res = run_once(path, [s.format(v=v) for s in knob.sets], seed)
        runs[v] = {"level": v, **res}
        if not quiet:
            print(
                f"[sensitivity] {path.stem} {knob.name} = {_fmt(v, knob.unit)}: "
                f"{res['failure'] or 'pass'} (sim {res['sim_time']:g} s, wall {res['wall']:g} s)",
                flush=True,
            )
        if res["failure"] is None:
            lo = mid + 1
        else:
            hi = mid
    first = runs.get(knob.levels[hi]) if hi < len(knob.levels) else None
    return {
        "course": path.stem,
        "knob": knob.name,
        "unit": knob.unit,
        "survived": knob.levels[hi - 1] if hi > 0 else None,
        "first_failure": None if first is None else first["level"],
        "failure": None if first is None else first["failure"],
        "tested": list(knob.levels),
        "runs": sorted(runs.values(), key=lambda r: knob.levels.index(r["level"])),
    }


def _ideal(path: Path, seed: int | None, quiet: bool) -> dict[str, Any]:
    res = run_once(path, [], seed)
    if not quiet:
        print(f"[sensitivity] {path.stem} ideal: {res['failure'] or 'pass'}", flush=True)
    return {"course": path.stem, "knob": None, **res}


def sweep(
    scenarios: list[Path],
    knobs: list[Knob],
    seed: int | None,
    quiet: bool,
    jobs: int,
    partial: Path | None = None,
) -> dict[str, Any]:
    """Every course: an ideal run, and each knob's search; ``jobs`` worker processes.
    ``partial``: the results so far are written there after each search (a run cut
    short still leaves a table: ``--table-from``)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    t_start = time.perf_counter()
    out: dict[str, Any] = {p.stem: {"ideal": None, "rows": []} for p in scenarios}
    order = {
        (p.stem, k.name): i for i, (p, k) in enumerate((p, k) for p in scenarios for k in knobs)
    }
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futs = [pool.submit(_ideal, p, seed, quiet) for p in scenarios]
        futs += [pool.submit(search, p, k, seed, quiet) for p in scenarios for k in knobs]
        for n, fut in enumerate(as_completed(futs), 1):
            res = fut.result()
            if res["knob"] is None:
                out[res["course"]]["ideal"] = res
            else:
                out[res["course"]]["rows"].append(res)
            if partial is not None:
                from agent.core.files import write_json

                out["_wall_s"] = round(time.perf_counter() - t_start, 1)
                write_json(partial, {**out, "_partial": True})
            if not quiet:
                el = (time.perf_counter() - t_start) / 60
                print(f"[sensitivity] {n}/{len(futs)} searches done, {el:.1f} min", flush=True)
    for course in [v for k, v in out.items() if not k.startswith("_")]:
        course["rows"].sort(key=lambda r: order[(r["course"], r["knob"])])
    out["_wall_s"] = round(time.perf_counter() - t_start, 1)
    return out


WHAT = {
    "lost": "loses the predecessor",
    "broken": "breaks a constraint",
    "stall": "stalls",
    "slow": "goal not reached in the duration",
}


def reclassify(results: dict[str, Any], duration: float) -> None:
    """Results of a run before ``slow`` existed: a ``stall`` that lasted the whole
    duration was the goal not reached in time (the monitor ends a real stall early)."""
    for course, res in results.items():
        if course.startswith("_"):
            continue
        ideal = [res["ideal"]] if res["ideal"] is not None else []
        for r in [*ideal, *(x for row in res["rows"] for x in row["runs"])]:
            if r["failure"] == "stall" and r["sim_time"] >= duration - 0.05:
                r["failure"] = "slow"
        for row in res["rows"]:
            first = [x for x in row["runs"] if x["level"] == row["first_failure"]]
            if first:
                row["failure"] = first[0]["failure"]


def table(results: dict[str, Any], load: str, seed: int | None) -> str:
    """The markdown section for docs/realism.md."""
    lines = [
        BEGIN,
        "",
        f"Measured by `benchmarks/sensitivity.py` (in-process backend, seed "
        f"{'of each scenario' if seed is None else seed}, one run per level; each "
        f"imperfection alone, every other one ideal; the levels in bold were run, the "
        f"first failing one found by bisection, assuming a failure at a level means one "
        f"at every more severe level) in {results['_wall_s'] / 60:.1f} min of wall time "
        f"on 2 shared cores, load average (1 / 5 / 15 min) {load} at the end.",
        "",
    ]
    for course, res in results.items():
        if course.startswith("_"):
            continue
        ideal = res["ideal"]
        cut = results.get("_partial") and len(res["rows"]) < len(KNOBS)
        done = (
            f"Only {len(res['rows'])} of the {len(KNOBS)} imperfections: the run was cut "
            "short at the deadline. "
            if cut
            else ""
        )
        verdict = (
            "not run"
            if ideal is None
            else f"{WHAT.get(ideal['failure'], 'passes')} (sim {ideal['sim_time']:g} s)"
        )
        lines += [
            f"### {course}",
            "",
            f"{done}Ideal run: {verdict}.",
            "",
            "| imperfection | levels | last level passed | first failing level | fails how |",
            "|---|---|---|---|---|",
        ]
        for r in res["rows"]:
            u = r["unit"]
            ran = {x["level"] for x in r["runs"]}
            tried = ", ".join(f"**{v:g}**" if v in ran else f"{v:g}" for v in r["tested"]) + (
                f" {u}" if u else ""
            )
            passed = "none" if r["survived"] is None else _fmt(r["survived"], u)
            if r["first_failure"] is None:
                first, how = f"none up to {_fmt(r['tested'][-1], u)}", "-"
            else:
                first, how = _fmt(r["first_failure"], u), WHAT[r["failure"]]
            lines.append(f"| {r['knob']} | {tried} | {passed} | {first} | {how} |")
        lines.append("")
    lines.append(END)
    return "\n".join(lines) + "\n"


def write_doc(doc: Path, section: str) -> None:
    """Replace the marked section of ``doc`` (or append it), atomically."""
    from agent.core.files import write_atomic

    text = doc.read_text() if doc.exists() else ""
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1].lstrip("\n")
        text = head + section + tail
    else:
        text = text.rstrip("\n") + "\n\n" + section
    write_atomic(doc, text)


def default_scenarios() -> list[Path]:
    """Study A, and Study B and the experiment course when shipped."""
    from sim_bridge.paths import SCENARIOS

    names = ["study_a", "study_b", "experiment"]
    return [SCENARIOS / f"{n}.yaml" for n in names if (SCENARIOS / f"{n}.yaml").exists()]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="sensitivity",
        description="Raise each realism imperfection alone until the default controller "
        "first loses its predecessor, breaks a constraint or stalls; write the table "
        "to docs/realism.md (in-process backend; a progress line per run).",
    )
    ap.add_argument(
        "--scenario",
        action="append",
        default=None,
        help="a shipped scenario's name or a YAML (repeatable; default: study_a, and "
        "study_b / experiment when shipped)",
    )
    names = ", ".join(k.name for k in KNOBS)
    ap.add_argument("--only", default="", help=f"comma-separated imperfections ({names})")
    ap.add_argument("--seed", type=int, default=None, help="override each scenario's seed")
    ap.add_argument(
        "--json",
        type=Path,
        default=REPO / "benchmarks" / "results" / "sensitivity.json",
        help="every run's verdict (default benchmarks/results/sensitivity.json)",
    )
    ap.add_argument(
        "--doc",
        type=Path,
        default=REPO / "docs" / "realism.md",
        help="the markdown file whose sensitivity section is replaced (default docs/realism.md)",
    )
    ap.add_argument("--no-doc", action="store_true", help="do not write --doc")
    ap.add_argument(
        "--table-from",
        type=Path,
        default=None,
        metavar="JSON",
        help="run nothing: write the table of an earlier run's --json into --doc",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument(
        "--jobs", type=int, default=2, help="worker processes (default 2: the machine's cores)"
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import configs
    from agent.core.files import write_json
    from agent.core.schema import ConfigError

    if args.table_from is not None:
        import json

        try:
            results = json.loads(args.table_from.read_text())
        except (OSError, ValueError) as exc:
            print(f"sensitivity: --table-from: {exc}", file=sys.stderr)
            return 2
        for course in [c for c in results if not c.startswith("_")]:
            from sim_bridge.scenario import load_scenario

            sc = load_scenario(configs.resolve(course, "scenario")).scenario
            reclassify({course: results[course]}, sc.duration)
        section = table(results, results.get("_load", "?"), args.seed)
        if not args.no_doc:
            write_doc(args.doc, section)
        print(section)
        return 0
    knobs = list(KNOBS)
    if args.only:
        wanted = [w.strip() for w in args.only.split(",") if w.strip()]
        unknown = [w for w in wanted if w not in {k.name for k in KNOBS}]
        if unknown:
            print(f"sensitivity: --only: unknown imperfection {unknown[0]!r}", file=sys.stderr)
            return 2
        knobs = [k for k in KNOBS if k.name in wanted]
    try:
        scenarios = (
            [Path(configs.resolve(s, "scenario")) for s in args.scenario]
            if args.scenario
            else default_scenarios()
        )
        results = sweep(scenarios, knobs, args.seed, args.quiet, args.jobs, args.json)
    except ConfigError as exc:
        print(f"sensitivity: {exc.one_line()}", file=sys.stderr)
        return 2
    load = " / ".join(f"{v:.1f}" for v in os.getloadavg())
    results["_load"] = load
    write_json(args.json, results)
    section = table(results, load, args.seed)
    if not args.no_doc:
        write_doc(args.doc, section)
    print(section)
    return 0


if __name__ == "__main__":
    sys.exit(main())
