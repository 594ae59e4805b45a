"""Bench check of an ODrive on CAN: is each axis there, which firmware, what errors.

Passive on purpose: it only *listens* to heartbeats and asks with RTR frames
(Get_Version on 0.6 / auto, Get_Error on 0.6, bus voltage, encoder estimates).
It sends no Set_* frame, so it never arms an axis nor moves a wheel, unlike
starting the driver (which puts both axes in closed loop). A failure is one line
saying why (bus does not open, no heartbeat from a node: power, wiring, node id
or bitrate; an axis error, decoded with the firmware's own table; a firmware
line that disagrees with the config), with a non-zero exit code.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from drivers.odrive import protocol as proto
from drivers.odrive.driver import OdriveConfig

EXIT_OK = 0
EXIT_NO_BUS = 2
EXIT_NO_HEARTBEAT = 3
EXIT_AXIS_ERROR = 4
EXIT_FIRMWARE = 5


@dataclass
class _Heard:
    """What the probe heard from each node, by node id."""

    heartbeats: dict[int, list[tuple[float, bytes]]]
    versions: dict[int, proto.Version] = field(default_factory=dict)
    errors: dict[int, proto.ErrorStatus] = field(default_factory=dict)
    vbus: dict[int, float] = field(default_factory=dict)
    encoders: dict[int, tuple[float, float]] = field(default_factory=dict)

    def record(self, node: int, cmd: int, data: bytes) -> None:
        """Keep one frame's content (raises ValueError on a frame too short to decode)."""
        if cmd == proto.Cmd.HEARTBEAT:
            self.heartbeats[node].append((time.monotonic(), data))
        elif cmd == proto.Cmd.GET_VERSION and len(data) >= 8:
            self.versions[node] = proto.decode_version(data)
        elif cmd == proto.Cmd.GET_ERROR and len(data) >= 8:
            self.errors[node] = proto.decode_error_status(data)
        elif cmd == proto.Cmd.GET_VBUS_VOLTAGE:
            self.vbus[node] = proto.decode_vbus_voltage(data)
        elif cmd == proto.Cmd.GET_ENCODER_ESTIMATES:
            self.encoders[node] = proto.decode_encoder_estimates(data)


def probe_motor(cfg: OdriveConfig, seconds: float, out: Callable[[str], object] = print) -> int:
    try:
        bus = can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        out(f"FAIL: cannot open CAN {cfg.interface}:{cfg.channel}: {e}")
        return EXIT_NO_BUS
    nodes = {cfg.left_node: "left", cfg.right_node: "right"}
    heard = _Heard({n: [] for n in nodes})
    try:
        _listen(bus, cfg, nodes, seconds, heard)
    finally:
        bus.shutdown()

    line = _line(cfg, heard.versions)
    for n, v in heard.versions.items():
        if v.line not in proto.FIRMWARES or (cfg.firmware != "auto" and v.line != cfg.firmware):
            out(
                f"FAIL: {nodes[n]} node {n} runs firmware {v.firmware} but "
                f"drivers.motor.firmware is {cfg.firmware!r}"
            )
            return EXIT_FIRMWARE
    _report_firmware(line, heard.versions, out)
    failed = 0
    for n, name in nodes.items():
        beats = heard.heartbeats[n]
        if not beats:
            out(
                f"FAIL: no heartbeat from {name} node {n} on {cfg.channel} in {seconds:.1f} s "
                f"(power, wiring, node id, bitrate {cfg.bitrate}?)"
            )
            return EXIT_NO_HEARTBEAT
        hb = proto.decode_heartbeat(beats[-1][1], line)
        out(_axis_report(n, name, hb, beats, line, heard))
        if hb.axis_error:
            failed = failed or EXIT_AXIS_ERROR
    if heard.vbus:
        out(f"bus voltage {next(iter(heard.vbus.values())):.1f} V")
    if failed:
        out("FAIL: an axis reports an error (see above); clear it or fix its cause")
    return failed


def _listen(
    bus: can.BusABC, cfg: OdriveConfig, nodes: dict[int, str], seconds: float, heard: _Heard
) -> None:
    """Ask each node for its version, bus voltage and encoders, then listen for ``seconds``;
    on 0.6, half-way through, also ask for the error status."""
    ask_version = cfg.firmware != "0.5"
    for n in nodes:
        if ask_version:
            bus.send(proto.request_version(n))
        bus.send(proto.request_vbus_voltage(n))
        bus.send(proto.request_encoder_estimates(n))
    end = time.monotonic() + seconds
    asked_errors = False
    while time.monotonic() < end:
        msg = bus.recv(timeout=0.05)
        if msg is None or msg.is_remote_frame or msg.is_extended_id:
            continue
        node, cmd = proto.split_arbitration_id(msg.arbitration_id)
        if node not in nodes:
            continue
        try:
            heard.record(node, cmd, bytes(msg.data))
        except ValueError:
            continue
        line = _line(cfg, heard.versions)
        if line == "0.6" and not asked_errors and time.monotonic() > end - seconds / 2:
            asked_errors = True
            for n in nodes:
                bus.send(proto.request_error(n))


def _report_firmware(
    line: str, versions: dict[int, proto.Version], out: Callable[[str], object]
) -> None:
    if versions:
        v = next(iter(versions.values()))
        out(
            f"firmware {v.firmware} (line {v.line})  hardware {v.hw_major}.{v.hw_minor}."
            f"{v.hw_variant}  CANSimple protocol {v.protocol}"
        )
    else:
        out(f"firmware line {line} (no Get_Version answer{': as on 0.5' if line == '0.5' else ''})")


def _axis_report(
    n: int,
    name: str,
    hb: proto.Heartbeat,
    beats: list[tuple[float, bytes]],
    line: str,
    heard: _Heard,
) -> str:
    """One axis's line: heartbeat rate, state, axis error (and 0.6's details), encoders."""
    rate = (len(beats) - 1) / (beats[-1][0] - beats[0][0]) if len(beats) > 1 else 0.0
    extra = ""
    if line == "0.6":
        res = proto.PROCEDURE_RESULTS_06.get(hb.procedure_result, str(hb.procedure_result))
        extra = f" procedure_result={res}"
        if n in heard.errors:
            st = heard.errors[n]
            extra += (
                f" active_errors={proto.describe_axis_error(st.active_errors, line)}"
                f" disarm_reason={proto.describe_axis_error(st.disarm_reason, line)}"
            )
    state = (
        proto.AxisState(hb.axis_state).name
        if hb.axis_state in {s.value for s in proto.AxisState}
        else str(hb.axis_state)
    )
    enc = heard.encoders
    pos = f" pos={enc[n][0]:+.3f} turns vel={enc[n][1]:+.3f} turns/s" if n in enc else ""
    return (
        f"{name} node {n}: heartbeat {rate:.1f} Hz  state {state}  axis error "
        f"0x{hb.axis_error:X} ({proto.describe_axis_error(hb.axis_error, line)}){extra}{pos}"
    )


def _line(cfg: OdriveConfig, versions: dict[int, proto.Version]) -> str:
    if cfg.firmware != "auto":
        return cfg.firmware
    lines = {v.line for v in versions.values() if v.line in proto.FIRMWARES}
    return lines.pop() if len(lines) == 1 else "0.5"
