"""ODrive CANSimple (firmware 0.5.x and 0.6.x): message ids and payload codecs.

Facts (ODrive "CAN Protocol" docs for 0.5.6 and 0.6.x, and ODrive's published
DBC files ``odrive-cansimple-0.5.6.dbc`` / ``odrive-cansimple-0.6.10.dbc``, as
shipped by the ``odrive-can`` package; design/protocols.md has the 0.5 facts). Every
frame built or parsed here is checked against both DBCs with cantools in
tests/drivers/test_odrive_dbc.py, so a layout mistake cannot pass:

* 11-bit arbitration id = ``node_id << 5 | cmd_id``; node 0..63; 250 kbit/s default.
* All payloads little-endian; floats are IEEE float32. "Get_" messages are
  requested with an RTR frame carrying the command's id.
* Each frame addressed to an axis feeds its watchdog; on expiry the axis reports
  WATCHDOG_TIMER_EXPIRED (0.5: axis error 0x800; 0.6: ODrive error 0x1000000)
  and drops to IDLE. Recovery: Clear_Errors, then Set_Axis_State CLOSED_LOOP_CONTROL.
* What differs between the lines (DBC 0.5.6 vs 0.6.10):

  - Heartbeat (0x01, 8 bytes): both start u32 error, u8 state. 0.5 then has three
    one-bit flags (motor / encoder / controller error, bit 0 of bytes 5, 6, 7) and
    Trajectory_Done at bit 63; 0.6 has u8 Procedure_Result (byte 5) and
    Trajectory_Done at bit 48. The 0.5 error is ``Axis.Error``; the 0.6 one is
    ``ODrive.Error`` (active errors, other bit values: :data:`ODRIVE_ERRORS_06`).
  - 0x03: 0.5 Get_Motor_Error; 0.6 Get_Error (u32 Active_Errors, u32 Disarm_Reason).
  - 0x00: 0.6 Get_Version (protocol, hardware and firmware versions); 0.5 does not
    answer it, which is how ``firmware: auto`` tells the lines apart.
  - Clear_Errors (0x18): 0 bytes on 0.5, 1 byte (``Identify``, 0 here) on 0.6.
  - Set_Axis_State is 8 bytes in both DBCs (u32 state, then padding): the earlier
    4-byte frame of this driver differed from the DBC and is padded now.

Everything here is pure: ``can.Message`` objects in and out, no bus.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import can

MAX_NODE_ID = 0x3F

FIRMWARES = ("0.5", "0.6")
"""The CANSimple lines this module speaks (firmware 0.5.x: ODrive v3.6; 0.6.x: S1, Pro)."""


def _check_fw(firmware: str) -> str:
    if firmware not in FIRMWARES:
        raise ValueError(f"firmware: {firmware!r} not one of {FIRMWARES}")
    return firmware


class Cmd(IntEnum):
    GET_VERSION = 0x00  # 0.6 only
    HEARTBEAT = 0x01
    ESTOP = 0x02
    GET_ERROR = 0x03  # 0.6 Get_Error; on 0.5 the same id is Get_Motor_Error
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
AXIS_ERRORS_05 = {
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
AXIS_ERRORS = AXIS_ERRORS_05  # the name earlier code used
AXIS_ERROR_WATCHDOG_TIMER_EXPIRED = 0x800

# ODrive.Error bits (firmware 0.6.x; the DBC 0.6.10's Axis_Error / Active_Errors /
# Disarm_Reason value table). Every bit the DBC names.
ODRIVE_ERRORS_06 = {
    0x1: "INITIALIZING",
    0x2: "SYSTEM_LEVEL",
    0x4: "TIMING_ERROR",
    0x8: "MISSING_ESTIMATE",
    0x10: "BAD_CONFIG",
    0x20: "DRV_FAULT",
    0x40: "MISSING_INPUT",
    0x100: "DC_BUS_OVER_VOLTAGE",
    0x200: "DC_BUS_UNDER_VOLTAGE",
    0x400: "DC_BUS_OVER_CURRENT",
    0x800: "DC_BUS_OVER_REGEN_CURRENT",
    0x1000: "CURRENT_LIMIT_VIOLATION",
    0x2000: "MOTOR_OVER_TEMP",
    0x4000: "INVERTER_OVER_TEMP",
    0x8000: "VELOCITY_LIMIT_VIOLATION",
    0x10000: "POSITION_LIMIT_VIOLATION",
    0x1000000: "WATCHDOG_TIMER_EXPIRED",
    0x2000000: "ESTOP_REQUESTED",
    0x4000000: "SPINOUT_DETECTED",
    0x8000000: "BRAKE_RESISTOR_DISARMED",
    0x10000000: "THERMISTOR_DISCONNECTED",
    0x40000000: "CALIBRATION_ERROR",
}

WATCHDOG_BIT = {"0.5": AXIS_ERROR_WATCHDOG_TIMER_EXPIRED, "0.6": 0x1000000}
ESTOP_BIT = {"0.5": 0x4000, "0.6": 0x2000000}

# 0.6 heartbeat Procedure_Result (DBC 0.6.10 value table): the outcome of the last
# state request; DISARMED etc. explain an axis that left closed loop.
PROCEDURE_RESULTS_06 = {
    0: "SUCCESS",
    1: "BUSY",
    2: "CANCELLED",
    3: "DISARMED",
    4: "NO_RESPONSE",
    5: "POLE_PAIR_CPR_MISMATCH",
    6: "PHASE_RESISTANCE_OUT_OF_RANGE",
    7: "PHASE_INDUCTANCE_OUT_OF_RANGE",
    8: "UNBALANCED_PHASES",
    9: "INVALID_MOTOR_TYPE",
    10: "ILLEGAL_HALL_STATE",
    11: "TIMEOUT",
    12: "HOMING_WITHOUT_ENDSTOP",
    13: "INVALID_STATE",
    14: "NOT_CALIBRATED",
    15: "NOT_CONVERGING",
}

# What an operator should do about a 0.6 error (ODrive 0.6 docs, "Troubleshooting").
ERROR_HINTS_06 = {
    0x1: "still initialising: wait",
    0x10: "BAD_CONFIG: check the ODrive's configuration (odrivetool / GUI)",
    0x20: "DRV_FAULT: gate driver fault, check the power stage and motor wiring",
    0x40: "MISSING_INPUT: the commanded input is missing (watchdog or input source)",
    0x200: "DC_BUS_UNDER_VOLTAGE: battery low or supply sagging",
    0x100: "DC_BUS_OVER_VOLTAGE: regenerated energy has nowhere to go (brake resistor?)",
    0x1000000: "WATCHDOG_TIMER_EXPIRED: commands stopped arriving (CAN cable, host)",
    0x2000000: "ESTOP_REQUESTED",
    0x8000000: "BRAKE_RESISTOR_DISARMED: brake resistor fault",
}


def error_table(firmware: str) -> dict[int, str]:
    return AXIS_ERRORS_05 if _check_fw(firmware) == "0.5" else ODRIVE_ERRORS_06


def describe_axis_error(error: int, firmware: str = "0.5") -> str:
    """Names of the set bits (``A|B``), unknown bits in hex, ``NONE`` for zero.

    The heartbeat's error word means different things on the two lines (0.5:
    Axis.Error, 0.6: ODrive.Error), so the firmware picks the table.
    """
    table = error_table(firmware)
    names = [name for bit, name in table.items() if error & bit]
    rest = error & ~sum(b for b in table if error & b)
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
    """u32 requested state, padded to the 8 bytes both DBCs define."""
    return _msg(node_id, Cmd.SET_AXIS_STATE, struct.pack("<I4x", state))


def set_controller_mode(node_id: int, control_mode: int, input_mode: int) -> can.Message:
    return _msg(node_id, Cmd.SET_CONTROLLER_MODE, struct.pack("<ii", control_mode, input_mode))


def set_input_vel(node_id: int, vel_turns_s: float, torque_ff: float = 0.0) -> can.Message:
    return _msg(node_id, Cmd.SET_INPUT_VEL, struct.pack("<ff", vel_turns_s, torque_ff))


def set_limits(node_id: int, velocity_limit: float, current_limit: float) -> can.Message:
    """Velocity limit in turns/s, current limit in A."""
    return _msg(node_id, Cmd.SET_LIMITS, struct.pack("<ff", velocity_limit, current_limit))


def clear_errors(node_id: int, firmware: str = "0.5") -> can.Message:
    """0.5: no payload. 0.6: one byte ``Identify`` (0: just clear; 1 would also
    blink the LED), as the 0.6.10 DBC defines it."""
    data = b"" if _check_fw(firmware) == "0.5" else b"\x00"
    return _msg(node_id, Cmd.CLEAR_ERRORS, data)


def request_encoder_estimates(node_id: int) -> can.Message:
    return _msg(node_id, Cmd.GET_ENCODER_ESTIMATES, rtr=True, dlc=8)


def request_vbus_voltage(node_id: int) -> can.Message:
    return _msg(node_id, Cmd.GET_VBUS_VOLTAGE, rtr=True, dlc=8)


def request_error(node_id: int) -> can.Message:
    """0.6 Get_Error (RTR): active errors and the disarm reason."""
    return _msg(node_id, Cmd.GET_ERROR, rtr=True, dlc=8)


def request_version(node_id: int) -> can.Message:
    """0.6 Get_Version (RTR); 0.5 firmware stays silent."""
    return _msg(node_id, Cmd.GET_VERSION, rtr=True, dlc=8)


# ---------------------------------------------------------------- ODrive -> host
@dataclass(frozen=True)
class Heartbeat:
    """Both lines' heartbeat; fields the other line lacks stay at their defaults.

    ``motor_flags`` / ``encoder_flags`` / ``controller_flags``: 0.5 only, 0 or 1
    (the DBC's one-bit *_Error_Flag signals). ``procedure_result``: 0.6 only.
    """

    axis_error: int
    axis_state: int
    motor_flags: int = 0
    encoder_flags: int = 0
    controller_flags: int = 0
    procedure_result: int = 0
    trajectory_done: bool = False


def encode_heartbeat(node_id: int, hb: Heartbeat, firmware: str = "0.5") -> can.Message:
    """Device side (the fake ODrive), laid out as the firmware's DBC says."""
    if _check_fw(firmware) == "0.5":
        tail = bytes(
            (
                hb.motor_flags & 1,
                hb.encoder_flags & 1,
                (hb.controller_flags & 1) | (0x80 if hb.trajectory_done else 0),
            )
        )
    else:
        tail = bytes((hb.procedure_result & 0xFF, 1 if hb.trajectory_done else 0, 0))
    data = struct.pack("<IB", hb.axis_error, hb.axis_state) + tail
    return _msg(node_id, Cmd.HEARTBEAT, data)


def decode_heartbeat(data: bytes | bytearray, firmware: str = "0.5") -> Heartbeat:
    """u32 error, u8 state, then the line's own fields (module docstring).

    Accepts the 5-byte heartbeat of 0.5 firmware before 0.5.2 (no flags).
    """
    _check_fw(firmware)
    if len(data) < 5:
        raise ValueError(f"heartbeat: {len(data)} bytes, need >= 5")
    err, state = struct.unpack_from("<IB", data)
    tail = bytes(data[5:8]).ljust(3, b"\0")
    if firmware == "0.5":
        return Heartbeat(
            err,
            state,
            motor_flags=tail[0] & 1,
            encoder_flags=tail[1] & 1,
            controller_flags=tail[2] & 1,
            trajectory_done=bool(tail[2] & 0x80),
        )
    return Heartbeat(err, state, procedure_result=tail[0], trajectory_done=bool(tail[1] & 1))


@dataclass(frozen=True)
class ErrorStatus:
    """0.6 Get_Error: the errors active now, and the one that disarmed the axis."""

    active_errors: int
    disarm_reason: int


def encode_error_status(node_id: int, st: ErrorStatus) -> can.Message:
    return _msg(node_id, Cmd.GET_ERROR, struct.pack("<II", st.active_errors, st.disarm_reason))


def decode_error_status(data: bytes | bytearray) -> ErrorStatus:
    if len(data) < 8:
        raise ValueError(f"get_error: {len(data)} bytes, need 8")
    active, reason = struct.unpack_from("<II", data)
    return ErrorStatus(active, reason)


@dataclass(frozen=True)
class Version:
    """0.6 Get_Version reply (DBC 0.6.10 Axis*_Get_Version), one byte each."""

    protocol: int
    hw_major: int
    hw_minor: int
    hw_variant: int
    fw_major: int
    fw_minor: int
    fw_revision: int
    fw_unreleased: int

    @property
    def firmware(self) -> str:
        return f"{self.fw_major}.{self.fw_minor}.{self.fw_revision}"

    @property
    def line(self) -> str:
        """``"0.6"`` for 0.6.x firmware, else ``"major.minor"`` (not one we speak)."""
        return f"{self.fw_major}.{self.fw_minor}"


def encode_version(node_id: int, v: Version) -> can.Message:
    data = bytes(
        (
            v.protocol,
            v.hw_major,
            v.hw_minor,
            v.hw_variant,
            v.fw_major,
            v.fw_minor,
            v.fw_revision,
            v.fw_unreleased,
        )
    )
    return _msg(node_id, Cmd.GET_VERSION, data)


def decode_version(data: bytes | bytearray) -> Version:
    if len(data) < 8:
        raise ValueError(f"version: {len(data)} bytes, need 8")
    return Version(*bytes(data[:8]))


def encode_encoder_estimates(node_id: int, pos_turns: float, vel_turns_s: float) -> can.Message:
    return _msg(node_id, Cmd.GET_ENCODER_ESTIMATES, struct.pack("<ff", pos_turns, vel_turns_s))


def decode_encoder_estimates(data: bytes | bytearray) -> tuple[float, float]:
    """(position in turns, velocity in turns/s)."""
    if len(data) < 8:
        raise ValueError(f"encoder estimates: {len(data)} bytes, need 8")
    pos, vel = struct.unpack_from("<ff", data)
    return pos, vel


def encode_vbus_voltage(node_id: int, volts: float, amps: float = 0.0) -> can.Message:
    """Get_Bus_Voltage_Current reply: f32 volts, f32 amps (8 bytes in both DBCs)."""
    return _msg(node_id, Cmd.GET_VBUS_VOLTAGE, struct.pack("<ff", volts, amps))


def decode_vbus_voltage(data: bytes | bytearray) -> float:
    """The bus voltage (first f32); the current that follows is not used."""
    if len(data) < 4:
        raise ValueError(f"vbus: {len(data)} bytes, need 4")
    return struct.unpack_from("<f", data)[0]


def decode_set_axis_state(data: bytes | bytearray) -> int:
    return struct.unpack_from("<I", data)[0]


def decode_clear_errors(data: bytes | bytearray) -> int:
    """The 0.6 Identify byte (0 when absent, as on 0.5)."""
    return data[0] if data else 0


def decode_set_controller_mode(data: bytes | bytearray) -> tuple[int, int]:
    return struct.unpack_from("<ii", data)


def decode_set_input_vel(data: bytes | bytearray) -> tuple[float, float]:
    return struct.unpack_from("<ff", data)


def decode_set_limits(data: bytes | bytearray) -> tuple[float, float]:
    return struct.unpack_from("<ff", data)
