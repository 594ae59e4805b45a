"""Configuration: every field validated at load, one-line errors, exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from agent.core.config import load_robot_config
from agent.core.schema import ConfigError
from sim_bridge.paths import CONFIGS, SCENARIOS

REPO = Path(__file__).resolve().parents[2]


def write(tmp: Path, data: dict, name: str = "robot.yaml") -> Path:
    p = tmp / name
    p.write_text(yaml.safe_dump(data))
    return p


def base() -> dict:
    return yaml.safe_load((CONFIGS / "study_a.yaml").read_text())


@pytest.mark.parametrize("name", ["study_a.yaml", "study_b.yaml"])
def test_shipped_parameter_sets_load(name: str) -> None:
    cfg = load_robot_config(CONFIGS / name)
    assert cfg.controller.zeta_beta == pytest.approx(0.85 * cfg.controller.beta_con, rel=1e-3)


@pytest.mark.parametrize(
    ("path", "value", "field", "why"),
    [
        ("controller.d_dse", 1.0, "controller.d_dse", "unknown key"),
        ("controller.d_col", 0.3, "controller.d_col", "radius + predecessor_radius"),
        ("controller.d_des", 5.0, "controller.d_des", "d_con"),
        ("controller.d_des", 0.4, "controller.d_des", "d_col"),
        ("controller.beta_con", 1.6, "controller.beta_con", "pi/2"),
        ("controller.zeta_d", 4.5, "controller.zeta_d", "d_con"),
        ("controller.zeta_beta", 0.5, "controller.zeta_beta", "beta_con"),
        ("controller.eps", 1.0, "controller.eps", "(0, 1)"),
        ("controller.k_d", -1.0, "controller.k_d", "> 0"),
        ("controller.u_max", 0.9, "controller.u_max", "max_wheel_speed"),
        ("controller.w_max", 9.0, "controller.w_max", "half_wheelbase"),
        ("controller.q_reading", "fast", "controller.q_reading", "one of"),
        ("controller.obstacle_sign", "up", "controller.obstacle_sign", "one of"),
        ("controller.scan_filter", "median", "controller.scan_filter", "one of"),
        ("controller.scan_filter_radius", 0.0, "controller.scan_filter_radius", "> 0"),
        ("controller.beta_envelope_share", 1.5, "controller.beta_envelope_share", "(0, 1]"),
        ("controller.beta_envelope_share", 0.1, "controller.beta_envelope_share", "no bearing"),
        ("leader.trace", "/nonexistent/trace.csv", "leader.trace", "cannot read"),
        ("geometry.radius", "big", "geometry.radius", "number"),
        ("loop.rate_hz", 0, "loop.rate_hz", "(0, 1000]"),
        ("link.lease_ms", 5, "link.lease_ms", "lease_ms"),
    ],
)
def test_bad_field_is_refused_naming_file_field_value(tmp_path, path, value, field, why) -> None:
    data = base()
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    p = write(tmp_path, data)
    with pytest.raises(ConfigError) as ei:
        load_robot_config(p)
    msg = ei.value.one_line()
    assert str(p) in msg and field in msg and why in msg and "\n" not in msg


def test_cli_check_ok_and_bad_exit_2_one_line(tmp_path) -> None:
    ok = subprocess.run(
        [
            sys.executable,
            "-m",
            "agent.runtime.cli",
            "--config",
            str(CONFIGS / "study_a.yaml"),
            "--check",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert ok.returncode == 0, ok.stderr
    assert "OK" in ok.stdout
    data = base()
    data["controller"]["zeta_d"] = 9.0
    p = write(tmp_path, data)
    bad = subprocess.run(
        [sys.executable, "-m", "agent.runtime.cli", "--config", str(p), "--check"],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert bad.returncode == 2
    lines = bad.stderr.strip().splitlines()
    assert len(lines) == 1 and "controller.zeta_d" in lines[0] and "Traceback" not in bad.stderr


def test_set_override_applies_and_is_validated(tmp_path) -> None:
    cfg = load_robot_config(CONFIGS / "study_a.yaml", ["controller.k_d=0.5", "robot.id=f7"])
    assert cfg.controller.k_d == 0.5 and cfg.robot.id == "f7"
    with pytest.raises(ConfigError, match=r"controller\.k_d"):
        load_robot_config(CONFIGS / "study_a.yaml", ["controller.k_d=-2"])


def test_invalid_yaml_is_one_line(tmp_path) -> None:
    p = tmp_path / "broken.yaml"
    p.write_text("controller: {d_des: 1\n")
    with pytest.raises(ConfigError) as ei:
        load_robot_config(p)
    assert "invalid YAML" in ei.value.one_line()


def test_scenario_errors(tmp_path) -> None:
    from sim_bridge.scenario import load_scenario

    sc = yaml.safe_load((SCENARIOS / "straight.yaml").read_text())
    sc["robot_config"] = str(CONFIGS / "study_a.yaml")
    sc["robots"][1]["pose"] = [-4.5, 0, 0]  # 4.5 m > d_con: violates (6)
    p = write(tmp_path, sc, "s.yaml")
    with pytest.raises(ConfigError, match=r"robots\[1\].pose.*eq. 6"):
        load_scenario(p)
    sc["robots"][1]["pose"] = [-1, 0, 0]
    sc["world"]["discs"] = [{"center": [-0.5, 0.0], "radius": 0.1}]  # blocks f1's LOS
    p = write(tmp_path, sc, "s.yaml")
    with pytest.raises(ConfigError, match=r"line of sight"):
        load_scenario(p)
    sc["world"] = {"walls": [{"start": [0, 0], "end": [1]}]}
    p = write(tmp_path, sc, "s.yaml")
    with pytest.raises(ConfigError, match=r"world.walls\[0\].end"):
        load_scenario(p)
    sc.pop("world")
    sc["wrold"] = {}
    p = write(tmp_path, sc, "s.yaml")
    with pytest.raises(ConfigError, match="wrold"):
        load_scenario(p)


def test_platoon_sim_bad_scenario_exit_2(tmp_path) -> None:
    p = tmp_path / "s.yaml"
    p.write_text("name: x\nduration: -1\n")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "sim_bridge.cli",
            "--backend",
            "inprocess",
            "--scenario",
            str(p),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
