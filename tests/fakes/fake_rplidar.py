"""A fake RPLIDAR A1/A2 on a pseudo-terminal, speaking the real protocol bytes.

The device sits in a rectangular room at a given pose and streams scan nodes of
the true ranges (ray to the room's walls) at a realistic rate: ``nodes_per_rotation``
nodes per rotation at ``rotation_hz``. Lidar angles grow clockwise, as on the real
device. Optionally inserts random bytes into the stream to exercise resync.

``scan_format``: what EXPRESS_SCAN (0x82) answers: "express" (legacy capsules,
type 0x82, 32 samples each, with non-zero angle offsets so the decoder must
apply them) or "dense" (type 0x85, 40 samples); SCAN always answers 5-byte
nodes. ``model`` is the GET_INFO model byte (0x18 A1, 0x28 A2, 0x41 C1, 0x61 S1,
0x71 S2, ...).
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass

from drivers.rplidar import protocol as proto


def open_raw_pty() -> tuple[int, int, str]:
    """A pty for a fake serial device: (master, slave, the slave's path); both ends raw
    (no echo, no line discipline), the master non-blocking."""
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


@dataclass(frozen=True)
class RectRoom:
    """Axis-aligned walls x0 <= x <= x1, y0 <= y <= y1 (world frame, metres)."""

    x0: float
    y0: float
    x1: float
    y1: float

    def range_from(self, x: float, y: float, heading: float) -> float:
        """Distance from an inside point to the wall along ``heading`` (CCW, rad)."""
        c, s = math.cos(heading), math.sin(heading)
        ts = []
        if c > 1e-12:
            ts.append((self.x1 - x) / c)
        elif c < -1e-12:
            ts.append((self.x0 - x) / c)
        if s > 1e-12:
            ts.append((self.y1 - y) / s)
        elif s < -1e-12:
            ts.append((self.y0 - y) / s)
        return min(ts)

    def wall_distance(self, x: float, y: float) -> float:
        """Distance of a point to the nearest wall segment (inside or outside)."""
        dx = max(self.x0 - x, 0.0, x - self.x1)
        dy = max(self.y0 - y, 0.0, y - self.y1)
        if dx == 0.0 and dy == 0.0:
            return min(x - self.x0, self.x1 - x, y - self.y0, self.y1 - y)
        return math.hypot(dx, dy)


class FakeRplidar:
    """Device side of the pty; the driver opens :attr:`port`."""

    def __init__(
        self,
        room: RectRoom,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        health_status: int = proto.HEALTH_GOOD,
        health_code: int = 0,
        rotation_hz: float = 5.5,
        nodes_per_rotation: int = 360,
        device_max_range_m: float = 12.0,
        corrupt_rate: float = 0.0,
        seed: int = 1,
        streaming_at_start: bool = False,
        model: int = 0x18,
        firmware: tuple[int, int] = (1, 29),
        hardware: int = 7,
        serial: bytes = bytes(range(0x10, 0x20)),
        scan_format: str = "express",
    ) -> None:
        self.scan_format = scan_format
        self.capsule_mode = False  # streaming capsules (after EXPRESS_SCAN) rather than nodes
        self.express_modes: list[int] = []
        self._capsule_start = True
        self.room = room
        self.pose = pose  # lidar centre x, y and its 0-degree direction (CCW rad) in the room
        self.health_status = health_status
        self.health_code = health_code
        self.rotation_hz = rotation_hz
        self.nodes_per_rotation = nodes_per_rotation
        self.device_max_range_m = device_max_range_m
        self.corrupt_rate = corrupt_rate
        self.model, self.firmware, self.hardware, self.serial = model, firmware, hardware, serial
        self._rng = random.Random(seed)
        self.requests: list[proto.Request] = []
        self.motor_pwm: int | None = None
        self.corrupt_bytes_inserted = 0
        self.rotations_sent = 0
        self.rotation_times: list[float] = []
        """time.monotonic() as each rotation's start (node or capsule) was written."""
        self.scanning = streaming_at_start
        self.mute = False  # True: stop streaming silently (simulates a glitch)
        self.silent = False
        """True: stop streaming until set False again; unlike ``mute``, a scan
        request (the driver's stall restart) does not clear it (a dead sensor)."""
        self._node_index = 0
        self._master, self._slave, self.port = open_raw_pty()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="fake-rplidar", daemon=True)
        self._thread.start()

    # -------------------------------------------------------------- geometry
    def true_node(self, index: int) -> tuple[bool, float, float]:
        """(start, clockwise angle deg, distance mm) of node ``index`` of the endless sweep."""
        k = index % self.nodes_per_rotation
        step = 360.0 / self.nodes_per_rotation
        angle_cw = (k + 0.25) * step
        x, y, yaw = self.pose
        rng = self.room.range_from(x, y, yaw - math.radians(angle_cw))
        dist_mm = rng * 1000.0 if rng <= self.device_max_range_m else 0.0
        return k == 0, angle_cw, dist_mm

    # -------------------------------------------------------------- device loop
    def _send(self, data: bytes) -> None:
        """Write without blocking; a UART without flow control loses what does not fit."""
        with contextlib.suppress(OSError):  # BlockingIOError included
            os.write(self._master, data)

    def _handle(self, req: proto.Request) -> None:
        self.requests.append(req)
        if req.cmd in (proto.CMD_STOP, proto.CMD_RESET):
            self.scanning = False
        elif req.cmd == proto.CMD_GET_INFO:
            self._send(
                proto.encode_descriptor(proto.INFO_LEN, proto.SEND_MODE_SINGLE, proto.TYPE_INFO)
                + proto.encode_info(self.model, self.firmware, self.hardware, self.serial)
            )
        elif req.cmd == proto.CMD_GET_HEALTH:
            self._send(
                proto.encode_descriptor(proto.HEALTH_LEN, proto.SEND_MODE_SINGLE, proto.TYPE_HEALTH)
                + proto.encode_health(self.health_status, self.health_code)
            )
        elif req.cmd in (proto.CMD_SCAN, proto.CMD_FORCE_SCAN):
            self._send(
                proto.encode_descriptor(proto.NODE_LEN, proto.SEND_MODE_MULTI, proto.TYPE_SCAN)
            )
            self.scanning = True
            self.capsule_mode = False
            self.mute = False
        elif req.cmd == proto.CMD_EXPRESS_SCAN and len(req.payload) == 5:
            self.express_modes.append(req.payload[0])
            kind = (
                proto.TYPE_DENSE_CAPSULE
                if self.scan_format == "dense"
                else proto.TYPE_EXPRESS_CAPSULE
            )
            self._send(proto.encode_descriptor(proto.CAPSULE_LEN, proto.SEND_MODE_MULTI, kind))
            self.scanning = True
            self.capsule_mode = True
            self._capsule_start = True
            self._node_index -= self._node_index % self._per_capsule
            self.mute = False
        elif req.cmd == proto.CMD_SET_MOTOR_PWM and len(req.payload) == 2:
            self.motor_pwm = int.from_bytes(req.payload, "little")

    @property
    def _per_capsule(self) -> int:
        return proto.DENSE_SAMPLES if self.scan_format == "dense" else proto.EXPRESS_SAMPLES

    def capsule_sample(self, index: int) -> tuple[float, int, int]:
        """(nominal clockwise angle deg, distance mm, offset q3) of sample ``index``.

        The nominal angles are what the decoder computes from two consecutive
        capsules' q6 start angles; an express sample lies ``offset`` below it,
        so the range is taken at ``nominal - offset``.
        """
        per = self._per_capsule
        k, j = divmod(index, per)
        start_q6 = self._capsule_q6(k)
        diff = (self._capsule_q6(k + 1) - start_q6) % (360 * 64)
        nominal = (start_q6 + j * diff / per) / 64.0
        off_q3 = 0 if self.scan_format == "dense" else (j * 5) % 24  # up to 2.875 deg
        true_cw = nominal - off_q3 / 8.0
        x, y, yaw = self.pose
        rng = self.room.range_from(x, y, yaw - math.radians(true_cw))
        dist = round(rng * 1000.0) if rng <= self.device_max_range_m else 0
        return nominal % 360.0, dist, off_q3

    def _capsule_q6(self, k: int) -> int:
        per_rot = self.nodes_per_rotation
        return round(((k * self._per_capsule) % per_rot) * 360.0 / per_rot * 64.0) % (360 * 64)

    def _capsule(self) -> bytes:
        per = self._per_capsule
        k = self._node_index // per
        samples = [self.capsule_sample(k * per + j) for j in range(per)]
        if self.scan_format == "dense":
            body = proto.encode_dense_body([d for _, d, _ in samples])
        else:
            body = proto.encode_express_body([d for _, d, _ in samples], [o for *_, o in samples])
        start, self._capsule_start = self._capsule_start, False
        if (k * per) % self.nodes_per_rotation < per:
            self.rotations_sent += 1
            self.rotation_times.append(time.monotonic())
        self._node_index += per
        return proto.encode_capsule(self._capsule_q6(k) / 64.0, start, body)

    def _stream_capsules(self, n_nodes: int) -> int:
        """Send whole capsules for up to ``n_nodes`` samples; returns samples sent.
        ``corrupt_rate`` is per capsule here (one inserted byte costs two capsules)."""
        per = self._per_capsule
        out = bytearray()
        sent = 0
        while sent + per <= n_nodes:
            cap = bytearray(self._capsule())
            if self.corrupt_rate > 0 and self._rng.random() < self.corrupt_rate:
                cap.insert(self._rng.randrange(0, len(cap) + 1), self._rng.randrange(256))
                self.corrupt_bytes_inserted += 1
            out += cap
            sent += per
        self._send(bytes(out))
        return sent

    def _stream_chunk(self, n_nodes: int) -> None:
        out = bytearray()
        for _ in range(n_nodes):
            start, angle, dist = self.true_node(self._node_index)
            if start:
                self.rotations_sent += 1
                self.rotation_times.append(time.monotonic())
            self._node_index += 1
            quality = 47 if dist > 0 else 0
            node = bytearray(proto.encode_node(start, quality, angle, dist))
            if self.corrupt_rate > 0 and self._rng.random() < self.corrupt_rate:
                node.insert(self._rng.randrange(0, proto.NODE_LEN + 1), self._rng.randrange(256))
                self.corrupt_bytes_inserted += 1
            out += node
        self._send(bytes(out))

    def _run(self) -> None:
        rx = bytearray()
        period = 0.005
        credit = 0.0
        last = time.monotonic()
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([self._master], [], [], period)
            except (OSError, ValueError):  # the device was unplugged (master closed)
                return
            if r:
                with contextlib.suppress(OSError):
                    rx += os.read(self._master, 4096)
                with self._lock:
                    for req in proto.decode_requests(rx):
                        self._handle(req)
            now = time.monotonic()
            credit += (now - last) * self.rotation_hz * self.nodes_per_rotation
            last = now
            if self.scanning and not self.mute and not self.silent:
                n = int(credit)
                if n:
                    with self._lock:
                        if self.capsule_mode:
                            credit -= self._stream_capsules(n)
                        else:
                            credit -= n
                            self._stream_chunk(n)
            else:
                credit = 0.0

    def commands(self) -> list[int]:
        return [r.cmd for r in self.requests]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
