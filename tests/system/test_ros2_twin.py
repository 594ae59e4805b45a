"""The same follower run twice: once on the sim drivers (platoon-sim, multi-process,
lockstep, rendered camera), once on ``ros2_twist`` / ``ros2_scan`` / ``ros2_image``
against the fake ROS 2 base (tests/fakes/fake_ros2_base.py: the same scenario's world,
the unicycle integrated in real time, the same rendered camera images, rmw_zenoh keys).
Same config as run (OUT/configs/f1.yaml of the sim run, only its drivers and the
scheduler changed), same start; the paths must agree within a stated tolerance.

The scenario: the leader stands still (its only waypoint is where it starts); f1 starts
2.65 m behind it and 0.5 m to the side, heading straight, so the APC law must turn and
close in to d_des = 1 m (control-law.md). Both runs are read back from the agents' tick
logs (every tick's odometry, start frame). One run of each, shared by every check.

Tolerances: end pose 5 cm, path (Hausdorff) 8 cm, pose at the same time 10 cm;
measured here (2 cores, load 16-20, three runs): 0.1-0.2 cm, 1.3-2.0 cm and 0.7-1.7 cm.
The real-time run sees its camera frames up to a frame (67 ms) plus transport late and
its odometry a few ms late, the lockstep run neither; it uses the robots' real-time
staleness timeouts (detection 0.3 s, scan 0.6 s) instead of the lockstep sim's fraction
of a step.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from agent.replay.ticklog import iter_robot_segments
from sim_bridge.paths import CONFIGS
from tests.support import free_port, wait_until

pytest.importorskip("rosbags.typesys")
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
DURATION = 9.0  # s: the approach takes ~6 s; the rest shows it settled
FINAL_TOL = 0.05  # m, the end poses
PATH_TOL = 0.08  # m, Hausdorff distance between the two paths
TIME_TOL = 0.10  # m, the poses at the same time since each run's first tick
D_DES = 1.0


def _scenario(tmp: Path) -> Path:
    sc = {
        "name": "ros2_twin",
        "description": "one follower closing in on a still leader (test_ros2_twin)",
        "robot_config": str(CONFIGS / "study_a.yaml"),
        "duration": DURATION,
        "dt": 0.01,
        "seed": 3,
        "monitor": {"settle_seconds": DURATION},
        "world": {"bounds": [-8, -5, 5, 5], "discs": []},
        "robots": [{"id": "leader", "pose": [0, 0, 0]}, {"id": "f1", "pose": [-2.6, -0.5, 0]}],
        "leader": {"waypoints": [[0.0, 0.0]]},
        "lidar": {"range_noise_std": 0.0},
        "rendered_camera": {
            "enabled": True,
            "calibration": str(CONFIGS / "camera" / "c270_640x480.yaml"),
            "rate_hz": 15,
            "noise_std": 0.0,
        },
    }
    p = tmp / "twin.yaml"
    p.write_text(yaml.safe_dump(sc, sort_keys=False))
    return p


def _path(ticks_dir: Path) -> np.ndarray:
    """(N, 4) agent clock, x, y, theta of f1's odometry, tick by tick (start frame)."""
    rows = []
    for rid, segs in iter_robot_segments(ticks_dir, ["f1"]):
        assert rid == "f1"
        for seg in segs:
            for t in seg.ticks:
                o = t.inputs.odometry
                if o is not None:
                    rows.append((t.inputs.now, o.x, o.y, o.theta))
    assert rows, f"no ticks of f1 under {ticks_dir}"
    return np.array(rows)


def _stop(p: subprocess.Popen) -> int | None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            return p.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            return p.wait(5)
    return p.returncode


