"""ODrive CANSimple driver against a fake two-axis ODrive on python-can's virtual bus."""

from __future__ import annotations

import math
import struct
import time

import can
import pytest

from drivers.base import DriverConfigError, DriverInitError
from drivers.odrive import protocol as proto
from drivers.odrive.driver import OdriveConfig, OdriveMotorBoard, wheel_turns_per_s
from tests.fakes.can_sniffer import CanSniffer, wait_for
from tests.fakes.fast_configs import (
    ODRIVE_HALF_WHEELBASE,
    ODRIVE_WHEEL_RADIUS,
    new_can_channel,
    odrive_fast_cfg,
)

R, B = ODRIVE_WHEEL_RADIUS, ODRIVE_HALF_WHEELBASE  # wheel radius, half wheelbase (m)


@pytest.fixture
def rig(odrive_bus):
    """Fake ODrive + board factory with short periods; everything closed afterwards
    (boards and sniffers here, the fakes by ``odrive_bus`` after them)."""
    made = []

    def make(start: bool = True, fake: bool = True, **kw):
        channel, f = odrive_bus(fake=fake)
        sniff = CanSniffer(channel)
        board = OdriveMotorBoard(odrive_fast_cfg(channel, **kw))
        made.append((board, sniff))
        if start:
            board.start()
        return board, f, sniff

    yield make
    for board, sniff in made:
        board.close()
        sniff.close()


# ------------------------------------------------------------------ protocol bytes
def test_frames_byte_exact_on_the_virtual_bus():
    channel = new_can_channel()
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        cases = [
            (proto.set_input_vel(1, -2.5, 0.25), 0x02D, "00 00 20 C0 00 00 80 3E", False),
            (proto.set_axis_state(0, 8), 0x007, "08 00 00 00 00 00 00 00", False),
            (proto.set_axis_state(1, 1), 0x027, "01 00 00 00 00 00 00 00", False),
            (proto.set_controller_mode(1, 2, 1), 0x02B, "02 00 00 00 01 00 00 00", False),
            (proto.set_limits(0, 10.0, 20.0), 0x00F, "00 00 20 41 00 00 A0 41", False),
            (proto.clear_errors(1), 0x038, "", False),
            (proto.estop(0), 0x002, "", False),
            (proto.request_encoder_estimates(1), 0x029, "", True),
            (proto.request_vbus_voltage(0), 0x017, "", True),
        ]
        for msg, arb, data, rtr in cases:
            tx.send(msg)
            got = rx.recv(timeout=1.0)
            assert got is not None
            assert got.arbitration_id == arb and not got.is_extended_id
            assert got.is_remote_frame == rtr
            if not rtr:
                assert bytes(got.data) == bytes.fromhex(data)
    finally:
        tx.shutdown()
        rx.shutdown()


def test_decoders():
    assert proto.split_arbitration_id(0x02D) == (1, proto.Cmd.SET_INPUT_VEL)
    hb = proto.decode_heartbeat(bytes.fromhex("00 08 00 00 08 00 00 80"))
    assert (hb.axis_error, hb.axis_state, hb.controller_flags) == (0x800, 8, 0)
    assert hb.trajectory_done  # bit 63 in DBC 0.5.6
    assert proto.decode_heartbeat(bytes.fromhex("00 00 00 00 01")).axis_state == 1
    assert proto.decode_encoder_estimates(struct.pack("<ff", 1.5, -0.25)) == (1.5, -0.25)
    assert proto.decode_vbus_voltage(struct.pack("<f", 24.0)) == 24.0
    assert proto.describe_axis_error(0x840) == "MOTOR_FAILED|WATCHDOG_TIMER_EXPIRED"
    with pytest.raises(ValueError):
        proto.decode_heartbeat(b"\x00\x00")
    with pytest.raises(ValueError, match="node_id"):
        proto.arbitration_id(64, 1)


# ------------------------------------------------------------------ kinematics
def test_wheel_speeds_from_u_omega_with_signs_clamp_and_nan():
    cfg = OdriveConfig(wheel_radius=R, half_wheelbase=B, left_sign=1, right_sign=-1)
    left, right = wheel_turns_per_s(0.5, 1.0, cfg)
    assert left == pytest.approx((0.5 - B) / (2 * math.pi * R))
    assert right == pytest.approx(-(0.5 + B) / (2 * math.pi * R))
    # Over the limit: both scaled by one factor, so the curvature is kept.
    cfg.max_wheel_turns_per_s = 2.0
    left, right = wheel_turns_per_s(3.0, 2.0, cfg)
    assert -right == pytest.approx(2.0)
    assert left / -right == pytest.approx((3.0 - 2 * B) / (3.0 + 2 * B))
    for bad in (float("nan"), float("inf"), -float("inf")):
        assert wheel_turns_per_s(bad, 0.0, cfg) == (0.0, 0.0)
        assert wheel_turns_per_s(0.1, bad, cfg) == (0.0, 0.0)
    assert wheel_turns_per_s(1e308, 1e308, cfg) == (0.0, 0.0)  # overflows to inf


