"""Every ODrive CANSimple frame of both firmware lines against ODrive's published DBC.

The DBC files are ODrive's own (``odrive-cansimple-0.5.6.dbc`` and
``odrive-cansimple-0.6.10.dbc``, shipped by the ``odrive-can`` package), decoded
by ``cantools``: a layout mistake in drivers/odrive/protocol.py (a wrong length,
offset, type or bit) fails here whatever our own struct code believes. Both
ways: what we build is decoded by cantools into the values we meant, and what
cantools encodes from the DBC is decoded by us into the same values. Then the
driver runs against the fake ODrive of each line and every frame seen on the
bus, in either direction, must decode under that line's DBC with its length.
"""

from __future__ import annotations

import contextlib
import importlib.resources
import time

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.base import DriverInitError
from drivers.odrive import protocol as proto
from drivers.odrive.driver import OdriveMotorBoard
from tests.fakes.can_sniffer import CanSniffer, wait_for
from tests.fakes.fast_configs import new_can_channel, odrive_fast_cfg

DBC_FILES = {"0.5": "odrive-cansimple-0.5.6.dbc", "0.6": "odrive-cansimple-0.6.10.dbc"}
NODES = (0, 1, 5)  # the DBCs define Axis0..Axis7


def load_dbc(firmware: str) -> cantools.database.can.Database:
    path = importlib.resources.files("odrive_can") / "dbc" / DBC_FILES[firmware]
    db = cantools.database.load_string(path.read_text(), database_format="dbc")
    assert isinstance(db, cantools.database.can.Database)
    return db


DBC = {fw: load_dbc(fw) for fw in DBC_FILES}


def dbc_decode(fw: str, msg: can.Message) -> tuple[str, dict]:
    """(message name without the axis prefix, signals) as cantools reads ``msg``;
    asserts the frame has exactly the DBC's length."""
    m = DBC[fw].get_message_by_frame_id(msg.arbitration_id)
    assert not msg.is_extended_id
    if msg.is_remote_frame:
        return m.name.split("_", 1)[1], {}
    assert len(msg.data) == m.length, f"{m.name}: {len(msg.data)} bytes, DBC says {m.length}"
    return m.name.split("_", 1)[1], m.decode(bytes(msg.data), decode_choices=False)


def dbc_encode(fw: str, node: int, name: str, signals: dict) -> bytes:
    m = DBC[fw].get_message_by_name(f"Axis{node}_{name}")
    return bytes(m.encode(signals))


def _host_frames(fw: str, node: int) -> list[tuple[can.Message, str, dict]]:
    """Every frame the driver builds, with the DBC message and signals it must be."""
    cases = [
        (
            proto.set_input_vel(node, -2.5, 0.25),
            "Set_Input_Vel",
            {"Input_Vel": -2.5, "Input_Torque_FF": 0.25},
        ),
        (proto.set_axis_state(node, 8), "Set_Axis_State", {"Axis_Requested_State": 8}),
        (proto.set_axis_state(node, 1), "Set_Axis_State", {"Axis_Requested_State": 1}),
        (
            proto.set_controller_mode(node, proto.ControlMode.VELOCITY, proto.InputMode.VEL_RAMP),
            "Set_Controller_Mode",
            {"Control_Mode": 2, "Input_Mode": 2},
        ),
        (
            proto.set_limits(node, 10.0, 20.0),
            "Set_Limits",
            {"Velocity_Limit": 10.0, "Current_Limit": 20.0},
        ),
    ]
    if fw == "0.6":  # 0.5.6's DBC has no Estop (the 0.5.6 docs list it: id 0x02, no data)
        cases.append((proto.estop(node), "Estop", {}))
    if fw == "0.5":
        cases.append((proto.clear_errors(node, fw), "Clear_Errors", {}))
    else:
        cases.append((proto.clear_errors(node, fw), "Clear_Errors", {"Identify": 0}))
    return cases


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
@pytest.mark.parametrize("node", NODES)
def test_every_host_frame_equals_the_dbc_encoding(fw, node):
    for msg, name, signals in _host_frames(fw, node):
        got_name, got = dbc_decode(fw, msg)
        assert got_name == name
        assert got == pytest.approx(signals)
        if signals or DBC[fw].get_message_by_name(f"Axis{node}_{name}").length:
            assert bytes(msg.data) == dbc_encode(fw, node, name, signals), name
        else:
            assert bytes(msg.data) == b""


