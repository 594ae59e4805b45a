"""platoon-teleop's operator actions (e-stop, detach) heard by a real Link on loopback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from agent.link.link import Link, LinkConfig
from agent.link.teleop import default_operator
from sim_bridge.paths import CONFIGS
from tests.support import free_port, wait_until

REPO = Path(__file__).resolve().parents[2]


def leader_yaml(tmp_path: Path, port: int) -> Path:
    cfg = yaml.safe_load((CONFIGS / "study_a.yaml").read_text())
    cfg["robot"].update(id="leader", role="leader", predecessor=None, follower="f1", fleet="t")
    cfg["link"] = {"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"]}
    p = tmp_path / "leader.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def teleop(config: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "agent.link.teleop", "--config", str(config), *args],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=REPO,
    )


def test_estop_engage_release_and_detach_from_the_command_line(tmp_path):
    port = free_port()
    config = leader_yaml(tmp_path, port)
    robot = Link(LinkConfig(listen=[f"tcp/127.0.0.1:{port}"]), "t", "leader", "f1")
    try:
        r = teleop(config, "--estop", "engage", "--operator", "alice")
        assert r.returncode == 0, r.stderr
        assert "e-stop engage as alice" in r.stdout
        wait_until(lambda: robot.estop_holders() == ["alice"])
        # a second, separate invocation: its release is newer than the engage
        r = teleop(config, "--estop", "release", "--operator", "alice")
        assert r.returncode == 0, r.stderr
        wait_until(lambda: not robot.estop_engaged())
        # the dead (never seen) follower f1 is removed from the leader's chain
        assert not robot.follower_removed()
        r = teleop(config, "--detach", "f1", "--operator", "alice")
        assert r.returncode == 0, r.stderr
        wait_until(robot.follower_removed)
        assert robot.follower_removed_by().msg.operator == "alice"
    finally:
        robot.close()


def test_operator_action_errors_and_nobody_listening(tmp_path):
    port = free_port()
    config = leader_yaml(tmp_path, port)
    r = teleop(config, "--estop", "engage", "--operator", "a/b")
    assert r.returncode == 2 and "operator" in r.stderr
    r = teleop(config, "--estop", "engage", "--detach", "f1")
    assert r.returncode == 2  # mutually exclusive
    # nobody subscribed: sent anyway, but the operator is told (exit 3)
    r = teleop(config, "--estop", "engage", "--operator", "alice", "--wait", "0.2")
    assert r.returncode == 3 and "no subscriber" in r.stdout, (r.stdout, r.stderr)
    who = default_operator()
    assert who and "/" not in who and " " not in who