def test_config_validation():
    OdriveConfig().validate()
    for kw, field in [
        ({"left_node": 64}, "left_node"),
        ({"right_node": 0}, "right_node"),
        ({"left_sign": 2}, "left_sign"),
        ({"wheel_radius": 0.0}, "wheel_radius"),
        ({"half_wheelbase": float("nan")}, "half_wheelbase"),
        ({"command_period": 0.6}, "command_period"),
        ({"input_mode": "torque"}, "input_mode"),
    ]:
        with pytest.raises(ValueError, match=f"^{field}:"):
            OdriveConfig(**kw).validate()


# ------------------------------------------------------------------ driver + fake
def test_startup_sequence_seen_by_fake(rig):
    board, f, _ = rig(velocity_limit=4.0, current_limit=15.0)
    for node in (0, 1):
        cmds = [fr.cmd for fr in f.frames_for(node) if not fr.rtr]
        arm = cmds.index(proto.Cmd.SET_AXIS_STATE)
        # Before arming only zero setpoints go out; the arm sequence itself is contiguous.
        assert set(cmds[: arm - 3]) <= {proto.Cmd.SET_INPUT_VEL}
        assert cmds[arm - 3 : arm + 1] == [
            proto.Cmd.SET_CONTROLLER_MODE,
            proto.Cmd.SET_LIMITS,
            proto.Cmd.SET_INPUT_VEL,
            proto.Cmd.SET_AXIS_STATE,
        ]
        assert all(fr.data == bytes(8) for fr in f.frames_for(node, proto.Cmd.SET_INPUT_VEL)[:3])
        mode = f.frames_for(node, proto.Cmd.SET_CONTROLLER_MODE)[0].data
        assert mode == bytes.fromhex("02 00 00 00 01 00 00 00")  # VELOCITY, PASSTHROUGH
        assert f.frames_for(node, proto.Cmd.SET_AXIS_STATE)[0].data == bytes.fromhex(
            "08000000 00000000"
        )
        ax = f.axis(node)
        assert ax.state == proto.AxisState.CLOSED_LOOP_CONTROL
        assert (ax.vel_limit, ax.current_limit) == (4.0, 15.0)
    st = board.status()
    assert st.connected and st.motors_enabled and st.battery_v == pytest.approx(24.0)


def test_vel_ramp_input_mode(rig):
    _, f, _ = rig(input_mode="vel_ramp")
    assert f.axis(0).input_mode == proto.InputMode.VEL_RAMP == f.axis(1).input_mode


def test_command_frames_byte_exact_with_signs(rig):
    board, _, sniff = rig()
    board.command(0.5, 1.0)
    want_l = struct.pack("<ff", (0.5 - B * 1.0) / (2 * math.pi * R), 0.0)
    want_r = struct.pack("<ff", -(0.5 + B * 1.0) / (2 * math.pi * R), 0.0)
    wait_for(lambda: any(bytes(m.data) == want_l for m in sniff.frames(0, 0x0D)), what="left")
    wait_for(lambda: any(bytes(m.data) == want_r for m in sniff.frames(1, 0x0D)), what="right")
    assert sniff.frames(1, 0x0D)[-1].arbitration_id == 0x02D
    board.command(float("nan"), 0.3)  # non-finite -> exactly zero on the wire
    n0 = len(sniff.frames(0, 0x0D))
    wait_for(lambda: len(sniff.frames(0, 0x0D)) > n0 + 1)
    assert bytes(sniff.frames(0, 0x0D)[-1].data) == bytes(8)
    assert bytes(sniff.frames(1, 0x0D)[-1].data) == bytes(8)


