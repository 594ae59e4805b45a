"""A new user's first hour (issue 14), the telemetry part: the agent's recording holds
the camera's picture with the detection drawn on it (read back from a real .rrd),
and an agent whose telemetry disk is already full runs without it instead of hanging
(a real full tmpfs under ``unshare -rm``)."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from agent.telemetry.read import read_entity_paths
from agent.telemetry.rrd import Telemetry, TelemetryConfig
from drivers.camera.detector import CameraCalibration
from drivers.camera.driver import BallCamera, BallCameraConfig, resolve_calibration_path
from drivers.camera.render import GREEN_BGR, project_point, render_ball_view

REPO = Path(__file__).resolve().parents[2]
CALIB = "configs/camera/c270_1280x720.yaml"
BALL = (3.0, 0.2, 0.0)  # m: ahead, a little to the left, at the camera's height


def _columns(rrd: Path, entity: str) -> dict[str, list[Any]]:
    """Every non-static row logged at ``entity``, column by column."""
    from rerun.chunk import RrdReader

    out: dict[str, list[Any]] = {}
    reader = RrdReader(str(rrd))
    for entry in reader.recordings():
        for chunk in reader.stream(store=entry).to_chunks():
            if chunk.entity_path != "/" + entity or chunk.is_static:
                continue
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if ":" in name:  # components, not the row ids and time columns
                    out.setdefault(name, []).extend(batch.column(name).to_pylist())
    return out


@pytest.fixture(scope="module")
def picture_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, CameraCalibration]:
    """A ball camera replaying rendered 720p views into a file telemetry, as the agent
    wires them (``camera_frame_hook``); one run shared by the tests below."""
    root = tmp_path_factory.mktemp("picture")
    calib = CameraCalibration.load(resolve_calibration_path(CALIB))
    rng = np.random.default_rng(3)
    frames = root / "frames"
    frames.mkdir()
    cfg = BallCameraConfig(source=str(frames), calibration_file=CALIB, fps=10.0)
    radius = cfg.detector.ball_radius_m
    for i in range(3):
        img = render_ball_view(calib, [(*BALL, radius, GREEN_BGR)], 3.0, rng, clutter=2)
        assert cv2.imwrite(str(frames / f"ball_{i:03d}.png"), img)
    rrd = root / "agent.rrd"
    tcfg = TelemetryConfig(sink="file", path=str(rrd), clock="wall", image_rate_hz=20.0)
    tel = Telemetry(tcfg)
    hook = tel.camera_frame_hook("amigo2")
    assert hook is not None
    cam = BallCamera(cfg, calibration=calib, frame_hook=hook)
    cam.start()
    try:
        assert cam.wait_finished(60.0), cam.stats()
    finally:
        cam.close()
    stats = cam.stats()
    tel.close()
    assert tel.stats["errors"] == 0, tel.last_error
    return rrd, {"camera": stats, "telemetry": dict(tel.stats)}, calib


def test_the_recording_holds_the_camera_picture_as_jpeg(picture_run) -> None:
    rrd, stats, calib = picture_run
    assert stats["camera"].detections >= 1, stats
    cols = _columns(rrd, "camera/amigo2/image")
    (media,) = set(np.ravel(cols["EncodedImage:media_type"]))
    assert media == "image/jpeg"
    blobs = cols["EncodedImage:blob"]
    assert 1 <= len(blobs) <= stats["camera"].processed
    img = cv2.imdecode(np.frombuffer(bytes(np.ravel(blobs[0]).astype(np.uint8)), np.uint8), 1)
    assert img is not None  # a whole JPEG
    # downscaled to image_max_width (640), the aspect kept
    assert img.shape == (round(640 * calib.height / calib.width), 640, 3)
    # the ball is where the camera sees it, and green there
    u, v = (c * 640 / calib.width for c in project_point(calib, *BALL))
    b, g, r = img[round(v), round(u)].astype(int)
    assert g > r + 40 and g > b + 40, (b, g, r)


def test_the_detection_is_drawn_on_the_picture(picture_run) -> None:
    rrd, _stats, calib = picture_run
    cols = _columns(rrd, "camera/amigo2/image/ball")
    centre = np.ravel(cols["Ellipses2D:centers"][0])
    u, v = (c * 640 / calib.width for c in project_point(calib, *BALL))
    assert math.hypot(centre[0] - u, centre[1] - v) < 3.0  # px, at 640 wide
    (label,) = np.ravel(cols["Ellipses2D:labels"][0])
    metres = float(label.split(" m,")[0])
    assert metres == pytest.approx(math.hypot(BALL[0], BALL[1]), rel=0.1), label


def test_pictures_off_at_rate_zero(tmp_path: Path) -> None:
    tel = Telemetry(TelemetryConfig(sink="file", path=str(tmp_path / "a.rrd"), image_rate_hz=0))
    assert tel.camera_frame_hook("amigo2") is None
    assert not tel.log_camera_image("amigo2", 0.0, np.zeros((8, 8, 3), np.uint8))
    tel.close()
    assert not any(p.startswith("camera") for p in read_entity_paths(tmp_path / "a.rrd"))
    for bad in ({"image_rate_hz": -1.0}, {"image_rate_hz": math.nan}, {"image_quality": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TelemetryConfig(**bad).validate()


FULL_DISK = """
import sys
from agent.telemetry.rrd import Telemetry, TelemetryConfig
tel = Telemetry(TelemetryConfig(sink="file", path=sys.argv[1] + "/agent.rrd"))
print("active", tel.active, "errors", tel.stats["errors"], flush=True)
tel.log_event("amigo2", 0.0, "after the failed open: a no-op")
tel.close()
print("closed", flush=True)
"""


def test_an_agent_on_a_full_disk_runs_without_telemetry_instead_of_hanging() -> None:
    """The tmpfs is filled to the last block before the agent's telemetry opens."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare")
    probe = subprocess.run(
        ["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=4k tmpfs /mnt"],
        capture_output=True,
    )
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs in a namespace: {probe.stderr.decode().strip()}")
    script = (
        'T=$(mktemp -d) && mount -t tmpfs -o size=64k tmpfs "$T" && '
        '{ dd if=/dev/zero of="$T/fill" bs=4k 2>/dev/null; '
        f'{sys.executable} -c "$0" "$T"; }}'
    )
    res = subprocess.run(
        ["unshare", "-rm", "sh", "-c", script, FULL_DISK],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert "active False errors 1" in res.stdout and "closed" in res.stdout, res
    (warning,) = [ln for ln in res.stderr.splitlines() if "telemetry open failed" in ln]
    assert "bytes free" in warning and "agent.rrd" in warning, warning
