"""``platoon-teleop``: drive a tele-operated leader from a terminal, as in the
paper's lab run (Sec. 5.3).

Keys: ``w``/``s`` faster/slower (backwards below zero), ``a``/``d`` turn left/
right, space stops, ``q`` quits (sending zero first). The current command is
published at ``--rate`` Hz on ``platoon/<fleet>/<leader>/teleop``; the leader
applies it only while fresh (``leader.teleop_timeout``), so a closed terminal,
a crash or a lost link means zero. Commands are clipped to the leader's input
set (the diamond of eq. 2) and still multiplied by the q of its follower.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import sys
import time

from agent.schema import ConfigError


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="platoon-teleop",
        description="Keyboard tele-operation of a platoon's leader over Zenoh.",
        epilog="Keys: w/s faster/slower, a/d left/right, space stop, q quit.",
    )
    ap.add_argument(
        "--config", required=True, help="the leader's robot YAML (fleet, id, input set, link)"
    )
    ap.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to (default: the leader's listen endpoints)",
    )
    ap.add_argument("--rate", type=float, default=10.0, help="publish rate, Hz (default 10)")
    ap.add_argument("--step-u", type=float, default=0.05, help="m/s per key press")
    ap.add_argument("--step-w", type=float, default=0.1, help="rad/s per key press")
    args = ap.parse_args(argv)
    from agent.config import load_robot_config

    try:
        cfg = load_robot_config(args.config)
    except ConfigError as exc:
        print(f"platoon-teleop: {exc.one_line()}", file=sys.stderr)
        return 2
    import zenoh

    from agent.drivers_factory import build_section
    from agent.keys import FleetKeys
    from agent.link import make_zenoh_config
    from agent.wire import TeleopMsg

    link = build_section(cfg, "link")
    link.mode = "peer"
    link.connect = list(args.connect) or [ep.replace("0.0.0.0", "127.0.0.1") for ep in link.listen]
    link.listen = []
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
        u = w = 0.0
        with contextlib.suppress(Exception):
            send()
        if old is not None:
            import termios

            termios.tcsetattr(fd, termios.TCSADRAIN, old)
        pub.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
