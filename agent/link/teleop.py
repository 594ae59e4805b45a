"""``platoon-teleop``: drive a tele-operated leader from a terminal, as in the
paper's lab run (Sec. 5.3).

Keys: ``w``/``s`` faster/slower (backwards below zero), ``a``/``d`` turn left/
right, space stops, ``q`` quits (sending zero first). The current command is
published at ``--rate`` Hz on ``platoon/<fleet>/<leader>/teleop``; the leader
applies it only while fresh (``leader.teleop_timeout``), so a closed terminal,
a crash or a lost link means zero. Commands are clipped to the leader's input
set (the diamond of eq. 2) and still multiplied by the q of its follower.

Operator actions (one message, then exit; the config gives the fleet and link):

- ``--estop engage`` / ``--estop release`` as ``--operator NAME``: the fleet
  e-stop (``platoon/<fleet>/estop``). Every robot latches an engage until the
  same operator releases it; robots that start later learn it from the others.
- ``--detach FOLLOWER [--robot R]``: tell R (default: the config's robot) that
  its dead follower has left the fleet, so R runs as the last robot (q_in = 1)
  until that follower's liveliness returns (docs/safety.md).

The seq of these messages is the wall clock in microseconds, so on the open peer
mesh a release sent by a later invocation is newer than the engage an earlier one
sent (a counter would restart at 1 with each process and the release would be
dropped as stale). In a secure fleet the seq decides nothing: robots order e-stop
messages by arrival, so a laptop whose clock is off cannot block another
operator's release (docs/safety.md, "Who may stop and release the fleet").
Exit status: 0 sent to at least one subscriber, 3 nobody was subscribed (the
message is still sent; an engage then reaches robots only when they start and
query a robot that heard it, so check), 2 bad arguments or config.
"""

from __future__ import annotations

import argparse
import contextlib
import getpass
import os
import re
import select
import socket
import sys
import time
from typing import TYPE_CHECKING

from agent.core.cliargs import (
    OneLineParser,
    add_config_args,
    add_endpoint_arg,
    nonneg_float,
    positive_float,
)
from agent.core.keys import ID_CHARS, MAX_ID_LEN
from agent.core.schema import ConfigError

if TYPE_CHECKING:  # the CLI imports zenoh (via the link) only once it needs it
    from agent.core.config import RobotConfig
    from agent.link.link import LinkConfig


def apply_key(
    key: str, u: float, w: float, du: float, dw: float, u_max: float, w_max: float
) -> tuple[float, float, bool]:
    """The new (u, w) after one key press, and whether to quit."""
    if key == "q":
        return 0.0, 0.0, True
    if key == " ":
        return 0.0, 0.0, False
    if key == "w":
        u += du
    elif key == "s":
        u -= du
    elif key == "a":
        w += dw
    elif key == "d":
        w -= dw
    u = max(-u_max, min(u_max, u))
    w = max(-w_max, min(w_max, w))
    s = abs(u) / u_max + abs(w) / w_max
    if s > 1.0:
        u, w = u / s, w / s
    return u, w, False


def default_operator() -> str:
    """``user@host`` made into a valid id (no ``/ * $ # ?``, spaces, non-ASCII)."""
    try:
        who = f"{getpass.getuser()}@{socket.gethostname()}"
    except Exception:
        who = "operator"
    return re.sub(rf"[^{ID_CHARS}]", "_", who).lstrip(".-")[:MAX_ID_LEN] or "operator"


def operator_seq() -> int:
    """Microseconds of the wall clock: increasing across separate invocations."""
    return time.time_ns() // 1000


def send_operator_message(session, key: str, payload: bytes, wait_s: float) -> bool:
    """Put ``payload`` once (reliable, blocking congestion control) after waiting up
    to ``wait_s`` for a subscriber; True if one was known when it was sent."""
    import zenoh

    pub = session.declare_publisher(
        key,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.BLOCK,
        express=True,
    )
    try:
        deadline = time.monotonic() + wait_s
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        matched = bool(pub.matching_status.matching)
        pub.put(payload)
        time.sleep(0.1)  # let the transport flush before the session closes
        return matched
    finally:
        pub.undeclare()


