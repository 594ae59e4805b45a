"""Wire format of the sim bridge's topics: the simulator as a device protocol.

Why in drivers/: to the agent the simulator is just another device; the bridge
plays it (as a fake ARCOS robot plays a motor board), so the protocol lives
with the driver that speaks it (architecture.md, "Layers").

Keys (prefix ``sim``; ids obey the same rules as :mod:`agent.core.keys`):

- ``sim/<fleet>/<robot>/sense``    bridge -> agent, one message per sim step;
- ``sim/<fleet>/<robot>/cmd_vel``  agent -> bridge, the answer to a step;
- ``sim/<fleet>/clock``            bridge -> anyone, optional (monitors).

Encoding: one zenoh-ext tuple per message (see :mod:`drivers.codec`),
little-endian, first field ``u8`` version = 1. A tuple has no optional fields,
so presence is in ``flags`` and absent fields travel as zeros.

=========  ==================================================================
SenseMsg   u8 ver, u64 step, f64 sim_time, u32 flags,
           f64 odom_x, f64 odom_y, f64 odom_theta, f64 odom_u, f64 odom_omega,
           f64 pose_x, f64 pose_y, f64 pose_theta,
           f64 det_x, f64 det_y, f64 det_confidence,
           bytes scan   (N x 2 float32 LE, x0 y0 x1 y1 ...; N <= 8192)
CmdVelMsg  u8 ver, u64 step (the sense step this answers), f64 sim_time,
           f64 u, f64 omega
ClockMsg   u8 ver, u64 step, f64 sim_time
=========  ==================================================================

SenseMsg flags: bit 0 ODOM (odometry in the robot's start frame), bit 1 POSE
(world pose: the bridge sets it for the leader only), bit 2 DETECTION (the
predecessor is visible; det_* in the body frame), bit 3 SCAN (a new scan is in
``scan``; N = 0 is a scan with no returns). ``scan`` must be empty without
bit 3. Other bits must be 0 (a newer bridge has to bump the version).

Decoders never raise: anything malformed (size over the max, unknown version,
truncation, trailing bytes, NaN/inf anywhere including scan points, values out
of range, unknown flags) gives None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntFlag

import numpy as np

from drivers.codec import DecodeError, Reader, Writer
from drivers.ids import validate_id

SIM_WIRE_VERSION = 1
DEFAULT_SIM_PREFIX = "sim"
MAX_SCAN_POINTS = 8192
MAX_SENSE_PAYLOAD = 160 + 8 * MAX_SCAN_POINTS
"""Bytes: the fixed fields (128 B) + a 3-byte length + the largest scan."""
MAX_SMALL_PAYLOAD = 64
MAX_RANGE_M = 1000.0
MAX_WORLD_M = 1.0e6
MAX_CMD_U = 10.0
MAX_CMD_OMEGA = 20.0


class SenseFlags(IntFlag):
    ODOM = 1 << 0
    POSE = 1 << 1
    DETECTION = 1 << 2
    SCAN = 1 << 3


_KNOWN_FLAGS = int(SenseFlags.ODOM | SenseFlags.POSE | SenseFlags.DETECTION | SenseFlags.SCAN)


class SimKeys:
    """Key expressions of one simulated fleet."""

    def __init__(self, fleet: str, prefix: str = DEFAULT_SIM_PREFIX) -> None:
        for chunk in prefix.split("/"):
            validate_id(chunk, "prefix")
        self.root = f"{prefix}/{validate_id(fleet, 'fleet')}"

    def sense(self, robot: str) -> str:
        return f"{self.root}/{validate_id(robot, 'robot')}/sense"

    def cmd_vel(self, robot: str) -> str:
        return f"{self.root}/{validate_id(robot, 'robot')}/cmd_vel"

    def all_cmd_vel(self) -> str:
        """What the bridge subscribes to: every robot's commands."""
        return f"{self.root}/*/cmd_vel"

    def clock(self) -> str:
        return f"{self.root}/clock"


def _finite(name: str, v: float, bound: float) -> None:
    if isinstance(v, bool) or not isinstance(v, float | int) or not math.isfinite(v):
        raise ValueError(f"{name}: must be finite")
    if abs(v) > bound:
        raise ValueError(f"{name}: |value| must be <= {bound}")


def _finite_tuple(
    field: str, values: tuple[float, ...], names: tuple[str, ...], bound: float
) -> None:
    """``values`` has one finite number within ``bound`` per name."""
    if len(values) != len(names):
        raise ValueError(f"{field}: must be ({', '.join(names)})")
    for name, v in zip(names, values, strict=True):
        _finite(f"{field}.{name}", v, bound)


def _check_detection(detection: tuple[float, float, float]) -> None:
    if len(detection) != 3:
        raise ValueError("detection: must be (x, y, confidence)")
    _finite("detection.x", detection[0], MAX_RANGE_M)
    _finite("detection.y", detection[1], MAX_RANGE_M)
    conf = detection[2]
    _finite("detection.confidence", conf, 1.0)
    if not 0.0 < conf <= 1.0:
        raise ValueError("detection.confidence: must be in (0, 1]")


def _check_scan(scan: np.ndarray) -> None:
    pts = np.asarray(scan)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) > MAX_SCAN_POINTS:
        raise ValueError(f"scan: must be (N, 2) with N <= {MAX_SCAN_POINTS}")
    if not np.all(np.isfinite(pts)) or np.any(np.abs(pts) > MAX_RANGE_M):
        raise ValueError(f"scan: points must be finite and within {MAX_RANGE_M} m")


