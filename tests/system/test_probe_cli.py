"""``platoon-probe``: the shipped robot configs, one device at a time, against fake devices.

Each check reads configs/amigobot.yaml (overriding only the port or the image
source with ``--set``, as an operator would), so these tests also hold the
shipped file to what the drivers accept.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from agent.core.config import load_robot_config
from agent.runtime.probe import EXIT_BAD_CONFIG, EXIT_DEVICE_FAILED, camera_bearing_limit, main
from drivers.camera.detector import BallDetectorConfig, CameraCalibration, detect_ball
from drivers.camera.driver import resolve_calibration_path
from drivers.camera.render import GREEN_BGR, render_ball_view
from tests.fakes.fake_arcos import FakeArcos
from tests.fakes.fake_ldlidar import FakeLdlidar
from tests.fakes.fake_odrive import FakeOdrive
from tests.fakes.fake_rplidar import FakeRplidar, RectRoom
from tests.fakes.fast_configs import new_can_channel

REPO = Path(__file__).resolve().parents[2]
AMIGO = REPO / "configs" / "amigobot.yaml"
P3DX = REPO / "configs" / "pioneer3dx.yaml"
S1 = REPO / "configs" / "diffbot_odrive_s1.yaml"
S1_LD19 = REPO / "configs" / "diffbot_odrive_s1_ld19.yaml"
CALIB_720P = REPO / "configs" / "camera" / "c270_1280x720.yaml"


def run(capsys, *argv: str) -> tuple[int, list[str], list[str]]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out.splitlines(), cap.err.splitlines()


def probe(
    capsys, device: str, *sets: str, config: Path = AMIGO, seconds: str | None = None
) -> tuple[int, list[str], list[str]]:
    """``platoon-probe <device> --config <config>``, a ``--set`` for each of ``sets``,
    then ``--seconds`` when given (else the probe's default)."""
    argv = [device, "--config", str(config)]
    for field in sets:
        argv += ["--set", field]
    if seconds is not None:
        argv += ["--seconds", seconds]
    return run(capsys, *argv)


def probe_lidar(
    capsys, fake, config: Path, seconds: str | None = None
) -> tuple[int, list[str], list[str]]:
    """``platoon-probe lidar`` with ``config`` on the fake's port; the fake is closed after."""
    try:
        return probe(
            capsys, "lidar", f"drivers.lidar.port={fake.port}", config=config, seconds=seconds
        )
    finally:
        fake.close()


def write_config(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(AMIGO.read_text())
    edit(data)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# ------------------------------------------------------------ the shipped configs


@pytest.mark.parametrize("path", [AMIGO, P3DX, S1, S1_LD19])
def test_shipped_configs_load_and_keep_the_ball_in_view(path: Path) -> None:
    cfg = load_robot_config(path)
    assert cfg.robot.role == "follower" and cfg.robot.follower is None
    c, g = cfg.controller, cfg.geometry
    assert c.d_col > g.radius + g.predecessor_radius
    assert c.zeta_beta == pytest.approx(0.85 * c.beta_con, abs=5e-4)
    cam = cfg.drivers["camera"]
    calib = CameraCalibration.load(resolve_calibration_path(cam["calibration_file"]))
    assert (calib.width, calib.height) == (cam["width"], cam["height"])
    det = BallDetectorConfig(**{k: v for k, v in cam["detector"].items()})
    limit = camera_bearing_limit(calib, det.ball_radius_m, c.d_col, det.border_margin_px)
    assert c.beta_con <= limit  # the hard bound is a bearing the camera can still range
    assert cfg.link["multicast_scouting"] is False and cfg.link["listen"]
    assert cfg.telemetry["sink"] == "file" and cfg.telemetry["clock"] == "wall"


def test_amigobot_is_the_paper_lab_table_where_the_hardware_allows() -> None:
    c = load_robot_config(AMIGO).controller
    lab = dict(d_des=1.0, d_con=12.0, lam=0.3, rho_inf_d=0.1, rho_inf_beta=0.085, k_d=0.095)
    lab |= dict(k_beta=0.107, delta=0.5, eps=0.75, u_max=0.25, w_max=0.33, zeta_d=0.5)
    assert {k: getattr(c, k) for k in lab} == lab
    # The two documented departures: d_col (0.2 < 2 r) and beta_con (0.48 > the C270's FOV).
    assert c.d_col == 0.40 and c.beta_con == 0.28
    with pytest.raises(ValueError, match=r"controller\.d_col"):
        load_robot_config(AMIGO, ["controller.d_col=0.2"])


def test_bearing_limit_agrees_with_the_detector() -> None:
    """Just inside the limit the detector ranges the ball; just outside it rejects it."""
    calib = CameraCalibration.load(CALIB_720P)
    det = BallDetectorConfig()
    d = 0.4
    limit = camera_bearing_limit(calib, det.ball_radius_m, d, det.border_margin_px)
    assert 0.28 < limit < 0.31
    rng = np.random.default_rng(3)
    for bearing, accepted in ((limit - 0.01, True), (limit + 0.01, False)):
        for side in (1, -1):
            b = side * bearing
            img = render_ball_view(
                calib, [(d * math.cos(b), d * math.sin(b), 0.0, 0.05, GREEN_BGR)], 3.0, rng
            )
            obs = detect_ball(img, det, calib)
            assert obs is not None and obs.accepted == accepted, (b, obs)


# ------------------------------------------------------------ configuration errors


def test_bad_config_is_exit_2_with_one_line() -> None:
    args = ["motor", "--config", str(AMIGO), "--set", "controller.d_col=0.2"]
    r = subprocess.run(
        [sys.executable, "-m", "agent.runtime.probe", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert r.returncode == EXIT_BAD_CONFIG
    assert r.stdout == ""
    assert r.stderr.splitlines() == [
        f"platoon-probe: {AMIGO}: controller.d_col = 0.2: must exceed radius + "
        "predecessor_radius = 0.36 (no collision with the predecessor)"
    ]


def test_bad_driver_field_is_located(capsys) -> None:
    rc, out, err = run(capsys, "lidar", "--config", str(AMIGO), "--set", "drivers.lidar.baud=-1")
    assert rc == EXIT_BAD_CONFIG and out == []
    assert err == [
        f"platoon-probe: {AMIGO}: drivers.lidar.baud = -1: -1 must be positive (or 0: the model's)"
    ]


def test_missing_device_section(capsys, tmp_path) -> None:
    cfg = write_config(tmp_path, lambda d: d["drivers"].pop("lidar"))
    rc, out, err = run(capsys, "lidar", "--config", str(cfg))
    assert rc == EXIT_BAD_CONFIG and out == []
    assert err == [
        f"platoon-probe: {cfg}: drivers.lidar = None: missing: this robot has no such device"
    ]


def test_device_type_without_a_bench_check(capsys, tmp_path) -> None:
    def sim(d: dict) -> None:
        d["drivers"]["motor"] = {"type": "sim"}

    cfg = write_config(tmp_path, sim)
    rc, _, err = run(capsys, "motor", "--config", str(cfg))
    assert rc == EXIT_BAD_CONFIG
    assert err == [
        f"platoon-probe: {cfg}: drivers.motor.type = 'sim': no bench check for this "
        "type (there is one for: arcos, odrive)"
    ]


def test_seconds_must_be_positive(capsys) -> None:
    rc, _, err = run(capsys, "motor", "--config", str(AMIGO), "--seconds", "0")
    assert rc == EXIT_BAD_CONFIG
    assert err == [f"platoon-probe: {AMIGO}: --seconds = 0.0: must be a positive number"]


# ------------------------------------------------------------ motor (fake ARCOS)


def test_motor_probe_against_the_fake_amigobot(capsys) -> None:
    with FakeArcos(robot="amigo", name="Amigo", battery_v=12.3) as fake:
        rc, out, err = probe(capsys, "motor", f"drivers.motor.port={fake.path}", seconds="0.5")
        assert fake.wait_for(lambda: not fake.is_open)
        vel = [f.arg for f in fake.frames() if f.name in ("VEL", "RVEL", "VEL2")]
    assert rc == 0, (out, err)
    assert err == []
    assert out[0] == "robot: name='Amigo' type='Pioneer' subtype='amigo'"
    assert out[1].startswith("battery: 12.3 V")
    assert sum(line.startswith("odometry: x=+0.000 m") for line in out) >= 1
    assert set(vel) <= {0}  # a bench check never commands motion


def test_motor_probe_port_missing(capsys) -> None:
    rc, out, err = probe(capsys, "motor", "drivers.motor.port=/nonexistent/ttyX")
    assert rc == EXIT_DEVICE_FAILED
    assert out == ["arcos probe: port missing: /nonexistent/ttyX"]
    assert err == [
        "platoon-probe: motor: FAIL (check code 2): arcos probe: port missing: /nonexistent/ttyX"
    ]


# ------------------------------------------------------------ lidar (fake RPLIDAR)


def test_lidar_probe_against_the_fake_rplidar(capsys) -> None:
    fake = FakeRplidar(RectRoom(-2.0, -1.5, 3.0, 1.5), rotation_hz=5.5)
    rc, out, err = probe_lidar(capsys, fake, AMIGO, "1.5")
    assert rc == 0, (out, err)
    assert out[0].startswith("model 0x18  firmware ")
    assert out[1] == "health good (status 0, code 0x0000)"
    m = re.match(r"scans (\d+)  rate ([\d.]+) Hz  points per scan mean (\d+)", out[2])
    assert m, out
    assert int(m.group(1)) >= 5
    # the rate the fake actually sent at (under load it may lag its nominal 5.5 Hz):
    # the probe counts the driver's rotations, so it matches that, not the nominal
    sent = fake.rotation_times
    assert len(sent) >= int(m.group(1))
    sent_hz = (len(sent) - 1) / (sent[-1] - sent[0])
    assert float(m.group(2)) == pytest.approx(sent_hz, rel=0.2), (sent_hz, out[2])
    assert 330 <= int(m.group(3)) <= 361  # 360 nodes a turn, all inside 12 m here


def test_lidar_probe_bad_health(capsys) -> None:
    fake = FakeRplidar(RectRoom(-2.0, -1.5, 3.0, 1.5), health_status=2, health_code=0x8001)
    rc, _, err = probe_lidar(capsys, fake, AMIGO)
    assert rc == EXIT_DEVICE_FAILED
    assert len(err) == 1 and "(check code 3)" in err[0] and "health ERROR" in err[0], err


# ------------------------------------------------------------ camera (rendered views)


def render_folder(folder: Path, ball: tuple[float, float] | None, n: int = 3) -> None:
    calib = CameraCalibration.load(CALIB_720P)
    folder.mkdir()
    rng = np.random.default_rng(5)
    balls = [] if ball is None else [(ball[0], ball[1], 0.0, 0.05, GREEN_BGR)]
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:02d}.png"), render_ball_view(calib, balls, 3.0, rng))


def test_camera_probe_ranges_the_ball(capsys, tmp_path) -> None:
    d, b = 2.0, -0.15
    render_folder(tmp_path / "views", (d * math.cos(b), d * math.sin(b)))
    rc, out, err = probe(capsys, "camera", f"drivers.camera.source={tmp_path / 'views'}")
    assert rc == 0, (out, err)
    assert out[0] == (
        "camera: controller.beta_con = 0.280 rad; a 0.05 m ball at d_col = 0.4 m stays in "
        f"view up to {camera_bearing_limit(CameraCalibration.load(CALIB_720P), 0.05, 0.4, 2):.3f}"
        " rad: OK"
    )
    m = re.search(
        r"ball: seen in (\d+)/(\d+) frames.* range ([\d.]+) m bearing ([-+\d.]+) deg$", out[-1]
    )
    assert m, out
    # every frame the detector got had the ball (the grabber keeps only the newest
    # frame, so on a loaded machine it may get 2 of the 3 replayed ones)
    assert m.group(1) == m.group(2) and int(m.group(1)) >= 1
    assert float(m.group(3)) == pytest.approx(d, rel=0.03)
    assert math.radians(float(m.group(4))) == pytest.approx(b, abs=0.005)


def test_camera_probe_warns_when_beta_con_exceeds_the_view(capsys, tmp_path) -> None:
    render_folder(tmp_path / "views", (1.5, 0.0), n=1)
    rc, out, _ = probe(
        capsys,
        "camera",
        f"drivers.camera.source={tmp_path / 'views'}",
        "controller.beta_con=0.48",  # the paper's lab value
        "controller.zeta_beta=0.408",
    )
    assert rc == 0  # the device works; the configuration is what is wrong
    assert out[0].startswith("camera: controller.beta_con = 0.480 rad")
    assert out[0].endswith("WARNING: the ball can leave the image")


def test_camera_probe_without_a_ball(capsys, tmp_path) -> None:
    render_folder(tmp_path / "views", None, n=2)
    rc, out, err = probe(capsys, "camera", f"drivers.camera.source={tmp_path / 'views'}")
    assert rc == EXIT_DEVICE_FAILED
    assert out[-1] == "ball: FAIL not seen in 2 frames"
    assert err == ["platoon-probe: camera: FAIL (check code 4): ball: FAIL not seen in 2 frames"]


def test_camera_calibration_must_match_the_capture_size(capsys) -> None:
    rc, out, err = probe(capsys, "camera", "drivers.camera.width=640", "drivers.camera.height=480")
    assert rc == EXIT_BAD_CONFIG and out == []
    assert err == [
        f"platoon-probe: {AMIGO}: drivers.camera.calibration_file = "
        "'configs/camera/c270_1280x720.yaml': is for 1280x720 but the camera runs at 640x480 "
        "(calibrate at the capture resolution)"
    ]


def test_camera_calibration_file_missing(capsys) -> None:
    rc, _, err = probe(capsys, "camera", "drivers.camera.calibration_file=configs/camera/nope.yaml")
    assert rc == EXIT_BAD_CONFIG
    assert (
        len(err) == 1 and "drivers.camera.calibration_file = 'configs/camera/nope.yaml'" in err[0]
    )
    assert err[0].endswith("does not exist")


def test_console_script_is_installed() -> None:
    exe = Path(sys.executable).parent / "platoon-probe"
    if not exe.exists():
        pytest.skip("platoon-probe not installed in this environment (pip install -e .)")
    r = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    assert "motor" in r.stdout and "Exit status: 0 device OK" in r.stdout


# ------------------------------------------------------------ a device lost mid-check


def run_losing(capsys, lose, device: str, port: str) -> tuple[int, list[str], list[str]]:
    """A 4 s probe of ``device`` on ``port`` (Amigo config), ``lose()`` called 1 s into it."""
    import threading

    timer = threading.Timer(1.0, lose)
    timer.start()
    try:
        return probe(capsys, device, f"drivers.{device}.port={port}", seconds="4")
    finally:
        timer.cancel()


def test_motor_probe_fails_when_the_board_is_unplugged_mid_check(capsys) -> None:
    """Unplugged after about 1 s of a 4 s check: exit 1, the reason on stderr, and no
    odometry printed after the loss (the probe used to print the last pose and exit 0)."""
    with FakeArcos(robot="amigo", name="Amigo") as fake:
        rc, out, err = run_losing(capsys, fake.vanish, "motor", fake.path)
    assert rc == EXIT_DEVICE_FAILED, (out, err)
    assert len(err) == 1 and "(check code 5)" in err[0] and "lost the board" in err[0], err
    assert out[-1].startswith("arcos probe: lost the board after "), out
    assert sum(line.startswith("odometry:") for line in out) <= 3  # ~1 s at one line per 0.5 s


def test_motor_probe_fails_when_the_board_goes_silent(capsys) -> None:
    """The board stops sending SIPs but the port stays: the probe says so, exit 1."""
    with FakeArcos(robot="amigo", name="Amigo") as fake:
        rc, out, err = run_losing(capsys, fake.mute, "motor", fake.path)
    assert rc == EXIT_DEVICE_FAILED, (out, err)
    assert len(err) == 1 and "lost the board" in err[0], err


def test_lidar_probe_fails_when_the_lidar_dies_mid_check(capsys) -> None:
    fake = FakeRplidar(RectRoom(-2.0, -1.5, 3.0, 1.5), rotation_hz=5.5)
    try:
        rc, out, err = run_losing(capsys, fake.close, "lidar", fake.port)
    finally:
        fake.close()
    assert rc == EXIT_DEVICE_FAILED, (out, err)
    assert len(err) == 1 and "(check code 6)" in err[0] and "lost the RPLIDAR" in err[0], err


# ------------------------------------------------------------ today's parts (ODrive S1, C1, LD19)


def _odrive_args(channel: str) -> list[str]:
    return [
        "--set",
        "drivers.motor.interface=virtual",
        "--set",
        f"drivers.motor.channel={channel}",
    ]


def test_new_configs_mark_what_the_project_cannot_know() -> None:
    for path in (S1, S1_LD19):
        text = path.read_text()
        assert text.count("UNKNOWN:") >= 10
        for field in ("bitrate:", "left_node:", "wheel_radius:", "left_sign:", "mount_yaw:"):
            line = next(ln for ln in text.splitlines() if ln.strip().startswith(field))
            assert "UNKNOWN" in line, line


@pytest.mark.parametrize("firmware", ['"0.6"', "auto"])  # quoted, or YAML reads a float
def test_odrive_probe_is_passive_and_reports_the_06_board(capsys, firmware) -> None:
    channel = new_can_channel()
    fake = FakeOdrive(channel, heartbeat_period=0.02, firmware="0.6")
    try:
        fake.inject_axis_error(1, 0)  # no error: just a disarmed, idle axis
        rc, out, err = run(
            capsys,
            "motor",
            "--config",
            str(S1),
            *_odrive_args(channel),
            "--set",
            f"drivers.motor.firmware={firmware}",
            "--seconds",
            "0.4",
        )
        sent = fake.frames_for()
    finally:
        fake.close()
    assert rc == 0, (out, err)
    assert out[0].startswith("firmware 0.6.10 (line 0.6)")
    assert any(ln.startswith("left node 0: heartbeat") and "state IDLE" in ln for ln in out)
    assert any(ln.startswith("right node 1: heartbeat") for ln in out)
    assert any(ln.startswith("bus voltage 24.0 V") for ln in out)
    assert sent and all(f.rtr for f in sent)  # only requests: nothing armed, nothing moved


def test_odrive_probe_names_a_06_error(capsys) -> None:
    channel = new_can_channel()
    fake = FakeOdrive(channel, heartbeat_period=0.02, firmware="0.6")
    try:
        fake.inject_axis_error(0, 0x200, sticky=True)
        rc, out, err = run(
            capsys, "motor", "--config", str(S1), *_odrive_args(channel), "--seconds", "0.4"
        )
    finally:
        fake.close()
    assert rc == EXIT_DEVICE_FAILED
    assert any("DC_BUS_UNDER_VOLTAGE" in ln for ln in out)
    assert "an axis reports an error" in err[-1]


def test_odrive_probe_without_heartbeats(capsys) -> None:
    rc, _out, err = run(
        capsys, "motor", "--config", str(S1), *_odrive_args(new_can_channel()), "--seconds", "0.2"
    )
    assert rc == EXIT_DEVICE_FAILED
    assert "no heartbeat from left node 0" in err[-1]


def test_rplidar_probe_refuses_a_model_mismatch(capsys) -> None:
    fake = FakeRplidar(RectRoom(-2.0, -1.5, 3.0, 1.5), rotation_hz=10.0)  # says A1 (0x18)
    rc, _out, err = probe_lidar(capsys, fake, S1)
    assert rc == EXIT_DEVICE_FAILED
    assert "drivers.lidar.model is 'c1'" in err[-1] and "model 0x18 (major 1: a1)" in err[-1]


def test_rplidar_probe_against_a_fake_c1(capsys) -> None:
    fake = FakeRplidar(
        RectRoom(-2.0, -1.5, 3.0, 1.5), rotation_hz=10.0, model=0x41, nodes_per_rotation=500
    )
    rc, out, err = probe_lidar(capsys, fake, S1, "1.0")
    assert rc == 0, (out, err)
    assert "(configured C1M1: 460800 baud, standard scan" in out[0]
    m = re.match(r"scans (\d+)  rate ([\d.]+) Hz", out[2])
    assert m and float(m.group(2)) == pytest.approx(10.0, rel=0.2)


def test_ldlidar_probe_against_a_fake_ld19(capsys) -> None:
    fake = FakeLdlidar(RectRoom(-2.0, -1.5, 3.0, 1.5))
    rc, out, err = probe_lidar(capsys, fake, S1_LD19, "1.0")
    assert rc == 0, (out, err)
    assert out[0].startswith("LD19 on ") and "230400 baud" in out[0]
    m = re.match(r"scans (\d+)  rate ([\d.]+) Hz  device speed 10.00 rev/s", out[1])
    assert m and float(m.group(2)) == pytest.approx(10.0, rel=0.2), out


def test_ldlidar_probe_silent_device(capsys) -> None:
    fake = FakeLdlidar(RectRoom(-2.0, -1.5, 3.0, 1.5))
    fake.mute = True
    rc, _out, err = probe_lidar(capsys, fake, S1_LD19, "0.5")
    assert rc == EXIT_DEVICE_FAILED
    assert "no valid packet" in err[-1]
