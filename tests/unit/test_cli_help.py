"""Every console script explains itself."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MODULES = {
    "platoon-agent": "agent.runtime.cli",
    "platoon-sim": "sim_bridge.cli",
    "platoon-sim-bridge": "sim_bridge.backends.bridge_cli",
    "platoon-probe": "agent.runtime.probe",
    "platoon-teleop": "agent.link.teleop",
    "platoon-calibrate": "drivers.camera.calibrate",
    "platoon-sweep": "sim_bridge.sweep.cli",
}


def test_every_console_script_is_listed() -> None:
    text = (REPO / "pyproject.toml").read_text()
    for script, module in MODULES.items():
        assert f'{script} = "{module}:main"' in text


@pytest.mark.parametrize("module", sorted(MODULES.values()))
def test_help_exits_0_and_says_what_it_does(module: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", module, "--help"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "usage:" in r.stdout and len(r.stdout) > 200
