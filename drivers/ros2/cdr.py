"""CDR (XCDR1, little-endian) encoders for the standard ROS 2 messages platoon-ros2 speaks.

Why our own writer instead of ``rosbags``' ``serialize_cdr`` at run time: the
republisher runs at the control rate on a small robot computer and these are
ten fixed layouts; ``tests/unit/test_ros2_cdr.py`` checks every encoder byte for
byte against rosbags' serialisation of the same message (the golden), and every
decoder against rosbags' bytes.

Layout rules (OMG CDR as ROS 2 uses it): a 4-byte encapsulation header
``00 01 00 00`` (CDR_LE), then the fields in order, each primitive aligned to
its own size counted from the end of the header; a string is a u32 length that
counts the terminating NUL, the UTF-8 bytes and the NUL; a sequence is a u32
count then its elements; a fixed array (``float64[36]``) has no count.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

CDR_LE_HEADER = b"\x00\x01\x00\x00"


class CdrWriter:
    """Appends aligned little-endian CDR fields."""

    def __init__(self) -> None:
        self.buf = bytearray(CDR_LE_HEADER)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def u8(self, v: int) -> CdrWriter:
        self.buf += struct.pack("<B", v)
        return self

    def i32(self, v: int) -> CdrWriter:
        self._align(4)
        self.buf += struct.pack("<i", v)
        return self

    def u32(self, v: int) -> CdrWriter:
        self._align(4)
        self.buf += struct.pack("<I", v)
        return self

    def f32(self, v: float) -> CdrWriter:
        self._align(4)
        self.buf += struct.pack("<f", v)
        return self

    def f64s(self, *vs: float) -> CdrWriter:
        self._align(8)
        self.buf += struct.pack(f"<{len(vs)}d", *vs)
        return self

    def string(self, s: str) -> CdrWriter:
        raw = s.encode("utf-8")
        self.u32(len(raw) + 1)
        self.buf += raw + b"\x00"
        return self

    def f32_seq(self, values: np.ndarray) -> CdrWriter:
        arr = np.asarray(values, dtype="<f4")
        self.u32(len(arr))
        self.buf += arr.tobytes()
        return self

    def bytes_(self) -> bytes:
        return bytes(self.buf)


@dataclass(frozen=True)
class Stamp:
    """builtin_interfaces/msg/Time: epoch seconds and nanoseconds."""

    sec: int
    nanosec: int

    @staticmethod
    def from_epoch(t: float) -> Stamp:
        ns = round(t * 1e9)
        return Stamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _header(w: CdrWriter, stamp: Stamp, frame_id: str) -> None:
    w.i32(stamp.sec).u32(stamp.nanosec).string(frame_id)


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``theta`` about z."""
    return (0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0))


def encode_float64(v: float) -> bytes:
    """std_msgs/msg/Float64."""
    return CdrWriter().f64s(v).bytes_()


def encode_bool(v: bool) -> bytes:
    """std_msgs/msg/Bool."""
    return CdrWriter().u8(1 if v else 0).bytes_()


def encode_string(s: str) -> bytes:
    """std_msgs/msg/String (the design document's example type)."""
    return CdrWriter().string(s).bytes_()


def encode_twist(u: float, omega: float, vy: float = 0.0) -> bytes:
    """geometry_msgs/msg/Twist of a unicycle: linear.x = u, angular.z = omega."""
    return CdrWriter().f64s(u, vy, 0.0, 0.0, 0.0, omega).bytes_()


def encode_point_stamped(stamp: Stamp, frame_id: str, x: float, y: float, z: float) -> bytes:
    """geometry_msgs/msg/PointStamped."""
    w = CdrWriter()
    _header(w, stamp, frame_id)
    return w.f64s(x, y, z).bytes_()


def encode_laser_scan(
    stamp: Stamp,
    frame_id: str,
    angle_min: float,
    angle_max: float,
    angle_increment: float,
    time_increment: float,
    scan_time: float,
    range_min: float,
    range_max: float,
    ranges: np.ndarray,
    intensities: np.ndarray | None = None,
) -> bytes:
    """sensor_msgs/msg/LaserScan."""
    w = CdrWriter()
    _header(w, stamp, frame_id)
    for v in (
        angle_min,
        angle_max,
        angle_increment,
        time_increment,
        scan_time,
        range_min,
        range_max,
    ):
        w.f32(v)
    w.f32_seq(ranges)
    w.f32_seq(np.zeros(0) if intensities is None else intensities)
    return w.bytes_()


def encode_odometry(
    stamp: Stamp,
    frame_id: str,
    child_frame_id: str,
    x: float,
    y: float,
    theta: float,
    u: float,
    omega: float,
) -> bytes:
    """nav_msgs/msg/Odometry of a planar robot (covariances zero: unknown)."""
    w = CdrWriter()
    _header(w, stamp, frame_id)
    w.string(child_frame_id)
    w.f64s(x, y, 0.0, *yaw_quaternion(theta))
    w.f64s(*([0.0] * 36))
    w.f64s(u, 0.0, 0.0, 0.0, 0.0, omega)
    w.f64s(*([0.0] * 36))
    return w.bytes_()


