"""RPLIDAR range sensor (A1, A2M8, A2M12, A3, C1, S1, S2) over a serial port (pyserial).

Models (``model``; facts in :data:`drivers.rplidar.protocol.RPLIDAR_MODELS`):
each has its baud rate, the scan format its useful mode needs (standard 5-byte
nodes, express capsules 0x82, dense capsules 0x85) and its motor control (A1:
DTR line; A2/A3: SET_MOTOR_PWM; C1/S1/S2 spin by themselves). GET_INFO's model
byte is checked against the configured model (its high nibble is the major
model) and a disagreement is refused with :class:`RplidarModelError`, naming
the model the device reports: a wrong model means a wrong baud or scan format,
which would otherwise show only as "no full scan".

Start-up follows the protocol notes and the Slamtec SDK: a lidar left scanning
by a client that died keeps streaming, so we always send STOP, wait, and flush
before talking; then GET_INFO and GET_HEALTH (refuse to run on health "error",
which needs a power cycle or RESET), start the motor (A1: DTR low; A2:
SET_MOTOR_PWM), then SCAN. An I/O thread parses nodes, groups them into
rotations and publishes each full rotation as a :class:`Scan` in the robot's
body frame. If the stream stalls (USB glitch, lidar reset) the thread restarts
the scan with the same STOP/flush/SCAN sequence; if the port itself fails (USB
unplugged) it closes it and retries opening it every ``reopen_period_s`` (a udev
symlink such as /dev/rplidar then finds the device again). ``error`` says why
no new scans arrive; ``latest()`` keeps the last scan, whose stamp shows its age.

Frames: the lidar reports clockwise angles; the body frame is counter-clockwise,
so a node at lidar angle ``a`` (deg) and range ``d`` is at
``phi = mount_yaw - radians(a)`` and ``p = (mount_x, mount_y) + d (cos phi, sin phi)``.
"""

from __future__ import annotations

import errno
import logging
import threading
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import serial

from drivers.base import (
    Clock,
    DriverConfigError,
    DriverError,
    DriverInitError,
    DriverTimeoutError,
    Rays,
    monotonic_clock,
)
from drivers.rplidar import protocol as proto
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


class RplidarModelError(DriverInitError):
    """GET_INFO reports a different model from the configured one."""


class RplidarHealthError(DriverInitError):
    """The lidar reports health status 2 (error): it will not scan reliably.

    Its own kind because the cure differs (power-cycle or RESET, not the cable).
    """