def build_parser() -> OneLineParser:
    ap = OneLineParser(
        prog="platoon-teleop",
        description="Keyboard tele-operation of a platoon's leader over Zenoh.",
        epilog="Keys: w/s faster/slower, a/d left/right, space stop, q quit.",
    )
    add_config_args(
        ap,
        config_help="the leader's robot YAML (fleet, id, input set, link)",
        set_help="override a field of that config, e.g. link.connect=[tcp/10.0.0.2:7447]",
    )
    add_endpoint_arg(
        ap,
        "--connect",
        "Zenoh endpoint to connect to (default: the leader's listen endpoints)",
    )
    ap.add_argument(
        "--rate", type=positive_float, default=10.0, help="publish rate, Hz (default 10)"
    )
    ap.add_argument("--step-u", type=positive_float, default=0.05, help="m/s per key press")
    ap.add_argument("--step-w", type=positive_float, default=0.1, help="rad/s per key press")
    act = ap.add_mutually_exclusive_group()
    act.add_argument(
        "--estop",
        choices=["engage", "release"],
        help="send the fleet e-stop as --operator, then exit (no keyboard mode)",
    )
    act.add_argument(
        "--detach",
        metavar="FOLLOWER",
        help="tell --robot that its dead FOLLOWER left the fleet, then exit",
    )
    ap.add_argument("--robot", help="--detach: the robot whose follower left (default: config's)")
    ap.add_argument("--operator", help="operator name (default: user@host)")
    ap.add_argument(
        "--wait",
        type=nonneg_float,
        default=2.0,
        help="seconds to wait for a subscriber (default 2)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from agent.core.config import load_robot_config

    try:
        cfg = load_robot_config(args.config, args.overrides)
    except ConfigError as exc:
        print(f"platoon-teleop: {exc.one_line()}", file=sys.stderr)
        return 2
    from agent.core.sections import build_section

    link = build_section(cfg, "link")
    _as_operator_session(link, args.connect)
    if args.estop or args.detach:
        return _operator_action(args, cfg, link)
    return _drive(args, cfg, link)


def _as_operator_session(link: LinkConfig, connect: list[str]) -> None:
    """Turn the leader's link section into this tool's session: no listening; it
    connects to ``connect``, else to the leader's own endpoints."""
    if link.security.enabled:
        # a secure fleet: stay a client of the router with this config's own
        # certificate and login (the router's access control names operators)
        link.connect = list(connect) or list(link.connect)
    else:
        link.mode = "peer"
        link.connect = list(connect) or [ep.replace("0.0.0.0", "127.0.0.1") for ep in link.listen]
    link.listen = []


def _send_stop(session, key: str, seq: int) -> None:
    """The final zero: BLOCK, not the stream's DROP (a dropped last zero left the
    leader on the previous command until its teleop timeout), put before the
    publisher is undeclared and the session closed."""
    import zenoh

    from agent.link.wire import TeleopMsg

    payload = TeleopMsg(seq, time.monotonic(), 0.0, 0.0).encode()
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK, express=True)


def _drive(args: argparse.Namespace, cfg: RobotConfig, link: LinkConfig) -> int:
    """The keyboard mode: publish (u, w) at ``--rate``, and zero on the way out."""
    import zenoh

    from agent.core.keys import FleetKeys
    from agent.link.link import make_zenoh_config
    from agent.link.wire import TeleopMsg

    session = zenoh.open(make_zenoh_config(link))
    key = FleetKeys(cfg.robot.fleet, link.prefix).teleop(cfg.robot.id)
    pub = session.declare_publisher(key, express=True)
    c = cfg.controller
    u = w = 0.0
    seq = 0
    fd = sys.stdin.fileno()
    old = None
    if os.isatty(fd):
        import termios
        import tty

        old = termios.tcgetattr(fd)
        tty.setcbreak(fd)
    print(
        f"platoon-teleop: driving {cfg.robot.id} of fleet {cfg.robot.fleet} on {key}; "
        "w/s a/d, space stop, q quit",
        flush=True,
    )

    def send() -> None:
        nonlocal seq
        seq += 1
        pub.put(TeleopMsg(seq, time.monotonic(), u, w).encode())

    try:
        period = 1.0 / args.rate
        nxt = time.monotonic()
        while True:
            r, _, _ = select.select([fd], [], [], max(0.0, nxt - time.monotonic()))
            if r:
                ch = os.read(fd, 1).decode(errors="ignore")
                if not ch:  # end of input: stop and leave
                    u = w = 0.0
                    break
                u, w, quit_ = apply_key(ch, u, w, args.step_u, args.step_w, c.u_max, c.w_max)
                print(f"u = {u:+.2f} m/s  w = {w:+.2f} rad/s", flush=True)
                if quit_:
                    break
            if time.monotonic() >= nxt:
                send()
                nxt += period
    except KeyboardInterrupt:
        u = w = 0.0
    finally:
        with contextlib.suppress(Exception):
            _send_stop(session, key, seq + 1)
        if old is not None:
            import termios

            termios.tcsetattr(fd, termios.TCSADRAIN, old)
        pub.undeclare()
        session.close()
    return 0


def _operator_action(args: argparse.Namespace, cfg, link) -> int:
    import zenoh

    from agent.core.keys import FleetKeys, validate_id
    from agent.link.link import make_zenoh_config
    from agent.link.wire import DetachMsg, EstopMsg

    keys = FleetKeys(cfg.robot.fleet, link.prefix)
    msg: EstopMsg | DetachMsg
    try:
        operator = validate_id(args.operator or default_operator(), "operator")
        if args.estop:
            key = keys.estop()
            msg = EstopMsg(args.estop == "engage", operator_seq(), time.time(), operator)
            what = f"e-stop {args.estop} as {operator}"
        else:
            robot = validate_id(args.robot or cfg.robot.id, "robot")
            key = keys.detach(robot)
            msg = DetachMsg(
                operator_seq(), time.time(), validate_id(args.detach, "follower"), operator
            )
            what = f"detach {args.detach} from {robot} as {operator}"
        payload = msg.encode()
    except ValueError as exc:
        print(f"platoon-teleop: {exc}", file=sys.stderr)
        return 2
    session = zenoh.open(make_zenoh_config(link))
    try:
        heard = send_operator_message(session, key, payload, args.wait)
    finally:
        session.close()
    if not heard:
        print(f"platoon-teleop: {what}: sent on {key}, but no subscriber was known", flush=True)
        return 3
    print(f"platoon-teleop: {what}: sent on {key}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
