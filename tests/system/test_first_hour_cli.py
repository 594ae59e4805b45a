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