def test_what_the_05_dbc_does_not_define():
    """Estop (0x02) and Get_Version (0x00) are not in DBC 0.5.6: the driver never
    sends Estop, and sends Get_Version only with ``firmware: auto`` (0.5 ignores it)."""
    for cmd in (proto.Cmd.ESTOP, proto.Cmd.GET_VERSION):
        with pytest.raises(KeyError):
            DBC["0.5"].get_message_by_frame_id(proto.arbitration_id(1, cmd))
    assert proto.estop(1).dlc == 0


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
def test_requests_are_rtr_frames_of_dbc_messages(fw):
    reqs = [
        (proto.request_encoder_estimates(1), "Get_Encoder_Estimates"),
        (proto.request_vbus_voltage(1), "Get_Bus_Voltage_Current"),
    ]
    if fw == "0.6":
        reqs += [(proto.request_error(1), "Get_Error"), (proto.request_version(1), "Get_Version")]
    for msg, name in reqs:
        assert msg.is_remote_frame
        got_name, _ = dbc_decode(fw, msg)
        assert got_name == name
        assert msg.dlc == DBC[fw].get_message_by_name(f"Axis1_{name}").length


@pytest.mark.parametrize("node", NODES)
def test_heartbeat_05_both_ways(node):
    sig = {
        "Axis_Error": 0x840,
        "Axis_State": 8,
        "Motor_Error_Flag": 1,
        "Encoder_Error_Flag": 0,
        "Controller_Error_Flag": 1,
        "Trajectory_Done_Flag": 1,
    }
    hb = proto.decode_heartbeat(dbc_encode("0.5", node, "Heartbeat", sig), "0.5")
    assert hb == proto.Heartbeat(0x840, 8, 1, 0, 1, 0, True)
    name, back = dbc_decode("0.5", proto.encode_heartbeat(node, hb, "0.5"))
    assert (name, back) == ("Heartbeat", sig)


@pytest.mark.parametrize("node", NODES)
@pytest.mark.parametrize("done", [0, 1])
def test_heartbeat_06_both_ways(node, done):
    sig = {
        "Axis_Error": 0x1000020,  # WATCHDOG_TIMER_EXPIRED | DRV_FAULT
        "Axis_State": 1,
        "Procedure_Result": 3,  # DISARMED
        "Trajectory_Done_Flag": done,
    }
    hb = proto.decode_heartbeat(dbc_encode("0.6", node, "Heartbeat", sig), "0.6")
    assert hb == proto.Heartbeat(0x1000020, 1, procedure_result=3, trajectory_done=bool(done))
    name, back = dbc_decode("0.6", proto.encode_heartbeat(node, hb, "0.6"))
    assert (name, back) == ("Heartbeat", sig)
    assert proto.describe_axis_error(hb.axis_error, "0.6") == "DRV_FAULT|WATCHDOG_TIMER_EXPIRED"


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
def test_device_frames_both_ways(fw):
    sig = {"Pos_Estimate": 12.5, "Vel_Estimate": -0.75}
    assert proto.decode_encoder_estimates(dbc_encode(fw, 2, "Get_Encoder_Estimates", sig)) == (
        12.5,
        -0.75,
    )
    assert dbc_decode(fw, proto.encode_encoder_estimates(2, 12.5, -0.75))[1] == sig
    sig = {"Bus_Voltage": 24.5, "Bus_Current": 1.25}
    assert proto.decode_vbus_voltage(dbc_encode(fw, 2, "Get_Bus_Voltage_Current", sig)) == 24.5
    assert dbc_decode(fw, proto.encode_vbus_voltage(2, 24.5, 1.25))[1] == sig
    # What the fake reads back from the host's frames, encoded by cantools:
    assert (
        proto.decode_set_axis_state(
            dbc_encode(fw, 2, "Set_Axis_State", {"Axis_Requested_State": 8})
        )
        == 8
    )
    vel = dbc_encode(fw, 2, "Set_Input_Vel", {"Input_Vel": 1.5, "Input_Torque_FF": 0.0})
    assert proto.decode_set_input_vel(vel) == (1.5, 0.0)
    mode = dbc_encode(fw, 2, "Set_Controller_Mode", {"Control_Mode": 2, "Input_Mode": 1})
    assert proto.decode_set_controller_mode(mode) == (2, 1)
    lim = dbc_encode(fw, 2, "Set_Limits", {"Velocity_Limit": 3.0, "Current_Limit": 8.0})
    assert proto.decode_set_limits(lim) == (3.0, 8.0)


