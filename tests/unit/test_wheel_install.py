"""A wheel install finds its own configs (issue 14): build the wheel once, install
it outside the repo, run the console scripts from an empty folder.

Cheap by design (CI budget): the wheel is built once per session without its
dependencies, installed with ``--no-deps --target`` (nothing is downloaded: the
dependencies are this venv's) and run with that folder first on ``PYTHONPATH``,
so the code and package data under test are the wheel's, not the source tree's.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel, installed into a target folder (about 15 s on this machine)."""
    root = tmp_path_factory.mktemp("wheel")
    dist, target, src = root / "dist", root / "site", root / "src"
    # build from a copy: setuptools writes build/ and *.egg-info beside pyproject.toml
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for part in ("agent", "drivers", "sim_bridge", "configs"):
        shutil.copytree(REPO / part, src / part, ignore=skip)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "-w", str(dist), str(src)],
        check=True,
        capture_output=True,
        timeout=240,
    )
    (wheel,) = dist.glob("platoon-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "configs/scenarios/study_a.yaml" in names
    assert "configs/camera/c270_1280x720.yaml" in names and "configs/amigobot.yaml" in names
    subprocess.run(
        [*pip, "install", "--no-deps", "--no-compile", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
        timeout=240,
    )
    return target


def _run(site: Path, script: str, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run(
        [str(site / "bin" / script), *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=120,
    )


def test_the_wheel_runs_from_an_empty_folder(installed: Path, tmp_path: Path) -> None:
    t0 = time.monotonic()
    empty = tmp_path / "empty"
    empty.mkdir()
    probe = _run(installed, "platoon-sim", "--list-scenarios", cwd=empty)
    assert probe.returncode == 0, probe.stderr
    assert "study_a" in probe.stdout and "short" in probe.stdout
    where = subprocess.run(
        [
            sys.executable,
            "-c",
            "import configs, sim_bridge; print(configs.ROOT, sim_bridge.__file__)",
        ],
        capture_output=True,
        text=True,
        cwd=empty,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(installed)},
    )
    assert where.stdout.split()[0] == str(installed / "configs")  # not the source tree
    assert where.stdout.split()[1].startswith(str(installed))
    r = _run(
        installed,
        "platoon-sim",
        "--backend",
        "inprocess",
        "--scenario",
        "short",
        "--duration",
        "2",
        "--out",
        "o",
        "--quiet",
        cwd=empty,
    )
    assert r.returncode in (0, 1), r.stderr  # 2 s: the goal is not reached, but it ran
    summary = json.loads((empty / "o" / "summary.json").read_text())
    assert summary["scenario"] == "short" and (empty / "o" / "recording.rrd").exists()
    a = _run(installed, "platoon-agent", "--config", "amigobot", "--check", cwd=empty)
    assert a.returncode == 0, a.stderr  # the camera calibration resolves inside the wheel
    print(f"wheel install runs: {time.monotonic() - t0:.1f} s")
