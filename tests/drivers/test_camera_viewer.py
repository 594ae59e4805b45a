"""``platoon-probe camera --viewer`` (issue 14, bring-up needs pictures): the image,
the ball's outline and range and the HSV mask reach a Rerun viewer. A headless
``rerun --port P --save F`` stands in for the viewer and the camera replays
rendered frames from a folder."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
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


def test_camera_probe_viewer_shows_image_mask_and_ball(tmp_path: Path) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, img in enumerate(_frames()):
        cv2.imwrite(str(frames / f"frame_{i:04d}.png"), img)
    port, saved = _free_port(), tmp_path / "viewer.rrd"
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
        lines: list[str] = []
        robot = load_robot_config("amigobot")
        rc = _run_camera(_cfg(str(frames), fps=5.0), 4.0, lines.append, robot, CALIB, port)
        assert rc == 0, lines
        want = {"camera/image", "camera/mask", "camera/image/ball", "camera/range_m"}
        for _ in range(100):
            if saved.exists() and want <= read_entity_paths(saved):
                break
            time.sleep(0.1)
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(timeout=10)
    assert want <= read_entity_paths(saved)