@dataclass
class RplidarConfig:
    port: str = "/dev/ttyUSB1"
    baud: int = 0  # 0 = the model's (A1/A2M8 115200, A2M12/A3/S1 256000, C1 460800, S2 1M)
    model: Literal["a1", "a2", "a2m8", "a2m12", "a3", "c1", "s1", "s2"] = "a1"
    scan_format: Literal["auto", "standard", "express", "dense"] = "auto"  # auto: the model's
    scan_mode_id: int = -1  # EXPRESS_SCAN working mode; -1 = the model's
    check_model: bool = True  # refuse when GET_INFO reports another model
    motor_pwm: int = 660  # A2/A3 only; Slamtec's default PWM
    mount_x: float = 0.0  # m, lidar centre in the robot frame
    mount_y: float = 0.0  # m
    mount_yaw: float = 0.0  # rad, lidar 0 deg direction in the robot frame (CCW)
    min_range: float = 0.15  # m; A1/A2 datasheets: 0.15 m minimum
    max_range: float = 12.0  # m; A1 12 m, A2M8 12 m (A2M6 18 m)
    min_quality: int = 0  # 0..63; 0 keeps every return
    stop_settle_s: float = 0.05  # wait after STOP before flushing (SDK waits >= 1 ms)
    motor_spinup_s: float = 0.5  # SDK waits 500 ms after starting the motor
    response_timeout_s: float = 1.0  # for INFO / HEALTH / SCAN descriptors
    stall_timeout_s: float = 2.0  # no node for this long -> restart the scan
    reopen_period_s: float = 1.0  # after a port error (USB unplugged), retry this often
    max_gap_deg: float = 10.0
    """A rotation with a wider sector without any node (lost bytes) is dropped,
    not published: its empty sector would read as free space. The device
    sends a node per sample (no-returns too), ~1 degree apart, so 10 degrees is
    ten samples lost in a row. Dropped rotations are counted (``scans_incomplete``);
    if too many are, the scan goes stale and the guard stops the robot."""

    def validate(self) -> None:
        check_port(self)
        check_baud(self)
        if self.model not in proto.RPLIDAR_MODELS:
            raise DriverConfigError(
                "model", f"{self.model!r} not one of {sorted(proto.RPLIDAR_MODELS)}"
            )
        if self.scan_format not in ("auto", "standard", "express", "dense"):
            raise DriverConfigError("scan_format", f"{self.scan_format!r} unknown")
        if not -1 <= self.scan_mode_id <= 255:
            raise DriverConfigError("scan_mode_id", f"{self.scan_mode_id} outside -1..255")
        if not 0 <= self.motor_pwm <= proto.MAX_MOTOR_PWM:
            raise DriverConfigError(
                "motor_pwm", f"{self.motor_pwm} outside 0..{proto.MAX_MOTOR_PWM}"
            )
        check_mount_and_range(self)
        if not 0 <= self.min_quality <= 63:
            raise DriverConfigError("min_quality", f"{self.min_quality} outside 0..63")
        for name in ("stop_settle_s", "motor_spinup_s"):
            if not getattr(self, name) >= 0.0:
                raise DriverConfigError(name, "must be >= 0")
        check_max_gap(self)
        for name in ("response_timeout_s", "stall_timeout_s", "reopen_period_s"):
            if not getattr(self, name) > 0.0:
                raise DriverConfigError(name, "must be > 0")

    @property
    def model_info(self) -> proto.RplidarModel:
        return proto.RPLIDAR_MODELS[self.model]

    @property
    def effective_baud(self) -> int:
        return self.baud or self.model_info.baud

    @property
    def effective_format(self) -> str:
        return self.model_info.scan_format if self.scan_format == "auto" else self.scan_format

    @property
    def effective_mode_id(self) -> int:
        return self.model_info.scan_mode_id if self.scan_mode_id < 0 else self.scan_mode_id


def nodes_to_points(nodes: list[proto.ScanNode], cfg: RplidarConfig) -> np.ndarray:
    """Convert one rotation to (N, 2) body-frame points, dropping no-returns and filtered nodes."""
    # Clockwise lidar angle -> counter-clockwise body angle, then the mounting yaw.
    return body_points(nodes, cfg, cfg.min_quality, clockwise=True)


