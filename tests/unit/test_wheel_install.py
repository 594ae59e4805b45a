"""A wheel install finds its own configs (issue 14): build the wheel once, install
it with its dependencies into a fresh venv, run the console scripts from an empty
folder.

The venv is made without pip (``venv --without-pip``, a second or so) and filled
by this interpreter's pip (``pip --python``): the wheel, its dependencies and the
``opencv`` and ``rerun`` extras (``--check`` of the camera robot needs OpenCV, the
in-process run's recording Rerun), resolved from the package index as a user's
``pip install`` would, through pip's cache, without byte-compiling. Nothing of the
source tree or of the test venv is on that interpreter's path, so the code, the
package data and the dependency set under test are the wheel's. One build and one
venv per module, shared by the tests below (about 12 s of CPU; wall time is the
download or cache read).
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


def _clean_env() -> dict[str, str]:
    """This environment without anything that points Python at the repo or our venv."""
    drop = {"PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME", "PYTHONSTARTUP", "PYTHONUSERBASE"}
    return {k: v for k, v in os.environ.items() if k not in drop}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv holding the wheel and its dependencies; returns its bin/ folder."""
    root = tmp_path_factory.mktemp("wheel")
    dist, venv, src = root / "dist", root / "venv", root / "src"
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
        timeout=300,
    )
    (wheel,) = dist.glob("platoon-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "configs/scenarios/study_a.yaml" in names
    assert "configs/camera/c270_1280x720.yaml" in names and "configs/amigobot.yaml" in names
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", str(venv)],
        check=True,
        capture_output=True,
        timeout=120,
        env=_clean_env(),
    )
    py = venv / "bin" / "python"
    r = subprocess.run(
        [*pip, "--python", str(py), "install", "--no-compile", f"{wheel}[opencv,rerun]"],
        capture_output=True,
        text=True,
        timeout=600,
        env=_clean_env(),
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return venv / "bin"


def _run(bin_dir: Path, script: str, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(bin_dir / script), *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=_clean_env(),
        timeout=180,
    )


@pytest.fixture
def empty(tmp_path: Path) -> Path:
    folder = tmp_path / "empty"
    folder.mkdir()
    return folder


WHERE = (
    "import configs, sim_bridge, numpy; print(configs.ROOT, sim_bridge.__file__, numpy.__file__)"
)


def test_the_wheel_holds_its_code_data_and_dependencies(installed: Path, empty: Path) -> None:
    probe = _run(installed, "platoon-sim", "--list-scenarios", cwd=empty)
    assert probe.returncode == 0, probe.stderr
    assert "study_a" in probe.stdout and "short" in probe.stdout
    where = _run(installed, "python", "-c", WHERE, cwd=empty)
    configs_root, sim_file, numpy_file = where.stdout.split()
    venv = installed.parent
    assert Path(configs_root).is_relative_to(venv) and configs_root.endswith("configs")
    assert Path(sim_file).is_relative_to(venv)  # not the source tree
    assert Path(numpy_file).is_relative_to(venv)  # the venv's own dependencies, not ours
    v = _run(installed, "platoon-agent", "--version", cwd=empty)
    assert v.returncode == 0 and "0.1.0" in v.stdout  # the installed distribution's version


def test_the_wheels_sim_runs_the_short_course_from_an_empty_folder(
    installed: Path, empty: Path
) -> None:
    t0 = time.monotonic()
    r = _run(
        installed, "platoon-sim", "--backend", "inprocess", "--scenario", "short",
        "--out", "o", "--quiet", cwd=empty,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-1500:] + r.stderr  # the whole course: PASS
    summary = json.loads((empty / "o" / "summary.json").read_text())
    assert summary["scenario"] == "short" and (empty / "o" / "recording.rrd").exists()
    print(f"wheel: short course in {time.monotonic() - t0:.1f} s")


def test_the_wheels_agent_checks_a_shipped_config_from_an_empty_folder(
    installed: Path, empty: Path
) -> None:
    a = _run(installed, "platoon-agent", "--config", "amigobot", "--check", cwd=empty)
    assert a.returncode == 0, a.stderr  # the camera calibration resolves inside the wheel
