"""Reuse or start a local Rerun viewer for ``platoon-sim --viewer``."""

from __future__ import annotations

import socket
import time

from agent.telemetry.rrd import TelemetryConfig, spawn_viewer


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def ensure_viewer(port: int = 9876) -> str:
    """The gRPC URL of a viewer on localhost, spawning one if none listens.

    The viewer is left running after the run (it is the user's window)."""
    cfg = TelemetryConfig(sink="grpc", url=f"rerun+http://127.0.0.1:{port}/proxy")
    if not _listening(port):
        spawn_viewer(cfg)
        for _ in range(100):
            if _listening(port):
                break
            time.sleep(0.1)
    return cfg.url