class RplidarSensor(SerialScanSensor[RplidarConfig]):
    """Range sensor for RPLIDAR A1/A2; ``latest()`` is the newest full rotation.

    :meth:`start` raises :class:`DriverInitError` (no port, no answer: the
    cause is a :class:`DriverTimeoutError`) or :class:`RplidarHealthError`.
    Later losses are handled on the I/O thread (``error`` says why).
    """

    config_type = RplidarConfig
    _log = log
    _close_fail_log = "RPLIDAR close after error: %s"

    def __init__(self, cfg: RplidarConfig, clock: Clock = monotonic_clock) -> None:
        super().__init__(cfg, clock)
        self._io_lock = threading.Lock()  # serialises writes from start/close/thread
        self.info: proto.DeviceInfo | None = None
        self.health: proto.HealthInfo | None = None
        fmt = cfg.effective_format
        self.parser: proto.ScanNodeParser | proto.CapsuleParser = (
            proto.ScanNodeParser() if fmt == "standard" else proto.CapsuleParser(fmt == "dense")
        )

    def _who(self) -> str:
        return f"RPLIDAR on {self.cfg.port}"

    def _points(self, rotation: list[proto.ScanNode]) -> np.ndarray:
        return nodes_to_points(rotation, self.cfg)

    def _rays(self, rotation: list[proto.ScanNode]) -> Rays:
        return sensor_rays(rotation, self.cfg, self.cfg.min_quality, clockwise=True)

    # ---------------------------------------------------------------- start-up
    def _open(self) -> None:
        cfg = self.cfg
        try:
            self._ser = serial.Serial(cfg.port, cfg.effective_baud, timeout=0.05, write_timeout=1.0)
        except (serial.SerialException, OSError) as e:
            raise DriverInitError(f"cannot open RPLIDAR port {cfg.port}: {e}") from e
        try:
            self._stop_and_flush()
            self.info = self._get_info()
            self._check_model(self.info)
            self.health = self._get_health()
            if self.health.status == proto.HEALTH_ERROR:
                raise RplidarHealthError(
                    f"RPLIDAR on {cfg.port} reports health ERROR "
                    f"(error code 0x{self.health.error_code:04X}); refusing to run - "
                    "power-cycle the lidar or send RESET"
                )
            if self.health.status == proto.HEALTH_WARNING:
                log.warning(
                    "RPLIDAR on %s reports health WARNING (error code 0x%04X)",
                    cfg.port,
                    self.health.error_code,
                )
            self._motor(True)
            if cfg.motor_spinup_s > 0:
                time.sleep(cfg.motor_spinup_s)
            self._start_scan()
        except BaseException:
            self._shutdown_device()
            raise
        self._start_io("rplidar-io")

    def _check_model(self, info: proto.DeviceInfo) -> None:
        want = self.cfg.model_info
        major = info.model >> 4
        if not self.cfg.check_model or major == want.major:
            return
        names = ", ".join(proto.model_for_major(major)) or "a model this driver does not know"
        raise RplidarModelError(
            f"RPLIDAR on {self.cfg.port}: drivers.lidar.model is {self.cfg.model!r} "
            f"({want.name}, major model {want.major}) but GET_INFO reports model "
            f"0x{info.model:02X} (major {major}: {names}); set the model to match "
            "(it picks the baud rate and scan format)"
        )

    def _write(self, data: bytes) -> None:
        assert self._ser is not None
        with self._io_lock:
            self._ser.write(data)
            self._ser.flush()

    def _stop_and_flush(self) -> None:
        """STOP, wait, flush: gets a lidar left streaming by a dead client quiet."""
        assert self._ser is not None
        self._write(proto.stop_request())
        time.sleep(self.cfg.stop_settle_s)
        self._ser.reset_input_buffer()

    def _read_exact(self, n: int, deadline: float) -> bytes:
        assert self._ser is not None
        out = bytearray()
        while len(out) < n:
            if time.monotonic() > deadline:
                raise DriverTimeoutError(
                    f"RPLIDAR on {self.cfg.port}: timeout ({len(out)}/{n} bytes of a response)"
                )
            out += self._ser.read(n - len(out))
        return bytes(out)

    def _read_descriptor(self, expected: proto.ResponseDescriptor) -> None:
        """Hunt for the expected descriptor, skipping leftovers of an earlier stream.

        Stale scan nodes can contain ``A5 5A`` by chance, so a descriptor that is
        not the expected one means "keep hunting", until the timeout.
        """
        assert self._ser is not None
        deadline = time.monotonic() + self.cfg.response_timeout_s
        window = bytearray()
        while True:
            window += self._read_exact(1, deadline)
            if len(window) > proto.DESCRIPTOR_LEN:
                del window[0]
            if len(window) == proto.DESCRIPTOR_LEN and window[0] == proto.SYNC_BYTE:
                try:
                    if proto.parse_descriptor(bytes(window)) == expected:
                        return
                except ValueError:
                    pass

    def _get_info(self) -> proto.DeviceInfo:
        for attempt in (1, 2):
            self._write(proto.get_info_request())
            try:
                self._read_descriptor(proto.INFO_DESCRIPTOR)
                break
            except DriverTimeoutError:
                if attempt == 2:
                    raise
                self._stop_and_flush()  # maybe still streaming: quiet it once more
        deadline = time.monotonic() + self.cfg.response_timeout_s
        return proto.parse_info(self._read_exact(proto.INFO_LEN, deadline))

    def _get_health(self) -> proto.HealthInfo:
        self._write(proto.get_health_request())
        self._read_descriptor(proto.HEALTH_DESCRIPTOR)
        deadline = time.monotonic() + self.cfg.response_timeout_s
        return proto.parse_health(self._read_exact(proto.HEALTH_LEN, deadline))

    def _start_scan(self) -> None:
        fmt = self.cfg.effective_format
        if fmt == "standard":
            self._write(proto.scan_request())
            self._read_descriptor(proto.SCAN_DESCRIPTOR)
        else:
            kind = proto.TYPE_DENSE_CAPSULE if fmt == "dense" else proto.TYPE_EXPRESS_CAPSULE
            self._write(proto.express_scan_request(self.cfg.effective_mode_id))
            self._read_descriptor(proto.capsule_descriptor(kind))
        self.parser.reset()

    def _motor(self, on: bool) -> None:
        """A1: the adapter drives the motor from DTR (low = run). A2/A3: SET_MOTOR_PWM.
        C1/S1/S2 run their motor themselves (nothing to do)."""
        assert self._ser is not None
        motor = self.cfg.model_info.motor
        if motor == "self":
            return
        if motor == "pwm":
            self._write(proto.set_motor_pwm_request(self.cfg.motor_pwm if on else 0))
            return
        try:
            self._ser.dtr = not on
        except OSError as e:  # a pseudo-terminal has no modem lines
            if e.errno not in (errno.ENOTTY, errno.EINVAL):
                raise
            log.debug("DTR not supported on %s (%s); motor line left alone", self.cfg.port, e)

    # ---------------------------------------------------------------- I/O thread
    def _run(self) -> None:
        assembler = proto.RotationAssembler()

        def reopen() -> None:  # lost the port: reopen (a udev symlink may point anew)
            self._reopen()
            assembler.reset()

        def on_data(data: bytes, now: float, last_node: float) -> float:
            nodes = self.parser.feed(data) if data else []
            if nodes:
                last_node = now
            for rotation in assembler.push_many(nodes):
                self._publish(rotation)
            if now - last_node > self.cfg.stall_timeout_s:
                last_node = now
                assembler.reset()
                self._restart_scan()
            return last_node

        self._io_loop(on_data, reopen)

    def _restart_scan(self) -> None:
        log.warning("RPLIDAR on %s: no data, restarting the scan", self.cfg.port)
        try:
            self._stop_and_flush()
            self._motor(True)
            self._start_scan()
            self.restarts += 1
            self.error = ""
        except (DriverError, ValueError, serial.SerialException, OSError) as e:
            self.error = f"scan restart failed: {e}"
            log.error("RPLIDAR on %s: %s", self.cfg.port, self.error)

    def _reopen(self) -> None:
        cfg = self.cfg
        try:
            self._ser = serial.Serial(cfg.port, cfg.effective_baud, timeout=0.05, write_timeout=1.0)
            self._stop_and_flush()
            self.health = self._get_health()
            if self.health.status == proto.HEALTH_ERROR:
                raise RplidarHealthError(
                    f"health ERROR (error code 0x{self.health.error_code:04X}) after reopen"
                )
            self._motor(True)
            self._start_scan()
        except (DriverError, ValueError, serial.SerialException, OSError) as e:
            self.error = f"reopen failed: {e}"
            log.debug("RPLIDAR on %s: %s", cfg.port, self.error)
            self._drop_port()
            return
        self.restarts += 1
        self.error = ""
        log.warning("RPLIDAR on %s: port reopened, scanning again", cfg.port)

    # ---------------------------------------------------------------- interface
    def _shutdown_device(self) -> None:
        """STOP, motor off, close; every step guarded so close() works on any exit path."""
        ser = self._ser
        if ser is None:
            return
        for step in (lambda: self._write(proto.stop_request()), lambda: self._motor(False)):
            try:
                step()
            except (serial.SerialException, OSError, ValueError) as e:
                log.debug("RPLIDAR close step failed: %s", e)
        self._ser = None
        try:
            ser.close()
        except (serial.SerialException, OSError) as e:
            log.debug("RPLIDAR close failed: %s", e)