@dataclass(frozen=True)
class Transform:
    """One geometry_msgs/msg/TransformStamped of a planar pose."""

    stamp: Stamp
    frame_id: str
    child_frame_id: str
    x: float
    y: float
    theta: float


def encode_tf(transforms: Sequence[Transform]) -> bytes:
    """tf2_msgs/msg/TFMessage."""
    w = CdrWriter()
    w.u32(len(transforms))
    for t in transforms:
        _header(w, t.stamp, t.frame_id)
        w.string(t.child_frame_id)
        w.f64s(t.x, t.y, 0.0, *yaw_quaternion(t.theta))
    return w.bytes_()


_STAMP = struct.Struct("<iI")
_POSE = struct.Struct("<7d")
_TWIST6 = struct.Struct("<6d")
_ZERO36 = bytes(36 * 8)


class OdometryTemplate:
    """:func:`encode_odometry` for fixed frame ids, by struct packs into a layout
    built once (a robot's odometry goes out every step: 4x fewer Python calls than
    the field-by-field writer; byte-identical, tests/unit/test_ros2_cdr.py)."""

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        full = encode_odometry(Stamp(0, 0), frame_id, child_frame_id, 0.0, 0.0, 0.0, 0.0, 0.0)
        body = len(full) - (7 + 36 + 6 + 36) * 8
        self._mid = full[4 + _STAMP.size : body]

    def encode(
        self, stamp: Stamp, x: float, y: float, theta: float, u: float, omega: float
    ) -> bytes:
        s, c = math.sin(theta / 2.0), math.cos(theta / 2.0)
        return b"".join(
            (
                CDR_LE_HEADER,
                _STAMP.pack(stamp.sec, stamp.nanosec),
                self._mid,
                _POSE.pack(x, y, 0.0, 0.0, 0.0, s, c),
                _ZERO36,
                _TWIST6.pack(u, 0.0, 0.0, 0.0, 0.0, omega),
                _ZERO36,
            )
        )


class TfTemplate:
    """:func:`encode_tf` of one transform between fixed frames, packed the same way."""

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        full = encode_tf([Transform(Stamp(0, 0), frame_id, child_frame_id, 0.0, 0.0, 0.0)])
        self._head = full[:8]  # encapsulation header, u32 count 1
        self._mid = full[8 + _STAMP.size : len(full) - 7 * 8]

    def encode(self, stamp: Stamp, x: float, y: float, theta: float) -> bytes:
        s, c = math.sin(theta / 2.0), math.cos(theta / 2.0)
        return b"".join(
            (
                self._head,
                _STAMP.pack(stamp.sec, stamp.nanosec),
                self._mid,
                _POSE.pack(x, y, 0.0, 0.0, 0.0, s, c),
            )
        )


@dataclass(frozen=True)
class DiagStatus:
    """One diagnostic_msgs/msg/DiagnosticStatus (level 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...] = ()


def encode_diagnostic_array(stamp: Stamp, frame_id: str, statuses: Iterable[DiagStatus]) -> bytes:
    """diagnostic_msgs/msg/DiagnosticArray."""
    items = list(statuses)
    w = CdrWriter()
    _header(w, stamp, frame_id)
    w.u32(len(items))
    for s in items:
        w.u8(s.level).string(s.name).string(s.message).string(s.hardware_id)
        w.u32(len(s.values))
        for k, v in s.values:
            w.string(k).string(v)
    return w.bytes_()


# --- decoders of what platoon-ros2 takes from ROS 2 (never raise: None) -------------------


TWIST_LEN = 4 + 48
BOOL_LEN = 4 + 1


def decode_twist(payload: bytes) -> tuple[float, ...] | None:
    """(linear x, y, z, angular x, y, z) of a CDR geometry_msgs/msg/Twist, or None.

    Accepts either endianness header; refuses anything but 48 bytes of body (a
    DDS sender may pad the sample to a multiple of 4, so up to 3 trailing
    zero bytes are allowed) and non-finite values.
    """
    try:
        b = bytes(payload)
        if len(b) < TWIST_LEN or len(b) > TWIST_LEN + 3 or b[0] != 0 or b[1] not in (0, 1):
            return None
        fmt = "<6d" if b[1] == 1 else ">6d"
        vals = struct.unpack_from(fmt, b, 4)
        if any(c != 0 for c in b[TWIST_LEN:]) or not all(math.isfinite(v) for v in vals):
            return None
        return tuple(vals)
    except Exception:
        return None


def decode_bool(payload: bytes) -> bool | None:
    """A CDR std_msgs/msg/Bool, or None (the body byte must be 0 or 1)."""
    try:
        b = bytes(payload)
        if len(b) < BOOL_LEN or len(b) > BOOL_LEN + 3 or b[0] != 0 or b[1] not in (0, 1):
            return None
        if b[4] not in (0, 1) or any(c != 0 for c in b[BOOL_LEN:]):
            return None
        return b[4] == 1
    except Exception:
        return None
