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

from drivers.arcos.driver import ArcosConfig, ArcosMotorBoard
from drivers.base import DriverConfigError

EXIT_OK = 0
EXIT_PORT_MISSING = 2
EXIT_NO_ANSWER = 3
EXIT_NO_SIPS = 4


def probe_motor(cfg: ArcosConfig, seconds: float, out: Callable[[str], object] = print) -> int:
    """Connect, print identity, battery and odometry for ``seconds``; return an exit code."""
    try:
        cfg.validate()
    except DriverConfigError as exc:
        out(f"arcos probe: bad config: {exc.field}: {exc.reason}")
        return 1
    if not os.path.exists(cfg.port):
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
        end = time.monotonic() + seconds
        while True:
            odo = board.odometry()
            if odo is not None:
                out(
                    f"odometry: x={odo.x:+.3f} m y={odo.y:+.3f} m theta={odo.theta:+.3f} rad "
                    f"u={odo.u:+.3f} m/s omega={odo.omega:+.3f} rad/s"
                )
            if time.monotonic() >= end:
                break
            time.sleep(min(0.5, max(0.0, end - time.monotonic())))
        return EXIT_OK
    finally:
        board.close()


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