def _ros2_config(sim_cfg: Path, ep: str, tmp: Path) -> Path:
    """The sim run's f1 config with the ROS 2 drivers, a periodic loop at the same
    rate, its own tick log, no telemetry."""
    cfg = yaml.safe_load(sim_cfg.read_text())
    ros = {"connect": [ep], "convention": "rmw_zenoh", "domain": 0, "namespace": ""}
    cfg["drivers"] = {
        "motor": {"type": "ros2_twist", **ros, "timeout_s": 0.5},
        "lidar": {"type": "ros2_scan", **ros, "min_range": 0.0, "max_range": 8.0},
        "camera": {
            "type": "ros2_image",
            "ros": ros,
            "image_topic": "camera/image_raw",
            "width": 640,
            "height": 480,
            "fps": 15.0,
            "calibration_file": str(CONFIGS / "camera" / "c270_640x480.yaml"),
            "max_age_s": 0.3,
        },
    }
    cfg.pop("sim_faults", None)
    # real-time staleness (the sim's lockstep ones are a fraction of a step): the
    # shipped robots' values (configs/turtlebot4.yaml)
    cfg["safety"] = {
        **cfg.get("safety", {}),
        "detection_timeout": 0.3,
        "scan_timeout": 0.6,
        "motor_status_timeout": 0.5,
    }
    cfg["loop"] = {**cfg.get("loop", {}), "lockstep": False}
    cfg["link"] = {"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"], "connect": []}
    cfg["telemetry"] = {"enabled": False}
    cfg["recorder"] = {"enabled": True, "dir": str(tmp / "ticks_ros2"), "max_mb": 0}
    p = tmp / "f1_ros2.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("twin")
    scenario = _scenario(tmp)
    out = tmp / "sim"
    sim_cmd = [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario)]
    sim_cmd += ["--out", str(out), "--quiet", "--step-timeout", "20"]
    sim = subprocess.run(
        sim_cmd,
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    assert sim.returncode == 0, sim.stdout[-2000:] + sim.stderr[-2000:]
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = _ros2_config(out / "configs" / "f1.yaml", ep, tmp)
    procs: list[subprocess.Popen] = []
    with contextlib.ExitStack() as files:
        base_out = files.enter_context(open(tmp / "base.out", "w"))
        agent_out = files.enter_context(open(tmp / "agent.out", "w"))
        try:
            base_cmd = [sys.executable, "-m", "tests.fakes.fake_ros2_base", "--listen", ep]
            base_cmd += ["--scenario", str(scenario), "--robot", "f1"]
            base_cmd += ["--trace", str(tmp / "trace.json")]
            base = subprocess.Popen(
                base_cmd,
                stdout=base_out,
                stderr=subprocess.STDOUT,
                cwd=REPO,
                start_new_session=True,
            )
            procs.append(base)
            wait_until(lambda: "READY" in (tmp / "base.out").read_text(), 60)
            agent = subprocess.Popen(
                [sys.executable, "-m", "agent.runtime.cli", "--config", str(cfg)],
                stdout=agent_out,
                stderr=subprocess.STDOUT,
                cwd=REPO,
                start_new_session=True,
            )
            procs.append(agent)
            ticks = tmp / "ticks_ros2"
            # the agent's own clock: DURATION seconds of ticks after its first one
            wait_until(lambda: any(ticks.glob("*.ticks")), 90)

            def long_enough() -> bool:
                try:
                    p = _path(ticks)
                except (AssertionError, ValueError):
                    return False
                return p[-1, 0] - p[0, 0] >= DURATION

            wait_until(long_enough, 120)
            rc = _stop(agent)
            _stop(base)
            yield {
                "sim": _path(out / "ticks"),
                "ros2": _path(ticks),
                "agent_rc": rc,
                "tmp": tmp,
            }
        finally:
            for p in reversed(procs):
                _stop(p)


def _hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def test_both_runs_close_in_to_d_des(runs) -> None:
    leader = np.array([2.6, 0.5])  # the leader in f1's start frame
    for name in ("sim", "ros2"):
        p = runs[name]
        first, last = p[0], p[-1]
        assert math.hypot(first[1], first[2]) < 1e-9  # both start at the start pose
        d_end = math.hypot(*(leader - last[1:3]))
        assert abs(d_end - D_DES) < 0.15, (name, d_end)


def test_same_path_within_tolerance(runs) -> None:
    sim, ros2 = runs["sim"], runs["ros2"]
    # the same DURATION of each run's own clock from its first tick
    sim = sim[sim[:, 0] - sim[0, 0] <= DURATION]
    ros2 = ros2[ros2[:, 0] - ros2[0, 0] <= DURATION]
    end_gap = math.hypot(*(sim[-1, 1:3] - ros2[-1, 1:3]))
    path_gap = _hausdorff(sim[::5, 1:3], ros2[::5, 1:3])
    print(f"ros2 twin: end gap {end_gap:.3f} m, path (Hausdorff) gap {path_gap:.3f} m")
    assert end_gap < FINAL_TOL, end_gap
    assert path_gap < PATH_TOL, path_gap
    heading_gap = abs(math.remainder(sim[-1, 3] - ros2[-1, 3], 2 * math.pi))
    assert heading_gap < 0.1, heading_gap
    # and in time: the pose at the same time since each run's first tick
    grid = np.arange(0.0, DURATION - 0.5, 0.05)
    ts, tr = sim[:, 0] - sim[0, 0], ros2[:, 0] - ros2[0, 0]
    gap = np.hypot(
        np.interp(grid, ts, sim[:, 1]) - np.interp(grid, tr, ros2[:, 1]),
        np.interp(grid, ts, sim[:, 2]) - np.interp(grid, tr, ros2[:, 2]),
    )
    print(f"ros2 twin: same-time gap max {gap.max():.3f} m, median {np.median(gap):.3f} m")
    assert gap.max() < TIME_TOL, (gap.max(), grid[gap.argmax()])


def test_ros2_agent_stopped_cleanly(runs) -> None:
    assert runs["agent_rc"] == 0, (runs["tmp"] / "agent.out").read_text()[-2000:]
