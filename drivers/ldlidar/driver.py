"""LDRobot LD06 / LD19 / STL-27L range sensor over a serial port (pyserial).

The same range-sensor interface as the RPLIDAR (:class:`~drivers.base.Scan` per
full rotation, in the robot's body frame; ``latest()`` keeps the last one, whose
stamp shows its age, so the agent's stale-scan timeout applies unchanged). The
device has no commands: opening the port and hearing valid packets is the whole
start-up, so :meth:`start` waits up to ``response_timeout_s`` for the first
packet that passes its CRC and refuses with :class:`DriverInitError` otherwise
(wrong port, wrong baud, device unpowered). An I/O thread frames packets
(drivers/ldlidar/protocol.py), turns their 12 points into nodes and groups them
into rotations with the RPLIDAR's :class:`~drivers.rplidar.protocol.RotationAssembler`
(boundary at the 360 -> 0 wrap, out-of-order nodes dropped), and drops a
rotation with a gap wider than ``max_gap_deg`` (a sector without points would
read as free space). No packet for ``stall_timeout_s`` sets ``error`` and closes
and reopens the port (a cut cable, a brown-out); a port that fails to read is
reopened every ``reopen_period_s``.

Frames: a node at device angle ``a`` (deg, clockwise when ``clockwise``) and
range ``d`` is at ``phi = mount_yaw -/+ radians(a)``,
``p = (mount_x, mount_y) + d (cos phi, sin phi)``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import serial

from drivers.base import (
    Clock,
    DriverConfigError,
    DriverInitError,
    DriverTimeoutError,
    Rays,
    monotonic_clock,
)
from drivers.ldlidar import protocol as proto
from drivers.rplidar.protocol import RotationAssembler, ScanNode
from drivers.scan_config import (
    body_points,
    check_baud,
    check_max_gap,
    check_mount_and_range,
    check_port,
    sensor_rays,
)
from drivers.serial_scan import SerialScanSensor

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LdModel:
    """Datasheet figures of one model (the manuals named in protocol.py)."""

    name: str
    baud: int
    sample_hz: int
    scan_hz: float  # nominal rotation rate
    min_range_m: float
    max_range_m: float


LD_MODELS: dict[str, LdModel] = {
    "ld06": LdModel("LD06", 230400, 4500, 10.0, 0.02, 12.0),
    "ld19": LdModel("LD19", 230400, 4500, 10.0, 0.02, 12.0),
    "stl27l": LdModel("STL-27L", 921600, 21600, 10.0, 0.03, 25.0),
}


@dataclass
class LdlidarConfig:
    port: str = "/dev/ttyUSB1"
    model: Literal["ld06", "ld19", "stl27l"] = "ld19"
    baud: int = 0  # 0 = the model's (LD06/LD19 230400, STL-27L 921600)
    mount_x: float = 0.0  # m, lidar centre in the robot frame
    mount_y: float = 0.0  # m
    mount_yaw: float = 0.0  # rad, the lidar's 0 deg direction in the robot frame (CCW)
    clockwise: bool = True  # device angles grow clockwise (manuals); check on the bench
    min_range: float = 0.05  # m; below the datasheet's 0.02-0.03 m the readings are noise
    max_range: float = 12.0  # m; LD06/LD19 12 m, STL-27L 25 m
    min_intensity: int = 0  # 0..255; 0 keeps every return
    response_timeout_s: float = 1.0  # for the first valid packet at start
    stall_timeout_s: float = 0.5  # no packet this long: error, close, reopen
    reopen_period_s: float = 1.0
    max_gap_deg: float = 15.0
    """A rotation with a wider sector without nodes is dropped (it would read as free
    space). One packet spans 12 samples: 9.6 deg at 10 Hz, 12.5 deg at the LD06's
    13 Hz, so 15 deg tolerates one packet lost to a bad CRC but not two in a row."""

    @property
    def model_info(self) -> LdModel:
        return LD_MODELS[self.model]

    @property
    def effective_baud(self) -> int:
        return self.baud or self.model_info.baud

    def validate(self) -> None:
        check_port(self)
        if self.model not in LD_MODELS:
            raise DriverConfigError("model", f"{self.model!r} not one of {sorted(LD_MODELS)}")
        check_baud(self)
        check_mount_and_range(self)
        if not 0 <= self.min_intensity <= 255:
            raise DriverConfigError("min_intensity", f"{self.min_intensity} outside 0..255")
        check_max_gap(self)
        for name in ("response_timeout_s", "stall_timeout_s", "reopen_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise DriverConfigError(name, "must be > 0")


def nodes_to_points(nodes: list[ScanNode], cfg: LdlidarConfig) -> np.ndarray:
    """One rotation -> (N, 2) body-frame points; no-returns and filtered nodes dropped."""
    return body_points(nodes, cfg, cfg.min_intensity, cfg.clockwise)


class LdlidarSensor(SerialScanSensor[LdlidarConfig]):
    """Range sensor for LDRobot LD06 / LD19 / STL-27L; see the module docstring."""

    config_type = LdlidarConfig
    _log = log
    _close_fail_log = "ldlidar close: %s"

    def __init__(self, cfg: LdlidarConfig, clock: Clock = monotonic_clock) -> None:
        super().__init__(cfg, clock)
        self.parser = proto.PacketParser()
        self.assembler = RotationAssembler()
        self.speed_deg_s = 0  # the device's own rotation speed report, newest packet

    def _who(self) -> str:
        return f"{self.cfg.model_info.name} on {self.cfg.port}"

    def _points(self, rotation: list[ScanNode]) -> np.ndarray:
        return nodes_to_points(rotation, self.cfg)

    def _rays(self, rotation: list[ScanNode]) -> Rays:
        return sensor_rays(rotation, self.cfg, self.cfg.min_intensity, clockwise=self.cfg.clockwise)

    # ---------------------------------------------------------------- start-up
    def _open_port(self) -> serial.Serial:
        cfg = self.cfg
        return serial.Serial(cfg.port, cfg.effective_baud, timeout=0.02)

    def _open(self) -> None:
        cfg = self.cfg
        try:
            self._ser = self._open_port()
        except (serial.SerialException, OSError) as e:
            raise DriverInitError(f"cannot open LDRobot lidar port {cfg.port}: {e}") from e
        try:
            self._wait_first_packet()
        except BaseException:
            self._drop_port()
            raise
        self._start_io("ldlidar-io")

    def _wait_first_packet(self) -> None:
        assert self._ser is not None
        cfg = self.cfg
        deadline = time.monotonic() + cfg.response_timeout_s
        got = 0
        while time.monotonic() < deadline:
            data = self._ser.read(max(1, self._ser.in_waiting))
            got += len(data)
            if self._consume(data):
                return
        model = cfg.model_info.name
        why = (
            "no bytes at all (powered? the right port?)"
            if got == 0
            else f"{got} bytes but no packet with a valid CRC (baud {cfg.effective_baud} "
            f"right for an {model}? another model?)"
        )
        raise DriverInitError(
            f"{model} on {cfg.port}: no valid packet within {cfg.response_timeout_s:.1f} s: {why}"
        ) from DriverTimeoutError(why)

    # ---------------------------------------------------------------- I/O thread
    def _consume(self, data: bytes) -> int:
        """Parse ``data``; publish completed rotations; returns the packets framed."""
        packets = self.parser.feed(data) if data else []
        for pkt in packets:
            self.speed_deg_s = pkt.speed_deg_s
            for rotation in self.assembler.push_many(pkt.nodes()):
                self._publish(rotation)
        return len(packets)

    def _run(self) -> None:
        self._io_loop(self._on_data, self._reopen)

    def _on_data(self, data: bytes, now: float, last_packet: float) -> float:
        """Bytes read at ``now``: the new time of the last valid packet; a stall
        longer than ``stall_timeout_s`` sets ``error`` and drops the port."""
        cfg = self.cfg
        if self._consume(data):
            last_packet = now
            if self.error:
                self.error = ""
        elif now - last_packet > cfg.stall_timeout_s:
            self.error = f"no valid packet for {cfg.stall_timeout_s:.1f} s"
            log.error("%s on %s: %s; reopening", cfg.model_info.name, cfg.port, self.error)
            self._drop_port()
        return last_packet

    def _reopen(self) -> None:
        try:
            self._ser = self._open_port()
        except (serial.SerialException, OSError) as e:
            self.error = f"reopen failed: {e}"
            log.debug("%s on %s: %s", self.cfg.model_info.name, self.cfg.port, self.error)
            return
        self.parser.reset()
        self.assembler.reset()
        self.restarts += 1

    def _port_dropped(self) -> None:
        self.parser.reset()
        self.assembler.reset()