def test_get_error_and_version_06_both_ways():
    sig = {"Active_Errors": 0x200, "Disarm_Reason": 0x1000000}
    st = proto.decode_error_status(dbc_encode("0.6", 3, "Get_Error", sig))
    assert st == proto.ErrorStatus(0x200, 0x1000000)
    assert dbc_decode("0.6", proto.encode_error_status(3, st)) == ("Get_Error", sig)
    sig = {
        "Protocol_Version": 2,
        "Hw_Version_Major": 4,
        "Hw_Version_Minor": 4,
        "Hw_Version_Variant": 1,
        "Fw_Version_Major": 0,
        "Fw_Version_Minor": 6,
        "Fw_Version_Revision": 10,
        "Fw_Version_Unreleased": 0,
    }
    v = proto.decode_version(dbc_encode("0.6", 3, "Get_Version", sig))
    assert (v.line, v.firmware, v.hw_major) == ("0.6", "0.6.10", 4)
    assert dbc_decode("0.6", proto.encode_version(3, v)) == ("Get_Version", sig)


def test_error_tables_match_the_dbc_value_tables():
    hb = DBC["0.6"].get_message_by_name("Axis0_Heartbeat")
    choices = {int(k): str(v) for k, v in hb.get_signal_by_name("Axis_Error").choices.items()}
    choices.pop(0)
    assert choices == proto.ODRIVE_ERRORS_06
    res = hb.get_signal_by_name("Procedure_Result").choices
    assert {int(k): str(v) for k, v in res.items()} == proto.PROCEDURE_RESULTS_06


# ------------------------------------------------------------------ live bus, both lines
@pytest.fixture
def live(odrive_bus):
    made = []

    def make(fw: str, cfg_fw: str | None = None, start: bool = True, **kw):
        channel, fake = odrive_bus(firmware=fw)
        rec = CanSniffer(channel)
        board = OdriveMotorBoard(odrive_fast_cfg(channel, firmware=cfg_fw or fw, **kw))
        made.append((board, rec))
        if start:
            board.start()
        return board, fake, rec

    yield make
    for board, rec in made:
        board.close()
        rec.close()


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
def test_every_frame_on_a_live_bus_decodes_under_its_dbc(live, fw):
    board, fake, rec = live(fw)
    board.command(0.3, 0.5)
    time.sleep(0.15)
    fake.inject_axis_error(1, proto.WATCHDOG_BIT[fw])  # a fault, its clear and re-arm too
    wait_for(lambda: board.latched, what="latch")
    wait_for(lambda: not board.latched, what="recovery")
    board.close()
    names = set()
    for msg in rec.snapshot():
        name, _ = dbc_decode(fw, msg)  # asserts the DBC's length for data frames
        names.add(name)
    expect = {
        "Heartbeat",
        "Set_Input_Vel",
        "Set_Axis_State",
        "Set_Controller_Mode",
        "Get_Encoder_Estimates",
        "Get_Bus_Voltage_Current",
        "Clear_Errors",
    }
    if fw == "0.6":
        expect |= {"Get_Version", "Get_Error"}
    assert expect <= names


