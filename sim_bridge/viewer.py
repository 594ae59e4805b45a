"""Start (or reuse) a local Rerun viewer for ``platoon-sim --viewer``."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time

DEFAULT_PORT = 9876


def ensure_viewer(port: int = DEFAULT_PORT) -> str:
    """Return the gRPC URL of a viewer on localhost, spawning one if none listens."""
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with socket.socket() as s:
        if s.connect_ex(("127.0.0.1", port)) == 0:
            return url
    exe = shutil.which("rerun")
    cmd = [exe] if exe else [sys.executable, "-m", "rerun"]
    subprocess.Popen(
        [*cmd, "--port", str(port)],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    for _ in range(50):
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.1)
    return url
