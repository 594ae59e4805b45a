"""``platoon-sim``: run a simulated platoon on a scenario and judge it.

With no arguments it runs the default scenario (the Study A course) with the
multi-process backend: a sim bridge plus one ``platoon-agent`` process per
robot over Zenoh on loopback. ``--backend inprocess`` runs the same controller
in one numpy loop (fast; for studies and tests).

Writes ``OUT/summary.json`` (atomically) and prints a table; exit status 0
only when no hard constraint broke, every halt a fault required happened and
the leader reached its goal (2: bad config, 1: a constraint broke, a halt did
not happen, the goal was missed, a process died, or OUT is full: one line
"no space left on OUT").
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import Any

from agent.core.cliargs import OneLineParser, add_config_args, positive_float, seed_int
from agent.core.files import no_space, write_json
from agent.core.schema import ConfigError
from sim_bridge.paths import DEFAULT_SCENARIO


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(
        prog="platoon-sim",
        description="Simulate a platoon of camera-following unicycle robots on a scenario, "
        "check every step against the paper's constraints, write OUT/summary.json.",
        epilog="Examples:\n  platoon-sim                       # Study A course, multi-process\n"
        "  platoon-sim --backend inprocess --scenario configs/scenarios/slalom.yaml\n"
        "  platoon-sim --set controller.q_reading=printed --out runs/printed\n"
        "Exit status: 0 pass, 1 constraint broken / goal missed / process died, "
        "2 bad configuration.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--scenario",
        type=Path,
        default=DEFAULT_SCENARIO,
        help=f"scenario YAML (default: {DEFAULT_SCENARIO.name})",
    )
    ap.add_argument(
        "--backend",
        choices=("multiprocess", "inprocess"),
        default="multiprocess",
        help="multiprocess: bridge + one agent process per robot over Zenoh "
        "(default); inprocess: one numpy loop",
    )
    ap.add_argument(
        "--out", type=Path, default=None, help="output directory (default: runs/<scenario>-<time>)"
    )
    add_config_args(
        ap,
        with_config=False,
        set_help="override a robot config field for every robot, e.g. "
        "controller.q_reading=printed (repeatable)",
    )
    ap.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        help="override the scenario duration (s)",
    )
    ap.add_argument("--seed", type=seed_int, default=None, help="override the scenario seed")
    ap.add_argument(
        "--viewer",
        action="store_true",
        help="stream telemetry to a Rerun viewer (started if needed) as well",
    )
    ap.add_argument(
        "--no-record",
        action="store_true",
        help="do not save a .rrd recording nor the tick log (OUT/ticks/)",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument(
        "--plots",
        action="store_true",
        help="write PNG plots of errors against their bounds (in-process backend)",
    )
    ap.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault, e.g. kind=agent_freeze,robot=f2,start=20,end=25 "
        "(kinds: camera_dropout [p=, burst=], lidar_noise sigma=, lidar_spurious "
        "[p=, r_min=, r_max=], q_drop [p=], q_delay delay=, q_cut; multi-process only: "
        "agent_kill, agent_freeze, agent_restart; in-process only: motor_stuck, "
        "camera_blind); repeatable, see docs/safety.md",
    )
    ap.add_argument(
        "--ros2",
        choices=("rmw_zenoh", "bridge"),
        default=None,
        help="multi-process: also run platoon-ros2 for the fleet (docs/ros2.md) and print "
        "the endpoint a ROS 2 node or router connects to",
    )
    ap.add_argument(
        "--step-timeout",
        type=positive_float,
        default=5.0,
        help="multi-process lockstep: wall seconds the bridge waits for a robot's "
        "command each step before counting a miss (default 5)",
    )
    return ap


def _progress(quiet: bool, duration: float):
    def report(t: float, info: dict[str, Any]) -> None:
        if quiet:
            return
        bits = " ".join(f"{k}={v}" for k, v in info.items())
        print(f"[platoon-sim] t = {t:6.1f} / {duration:.0f} s  {bits}", flush=True)

    return report


def run_inprocess(args: argparse.Namespace, ls: Any, out: Path) -> dict[str, Any]:
    from sim_bridge.backends.inprocess import BatchSim
    from sim_bridge.backends.inprocess_record import ticks_dir

    # every robot's ticks in OUT/ticks/ for platoon-replay, as the agents write them
    sim = BatchSim(ls, ticks_dir=ticks_dir(out, record=not args.no_record))
    try:
        summary = sim.run(_progress(args.quiet, ls.scenario.duration))
    finally:
        if sim.recorder is not None:
            sim.recorder.close()
    sim.trace.save(out / "trace.npz")
    if args.plots:
        from sim_bridge.plots import plot_trace

        c = ls.configs[1]
        plot_trace(
            out / "trace.npz",
            out,
            title=ls.scenario.name,
            ids=ls.ids[1:],
            world=ls.world,
            beta_con=c.controller.beta_con,
            d_con=c.controller.d_con,
            radius=c.geometry.radius,
        )
    if not args.no_record:
        try:
            from sim_bridge.record import record_trace  # type: ignore[import-not-found]

            record_trace(ls, out / "trace.npz", out / "recording.rrd")
            summary["recording"] = str(out / "recording.rrd")
        except ImportError:
            pass
    return summary


def _exit_on_signal(signum: int, _frame: object) -> None:
    # SystemExit unwinds through every ``finally``: the multi-process backend
    # then terminates the bridge and the agents (none may outlive the run).
    # SIGKILL runs no finally: then each child notices on its own that its
    # parent is gone (agent/core/lifetime.py).
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _exit_on_signal)
    signal.signal(signal.SIGHUP, _exit_on_signal)  # a closed terminal
    args = build_parser().parse_args(argv)
    from agent.runtime.preflight import check_writable
    from sim_bridge.scenario import load_run

    try:
        ls = load_run(
            args.scenario, args.overrides, args.fault, args.backend, args.duration, args.seed
        )
    except ConfigError as exc:
        print(f"platoon-sim: {exc.one_line()}", file=sys.stderr)
        return 2
    if args.ros2:
        from drivers.ros2.rmw import ros_name_problem

        bad = [p for p in map(ros_name_problem, [ls.scenario.fleet, *ls.ids]) if p]
        if args.backend != "multiprocess" or bad:
            why = bad[0] if bad else "needs --backend multiprocess"
            print(f"platoon-sim: --ros2: {why}", file=sys.stderr)
            return 2
    out = args.out or Path("runs") / f"{ls.scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        check_writable("--out", str(out / "summary.json"))
    except OSError as exc:
        print(f"platoon-sim: --out = '{out}': cannot create: {exc.strerror}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"platoon-sim: {exc.one_line()}", file=sys.stderr)
        return 2
    stage = "the run stopped"
    try:
        # a summary.json left in OUT after this run is this run's
        (out / "summary.json").unlink(missing_ok=True)
        summary = _run(args, ls, out)
        stage = "summary.json not written"
        write_json(out / "summary.json", summary)
    except OSError as exc:
        if not no_space(exc):
            raise
        print(f"platoon-sim: no space left on {out} ({stage})", file=sys.stderr)
        return 1
    _report(ls, summary, out)
    fleet = summary["fleet"]
    return 0 if fleet["passed"] and not summary.get("process_failures") else 1


def _run(args: argparse.Namespace, ls: Any, out: Path) -> dict[str, Any]:
    if args.backend == "inprocess":
        return run_inprocess(args, ls, out)
    from sim_bridge.backends.multiproc import run_multiprocess

    return run_multiprocess(args, ls, out)


def _report(ls: Any, summary: dict[str, Any], out: Path) -> None:
    from sim_bridge.world.monitor import format_table

    print(
        f"scenario {ls.scenario.name} ({summary.get('backend')}), "
        f"q reading {summary.get('q_reading')}, obstacle sign {summary.get('obstacle_sign')}"
    )
    print(format_table(summary))
    for reason in summary["fleet"].get("fault_failures", []):
        print(f"FAIL: {reason}")
    print(f"summary: {out / 'summary.json'}")


if __name__ == "__main__":
    sys.exit(main())
