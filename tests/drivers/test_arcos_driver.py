"""ArcosMotorBoard against a fake robot on a pty that answers like a real one."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.arcos import protocol as ap
from drivers.arcos.driver import (
    PARAM_SETS,
    ArcosConfig,
    ArcosMotorBoard,
    OdometryTracker,
    motion_frames,
)
from drivers.arcos.probe import probe_motor
from drivers.base import DriverConfigError
from tests.fakes.fake_arcos import FakeArcos
from tests.fakes.fast_configs import arcos_fast_cfg

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def fake() -> Iterator[FakeArcos]:
    with FakeArcos() as f:
        yield f


@pytest.fixture
def boards() -> Iterator[list[ArcosMotorBoard]]:
    made: list[ArcosMotorBoard] = []
    yield made
    for b in made:
        b.close()


def connect(boards: list[ArcosMotorBoard], cfg: ArcosConfig, clock=None) -> ArcosMotorBoard:
    board = ArcosMotorBoard(cfg) if clock is None else ArcosMotorBoard(cfg, clock=clock)
    boards.append(board)
    board.start()
    assert board.wait_connected(3.0), board.status()
    return board


def names(frames) -> list[str]:
    return [f.name for f in frames]


def vel_args(fake: FakeArcos, since: float = -math.inf) -> list[int | None]:
    return [f.arg for f in fake.frames(ap.Cmd.VEL, since=since)]


# ---------------------------------------------------------------- configuration


def test_param_table_is_protocols_md() -> None:
    got = {k: (p.angle_conv, p.dist_conv, p.vel_conv, p.diff_conv) for k, p in PARAM_SETS.items()}
    assert got == {
        "amigo": (0.001534, 0.5083, 0.6154, 0.011),
        "amigo-sh": (0.00153, 1.0, 1.0, 0.011),
        "p3dx-sh": (0.001534, 1.0, 1.0, 0.0056),
    }


def test_config_defaults_and_validation() -> None:
    cfg = ArcosConfig()
    cfg.validate()
    assert (cfg.port, cfg.baud, cfg.host_baud, cfg.robot_params) == (
        "/dev/ttyUSB0",
        9600,
        38400,
        "amigo",
    )
    assert cfg.half_wheelbase_m == pytest.approx(1 / 0.011 / 1000)
    bad = [
        (dict(baud=1234), "baud:"),
        (dict(host_baud=1), "host_baud:"),
        (dict(resend_period=1.5), "resend_period:"),
        (dict(silence_timeout=0.0), "silence_timeout:"),
        (dict(reconnect_backoff_min=2.0, reconnect_backoff_max=1.0), "reconnect_backoff_max:"),
        (dict(sync_timeout=float("nan")), "sync_timeout:"),
        (dict(half_wheelbase=-0.1), "half_wheelbase:"),
        (dict(command="vel2", max_wheel_speed=3.0), "max_wheel_speed:"),
        (dict(robot_params="roomba"), "robot_params:"),
        (dict(port=""), "port:"),
    ]
    for kwargs, prefix in bad:
        with pytest.raises(ValueError, match=f"^{prefix}"):
            ArcosConfig(**kwargs).validate()  # type: ignore[arg-type]


@settings(max_examples=300)
@given(
    u=st.floats(allow_nan=False, allow_infinity=False),
    omega=st.floats(allow_nan=False, allow_infinity=False),
    mode=st.sampled_from(["vel_rvel", "vel2"]),
)
def test_motion_frames_stay_inside_the_device_limits(u: float, omega: float, mode: str) -> None:
    cfg = ArcosConfig(command=mode, max_wheel_speed=0.8, max_rot_speed=2.0)  # type: ignore[arg-type]
    raw = motion_frames(cfg, u, omega)
    rx = ap.PacketReceiver()
    packets = rx.feed(raw)
    assert b"".join(ap.frame(p) for p in packets) == raw
    for data in packets:
        arg = ap.decode_int_arg(data)
        if data[0] == ap.Cmd.VEL:
            assert abs(arg) <= 800 and (arg == 0 or (arg > 0) == (u > 0))
        elif data[0] == ap.Cmd.RVEL:
            assert abs(arg) <= round(math.degrees(2.0))
        else:
            left, right = ap.vel2_wheels(arg)
            assert max(abs(left), abs(right)) <= 40  # 0.8 m/s in 20 mm/s units


# ---------------------------------------------------------------- odometry (pure)


def sip(x: int, y: int, th: int, lvel: int = 0, rvel: int = 0) -> ap.Sip:
    return ap.Sip(0x32, x, y, th, lvel, rvel, 120, 0, 0, 1, 0)


def test_odometry_known_values_p3dx() -> None:
    trk = OdometryTracker(PARAM_SETS["p3dx-sh"])
    first = trk.update(sip(100, 200, 0), stamp=1.0)
    assert (first.x, first.y, first.theta) == (0.0, 0.0, 0.0)
    # 1000 mm ahead and a quarter turn (1024 * 0.001534 rad); wheels 100 / 300 mm/s.
    o = trk.update(sip(1100, 200, 1024, lvel=100, rvel=300), stamp=2.0)
    assert o.stamp == 2.0
    assert o.x == pytest.approx(1.0) and o.y == pytest.approx(0.0)
    assert o.theta == pytest.approx(1024 * 0.001534)
    assert o.u == pytest.approx(0.2)
    assert o.omega == pytest.approx((300 - 100) * 0.0056 / 2)


def test_odometry_amigo_factors_and_15_bit_unwrap() -> None:
    p = PARAM_SETS["amigo"]
    trk = OdometryTracker(p)
    trk.update(sip(32700, 5, 0), 0.0)
    # XPOS wraps 32700 -> 100: +168 units, not -32600. YPOS wraps backwards 5 -> 32760: -13.
    o = trk.update(sip(100, 32760, 0, lvel=-100, rvel=100), 0.1)
    assert o.x == pytest.approx(168 * p.dist_conv / 1000)
    assert o.y == pytest.approx(-13 * p.dist_conv / 1000)
    assert o.u == pytest.approx(0.0)
    assert o.omega == pytest.approx(200 * p.vel_conv * p.diff_conv / 2)
    # THPOS scaled by AngleConvFactor, wrapped to [-pi, pi).
    o = trk.update(sip(100, 32760, 3000), 0.2)
    assert o.theta == pytest.approx(3000 * p.angle_conv - 2 * math.pi)


def test_odometry_is_relative_to_the_first_heading_and_continuous_over_relinks() -> None:
    trk = OdometryTracker(PARAM_SETS["p3dx-sh"])
    trk.update(sip(0, 0, 1024), 0.0)  # starts facing +y in the robot's own frame
    o = trk.update(sip(0, 500, 1024), 0.1)  # 0.5 m along +y = straight ahead
    assert (o.x, o.y) == (pytest.approx(0.5), pytest.approx(0.0, abs=1e-4))  # 1024 units ~ pi/2
    trk.new_link()  # robot re-opened; its own pose restarts at zero
    o = trk.update(sip(0, 0, 0), 0.2)
    assert (o.x, o.y) == (pytest.approx(0.5), pytest.approx(0.0, abs=1e-4))  # 1024 units ~ pi/2
    o = trk.update(sip(300, 0, 0), 0.3)
    assert o.x == pytest.approx(0.8)


# ---------------------------------------------------------------- handshake


def test_handshake_reads_identity_and_sends_the_real_sequence(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path))
    assert board.identity is not None
    assert (board.identity.name, board.identity.type, board.identity.subtype) == (
        "Amigo",
        "Pioneer",
        "amigo",
    )
    assert fake.wait_for(lambda: len(fake.frames()) >= 10)
    head = [(f.name, f.arg) for f in fake.frames()[:10]]
    assert head == [
        ("STOP", None),
        ("SYNC0", None),
        ("SYNC1", None),
        ("SYNC2", None),
        ("OPEN", None),
        ("PULSE", None),
        ("HOSTBAUD", 2),
        ("ENABLE", 1),
        ("VEL", 0),
        ("RVEL", 0),
    ]
    # Byte-exact on the wire, checked with the fake's own decoder.
    assert [f.data for f in fake.frames()[:10]] == [
        ap.parse_frame(ap.command(c, a))
        for c, a in [
            (29, None),
            (0, None),
            (1, None),
            (2, None),
            (1, None),
            (0, None),
            (50, 2),
            (4, 1),
            (11, 0),
            (21, 0),
        ]
    ]
    assert fake.is_open and fake.enabled and fake.hostbaud == 2
    assert fake.wait_for(lambda: board.odometry() is not None)
    # the status is the newest SIP's: one sent before the robot took ENABLE still
    # says disabled (a loaded CI run read it), the next one says enabled
    assert fake.wait_for(lambda: board.status().motors_enabled)
    st = board.status()
    assert st.connected and st.motors_enabled and st.battery_v == pytest.approx(12.6)


def test_no_host_baud_switch_when_disabled(fake, boards) -> None:
    connect(boards, arcos_fast_cfg(fake.path, host_baud=None))
    assert fake.wait_for(lambda: fake.enabled)
    assert "HOSTBAUD" not in names(fake.frames())


def test_robot_left_open_is_closed_then_synced(boards) -> None:
    with FakeArcos(robot="p3dx-sh", name="Pioneer3", left_open=True) as fake:
        time.sleep(0.25)  # it is streaming SIPs before anyone syncs
        assert fake.sips_sent >= 2
        board = connect(boards, arcos_fast_cfg(fake.path, robot_params="p3dx-sh"))
        assert board.identity.subtype == "p3dx-sh" and board.identity.name == "Pioneer3"
        seq = names(fake.frames())
        # The open robot takes SYNC0 as a PULSE and goes on streaming: CLOSE, sync again.
        assert seq[:7] == ["STOP", "PULSE", "CLOSE", "SYNC0", "SYNC1", "SYNC2", "OPEN"]
        assert board.stats.left_open_closed == 1
        assert fake.wait_for(lambda: board.status().motors_enabled)


def test_no_answer_to_sync_is_a_one_line_fault(boards) -> None:
    master, slave = os.openpty()  # a port with nobody behind it
    try:
        cfg = arcos_fast_cfg(os.ttyname(slave), sync_timeout=0.1)
        board = ArcosMotorBoard(cfg)
        boards.append(board)
        board.start()
        deadline = time.monotonic() + 2.0
        while board.stats.connect_failures == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        st = board.status()
        assert not st.connected and st.fault == "no answer to SYNC0 within 0.1 s at 9600 baud"
    finally:
        boards[-1].close()
        os.close(master)
        os.close(slave)


def test_sync_alternates_between_baud_and_host_baud(boards) -> None:
    """A robot still open at 38400 from an earlier session does not hear 9600."""
    master, slave = os.openpty()
    seen: set[int] = set()
    try:
        board = ArcosMotorBoard(arcos_fast_cfg(os.ttyname(slave), sync_timeout=0.05))
        boards.append(board)
        board.start()
        deadline = time.monotonic() + 2.0
        while board.stats.connect_failures < 3 and time.monotonic() < deadline:
            seen.add(termios.tcgetattr(master)[4])  # the pty's speed, as the client set it
            time.sleep(0.005)
        assert {termios.B9600, termios.B38400} <= seen
        assert "at 38400 baud" in board.status().fault or "at 9600 baud" in board.status().fault
    finally:
        boards[-1].close()
        os.close(master)
        os.close(slave)


# ---------------------------------------------------------------- SIPs and motion


def test_sips_become_odometry_with_the_robots_factors(boards) -> None:
    with FakeArcos(robot="amigo") as fake:
        ticks = itertools.count()
        board = connect(boards, arcos_fast_cfg(fake.path), clock=lambda: 1000.0 + next(ticks))
        assert fake.wait_for(lambda: board.odometry() is not None)
        assert (fake.x_mm, fake.y_mm, fake.th) == (0.0, 0.0, 0.0)
        board.command(0.3, 0.0)
        assert fake.wait_for(lambda: abs(board.odometry().u - 0.3) < 0.002)
        assert board.odometry().stamp > 1000.0  # stamped with the injected clock
        time.sleep(0.3)
        board.command(0.0, 0.5)  # RVEL 29 deg/s
        assert fake.wait_for(lambda: abs(board.odometry().omega - math.radians(29)) < 0.01)
        time.sleep(0.3)
        board.command(0.0, 0.0)
        assert fake.wait_for(lambda: fake.wheel_speeds() == (0.0, 0.0))
        # A SIP at rest was sent after the stop, so it carries the final pose.
        assert fake.wait_for(lambda: (board.odometry().u, board.odometry().omega) == (0, 0))
        odo = board.odometry()
        # The fake integrated the pose and encoded it with the H8's factors
        # (DistConvFactor 0.5083 mm, AngleConvFactor 0.001534 rad per unit).
        assert fake.x_mm > 100 and fake.th > 0.1
        assert odo.x == pytest.approx(fake.x_mm / 1000, abs=0.001)
        assert odo.y == pytest.approx(fake.y_mm / 1000, abs=0.001)
        assert odo.theta == pytest.approx(fake.th, abs=0.002)


def test_status_flags_from_sips(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path))
    fake.battery_v = 11.3
    fake.stall = (False, True)
    fake.estop = True
    assert fake.wait_for(lambda: board.status().estop)
    st = board.status()
    assert st.battery_v == pytest.approx(11.3)
    assert (st.stall_left, st.stall_right, st.motors_enabled) == (False, True, True)


def test_vel2_mode_drives_both_wheels(boards) -> None:
    with FakeArcos(robot="amigo") as fake:
        board = connect(boards, arcos_fast_cfg(fake.path, command="vel2"))
        board.command(0.2, 1.1)  # wheels 0.1 and 0.3 m/s with the H8's 90.9 mm half wheelbase
        assert fake.wait_for(lambda: fake.set_wheels == (100.0, 300.0))
        frames = fake.frames(ap.Cmd.VEL2)
        assert frames[-1].data == ap.parse_frame(ap.command(ap.Cmd.VEL2, ap.vel2_word(5, 15)))
        assert "VEL" not in names(fake.frames())
        assert fake.wait_for(lambda: abs(board.odometry().omega - 1.1) < 0.02)


def test_resend_and_pulse_keep_the_robot_watchdog_fed(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path, resend_period=0.1, watchdog_s=1.0))
    time.sleep(0.6)  # idle: a few zeros, then PULSEs
    idle = [(f.name, f.arg) for f in fake.frames()][10:]
    assert ("PULSE", None) in idle and ("VEL", 200) not in idle
    t0 = time.monotonic()
    for _ in range(8):  # the guard's loop commanding a constant setpoint
        board.command(0.2, 0.0)
        time.sleep(0.1)
    sent = fake.frames(ap.Cmd.VEL, since=t0)
    assert [f.arg for f in sent].count(200) >= 5
    gaps = [b.t - a.t for a, b in itertools.pairwise(sent)]
    assert max(gaps) < 0.35  # resend_period 0.1 s, well inside the 1 s watchdog
    assert fake.watchdog_trips == 0


def test_non_finite_command_is_zero_and_counted(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path))
    board.command(0.25, 0.0)
    assert fake.wait_for(lambda: 250 in vel_args(fake))
    t = time.monotonic()
    board.command(float("nan"), 0.1)
    board.command(0.1, float("inf"))
    assert fake.wait_for(lambda: 0 in vel_args(fake, since=t))
    assert board.stats.non_finite_commands == 2
    time.sleep(0.3)
    assert set(vel_args(fake, since=t)) == {0}
    assert fake.set_vel == 0.0 and fake.set_rvel == 0.0


def test_stop_latches_zero_and_sends_it_now(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path))
    board.command(0.3, 0.2)
    assert fake.wait_for(lambda: fake.set_vel == 300.0)
    t = time.monotonic()
    board.stop()
    assert fake.wait_for(lambda: fake.frames(ap.Cmd.STOP, since=t), timeout=0.5)
    time.sleep(0.5)
    assert set(vel_args(fake, since=t)) == {0} and fake.set_vel == 0.0


def test_stale_setpoint_goes_to_zero_after_the_watchdog(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path, watchdog_s=0.5, resend_period=0.1))
    board.command(0.2, 0.0)  # and then the caller goes silent
    assert fake.wait_for(lambda: fake.set_vel == 200.0)
    assert fake.wait_for(lambda: fake.set_vel == 0.0, timeout=1.0)
    assert board.stats.stale_commands == 1


# ---------------------------------------------------------------- faults


def test_robot_reset_packet_is_a_fault_then_reconnect(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path))
    board.command(0.2, 0.0)
    assert fake.wait_for(lambda: fake.set_vel == 200.0)
    t = time.monotonic()
    fake.inject(bytes.fromhex("FA FB 03 FF 00 FF"))  # 0xFF: the robot was reset
    assert fake.wait_for(lambda: board.stats.faults == 1)
    # the reconnect is counted when its handshake completes (give a loaded CI time)
    assert fake.wait_for(lambda: board.stats.connects == 2, timeout=10.0)
    assert board.wait_connected(3.0)
    assert fake.wait_for(lambda: vel_args(fake, since=t), timeout=5.0)
    assert set(vel_args(fake, since=t)) == {0}


def test_subtype_mismatch_is_warned(boards, caplog) -> None:
    with FakeArcos(robot="amigo-sh") as fake:
        connect(boards, arcos_fast_cfg(fake.path, robot_params="amigo"))
        assert "reports subtype 'amigo-sh' but robot_params is 'amigo'" in caplog.text


def test_port_vanishing_mid_run_latches_zero_and_never_resumes(boards) -> None:
    with FakeArcos(watchdog_s=0.3) as fake:
        board = connect(boards, arcos_fast_cfg(fake.path))
        board.command(0.3, 0.0)
        assert fake.wait_for(lambda: fake.set_vel == 300.0)
        fake.vanish()
        assert fake.wait_for(lambda: not board.status().connected, timeout=1.0)
        assert "read failed" in board.status().fault or "write failed" in board.status().fault
        # The robot's own watchdog stops it, remembering 300 mm/s.
        assert fake.wait_for(lambda: fake.watchdog_trips == 1)
        assert fake.set_vel == 300.0
        t_back = time.monotonic()
        fake.reappear()  # same robot, still open: like a USB adapter replugged
        assert board.wait_connected(3.0)
        assert board.stats.connects == 2 and board.stats.faults == 1
        # STOP first: the open robot resumes 300 mm/s on it and zeroes it at once.
        assert names(fake.frames(since=t_back))[:3] == ["STOP", "PULSE", "CLOSE"]
        assert fake.watchdog_resumes == 1
        time.sleep(0.5)  # no new command: stays still, only zeros on the wire
        assert set(vel_args(fake, since=t_back)) == {0}
        assert fake.last_moving_t < t_back, "the robot resumed old motion after the replug"
        assert board.status().connected
        board.command(0.1, 0.0)  # a command after the reconnect moves it again
        assert fake.wait_for(lambda: fake.set_vel == 100.0)


def test_silent_port_faults_and_recovers_with_zero(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path))
    board.command(0.2, 0.0)
    assert fake.wait_for(lambda: fake.set_vel == 200.0)
    fake.mute(True)
    assert fake.wait_for(lambda: not board.status().connected, timeout=1.5)
    assert board.status().fault == "robot silent for 0.4 s"
    board.command(0.2, 0.0)  # the guard keeps calling during the outage
    t = time.monotonic()
    fake.mute(False)
    assert board.wait_connected(3.0)
    assert fake.wait_for(lambda: vel_args(fake, since=t))
    time.sleep(0.3)
    assert set(vel_args(fake, since=t)) == {0}
    board.command(0.15, 0.0)
    assert fake.wait_for(lambda: fake.set_vel == 150.0)


def test_garbage_and_bad_checksums_are_survived(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path))
    assert fake.wait_for(lambda: board.stats.sips > 2)
    fake.garbage_before_sips(b"\xfa\xfb\x30\x00\x11\xfa")
    fake.corrupt_next_sips(3)
    n = board.stats.sips
    rs = board.receiver_stats
    assert fake.wait_for(lambda: rs.bad_checksum >= 3 and board.stats.sips >= n + 3)
    assert rs.garbage_bytes > 0 and board.status().connected
    assert board.stats.faults == 0


# ---------------------------------------------------------------- close


def test_close_sends_stop_then_close_and_is_idempotent(fake, boards) -> None:
    board = connect(boards, arcos_fast_cfg(fake.path))
    board.command(0.3, 0.0)
    assert fake.wait_for(lambda: fake.set_vel == 300.0)
    board.close()
    board.close()
    assert fake.wait_for(lambda: not fake.is_open)
    tail = names(fake.frames())[-2:]
    assert tail == ["STOP", "CLOSE"]
    assert not board.status().connected
    board.command(0.5, 0.0)  # after close: nothing reaches the robot
    time.sleep(0.2)
    assert names(fake.frames())[-1] == "CLOSE"


def test_close_from_a_signal_handler_does_not_deadlock(fake, boards) -> None:
    """SIGUSR1 arrives while the main thread is inside a write (it holds the
    write lock): close() in the handler must still return and say goodbye."""
    board = connect(boards, arcos_fast_cfg(fake.path))
    board.command(0.3, 0.0)
    assert fake.wait_for(lambda: fake.set_vel == 300.0)
    old = signal.signal(signal.SIGUSR1, lambda *_: board.close())
    try:
        t = time.monotonic()
        with board._write_lock:  # white-box: the moment a signal lands mid-write
            signal.raise_signal(signal.SIGUSR1)
        took = time.monotonic() - t
    finally:
        signal.signal(signal.SIGUSR1, old)
    assert took < 1.0
    assert fake.wait_for(lambda: not fake.is_open)
    assert names(fake.frames())[-2:] == ["STOP", "CLOSE"]


def test_close_before_start_and_without_robot() -> None:
    board = ArcosMotorBoard(arcos_fast_cfg("/nonexistent/ttyARCOS"))
    board.close()
    board.close()
    assert board.status().connected is False


# ---------------------------------------------------------------- subprocess fake


def test_fake_as_a_process_logs_frames_as_json_lines(tmp_path, boards) -> None:
    link, logf = tmp_path / "ttyARCOS", tmp_path / "frames.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.fakes.fake_arcos", "--link", str(link), "--log", str(logf)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        ready = proc.stdout.readline()
        assert ready.strip() == f"READY {link}"
        board = connect(boards, arcos_fast_cfg(str(link)))
        board.command(0.2, 0.0)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and '"arg": 200' not in logf.read_text():
            time.sleep(0.02)
        board.close()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and '"CLOSE"' not in logf.read_text()[-200:]:
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    rows = [json.loads(line) for line in logf.read_text().splitlines()]
    frames = [r for r in rows if "cmd" in r]
    assert [r["name"] for r in frames[:5]] == ["STOP", "SYNC0", "SYNC1", "SYNC2", "OPEN"]
    assert {"name": "VEL", "arg": 200} in [{"name": r["name"], "arg": r["arg"]} for r in frames]
    assert [r["name"] for r in frames[-2:]] == ["STOP", "CLOSE"]
    assert frames[-1]["hex"] == "fa fb 03 02 00 02"
    assert all(isinstance(r["t"], float) for r in rows)
    assert not link.exists()


# ---------------------------------------------------------------- probe


def test_probe_against_the_fake(fake) -> None:
    fake.battery_v = 12.1
    lines: list[str] = []
    rc = probe_motor(arcos_fast_cfg(fake.path), seconds=0.6, out=lines.append)
    assert rc == 0, lines
    assert lines[0] == "robot: name='Amigo' type='Pioneer' subtype='amigo'"
    assert lines[1].startswith("battery: 12.1 V")
    assert sum(line.startswith("odometry:") for line in lines) >= 2
    assert fake.wait_for(lambda: not fake.is_open)  # the probe closed the robot again
    assert set(vel_args(fake)) == {0}  # and never commanded motion


def test_probe_missing_port() -> None:
    lines: list[str] = []
    rc = probe_motor(arcos_fast_cfg("/nonexistent/ttyUSB9"), seconds=0.1, out=lines.append)
    assert rc != 0
    assert lines == ["arcos probe: port missing: /nonexistent/ttyUSB9"]


def test_probe_no_answer() -> None:
    master, slave = os.openpty()
    try:
        lines: list[str] = []
        t = time.monotonic()
        rc = probe_motor(
            arcos_fast_cfg(os.ttyname(slave), sync_timeout=0.1), seconds=0.1, out=lines.append
        )
        assert rc != 0 and time.monotonic() - t < 2.0
        assert lines == ["arcos probe: no answer to SYNC0 within 0.1 s at 38400 baud"]
    finally:
        os.close(master)
        os.close(slave)


def test_driver_thread_does_not_outlive_close(fake) -> None:
    before = {t.name for t in threading.enumerate()}
    board = ArcosMotorBoard(arcos_fast_cfg(fake.path))
    board.start()
    assert board.wait_connected(2.0)
    board.close()
    assert "arcos-io" not in {t.name for t in threading.enumerate()} - before


# ---------------------------------------------------------------- base-class contract


def test_config_errors_name_their_field() -> None:
    with pytest.raises(DriverConfigError) as info:
        ArcosConfig(resend_period=1.5, watchdog_s=2.0).validate()
    assert (info.value.field, info.value.reason) == (
        "resend_period",
        "must be at most half of watchdog_s",
    )


def test_with_statement_connects_and_says_goodbye(fake) -> None:
    with ArcosMotorBoard(arcos_fast_cfg(fake.path)) as board:
        assert board.started and board.wait_connected(3.0)
        board.command(0.3, 0.0)
        assert fake.wait_for(lambda: fake.set_vel == 300.0)
    assert board.closed
    assert fake.wait_for(lambda: not fake.is_open)
    assert names(fake.frames())[-2:] == ["STOP", "CLOSE"]


def test_connect_failures_stay_on_the_io_thread() -> None:
    """start() never raises for ARCOS: the thread retries, the status says why."""
    board = ArcosMotorBoard(arcos_fast_cfg("/nonexistent/ttyARCOS"))
    try:
        board.start()
        deadline = time.monotonic() + 2.0
        while board.stats.connect_failures == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        st_ = board.status()
        assert st_ is not None and not st_.connected
        assert st_.fault == "port missing: /nonexistent/ttyARCOS"
    finally:
        board.close()
