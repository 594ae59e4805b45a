"""``platoon-sim-bridge --scenario F``: the sim bridge as its own process.

Normally started by ``platoon-sim``; run it by hand to drive agents you
started yourself (each with its ``drivers.*.type: sim`` config connecting to
``--listen``). Writes the run's summary JSON to ``--summary``.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import Any, Literal

from agent.core.cliargs import OneLineParser, add_config_args, endpoint, positive_float, seed_int
from agent.core.files import no_space, write_json
from agent.core.lifetime import at_hard_exit, watch_parent
from agent.core.schema import ConfigError


def main(argv: list[str] | None = None) -> int:
    watch_parent("platoon-sim-bridge")  # started by platoon-sim: end with it
    ap = OneLineParser(
        prog="platoon-sim-bridge",
        description="Own the simulated world and clock; play every "
        "robot's sensors and motors over Zenoh (lockstep).",
    )
    ap.add_argument("--scenario", type=Path, required=True)
    add_config_args(ap, with_config=False, set_help="override a robot config field for every robot")
    ap.add_argument(
        "--listen",
        type=endpoint,
        default="tcp/127.0.0.1:7446",
        help="the bridge's router endpoint (default tcp/127.0.0.1:7446)",
    )
    ap.add_argument("--summary", type=Path, default=None, help="write the summary JSON here")
    ap.add_argument("--duration", type=positive_float, default=None)
    ap.add_argument("--seed", type=seed_int, default=None)
    ap.add_argument("--rrd", type=Path, default=None, help="save the bridge's telemetry here")
    ap.add_argument("--viewer-url", default=None, help="also stream to this Rerun viewer")
    ap.add_argument("--recording-id", default="", help="shared Rerun recording id")
    ap.add_argument("--step-timeout", type=positive_float, default=5.0)
    ap.add_argument(
        "--pids-file",
        type=Path,
        default=None,
        help="JSON {robot: pid} of the agents (process faults signal these pids)",
    )
    ap.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="add a fault to the scenario's (kind=K,robot=R,start=S[,end=E][,p=P])",
    )
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    from agent.runtime.preflight import check_writable
    from sim_bridge.scenario import load_run

    try:
        ls = load_run(
            args.scenario, args.overrides, args.fault, "multiprocess", args.duration, args.seed
        )
        for flag, target in (("--summary", args.summary), ("--rrd", args.rrd)):
            if target is not None:
                check_writable(flag, str(target))
    except ConfigError as exc:
        print(f"platoon-sim-bridge: {exc.one_line()}", file=sys.stderr)
        return 2
    from sim_bridge.faults.spec import PROCESS_KINDS

    if args.pids_file is None and any(f.kind in PROCESS_KINDS for f in ls.scenario.faults):
        print("platoon-sim-bridge: process faults need --pids-file", file=sys.stderr)
        return 2
    import zenoh

    from sim_bridge.backends.bridge import bridge_zenoh_config

    tel = None
    if args.rrd is not None or args.viewer_url:
        from agent.telemetry.config import TelemetryConfig
        from sim_bridge.telemetry import WorldTelemetry, default_blueprint

        sink: Literal["grpc", "file"] = "grpc" if args.viewer_url else "file"
        tel = WorldTelemetry(
            TelemetryConfig(
                sink=sink,
                path=str(args.rrd or ""),
                url=args.viewer_url or TelemetryConfig.url,
                recording_id=args.recording_id,
            ),
            blueprint=default_blueprint(ls.ids, ls.ids[1:]),
        )
    session = zenoh.open(bridge_zenoh_config(args.listen))
    return _run(args, ls, tel, session)


def _write_summary(path: Path, summary: dict[str, Any]) -> bool:
    """Atomically (never an empty file); False, said in one line, on a full disk."""
    try:
        write_json(path, summary)
    except OSError as exc:
        if not no_space(exc):
            raise
        print(
            f"platoon-sim-bridge: no space left on {path.parent} ({path.name} not written)",
            file=sys.stderr,
        )
        return False
    return True


def _run(args: argparse.Namespace, ls: Any, tel: Any, session: Any) -> int:
    """Run the bridge on ``session`` to the end; close it, ``tel`` and the session."""
    from sim_bridge.backends.bridge import Bridge
    from sim_bridge.faults.spec import RESPAWN_TAG

    bridge = None
    interrupted = {"flag": False}

    def on_signal(*_: object) -> None:
        if interrupted["flag"]:
            return  # a second SIGTERM (the parent's and its own death signal) must not cut close()
        interrupted["flag"] = True
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_signal)
    try:

        def respawn(robot: str) -> None:
            print(f"{RESPAWN_TAG}{robot}", flush=True)  # platoon-sim starts the agent again

        bridge = Bridge(
            ls,
            session,
            tel,
            step_timeout=args.step_timeout,
            pids_file=args.pids_file,
            on_respawn=respawn,
        )
        at_hard_exit(bridge.thaw)  # an orphaned bridge continues what it froze, whatever hangs

        from sim_bridge.backends.runloop import ProgressReport

        # lines, never a bar: platoon-sim relays them from a pipe
        progress = ProgressReport("[bridge]", args.quiet, ls.scenario.duration, tty=False)

        summary = bridge.run(progress)
        if args.summary and not _write_summary(args.summary, summary):
            return 1
        return 0 if summary.get("handshake_ok") else 1
    except KeyboardInterrupt:
        return 130
    finally:
        if bridge is not None:
            bridge.close()
        if tel is not None:
            tel.close()
        session.close()


if __name__ == "__main__":
    sys.exit(main())