def _step(v: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < (1 << 64):
        raise ValueError("step: must be an integer in [0, 2**64)")


@dataclass(frozen=True)
class SenseMsg:
    """One step of sensor data for one robot.

    ``odom``: (x, y, theta, u, omega) in the robot's start frame; ``leader_pose``:
    (x, y, theta) world frame; ``detection``: (x, y, confidence) body frame;
    ``scan``: (N, 2) float64 body-frame points when a new scan came with this step.
    """

    step: int
    sim_time: float
    odom: tuple[float, float, float, float, float] | None = None
    leader_pose: tuple[float, float, float] | None = None
    detection: tuple[float, float, float] | None = None
    scan: np.ndarray | None = field(default=None, compare=False)

    def validate(self) -> None:
        _step(self.step)
        _finite("sim_time", self.sim_time, float("inf"))
        if self.sim_time < 0:
            raise ValueError("sim_time: must be >= 0")
        if self.odom is not None:
            _finite_tuple("odom", self.odom, ("x", "y", "theta", "u", "omega"), MAX_WORLD_M)
        if self.leader_pose is not None:
            _finite_tuple("leader_pose", self.leader_pose, ("x", "y", "theta"), MAX_WORLD_M)
        if self.detection is not None:
            _check_detection(self.detection)
        if self.scan is not None:
            _check_scan(self.scan)

    @property
    def flags(self) -> int:
        f = SenseFlags(0)
        if self.odom is not None:
            f |= SenseFlags.ODOM
        if self.leader_pose is not None:
            f |= SenseFlags.POSE
        if self.detection is not None:
            f |= SenseFlags.DETECTION
        if self.scan is not None:
            f |= SenseFlags.SCAN
        return int(f)

    def encode(self) -> bytes:
        self.validate()
        w = Writer().u8(SIM_WIRE_VERSION).u64(self.step).f64(self.sim_time).u32(self.flags)
        for v in self.odom or (0.0,) * 5:
            w.f64(v)
        for v in self.leader_pose or (0.0,) * 3:
            w.f64(v)
        for v in self.detection or (0.0,) * 3:
            w.f64(v)
        pts = b"" if self.scan is None else np.asarray(self.scan, dtype="<f4").tobytes()
        return bytes(w.raw(pts))


@dataclass(frozen=True)
class CmdVelMsg:
    """The agent's velocity command answering sense step ``step``."""

    step: int
    sim_time: float
    u: float
    omega: float

    def validate(self) -> None:
        _step(self.step)
        _finite("sim_time", self.sim_time, float("inf"))
        _finite("u", self.u, MAX_CMD_U)
        _finite("omega", self.omega, MAX_CMD_OMEGA)

    def encode(self) -> bytes:
        self.validate()
        w = Writer().u8(SIM_WIRE_VERSION).u64(self.step).f64(self.sim_time)
        return bytes(w.f64(self.u).f64(self.omega))


@dataclass(frozen=True)
class ClockMsg:
    step: int
    sim_time: float

    def validate(self) -> None:
        _step(self.step)
        _finite("sim_time", self.sim_time, float("inf"))

    def encode(self) -> bytes:
        self.validate()
        return bytes(Writer().u8(SIM_WIRE_VERSION).u64(self.step).f64(self.sim_time))


def _reader(payload: object, max_len: int) -> Reader:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError("not bytes")
    if len(payload) > max_len:
        raise DecodeError("oversized")
    r = Reader(payload)
    if r.u8() != SIM_WIRE_VERSION:
        raise DecodeError("unknown version")
    return r


def decode_sense(payload: bytes) -> SenseMsg | None:
    try:
        r = _reader(payload, MAX_SENSE_PAYLOAD)
        step, sim_time, flags = r.u64(), r.f64(), r.u32()
        if flags & ~_KNOWN_FLAGS:
            return None
        f = r.finite_f64  # a tuple display reads its items left to right
        odom = (f(), f(), f(), f(), f())
        pose = (f(), f(), f())
        det = (f(), f(), f())
        raw = r.raw(8 * MAX_SCAN_POINTS)
        r.end()
        if len(raw) % 8:
            return None
        scan = None
        if flags & SenseFlags.SCAN:
            scan = np.frombuffer(raw, dtype="<f4").reshape(-1, 2).astype(np.float64)
        elif raw:
            return None
        msg = SenseMsg(
            step,
            sim_time,
            odom if flags & SenseFlags.ODOM else None,
            pose if flags & SenseFlags.POSE else None,
            det if flags & SenseFlags.DETECTION else None,
            scan,
        )
        msg.validate()
        return msg
    except Exception:  # malformed: dropped and counted by the caller, never raised
        return None


def decode_cmd_vel(payload: bytes) -> CmdVelMsg | None:
    try:
        r = _reader(payload, MAX_SMALL_PAYLOAD)
        msg = CmdVelMsg(r.u64(), r.f64(), r.f64(), r.f64())
        r.end()
        msg.validate()
        return msg
    except Exception:
        return None


def decode_clock(payload: bytes) -> ClockMsg | None:
    try:
        r = _reader(payload, MAX_SMALL_PAYLOAD)
        msg = ClockMsg(r.u64(), r.f64())
        r.end()
        msg.validate()
        return msg
    except Exception:
        return None
