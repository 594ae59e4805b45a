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
from agent.core.files import no_space, require_free_space, write_json
from agent.core.schema import ConfigError
from drivers.extras import MissingExtra, extra_hint, require
from sim_bridge.backends.runloop import ProgressReport
from sim_bridge.paths import DEFAULT_SCENARIO


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(
        prog="platoon-sim",
        description="Simulate a platoon of camera-following unicycle robots on a scenario, "
        "check every step against the paper's constraints, write OUT/summary.json.",
        epilog="Examples:\n  platoon-sim                       # Study A course, multi-process\n"
        "  platoon-sim --list-scenarios      # the shipped courses\n"
        "  platoon-sim --backend inprocess --scenario slalom --plots\n"
        "  platoon-sim --scenario my_course.yaml --out runs/mine\n"
        "  platoon-sim --set controller.q_reading=printed --out runs/printed\n"
        "Exit status: 0 pass, 1 constraint broken / goal missed / process died, "
        "2 bad configuration.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO.stem,
        help="a shipped scenario's name (see --list-scenarios) or a scenario YAML file "
        f"(docs/scenarios.md; default: {DEFAULT_SCENARIO.stem})",
    )
    ap.add_argument(
        "--list-scenarios",
        action="store_true",
        help="print the shipped scenarios (name, robots, description) and exit",
    )
    ap.add_argument(
        "--schema",
        action="store_true",
        help="print the scenario file's JSON Schema (keys and types, docs/scenarios.md) and exit",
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
        set_help="override a field (repeatable; YAML values): a scenario field "
        "(dt=0.005, monitor.stall_seconds=90, lidar.beams=180: docs/scenarios.md) or "
        "one of every robot's config (controller.q_reading=printed)",
    )
    ap.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        help="override the scenario duration (s)",
    )
    ap.add_argument("--seed", type=seed_int, default=None, help="override the scenario seed")
    ap.add_argument(
        "--realism",
        choices=("ideal", "realistic"),
        default=None,
        help="the scenario's realism profile: ideal (every imperfection off) or realistic "
        "(motor lag, slip, camera timing, LiDAR rotation timing, clock offsets, link "
        "delay, with the robot config's defaults: docs/realism.md); fields are set "
        "with --set realism.motor.tau=0.2",
    )
    ap.add_argument(
        "--viewer",
        nargs="?",
        const=9876,
        default=None,
        type=_port,
        metavar="PORT",
        help="stream the run to a live Rerun viewer on 127.0.0.1:PORT (default 9876; "
        "started if none listens) as well; both backends; needs the 'rerun' extra",
    )
    ap.add_argument(
        "--no-record",
        action="store_true",
        help="do not save the .rrd recording (OUT/rrd/*.rrd multi-process, "
        "OUT/recording.rrd in-process; recording needs the 'rerun' extra) nor the tick log "
        "(OUT/ticks/, for platoon-replay)",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument(
        "--plots",
        action="store_true",
        help="also write PNG plots (errors against their bounds, velocities, q, paths) "
        "to OUT after summary.json; both backends; needs the 'plots' extra",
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


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} not in [1, 65535]")
    return port


def _progress(quiet: bool, duration: float) -> ProgressReport:
    return ProgressReport("[platoon-sim]", quiet, duration, sys.stdout.isatty())


def run_inprocess(args: argparse.Namespace, ls: Any, out: Path) -> dict[str, Any]:
    from sim_bridge.backends.inprocess import BatchSim
    from sim_bridge.backends.inprocess_record import ticks_dir

    # every robot's ticks in OUT/ticks/ for platoon-replay, as the agents write them
    sim = BatchSim(ls, ticks_dir=ticks_dir(out, record=not args.no_record))
    tel = None
    rrd = None if args.no_record else out / "recording.rrd"
    viewer_url = _viewer_url(args.viewer) if args.viewer else None
    if rrd is not None or viewer_url:
        from sim_bridge.backends.inprocess_telemetry import attach

        if rrd is not None:
            rrd.unlink(missing_ok=True)  # a recording left in OUT after this run is this run's
            require_free_space(rrd)  # ENOSPC: "no space left on OUT" in one line
        tel = attach(sim, rrd, viewer_url)
    progress = _progress(args.quiet, ls.scenario.duration)
    try:
        summary = sim.run(progress)
    finally:
        progress.end()
        if tel is not None:
            tel.close()
        if sim.recorder is not None:
            sim.recorder.close()
    sim.trace.save(out / "trace.npz")
    if rrd is not None:
        summary["recording"] = str(rrd)
        summary["recording_id"] = tel.recording_id if tel is not None else ""
    if tel is not None and tel.stats["errors"]:
        summary["telemetry_errors"] = tel.last_error
    return summary


def _viewer_url(port: int) -> str:
    from sim_bridge.viewer import ensure_viewer

    return ensure_viewer(port)


def _plots(args: argparse.Namespace, ls: Any, out: Path) -> None:
    """``--plots``: after summary.json, from the in-process trace or, multi-process,
    from the agents' recordings (their follower series) and the bridge's poses."""
    from sim_bridge.plots import plot_trace

    trace = out / "trace.npz"
    if args.backend != "inprocess":
        from sim_bridge.plots import trace_from_recordings

        trace = trace_from_recordings(sorted((out / "rrd").glob("*.rrd")), ls, out / "trace.npz")
    c = ls.configs[1]
    plot_trace(
        trace,
        out,
        title=ls.scenario.name,
        ids=ls.ids[1:],
        world=ls.world,
        beta_con=c.controller.beta_con,
        d_con=c.controller.d_con,
        radius=c.geometry.radius,
    )


def list_scenarios() -> int:
    """``--list-scenarios``: the shipped courses, one per line."""
    import configs
    from agent.core.config import _read_yaml

    for name in configs.list_scenarios():
        data = _read_yaml(configs.SCENARIOS / f"{name}.yaml")
        robots = len(data.get("robots", [])) if isinstance(data, dict) else 0
        text = str(data.get("description", "")) if isinstance(data, dict) else ""
        first = " ".join(text.split())
        first = first if len(first) <= 70 else first[:67] + "..."
        print(f"{name:<16} {robots:>2} robots  {first}")
    return 0


def _check_flags(args: argparse.Namespace) -> str | None:
    """Flags that cannot work together: one line, before anything runs."""
    if args.plots and args.backend == "multiprocess" and (args.no_record or args.viewer):
        flag = "--no-record" if args.no_record else "--viewer"
        return (
            f"--plots: the multi-process backend plots from OUT/rrd/*.rrd, which {flag} "
            "does not write (use --backend inprocess, or drop one of the flags)"
        )
    return None


def _check_extras(args: argparse.Namespace) -> None:
    """Every optional library the flags need, before anything runs (MissingExtra)."""
    if args.plots:
        require("matplotlib", "--plots")
    if args.viewer:
        require("rerun", "--viewer")
    if not args.no_record:
        require("rerun", "the recording (or pass --no-record)")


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
    if args.realism is not None:  # first, so --set realism.* refines the profile
        args.overrides = [f"realism.profile={args.realism}", *args.overrides]
    early = _before_the_run(args)
    if early is not None:
        return early
    try:
        ls = _load(args)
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
    problem = _prepare_out(out)
    if problem:
        print(f"platoon-sim: {problem}", file=sys.stderr)
        return 2
    return _execute(args, ls, out)


def _before_the_run(args: argparse.Namespace) -> int | None:
    """--list-scenarios / --schema (exit 0), or a flag that cannot work: one line, 2."""
    if args.list_scenarios:
        return list_scenarios()
    if args.schema:
        from agent.core.json_schema import dump
        from sim_bridge.scenario import Scenario

        print(dump(Scenario, "platoon scenario"))
        return 0
    problem = _check_flags(args)
    if not problem:
        try:
            _check_extras(args)
        except MissingExtra as exc:
            problem = str(exc)
    if problem:
        print(f"platoon-sim: {problem}", file=sys.stderr)
        return 2
    return None


def _load(args: argparse.Namespace) -> Any:
    """The scenario as this run uses it (ConfigError: one line; a missing extra too)."""
    import configs
    from sim_bridge.scenario import load_run

    try:
        return load_run(
            configs.resolve(args.scenario, "scenario"),
            args.overrides,
            args.fault,
            args.backend,
            args.duration,
            args.seed,
        )
    except ImportError as exc:
        hint = extra_hint(exc)
        if hint is None:
            raise
        raise ConfigError("--scenario", args.scenario, hint) from None


def _prepare_out(out: Path) -> str:
    """Create OUT and check it is writable; the problem in one line, or ""."""
    from agent.runtime.preflight import check_writable

    try:
        out.mkdir(parents=True, exist_ok=True)
        check_writable("--out", str(out / "summary.json"))
    except OSError as exc:
        return f"--out = '{out}': cannot create: {exc.strerror}"
    except ConfigError as exc:
        return exc.one_line()
    return ""


def _execute(args: argparse.Namespace, ls: Any, out: Path) -> int:
    """Run, write summary.json (before anything optional), plots, the table; exit code."""
    stage = "the run stopped"
    try:
        # a summary.json left in OUT after this run is this run's
        (out / "summary.json").unlink(missing_ok=True)
        summary = _run(args, ls, out)
        stage = "summary.json not written"
        # the verdict first: nothing optional (plots) can keep it from OUT
        write_json(out / "summary.json", summary)
        if args.plots:
            stage = "plots not written"
            _plots(args, ls, out)
    except OSError as exc:
        if not no_space(exc):
            raise
        print(f"platoon-sim: no space left on {out} ({stage})", file=sys.stderr)
        return 1
    _report(ls, summary, out)
    if args.plots:
        print(f"plots: {out}/{{errors,velocities,q,paths}}.png")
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
    for f in summary.get("process_failures", []):
        why = f.get("reason") or f"exit {f.get('exit_code')}"
        err = out / "logs" / f"{f['process']}.err"
        print(f"FAIL: process {f['process']} ({why}); its stderr: {err}")
    print(f"summary: {out / 'summary.json'}")


if __name__ == "__main__":
    sys.exit(main())
