"""``platoon-agent --config ROBOT.yaml``: one robot's onboard process.

Starts the robot's drivers, its Zenoh link and its control loop (leader or
follower by role). ``--check`` validates the configuration and exits.
Exit status: 0 clean stop (SIGINT/SIGTERM: motors zeroed, session closed),
2 bad configuration, 1 a fault that stopped the robot.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from agent.core.cliargs import OneLineParser, add_config_args
from agent.core.schema import ConfigError


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(
        prog="platoon-agent",
        description="Run one robot of a platoon: drivers -> guard -> APC controller "
        "(follower) or VFO waypoint leader, q signal over Zenoh.",
        epilog="Examples:\n  platoon-agent --config amigobot --check   # a shipped config by name\n"
        "  platoon-agent --config configs/amigobot.yaml --check\n"
        "  platoon-agent --schema > robot.schema.json   # for an editor's YAML checks\n"
        "  platoon-agent --config configs/amigobot.yaml "
        "--set drivers.motor.port=/dev/ttyUSB0\n"
        "Exit status: 0 clean stop, 1 fault, 2 bad configuration.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_args(ap, config_required=False)
    ap.add_argument("--check", action="store_true", help="validate the configuration and exit")
    ap.add_argument(
        "--schema",
        action="store_true",
        help="print the robot config's JSON Schema (keys and types; ranges are checked "
        "at load) and exit",
    )
    ap.add_argument(
        "--stats-out",
        default=None,
        metavar="FILE",
        help="write the run's counters (envelope exits, drops, latency) as JSON on exit",
    )
    ap.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective configuration (after --set) and exit",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    from agent.core.lifetime import watch_parent

    watch_parent("platoon-agent")  # started by platoon-sim: end with it
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.schema:
        return _print_schema()
    if not args.config:
        parser.error("the following arguments are required: --config")
    from agent.core.config import load_robot_config
    from agent.runtime.preflight import check_run_files, check_writable

    try:
        if args.stats_out and not args.print_config:
            check_writable("--stats-out", args.stats_out)
    except ConfigError as exc:
        print(f"platoon-agent: {exc.one_line()}", file=sys.stderr)
        return 2
    try:
        cfg = load_robot_config(args.config, args.overrides)
        if not args.print_config:
            check_run_files(cfg)
    except ConfigError as exc:
        exc = exc if exc.file else exc.in_file(args.config)
        print(f"platoon-agent: {exc.one_line()}", file=sys.stderr)
        return 2
    if args.print_config:
        import yaml

        from agent.core.schema import to_dict

        print(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        return 0
    if args.check:
        r = cfg.robot
        print(
            f"{args.config}: OK ({r.role} {r.id} of fleet {r.fleet}"
            + (f", follows {r.predecessor}" if r.predecessor else "")
            + ")"
        )
        return 0
    return _run(cfg, args.stats_out)


def _print_schema() -> int:
    """``--schema``: the robot config's JSON Schema on stdout."""
    from agent.core.config import RobotConfig
    from agent.core.json_schema import dump

    print(dump(RobotConfig, "platoon robot config"))
    return 0


def _run(cfg: Any, stats_out: str | None) -> int:
    """Run the agent; a missing optional library (opencv, can, rerun) is one line, exit 2."""
    from agent.runtime.runtime import run_agent
    from drivers.extras import extra_hint

    try:
        return run_agent(cfg, stats_out)
    except ImportError as exc:
        hint = extra_hint(exc)
        if hint is None:
            raise
        print(f"platoon-agent: {hint}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
