"""``platoon-ros2``: a robot's (or a whole fleet's) platoon keys as ROS 2 topics over Zenoh.

No ROS installation is needed: messages are CDR-encoded by drivers/ros2/cdr.py and the
keys, attachment and liveliness tokens follow rmw_zenoh or zenoh-bridge-ros2dds
(drivers/ros2/rmw.py). See docs/ros2.md.

    platoon-ros2 --config configs/amigobot.yaml --convention rmw_zenoh
    platoon-ros2 --config runs/x/configs/f1.yaml --robot leader --robot f1 --robot f2

Exit status: 0 after SIGTERM / SIGINT / ``--duration``, 2 for a bad flag or config
(one line naming it), 1 if the Zenoh session cannot open.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from typing import TYPE_CHECKING

from agent.core.cliargs import (
    OneLineParser,
    add_config_args,
    add_endpoint_arg,
    nonneg_float,
    positive_float,
)
from agent.core.schema import ConfigError
from agent.core.stop_signals import set_on_signals
from drivers.ros2.rmw import CONVENTIONS

if TYPE_CHECKING:
    import zenoh

    from agent.core.config import RobotConfig
    from agent.link.link import LinkConfig
    from agent.ros2.node import Ros2Options

PROG = "platoon-ros2"


def _domain(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 232:
        raise argparse.ArgumentTypeError(f"{text!r} is not a ROS 2 domain id in [0, 232]")
    return v


def build_parser() -> OneLineParser:
    ap = OneLineParser(
        prog=PROG,
        description="Republish a robot's platoon keys as ROS 2 topics (rmw_zenoh or "
        "zenoh-bridge-ros2dds keys, CDR), and take the leader's cmd_vel and a Bool e-stop "
        "from ROS 2.",
    )
    add_config_args(ap, config_help="a robot YAML of the fleet (fleet, id, link)")
    ap.add_argument("--convention", choices=CONVENTIONS, default="rmw_zenoh")
    ap.add_argument("--domain", type=_domain, default=0, help="ROS_DOMAIN_ID (rmw_zenoh)")
    ap.add_argument(
        "--robot",
        action="append",
        default=[],
        metavar="ID",
        help="robot to republish (repeatable; default: the config's robot)",
    )
    ap.add_argument(
        "--teleop",
        metavar="LEADER",
        help="take ROS 2 cmd_vel for LEADER (default: the config's robot if it is a "
        "leader with leader.pose_source teleop)",
    )
    ap.add_argument("--no-teleop", action="store_true", help="never forward ROS 2 cmd_vel")
    ap.add_argument(
        "--sense",
        choices=("agent", "sim", "none"),
        default=None,
        help="where odom/tf/scan come from: the agent's own odom/scan keys "
        "(link.odom_hz, link.scan_hz), the sim bridge's sense keys (every step), or none "
        "(default: sim when the config's drivers are sim drivers, else agent)",
    )
    ap.add_argument(
        "--operator",
        default="ros2",
        help="operator name of the e-stops sent for ROS 2 (default: ros2)",
    )
    ap.add_argument(
        "--operator-release",
        action="store_true",
        help="this process acts for --operator: a Bool false on /<fleet>/estop releases "
        "that operator's e-stop (without it a release from ROS 2 is refused)",
    )
    add_endpoint_arg(
        ap,
        "--connect",
        "Zenoh endpoint to connect to (default: the config's listen endpoints)",
    )
    add_endpoint_arg(
        ap,
        "--listen",
        "Zenoh endpoint a ROS 2 node or router may connect to (default: none)",
    )
    ap.add_argument(
        "--scan-resolution-deg", type=positive_float, default=1.0, help="LaserScan bin width"
    )
    ap.add_argument("--range-max", type=positive_float, default=12.0, help="LaserScan range_max")
    ap.add_argument("--duration", type=nonneg_float, default=0.0, help="wall seconds (0: forever)")
    ap.add_argument("--stats-out", default=None, help="write the counters as JSON here at exit")
    return ap


def _ids(args: argparse.Namespace, cfg: RobotConfig) -> tuple[list[str], str | None, str]:
    """The robots to bridge, the tele-operated one (None: none) and the operator,
    each checked as a key segment (ValueError names the flag)."""
    from agent.core.keys import validate_id

    r = cfg.robot
    robots = [validate_id(x, "--robot") for x in args.robot] or [r.id]
    teleop = None
    if not args.no_teleop:
        if args.teleop:
            teleop = validate_id(args.teleop, "--teleop")
        elif r.role == "leader" and cfg.leader.pose_source == "teleop":
            teleop = r.id
    operator = validate_id(args.operator, "--operator")
    return robots, teleop, operator


def _options(
    args: argparse.Namespace,
    cfg: RobotConfig,
    robots: list[str],
    teleop: str | None,
    operator: str,
) -> Ros2Options:
    """The node's options; ``--sense`` defaults to ``sim`` when the config has a sim driver."""
    from agent.ros2.node import Ros2Options

    sense = args.sense
    if sense is None:
        kinds = {d.get("type") for d in cfg.drivers.values()}
        sense = "sim" if "sim" in kinds else "agent"
    return Ros2Options(
        fleet=cfg.robot.fleet,
        robots=robots,
        convention=args.convention,
        domain=args.domain,
        sim_prefix="sim" if sense == "sim" else None,
        agent_data=sense == "agent",
        teleop_robot=teleop,
        operator=operator,
        operator_release=args.operator_release,
        scan_resolution=math.radians(args.scan_resolution_deg),
        range_max=args.range_max,
    )


