"""A new user's first hour (issue 14), the command-line part: a missing extra is one
line naming it (platoon-calibrate without OpenCV), and ``--log-level debug`` routes
Zenoh's own log through Python's logging. Each runs the real CLI in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ENV = {k: v for k, v in os.environ.items() if k != "RUST_LOG"} | {"PYTHONPATH": str(REPO)}


def _without(tmp_path: Path, module: str) -> dict[str, str]:
    """An environment in which ``import module`` fails as on a plain install."""
    shadow = tmp_path / f"shadow_{module}"
    shadow.mkdir(exist_ok=True)
    (shadow / f"{module}.py").write_text(
        f"raise ModuleNotFoundError(\"No module named '{module}'\", name='{module}')\n"
    )
    return {**ENV, "PYTHONPATH": f"{shadow}{os.pathsep}{REPO}"}


def _run(module: str, *args: str, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=120,
    )


def test_calibrate_without_opencv_names_the_extra(tmp_path: Path) -> None:
    env = _without(tmp_path, "cv2")
    args = ["--images", "calib/*.png", "--rows", "6", "--cols", "9", "--square-m", "0.025"]
    r = _run("drivers.camera.calibrate", *args, "--out", "c.yaml", cwd=tmp_path, env=env)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "platoon[opencv]" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "c.yaml").exists()
    h = _run("drivers.camera.calibrate", "--help", cwd=tmp_path, env=env)
    assert h.returncode == 0 and "--square-m" in h.stdout  # the help needs no OpenCV


def _agent_opening_zenoh(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    """``platoon-agent`` on the bare study_a config: it opens its Zenoh session (a lone
    peer on a free loopback port, multicast off), then stops at the missing drivers."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = f"link.listen=[tcp/127.0.0.1:{port}]"
    return _run(
        "agent.runtime.cli", "--config", "study_a", "--set", link, *args, cwd=tmp_path, env=ENV
    )


def test_log_level_debug_shows_zenohs_log_through_python_logging(tmp_path: Path) -> None:
    r = _agent_opening_zenoh(tmp_path, "--log-level", "debug")
    assert r.returncode == 1 and "drivers.motor: missing" in r.stderr, r.stderr
    zenoh = [ln for ln in r.stderr.splitlines() if " zenoh." in ln]
    # Zenoh's lines in our format ("LEVEL logger: text"), its listener among them
    assert zenoh and all(ln.split()[0] in ("DEBUG", "INFO", "WARNING") for ln in zenoh), zenoh
    assert any(ln.startswith("DEBUG zenoh.net.runtime") for ln in zenoh), zenoh
    assert any("Listener added: tcp/127.0.0.1:" in ln for ln in zenoh), zenoh
    assert "\x1b[" not in r.stderr and "zenoh" not in r.stdout  # no raw Rust log left


def test_the_default_log_level_keeps_zenoh_quiet(tmp_path: Path) -> None:
    r = _agent_opening_zenoh(tmp_path)
    assert r.returncode == 1, r.stderr
    assert "zenoh" not in r.stdout
    assert r.stderr.strip().splitlines() == [
        "platoon-agent: r0: cannot start: drivers.motor: missing (needed by a follower)"
    ]
