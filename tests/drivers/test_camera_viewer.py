"""``platoon-probe camera|lidar --viewer`` (issue 14, bring-up needs pictures): the
image, the ball's outline and range and the HSV mask, or the LiDAR's scans, reach a
Rerun viewer. A headless ``rerun --port P --save F`` stands in for the viewer; the
camera replays rendered frames from a folder, the LiDAR is the fake RPLIDAR."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import cv2

from agent.core.config import load_robot_config
from agent.runtime.probe import _run_camera
from agent.telemetry.read import read_entity_paths, rerun_cli
from tests.drivers.test_ball_camera import CALIB, _cfg, _frames


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _headless_viewer(saved: Path) -> Iterator[int]:
    port = _free_port()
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
        yield port
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(timeout=10)


def _wait_for(saved: Path, want: set[str]) -> set[str]:
    for _ in range(100):
        if saved.exists() and want <= read_entity_paths(saved):
            break
        time.sleep(0.1)
    return read_entity_paths(saved) if saved.exists() else set()


def test_camera_probe_viewer_shows_image_mask_and_ball(tmp_path: Path) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, img in enumerate(_frames()):
        cv2.imwrite(str(frames / f"frame_{i:04d}.png"), img)
    saved = tmp_path / "viewer.rrd"
    want = {"camera/image", "camera/mask", "camera/image/ball", "camera/range_m"}
    with _headless_viewer(saved) as port:
        lines: list[str] = []
        robot = load_robot_config("amigobot")
        rc = _run_camera(_cfg(str(frames), fps=5.0), 4.0, lines.append, robot, CALIB, port)
        assert rc == 0, lines
        assert want <= _wait_for(saved, want)


def test_lidar_probe_viewer_shows_the_scans(tmp_path: Path) -> None:
    from agent.runtime.probe import _run_lidar
    from tests.fakes.fake_rplidar import FakeRplidar, RectRoom
    from tests.fakes.fast_configs import rplidar_fast_cfg

    fake = FakeRplidar(RectRoom(-1.0, -0.5, 3.0, 2.0), (0.0, 0.0, 0.0), rotation_hz=10.0)
    saved = tmp_path / "viewer.rrd"
    try:
        with _headless_viewer(saved) as port:
            lines: list[str] = []
            assert _run_lidar(rplidar_fast_cfg(fake), 0.8, lines.append, None, None, port) == 0
            assert {"lidar/scan", "lidar/origin"} <= _wait_for(saved, {"lidar/scan"})
    finally:
        fake.close()