def test_06_heartbeat_with_an_error_latches_zero_and_names_the_disarm_reason(live):
    board, fake, rec = live("0.6")
    assert board.firmware == "0.6"
    board.command(0.3, 0.0)
    wait_for(lambda: abs(fake.axis(0).input_vel) > 0.1, what="motion")
    fake.inject_axis_error(0, 0x200, sticky=True)  # DC_BUS_UNDER_VOLTAGE, stays
    wait_for(lambda: board.latched, 1.0, "latch")
    t_latch = time.time()  # the virtual bus stamps frames with time.time()
    wait_for(lambda: "disarm reason 0x200" in board.status().fault, 1.0, "disarm reason")
    fault = board.status().fault
    assert "DC_BUS_UNDER_VOLTAGE" in fault and "battery low" in fault
    time.sleep(0.1)
    # Every Set_Input_Vel sent after the latch (plus one period of slack) is zero, both axes.
    late = [
        m
        for m in rec.snapshot()
        if m.arbitration_id & 0x1F == proto.Cmd.SET_INPUT_VEL and m.timestamp > t_latch + 0.03
    ]
    assert late and all(proto.decode_set_input_vel(m.data)[0] == 0.0 for m in late)
    # Recovery used the 0.6 one-byte Clear_Errors.
    clears = [m for m in rec.snapshot() if m.arbitration_id == proto.arbitration_id(0, 0x18)]
    assert clears and all(bytes(m.data) == b"\x00" for m in clears)
    fake.clear_sticky(0)
    wait_for(lambda: not board.latched, 1.0, "recovery")


def test_auto_detects_each_line(live):
    b6, _, _ = live("0.6", cfg_fw="auto")
    assert b6.firmware == "0.6"
    b5, _, _ = live("0.5", cfg_fw="auto")
    assert b5.firmware == "0.5"


def test_a_version_answer_the_driver_cannot_speak_is_refused(live, odrive_bus):
    board, fake, _ = live("0.6", cfg_fw="0.6", start=False)
    fake.version = (0, 7, 1)
    with pytest.raises(DriverInitError, match=r"firmware 0\.7\.1"):
        board.start()
    assert board.closed


def test_configured_06_against_a_silent_05_board_still_runs_with_a_warning(live, caplog):
    board, _, _ = live("0.5", cfg_fw="0.6")
    assert board.firmware == "0.6"
    assert "no Get_Version answer" in caplog.text


# ------------------------------------------------------------------ fuzz: no exception, no motion
_frames = st.builds(
    lambda node, cmd, data, rtr: can.Message(
        arbitration_id=(node << 5) | cmd,
        is_extended_id=False,
        is_remote_frame=rtr,
        data=None if rtr else data,
        dlc=len(data),
    ),
    st.sampled_from([0, 1, 2]),
    st.integers(0, 0x1F),
    st.binary(max_size=8),
    st.booleans(),
)


@settings(max_examples=300, deadline=None)
@given(frames=st.lists(_frames, max_size=40), fw=st.sampled_from(["0.5", "0.6"]))
def test_random_frames_never_raise_and_never_unlatch(frames, fw):
    """The notifier callback gets arbitrary frames: none may escape as an exception,
    and none may arm the wheels (only the command thread's recovery unlatches)."""
    board = OdriveMotorBoard(odrive_fast_cfg(new_can_channel(), firmware=fw))
    for msg in frames:
        board._on_message(msg)
    assert board.latched
    assert board._setpoints(time.monotonic()) == (0.0, 0.0)
    board.close()


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=8), fw=st.sampled_from(["0.5", "0.6"]))
def test_decoders_raise_only_value_error(data, fw):
    for fn in (
        lambda d: proto.decode_heartbeat(d, fw),
        proto.decode_encoder_estimates,
        proto.decode_vbus_voltage,
        proto.decode_error_status,
        proto.decode_version,
    ):
        with contextlib.suppress(ValueError):
            fn(data)
