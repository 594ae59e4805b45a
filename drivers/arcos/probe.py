"""Bench check of an ARCOS motor board: does it answer, who is it, what does it report.

Meant for the first minute with a real robot (or to check a cable): it
connects with the same driver the agent uses, prints the SYNC2 identity, the
battery and the odometry for a while, and never commands motion. A failure
is one line saying why (port missing, no answer to sync), with a non-zero
exit code, so it also works in scripts.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable

from drivers.arcos.driver import ArcosConfig, ArcosMotorBoard, is_url
from drivers.base import DriverConfigError

EXIT_OK = 0
EXIT_PORT_MISSING = 2
EXIT_NO_ANSWER = 3
EXIT_NO_SIPS = 4
EXIT_LOST = 5
SIP_LOST_S = 1.0
"""A board streams a SIP every 100 ms; a second without one is a lost board."""


def probe_motor(cfg: ArcosConfig, seconds: float, out: Callable[[str], object] = print) -> int:
    """Connect, print identity, battery and odometry for ``seconds``; return an exit code."""
    try:
        cfg.validate()
    except DriverConfigError as exc:
        out(f"arcos probe: bad config: {exc.field}: {exc.reason}")
        return 1
    if not is_url(cfg.port) and not os.path.exists(cfg.port):
        out(f"arcos probe: port missing: {cfg.port}")
        return EXIT_PORT_MISSING
    board = ArcosMotorBoard(cfg)
    board.start()
    try:
        # One connection attempt per sync baud rate (three sync steps a round,
        # sync_attempts rounds), plus the back-off between them.
        tries = len(board.sync_bauds)
        per_try = 3 * cfg.sync_timeout * cfg.sync_attempts + cfg.reconnect_backoff_max
        deadline = time.monotonic() + tries * per_try + 1.0
        while not board.wait_connected(0.05):
            if board.stats.connect_failures >= tries or time.monotonic() > deadline:
                status = board.status()
                reason = status.fault if status is not None and status.fault else "no answer"
                out(f"arcos probe: {reason}")
                return EXIT_NO_ANSWER
        ident = board.identity
        if ident is not None:
            out(f"robot: name={ident.name!r} type={ident.type!r} subtype={ident.subtype!r}")
        deadline = time.monotonic() + max(1.0, 3 * 0.1)
        while board.odometry() is None:
            if time.monotonic() > deadline:
                out("arcos probe: robot synced but sent no SIPs after OPEN")
                return EXIT_NO_SIPS
            time.sleep(0.02)
        status = board.status()
        if status is not None:
            out(
                f"battery: {status.battery_v:.1f} V  motors_enabled={status.motors_enabled} "
                f"estop={status.estop} stall=({status.stall_left}, {status.stall_right})"
            )
        return _watch_odometry(board, seconds, out)
    finally:
        board.close()


def _watch_odometry(board: ArcosMotorBoard, seconds: float, out: Callable[[str], object]) -> int:
    """Print fresh odometry (never the same SIP twice) every 0.5 s for ``seconds``.

    Fails as soon as the board is lost (the driver reports it disconnected) or sends
    no SIP for ``SIP_LOST_S``: a probe must never print a stale pose as if the board
    still answered."""
    start = time.monotonic()
    end = start + seconds
    last = board.odometry()
    last_new = start
    next_print = start
    printed = None
    while True:
        now = time.monotonic()
        status = board.status()
        if status is not None and not status.connected:
            why = status.fault or "disconnected"
            out(f"arcos probe: lost the board after {now - start:.1f} s: {why}")
            return EXIT_LOST
        odo = board.odometry()
        if odo is not None and odo is not last:
            last, last_new = odo, now
        elif now - last_new > SIP_LOST_S:
            out(
                f"arcos probe: lost the board after {now - start:.1f} s: "
                f"no SIP for {now - last_new:.1f} s"
            )
            return EXIT_LOST
        if now >= next_print and last is not None and last is not printed:
            printed = last
            out(
                f"odometry: x={last.x:+.3f} m y={last.y:+.3f} m theta={last.theta:+.3f} rad "
                f"u={last.u:+.3f} m/s omega={last.omega:+.3f} rad/s"
            )
            next_print = now + 0.5
        if now >= end:
            return EXIT_OK
        time.sleep(min(0.02, max(0.0, end - now)))


def main(argv: list[str] | None = None) -> int:
    """``python -m drivers.arcos.probe --port /dev/ttyUSB0 --robot-params amigo``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", default=ArcosConfig.port)
    parser.add_argument("--robot-params", default=ArcosConfig.robot_params)
    parser.add_argument("--baud", type=int, default=ArcosConfig.baud)
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args(argv)
    cfg = ArcosConfig(port=args.port, robot_params=args.robot_params, baud=args.baud)
    return probe_motor(cfg, args.seconds)


if __name__ == "__main__":
    sys.exit(main())
