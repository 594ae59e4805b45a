"""A new user's first hour (issue 14): shipped names, --list-scenarios, the
in-process recording and --viewer, --plots on both backends and without
matplotlib, one line naming the extra. Each runs the real CLI in a subprocess."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import configs
from agent.telemetry.read import read_entity_paths

REPO = Path(__file__).resolve().parents[2]
SIM = [sys.executable, "-m", "sim_bridge.cli"]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}

# what the multi-process run's bridge and agents write between them (per robot)
WORLD = {"world/obstacles/segments", "world/obstacles/discs", "world/obstacles/polygons"}
PER_ROBOT = {"world/robots/{r}", "world/robots/{r}/scan"}
PER_FOLLOWER = {
    "world/robots/{r}/fov",
    "world/robots/{r}/los",
    *(
        f"plots/{{r}}/{g}/{k}"
        for g, k in [
            ("distance", "e_d"),
            ("distance", "rho_hi_d"),
            ("bearing", "e_beta"),
            ("velocity", "u"),
            ("q", "q_out"),
        ]
    ),
}


def _sim(*args: str, cwd: Path, timeout: float = 120, env: dict | None = None):
    return subprocess.run(
        [*SIM, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout, env=env or ENV
    )


def _expected(ids: list[str]) -> set[str]:
    out = set(WORLD) | {f"plots/{ids[0]}/{k}" for k in ("q/q_in", "velocity/u", "velocity/w")}
    for i, r in enumerate(ids):
        out |= {p.format(r=r) for p in PER_ROBOT}
        if i:
            out |= {p.format(r=r) for p in PER_FOLLOWER}
    return out


def test_list_scenarios_names_every_shipped_course(tmp_path: Path) -> None:
    r = _sim("--list-scenarios", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    names = [line.split()[0] for line in r.stdout.splitlines()]
    assert names == configs.list_scenarios()
    assert {"study_a", "short", "ten_robots"} <= set(names)


def test_shipped_names_resolve_and_paths_stay_paths(tmp_path: Path) -> None:
    assert configs.resolve("short", "scenario") == configs.SCENARIOS / "short.yaml"
    assert configs.resolve("amigobot", "robot") == configs.ROOT / "amigobot.yaml"
    mine = tmp_path / "short.yaml"
    assert configs.resolve(mine, "scenario") == mine  # a path is never a name
    assert configs.resolve("nosuch", "scenario") == Path("nosuch")  # "cannot read nosuch"


def test_unknown_scenario_name_is_one_line_exit_2(tmp_path: Path) -> None:
    r = _sim("--scenario", "nosuch", "--backend", "inprocess", cwd=tmp_path)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "nosuch" in r.stderr


def test_inprocess_run_writes_a_recording_with_the_bridge_entities(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = _sim(
        "--backend",
        "inprocess",
        "--scenario",
        "short",
        "--duration",
        "3",
        "--out",
        str(out),
        "--quiet",
        cwd=tmp_path,
    )
    assert r.returncode in (0, 1), r.stderr  # 3 s: the goal is not reached
    summary = json.loads((out / "summary.json").read_text())
    rrd = out / "recording.rrd"
    assert summary["recording"] == str(rrd) and rrd.stat().st_size > 0
    ids = summary["robots"]
    assert _expected(ids) <= read_entity_paths(rrd)


def test_no_record_writes_no_recording(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = _sim(
        "--backend",
        "inprocess",
        "--scenario",
        "short",
        "--duration",
        "1",
        "--out",
        str(out),
        "--quiet",
        "--no-record",
        cwd=tmp_path,
    )
    assert r.returncode in (0, 1), r.stderr
    assert not (out / "recording.rrd").exists()
    assert "recording" not in json.loads((out / "summary.json").read_text())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_viewer_on_the_inprocess_backend_streams_the_run(tmp_path: Path) -> None:
    """A headless Rerun server (``rerun --port P --save F``) stands in for the viewer."""
    from agent.telemetry.read import rerun_cli

    port = _free_port()
    saved = tmp_path / "viewer.rrd"
    viewer = subprocess.Popen(
        [*rerun_cli(), "--port", str(port), "--save", str(saved)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # the `rerun` wrapper execs a binary: end the whole group
    )
    try:
        for _ in range(200):
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)
        r = _sim(
            "--backend",
            "inprocess",
            "--scenario",
            "short",
            "--duration",
            "2",
            "--out",
            str(tmp_path / "out"),
            "--quiet",
            "--no-record",
            "--viewer",
            str(port),
            cwd=tmp_path,
        )
        assert r.returncode in (0, 1), r.stderr
        for _ in range(100):  # the server writes as it receives
            if saved.exists() and {"world/robots/f1"} <= read_entity_paths(saved):
                break
            time.sleep(0.1)
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(timeout=10)
    assert _expected(["leader", "f1", "f2"]) <= read_entity_paths(saved)


@pytest.fixture
def no_matplotlib(tmp_path: Path) -> dict[str, str]:
    """An environment in which ``import matplotlib`` fails as on a plain install."""
    shadow = tmp_path / "shadow"
    shadow.mkdir()
    (shadow / "matplotlib.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'matplotlib'\", name='matplotlib')\n"
    )
    return {**ENV, "PYTHONPATH": f"{shadow}{os.pathsep}{REPO}"}


@pytest.mark.parametrize("backend", ["inprocess", "multiprocess"])
def test_plots_without_matplotlib_is_one_line_before_the_run(
    tmp_path: Path, no_matplotlib: dict[str, str], backend: str
) -> None:
    out = tmp_path / "out"
    r = _sim(
        "--backend",
        backend,
        "--scenario",
        "short",
        "--plots",
        "--out",
        str(out),
        cwd=tmp_path,
        env=no_matplotlib,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "platoon[plots]" in lines[0] and "--plots" in lines[0]
    assert not out.exists()  # checked before anything ran


def test_plots_inprocess_after_summary(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = _sim(
        "--backend",
        "inprocess",
        "--scenario",
        "short",
        "--duration",
        "2",
        "--plots",
        "--no-record",
        "--out",
        str(out),
        "--quiet",
        cwd=tmp_path,
    )
    assert r.returncode in (0, 1), r.stderr
    assert (out / "summary.json").exists()
    for name in ("errors", "velocities", "q", "paths"):
        assert (out / f"{name}.png").stat().st_size > 1000


@pytest.mark.slow
def test_plots_multiprocess_from_the_recordings(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = _sim(
        "--scenario",
        "short",
        "--duration",
        "3",
        "--plots",
        "--out",
        str(out),
        "--quiet",
        cwd=tmp_path,
        timeout=180,
    )
    assert r.returncode in (0, 1), r.stderr
    assert (out / "summary.json").exists() and (out / "trace.npz").exists()
    for name in ("errors", "velocities", "q", "paths"):
        assert (out / f"{name}.png").stat().st_size > 1000
    # the two backends' recordings hold the same entities
    paths = set().union(*(read_entity_paths(p) for p in (out / "rrd").glob("*.rrd")))
    assert _expected(["leader", "f1", "f2"]) <= paths
    single = tmp_path / "single"
    r = _sim("--backend", "inprocess", "--scenario", "short", "--duration", "3",
             "--out", str(single), "--quiet", cwd=tmp_path)  # fmt: skip
    assert r.returncode in (0, 1), r.stderr
    assert read_entity_paths(single / "recording.rrd") == paths


def test_plots_multiprocess_without_a_recording_is_refused(tmp_path: Path) -> None:
    r = _sim(
        "--scenario", "short", "--plots", "--no-record", "--out", str(tmp_path / "o"), cwd=tmp_path
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--no-record" in r.stderr


def test_agent_check_takes_a_shipped_config_name(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "agent.runtime.cli", "--config", "study_a", "--check"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
        env=ENV,
    )
    assert r.returncode == 0, r.stderr


def _without(tmp_path: Path, *modules: str) -> dict[str, str]:
    """An environment in which importing ``modules`` fails as on a plain install."""
    shadow = tmp_path / ("shadow_" + "_".join(modules))
    shadow.mkdir(exist_ok=True)
    for m in modules:
        (shadow / f"{m}.py").write_text(
            f"raise ModuleNotFoundError(\"No module named '{m}'\", name='{m}')\n"
        )
    return {**ENV, "PYTHONPATH": f"{shadow}{os.pathsep}{REPO}"}


def test_without_opencv_the_sim_runs_and_a_camera_robot_names_the_extra(tmp_path: Path) -> None:
    env = _without(tmp_path, "cv2")
    r = _sim(
        "--backend",
        "inprocess",
        "--scenario",
        "short",
        "--duration",
        "1",
        "--no-record",
        "--out",
        str(tmp_path / "o"),
        "--quiet",
        cwd=tmp_path,
        env=env,
    )
    assert r.returncode in (0, 1), r.stderr  # the sim never needs OpenCV
    a = subprocess.run(
        [sys.executable, "-m", "agent.runtime.cli", "--config", "amigobot", "--check"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
        env=env,
    )
    assert a.returncode == 2, a.stderr
    lines = a.stderr.strip().splitlines()
    assert len(lines) == 1 and "drivers.camera.type" in lines[0] and "platoon[opencv]" in lines[0]


def test_without_rerun_the_recording_names_the_extra(tmp_path: Path) -> None:
    env = _without(tmp_path, "rerun")
    out = tmp_path / "o"
    r = _sim(
        "--backend", "inprocess", "--scenario", "short", "--out", str(out), cwd=tmp_path, env=env
    )
    assert r.returncode == 2 and not out.exists()
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "platoon[rerun]" in lines[0] and "--no-record" in lines[0]


CLIS = [
    "agent.runtime.cli",
    "sim_bridge.cli",
    "sim_bridge.backends.bridge_cli",
    "agent.runtime.probe",
    "agent.link.teleop",
    "agent.link.router",
]


@pytest.mark.parametrize("module", CLIS)
def test_every_command_has_version_and_log_level(module: str, tmp_path: Path) -> None:
    v = subprocess.run(
        [sys.executable, "-m", module, "--version"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
        env=ENV,
    )
    assert v.returncode == 0 and "0.1.0" in v.stdout + v.stderr, v.stderr
    bad = subprocess.run(
        [sys.executable, "-m", module, "--log-level", "loud"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
        env=ENV,
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "--log-level" in bad.stderr


def test_set_reaches_the_scenario_fields_too(tmp_path: Path) -> None:
    from sim_bridge.scenario import load_scenario

    ls = load_scenario(
        configs.SCENARIOS / "short.yaml",
        [
            "dt=0.005",
            "monitor.stall_seconds=90",
            "lidar.beams=180",
            "controller.q_reading=printed",
            "leader.goal_tolerance=0.2",
        ],
    )
    assert ls.scenario.dt == 0.005 and ls.scenario.monitor.stall_seconds == 90
    assert ls.scenario.lidar.beams == 180
    assert all(c.controller.q_reading == "printed" for c in ls.configs)
    assert ls.configs[0].leader.goal_tolerance == 0.2
    ls = load_scenario(configs.SCENARIOS / "short.yaml", ["leader.goal_tolerance=0.25"])
    assert ls.configs[0].leader.goal_tolerance == 0.25
    r = _sim(
        "--backend",
        "inprocess",
        "--scenario",
        "short",
        "--set",
        "dt=0.5",
        "--out",
        str(tmp_path / "o"),
        cwd=tmp_path,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "dt" in r.stderr


def test_progress_lines_are_readable_when_not_a_terminal(tmp_path: Path) -> None:
    import re

    r = _sim(
        "--backend",
        "inprocess",
        "--scenario",
        "short",
        "--duration",
        "5.5",
        "--no-record",
        "--out",
        str(tmp_path / "o"),
        cwd=tmp_path,
    )
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("[platoon-sim] t =")]
    assert lines and "\r" not in r.stdout  # a pipe gets lines, not a bar
    assert "real time" in lines[0] and "ETA" in lines[0]
    assert not re.search(r"\d\.\d{4,}", lines[0]) and "np.float" not in r.stdout


def test_a_start_outside_the_world_says_so(tmp_path: Path) -> None:
    import yaml

    data = yaml.safe_load((configs.SCENARIOS / "short.yaml").read_text())
    data["robot_config"] = "study_a"  # a shipped name, from a scenario outside configs/
    data["robots"][0]["pose"] = [-100, 0, 0]
    path = tmp_path / "outside.yaml"
    path.write_text(yaml.safe_dump(data))
    r = _sim("--backend", "inprocess", "--scenario", str(path), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "outside the world's bounds" in r.stderr and "np.float" not in r.stderr
    assert "[-100.0, 0.0, 0.0]" in r.stderr


def test_log_level_debug_starts_zenohs_log(tmp_path: Path) -> None:
    code = (
        "import zenoh\n"
        "from agent.core.cliargs import OneLineParser\n"
        "import logging\n"
        "OneLineParser(prog='x').parse_args(['--log-level', 'debug'])\n"
        "logging.getLogger('agent.test').info('armed')\n"
        'c = zenoh.Config.from_json5(\'{mode: "peer", scouting: {multicast: {enabled: false}},'
        ' listen: {endpoints: ["tcp/127.0.0.1:0"]}}\')\n'
        "zenoh.open(c).close()\n"
    )
    env = {k: v for k, v in ENV.items() if k != "RUST_LOG"}
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    assert "INFO agent.test: armed" in r.stderr  # our logger: level and name on each line
    # Zenoh's own log, started and routed through Python's logging (agent.core.zenoh_log)
    assert "DEBUG zenoh." in r.stderr and "zenoh" not in r.stdout


def test_camera_probe_without_opencv_names_the_extra(tmp_path: Path) -> None:
    env = _without(tmp_path, "cv2")
    r = subprocess.run(
        [sys.executable, "-m", "agent.runtime.probe", "camera", "--config", "amigobot"],
        capture_output=True, text=True, cwd=tmp_path, timeout=60, env=env,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "platoon[opencv]" in lines[0]


def test_scenario_leader_takes_the_goal_tolerance(tmp_path: Path) -> None:
    import yaml

    from sim_bridge.scenario import load_scenario

    data = yaml.safe_load((configs.SCENARIOS / "short.yaml").read_text())
    data["robot_config"] = "study_a"
    data["leader"]["goal_tolerance"] = 0.15
    path = tmp_path / "tol.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_scenario(path).configs[0].leader.goal_tolerance == 0.15
