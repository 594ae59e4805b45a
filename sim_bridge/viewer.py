"""Reuse or start a local Rerun viewer for ``platoon-sim --viewer``."""

from __future__ import annotations

import logging
import socket
import subprocess
import time

from agent.telemetry.config import _URL_RE, TelemetryConfig
from agent.telemetry.read import rerun_cli

log = logging.getLogger(__name__)


def spawn_viewer(config: TelemetryConfig) -> subprocess.Popen[bytes] | None:
    """Start a Rerun viewer listening where ``config.url`` points (for ``--viewer``).

    Returns the process (the caller owns it and ends it by pid) or None when
    no viewer executable is available. The viewer keeps at most
    ``config.memory_limit`` and drops the oldest data beyond it.
    """
    match = _URL_RE.match(config.url)
    port = match.group(2) if match else "9876"
    try:
        return subprocess.Popen(
            [*rerun_cli(), "--port", port, "--memory-limit", config.memory_limit],
            stdin=subprocess.DEVNULL,
        )
    except OSError as exc:
        log.warning("cannot start the rerun viewer: %s", exc)
        return None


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