def _link(args: argparse.Namespace, cfg: RobotConfig) -> LinkConfig:
    """The config's link section turned into this process' own: without security a
    peer connecting to the robot's listen endpoints (unless ``--connect``), listening
    only on ``--listen``."""
    from agent.core.sections import build_section

    link: LinkConfig = build_section(cfg, "link")
    if not link.security.enabled:
        link.mode = "peer"
        link.connect = list(args.connect) or [
            ep.replace("0.0.0.0", "127.0.0.1") for ep in link.listen
        ]
    else:
        link.connect = list(args.connect) or list(link.connect)
    link.listen = list(args.listen)
    return link


def _serve(
    session: zenoh.Session,
    opts: Ros2Options,
    args: argparse.Namespace,
    link: LinkConfig,
) -> None:
    """Run the node until SIGTERM/SIGINT or ``--duration``; then close it (writing
    ``--stats-out``) and the session, whatever happened."""
    from agent.ros2.node import Ros2Node

    stop = threading.Event()
    set_on_signals(stop)  # SIGTERM, SIGINT; a handler that takes no lock (see there)
    node = None
    try:
        node = Ros2Node(session, opts)
        print(
            f"{PROG}: {args.convention} domain {args.domain}, fleet {opts.fleet}, robots "
            f"{','.join(opts.robots)}, teleop {opts.teleop_robot or '-'}; "
            f"connect {','.join(link.connect)}"
            + (f"; ROS 2 nodes connect to {','.join(link.listen)}" if link.listen else ""),
            flush=True,
        )
        deadline = time.monotonic() + args.duration if args.duration else math.inf
        while not stop.is_set() and time.monotonic() < deadline:
            stop.wait(min(0.2, max(0.0, deadline - time.monotonic())))
    finally:
        if node is not None:
            node.close()
            if args.stats_out:
                from dataclasses import asdict

                from agent.core.files import write_json

                write_json(args.stats_out, asdict(node.counters))
        session.close()


def main(argv: list[str] | None = None) -> int:
    from agent.core.lifetime import watch_parent

    watch_parent(PROG)
    args = build_parser().parse_args(argv)
    from agent.core.config import load_robot_config

    try:
        cfg = load_robot_config(args.config, args.overrides)
    except ConfigError as exc:
        exc = exc if exc.file else exc.in_file(args.config)
        print(f"{PROG}: {exc.one_line()}", file=sys.stderr)
        return 2
    try:
        robots, teleop, operator = _ids(args, cfg)
    except ValueError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    opts = _options(args, cfg, robots, teleop, operator)
    probs = opts.problems()
    if probs:
        print(f"{PROG}: {probs[0]}", file=sys.stderr)
        return 2
    link = _link(args, cfg)
    opts.prefix = link.prefix
    import zenoh

    from agent.link.link import make_zenoh_config

    try:
        session = zenoh.open(make_zenoh_config(link))
    except Exception as exc:
        print(f"{PROG}: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 1
    _serve(session, opts, args, link)
    return 0


if __name__ == "__main__":
    sys.exit(main())