def test_periodic_commands_feed_the_odrive_watchdog(rig):
    board, f, _ = rig()
    board.command(0.1, 0.0)
    time.sleep(0.5)  # > 3x the fake's 0.15 s watchdog
    for node in (0, 1):
        assert f.axis(node).error == 0 and f.axis(node).state == 8
    t = [fr.t for fr in f.frames_for(0, proto.Cmd.SET_INPUT_VEL)]
    gaps = sorted(b - a for a, b in zip(t[-21:-1], t[-20:], strict=True))
    assert 0.015 < gaps[len(gaps) // 2] < 0.03  # median period = command_period (20 ms)


def test_command_timeout_means_zero(rig):
    board, f, _ = rig(command_timeout=0.15)
    board.command(0.3, 0.0)
    wait_for(lambda: f.axis(0).input_vel > 0.1, what="motion")
    wait_for(lambda: f.axis(0).input_vel == 0.0 == f.axis(1).input_vel, 1.0, "zero")


def test_stop_latches_zero_at_once(rig):
    board, f, _ = rig()
    board.command(0.3, 0.0)
    wait_for(lambda: f.axis(0).input_vel > 0.1, what="motion")
    board.stop()
    wait_for(lambda: f.axis(0).input_vel == 0.0, 0.05, "zero within 50 ms")


def test_heartbeat_loss_latches_zero_and_recovers_on_fresh_command(rig):
    board, f, _ = rig()
    board.command(0.3, 0.5)
    wait_for(lambda: f.axis(1).input_vel != 0.0, what="motion")
    f.silence_heartbeat(1)
    st = wait_for(lambda: (s := board.status()) and not s.connected and s, 0.5, "disconnect")
    assert "right node 1: heartbeat lost" in st.fault
    # Zero is latched on BOTH wheels while the command is unchanged.
    wait_for(lambda: f.axis(0).input_vel == 0.0 == f.axis(1).input_vel, 0.2, "zero")
    f.silence_heartbeat(1, False)
    wait_for(lambda: not board.latched, 0.5, "recovery")
    assert board.recoveries == 1
    assert board.status().connected and board.status().motors_enabled
    time.sleep(0.1)  # back, but the old setpoint must not resume
    assert f.axis(0).input_vel == 0.0 == f.axis(1).input_vel
    board.command(0.3, 0.5)
    wait_for(lambda: f.axis(0).input_vel > 0.0 and f.axis(1).input_vel < 0.0, what="resume")


def test_disconnected_axis_watchdog_error_is_cleared_and_rearmed(rig):
    board, f, _ = rig()
    board.command(0.2, 0.0)
    f.disconnect(0)
    wait_for(lambda: f.axis(0).error == proto.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED, 1.0, "0x800")
    wait_for(lambda: not board.status().connected, 0.3, "disconnected")
    wait_for(lambda: f.axis(1).input_vel == 0.0, 0.2, "healthy wheel held at zero too")
    f.disconnect(0, False)
    wait_for(lambda: not board.latched, 1.0, "rearm")
    assert board.status().connected and board.status().motors_enabled
    cmds = [fr.cmd for fr in f.frames_for(0) if not fr.rtr]
    last_clear = len(cmds) - 1 - cmds[::-1].index(proto.Cmd.CLEAR_ERRORS)
    assert proto.Cmd.SET_AXIS_STATE in cmds[last_clear:]
    assert f.axis(0).state == 8 and f.axis(0).error == 0


def test_axis_error_handled_and_recovered(rig):
    board, f, _ = rig()
    board.command(0.2, 0.0)
    wait_for(lambda: f.axis(0).input_vel > 0.0, what="motion")
    f.inject_axis_error(0, 0x40)  # MOTOR_FAILED: the axis drops to IDLE
    st = wait_for(lambda: (s := board.status()) and "MOTOR_FAILED" in s.fault and s, 0.5, "err")
    assert not st.connected
    wait_for(lambda: not board.latched, 1.0, "recovery")
    assert f.axis(0).state == 8 and board.status().connected
    assert f.frames_for(0, proto.Cmd.CLEAR_ERRORS)
    assert board.recoveries == 1
    time.sleep(0.06)
    assert f.axis(0).input_vel == 0.0  # no fresh command yet
    board.command(0.2, 0.0)
    wait_for(lambda: f.axis(0).input_vel > 0.0, what="resume")


def test_sticky_error_stays_latched_with_rate_limited_clears(rig):
    board, f, _ = rig()
    f.inject_axis_error(1, 0x100, sticky=True)  # ENCODER_FAILED that Clear_Errors cannot fix
    time.sleep(0.4)
    clears = f.frames_for(1, proto.Cmd.CLEAR_ERRORS)
    assert 3 <= len(clears) <= 10  # every recovery_period (0.05 s), not every command period
    st = board.status()
    assert not st.connected and "ENCODER_FAILED" in st.fault
    assert board.latched
    f.clear_sticky(1)
    wait_for(lambda: not board.latched, 1.0, "recovery")


def test_odometry_from_encoders(rig):
    board, f, _ = rig()
    t_end = time.monotonic() + 0.4
    while time.monotonic() < t_end:
        board.command(0.25, 0.0)
        time.sleep(0.02)
    board.stop()
    time.sleep(0.1)
    od = board.odometry()
    p0, p1 = f.axis(0).pos, f.axis(1).pos
    assert p0 > 0 > p1  # mirrored motors
    assert od.x == pytest.approx((p0 - p1) / 2 * 2 * math.pi * R, abs=2e-3)
    assert od.x == pytest.approx(0.1, rel=0.3)
    assert abs(od.y) < 1e-3 and abs(od.theta) < 1e-3
    # Turn on the spot, counter-clockwise.
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        board.command(0.0, 1.0)
        time.sleep(0.02)
    od = board.odometry()
    assert od.omega == pytest.approx(1.0, rel=1e-3)
    board.stop()
    time.sleep(0.1)
    od = board.odometry()
    q0, q1 = f.axis(0).pos, f.axis(1).pos
    s_l, s_r = (q0 - p0) * 2 * math.pi * R, -(q1 - p1) * 2 * math.pi * R
    assert od.theta == pytest.approx((s_r - s_l) / (2 * B), abs=2e-3)
    assert od.theta > 0.15


def test_close_sends_zero_and_idle_and_is_idempotent(rig):
    board, f, _ = rig()
    board.command(0.2, 0.0)
    wait_for(lambda: f.axis(0).input_vel > 0.0, what="motion")
    board.close()
    board.close()
    wait_for(lambda: f.axis(0).state == 1 and f.axis(1).state == 1, 0.5, "IDLE")
    for node in (0, 1):
        frames = [fr for fr in f.frames_for(node) if not fr.rtr]
        assert (frames[-2].cmd, frames[-2].data) == (proto.Cmd.SET_INPUT_VEL, bytes(8))
        assert (frames[-1].cmd, frames[-1].data) == (proto.Cmd.SET_AXIS_STATE, b"\x01" + bytes(7))
        assert f.axis(node).input_vel == 0.0
    assert not board.status().connected


def test_start_fails_clearly_without_heartbeats(rig):
    board, _, _ = rig(start=False, fake=False, startup_timeout=0.3)
    with pytest.raises(DriverInitError, match="no heartbeat from left node 0"):
        board.start()
    board.close()


def test_start_fails_when_an_axis_will_not_arm(rig):
    board, f, sniff = rig(start=False, startup_timeout=0.4)
    f.inject_axis_error(1, 0x40, sticky=True)
    with pytest.raises(DriverInitError, match="right node 1 axis error 0x40"):
        board.start()
    wait_for(lambda: f.axis(0).state == 1, 0.5, "left back to IDLE")
    # The fake and the sniffer each hear the frame on their own thread: that the
    # fake is IDLE does not mean the sniffer has recorded the request yet.
    idle = b"\x01" + bytes(7)
    wait_for(
        lambda: [bytes(m.data) for m in sniff.frames(0, proto.Cmd.SET_AXIS_STATE)][-1:] == [idle],
        0.5,
        "the IDLE request to the left axis, last on the bus",
    )


# ------------------------------------------------------------------ base-class contract
def test_a_failed_start_leaves_the_board_closed(rig):
    board, _, sniff = rig(start=False, fake=False, startup_timeout=0.2)
    with pytest.raises(DriverInitError):
        board.start()
    assert board.closed and not board.started
    n = len(sniff.msgs)
    board.start()  # closed: a no-op, never a second bus
    time.sleep(0.1)
    assert len(sniff.msgs) == n
    assert not board.status().connected


def test_with_statement_arms_and_leaves_the_axes_idle(odrive_bus):
    channel, f = odrive_bus()
    with OdriveMotorBoard(odrive_fast_cfg(channel)) as board:
        assert board.started and not board.latched
        board.command(0.2, 0.0)
        wait_for(lambda: f.axis(0).input_vel > 0.0, what="motion")
    assert board.closed
    wait_for(lambda: f.axis(0).state == 1 and f.axis(1).state == 1, 0.5, "IDLE")
    assert f.axis(0).input_vel == 0.0 and f.axis(1).input_vel == 0.0


def test_config_errors_name_their_field():
    with pytest.raises(DriverConfigError) as info:
        OdriveConfig(left_node=3, right_node=3).validate()
    assert (info.value.field, info.value.reason) == ("right_node", "must differ from left_node")
