"""ODrive CANSimple (firmware 0.5.x): message ids and payload codecs.

Facts (ODrive "CAN Protocol" docs for 0.5.x and its published DBC; summarised in
design/protocols.md):

* 11-bit arbitration id = ``node_id << 5 | cmd_id``; node 0..63; 250 kbit/s default.
* All payloads little-endian; floats are IEEE float32. "Get_" messages are
  requested with an RTR frame carrying the command's id.
* Each frame addressed to an axis feeds its watchdog; on expiry the axis reports
  ``AXIS_ERROR_WATCHDOG_TIMER_EXPIRED`` (0x800) and drops to IDLE. Recovery:
  Clear_Errors, then Set_Axis_State CLOSED_LOOP_CONTROL.

Everything here is pure: ``can.Message`` objects in and out, no bus.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import can

MAX_NODE_ID = 0x3F


class Cmd(IntEnum):
    HEARTBEAT = 0x01
    ESTOP = 0x02
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_VEL = 0x0D
    SET_LIMITS = 0x0F
    GET_VBUS_VOLTAGE = 0x17
    CLEAR_ERRORS = 0x18


class AxisState(IntEnum):
    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8


class ControlMode(IntEnum):
    VOLTAGE = 0
    TORQUE = 1
    VELOCITY = 2
    POSITION = 3


class InputMode(IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2


# Axis error bits (firmware 0.5.x, ODrive.Axis.Error) - the ones worth naming in a log.
AXIS_ERRORS = {
    0x1: "INVALID_STATE",
    0x40: "MOTOR_FAILED",
    0x100: "ENCODER_FAILED",
    0x200: "CONTROLLER_FAILED",
    0x800: "WATCHDOG_TIMER_EXPIRED",
    0x1000: "MIN_ENDSTOP_PRESSED",
    0x2000: "MAX_ENDSTOP_PRESSED",
    0x4000: "ESTOP_REQUESTED",
    0x20000: "HOMING_WITHOUT_ENDSTOP",
    0x40000: "OVER_TEMP",
    0x80000: "UNKNOWN_POSITION",
}
AXIS_ERROR_WATCHDOG_TIMER_EXPIRED = 0x800


def describe_axis_error(error: int) -> str:
    names = [name for bit, name in AXIS_ERRORS.items() if error & bit]
    rest = error & ~sum(b for b in AXIS_ERRORS if error & b)
    if rest:
        names.append(f"0x{rest:X}")
    return "|".join(names) if names else "NONE"


def arbitration_id(node_id: int, cmd: int) -> int:
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id: {node_id} outside 0..{MAX_NODE_ID}")
    if not 0 <= cmd <= 0x1F:
        raise ValueError(f"cmd: {cmd} outside 0..0x1F")
    return (node_id << 5) | cmd


def split_arbitration_id(arb_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit id."""
    return (arb_id >> 5) & MAX_NODE_ID, arb_id & 0x1F


def _msg(node_id: int, cmd: int, data: bytes = b"", rtr: bool = False, dlc: int = 0) -> can.Message:
    return can.Message(
        arbitration_id=arbitration_id(node_id, cmd),
        is_extended_id=False,
        is_remote_frame=rtr,
        data=None if rtr else data,
        dlc=dlc if rtr else len(data),
    )


# ---------------------------------------------------------------- host -> ODrive
def estop(node_id: int) -> can.Message:
    return _msg(node_id, Cmd.ESTOP)


def set_axis_state(node_id: int, state: int) -> can.Message:
    return _msg(node_id, Cmd.SET_AXIS_STATE, struct.pack("<I", state))


def set_controller_mode(node_id: int, control_mode: int, input_mode: int) -> can.Message:
    return _msg(node_id, Cmd.SET_CONTROLLER_MODE, struct.pack("<ii", control_mode, input_mode))


def set_input_vel(node_id: int, vel_turns_s: float, torque_ff: float = 0.0) -> can.Message:
    return _msg(node_id, Cmd.SET_INPUT_VEL, struct.pack("<ff", vel_turns_s, torque_ff))


def set_limits(node_id: int, velocity_limit: float, current_limit: float) -> can.Message:
    """Velocity limit in turns/s, current limit in A."""
    return _msg(node_id, Cmd.SET_LIMITS, struct.pack("<ff", velocity_limit, current_limit))


def clear_errors(node_id: int) -> can.Message:
    return _msg(node_id, Cmd.CLEAR_ERRORS)


def request_encoder_estimates(node_id: int) -> can.Message:
    return _msg(node_id, Cmd.GET_ENCODER_ESTIMATES, rtr=True, dlc=8)


def request_vbus_voltage(node_id: int) -> can.Message:
    return _msg(node_id, Cmd.GET_VBUS_VOLTAGE, rtr=True, dlc=8)


# ---------------------------------------------------------------- ODrive -> host
@dataclass(frozen=True)
class Heartbeat:
    axis_error: int
    axis_state: int
    motor_flags: int = 0
    encoder_flags: int = 0
    controller_flags: int = 0


def encode_heartbeat(node_id: int, hb: Heartbeat) -> can.Message:
    data = struct.pack(
        "<IBBBB",
        hb.axis_error,
        hb.axis_state,
        hb.motor_flags,
        hb.encoder_flags,
        hb.controller_flags,
    )
    return _msg(node_id, Cmd.HEARTBEAT, data)


def decode_heartbeat(data: bytes | bytearray) -> Heartbeat:
    """u32 axis_error, u8 axis_state, then (0.5.2+) motor/encoder/controller flag bytes."""
    if len(data) < 5:
        raise ValueError(f"heartbeat: {len(data)} bytes, need >= 5")
    err, state = struct.unpack_from("<IB", data)
    flags = bytes(data[5:8]).ljust(3, b"\0")
    return Heartbeat(err, state, flags[0], flags[1], flags[2])


def encode_encoder_estimates(node_id: int, pos_turns: float, vel_turns_s: float) -> can.Message:
    return _msg(node_id, Cmd.GET_ENCODER_ESTIMATES, struct.pack("<ff", pos_turns, vel_turns_s))


def decode_encoder_estimates(data: bytes | bytearray) -> tuple[float, float]:
    """(position in turns, velocity in turns/s)."""
    if len(data) < 8:
        raise ValueError(f"encoder estimates: {len(data)} bytes, need 8")
    pos, vel = struct.unpack_from("<ff", data)
    return pos, vel


def encode_vbus_voltage(node_id: int, volts: float) -> can.Message:
    return _msg(node_id, Cmd.GET_VBUS_VOLTAGE, struct.pack("<f", volts))


def decode_vbus_voltage(data: bytes | bytearray) -> float:
    if len(data) < 4:
        raise ValueError(f"vbus: {len(data)} bytes, need 4")
    return struct.unpack_from("<f", data)[0]


def decode_set_axis_state(data: bytes | bytearray) -> int:
    return struct.unpack_from("<I", data)[0]


def decode_set_controller_mode(data: bytes | bytearray) -> tuple[int, int]:
    return struct.unpack_from("<ii", data)


def decode_set_input_vel(data: bytes | bytearray) -> tuple[float, float]:
    return struct.unpack_from("<ff", data)


def decode_set_limits(data: bytes | bytearray) -> tuple[float, float]:
    return struct.unpack_from("<ff", data)
