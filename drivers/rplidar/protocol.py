"""Slamtec RPLIDAR A1/A2 serial protocol: pure byte encoding and decoding, no I/O.

Facts (Slamtec "RPLIDAR Interface Protocol and Application Notes", the public
rplidar SDK; summarised in design/protocols.md):

* Request: ``A5 cmd``; a request with payload is
  ``A5 cmd size payload... checksum`` where checksum is the XOR of every byte
  before it (``A5``, ``cmd``, ``size`` and the payload).
* Response descriptor (7 bytes): ``A5 5A``, a little-endian u32 whose low 30
  bits are the response length and whose top 2 bits are the send mode
  (1 = multiple responses, i.e. a stream), then a data-type byte.
* Scan node (5 bytes): b0 bit 0 = S (first node of a new rotation), bit 1 = not S,
  bits 2..7 quality; b1..b2 little-endian u16 with bit 0 = check bit (always 1)
  and bits 1..15 = angle in 1/64 degree; b3..b4 distance in 1/4 mm (0 = no return).
  Angles grow clockwise seen from above.

The stream parser never trusts the byte alignment: a 5-byte window that fails
the two consistency checks is rejected by sliding one byte, the resync the SDK
and the protocol notes recommend. It never raises on bad bytes, because a noisy
cable must cost points, not the driver thread.
"""

from __future__ import annotations

import itertools
import struct
from collections.abc import Iterable
from dataclasses import dataclass

SYNC_BYTE = 0xA5
SYNC_BYTE2 = 0x5A

CMD_STOP = 0x25
CMD_RESET = 0x40
CMD_SCAN = 0x20
CMD_FORCE_SCAN = 0x21
CMD_GET_INFO = 0x50
CMD_GET_HEALTH = 0x52
CMD_SET_MOTOR_PWM = 0xF0

DESCRIPTOR_LEN = 7
SEND_MODE_SINGLE = 0
SEND_MODE_MULTI = 1

TYPE_INFO = 0x04
TYPE_HEALTH = 0x06
TYPE_SCAN = 0x81

INFO_LEN = 20
HEALTH_LEN = 3
NODE_LEN = 5

HEALTH_GOOD = 0
HEALTH_WARNING = 1
HEALTH_ERROR = 2

MAX_MOTOR_PWM = 1023  # A2 motor PWM range 0..1023 (Slamtec protocol notes).

_ANGLE_Q6_LIMIT = 360 * 64  # a real device never reports >= 360 deg


def encode_request(cmd: int, payload: bytes = b"") -> bytes:
    """Frame a request: ``A5 cmd`` or ``A5 cmd size payload xor``."""
    if not 0 <= cmd <= 0xFF:
        raise ValueError(f"cmd: {cmd} is not a byte")
    if not payload:
        return bytes((SYNC_BYTE, cmd))
    if len(payload) > 0xFF:
        raise ValueError(f"payload: {len(payload)} bytes, at most 255")
    body = bytes((SYNC_BYTE, cmd, len(payload))) + bytes(payload)
    checksum = 0
    for b in body:
        checksum ^= b
    return body + bytes((checksum,))


def stop_request() -> bytes:
    return encode_request(CMD_STOP)


def scan_request() -> bytes:
    return encode_request(CMD_SCAN)


def get_info_request() -> bytes:
    return encode_request(CMD_GET_INFO)


def get_health_request() -> bytes:
    return encode_request(CMD_GET_HEALTH)


def set_motor_pwm_request(pwm: int) -> bytes:
    """A2 only: motor PWM 0..1023 as a u16 LE payload (0 stops the motor)."""
    if not 0 <= pwm <= MAX_MOTOR_PWM:
        raise ValueError(f"pwm: {pwm} outside 0..{MAX_MOTOR_PWM}")
    return encode_request(CMD_SET_MOTOR_PWM, struct.pack("<H", pwm))


@dataclass(frozen=True)
class Request:
    """A request decoded from bytes (used by the fake device)."""

    cmd: int
    payload: bytes = b""


def decode_requests(buffer: bytearray) -> list[Request]:
    """Pop every complete request from the front of ``buffer`` (device side).

    Commands >= 0x80 carry a payload (protocol notes: the top bit of the command
    byte says so). Bytes before an ``A5`` and payload frames with a wrong
    checksum are dropped.
    """
    out: list[Request] = []
    while buffer:
        if buffer[0] != SYNC_BYTE:
            del buffer[0]
            continue
        if len(buffer) < 2:
            break
        cmd = buffer[1]
        if cmd < 0x80:
            out.append(Request(cmd))
            del buffer[:2]
            continue
        if len(buffer) < 3:
            break
        size = buffer[2]
        if len(buffer) < 4 + size:
            break
        frame = bytes(buffer[: 4 + size])
        del buffer[: 4 + size]
        if encode_request(cmd, frame[3 : 3 + size]) == frame:
            out.append(Request(cmd, frame[3 : 3 + size]))
    return out


@dataclass(frozen=True)
class ResponseDescriptor:
    length: int
    send_mode: int
    data_type: int


def encode_descriptor(length: int, send_mode: int, data_type: int) -> bytes:
    word = (length & 0x3FFFFFFF) | ((send_mode & 0x3) << 30)
    return bytes((SYNC_BYTE, SYNC_BYTE2)) + struct.pack("<IB", word, data_type)


def parse_descriptor(data: bytes) -> ResponseDescriptor:
    """Decode a 7-byte response descriptor; ValueError if it is not one."""
    if len(data) != DESCRIPTOR_LEN:
        raise ValueError(f"descriptor: {len(data)} bytes, expected {DESCRIPTOR_LEN}")
    if data[0] != SYNC_BYTE or data[1] != SYNC_BYTE2:
        raise ValueError(f"descriptor: bad sync {data[:2].hex(' ')}")
    word, data_type = struct.unpack("<IB", data[2:7])
    return ResponseDescriptor(word & 0x3FFFFFFF, word >> 30, data_type)


INFO_DESCRIPTOR = ResponseDescriptor(INFO_LEN, SEND_MODE_SINGLE, TYPE_INFO)
HEALTH_DESCRIPTOR = ResponseDescriptor(HEALTH_LEN, SEND_MODE_SINGLE, TYPE_HEALTH)
SCAN_DESCRIPTOR = ResponseDescriptor(NODE_LEN, SEND_MODE_MULTI, TYPE_SCAN)


@dataclass(frozen=True)
class DeviceInfo:
    model: int
    firmware_major: int
    firmware_minor: int
    hardware: int
    serial: str  # 16 bytes as 32 upper-case hex digits, as Slamtec's tools print it

    @property
    def firmware(self) -> str:
        return f"{self.firmware_major}.{self.firmware_minor:02d}"


def encode_info(model: int, firmware: tuple[int, int], hardware: int, serial: bytes) -> bytes:
    if len(serial) != 16:
        raise ValueError("serial: must be 16 bytes")
    major, minor = firmware
    return struct.pack("<BHB", model, (major << 8) | minor, hardware) + serial


def parse_info(data: bytes) -> DeviceInfo:
    """INFO payload: model u8, firmware u16 LE (major = high byte), hardware u8, serial[16]."""
    if len(data) != INFO_LEN:
        raise ValueError(f"info: {len(data)} bytes, expected {INFO_LEN}")
    model, firmware, hardware = struct.unpack("<BHB", data[:4])
    return DeviceInfo(model, firmware >> 8, firmware & 0xFF, hardware, data[4:].hex().upper())


@dataclass(frozen=True)
class HealthInfo:
    status: int  # 0 good, 1 warning, 2 error
    error_code: int

    @property
    def status_name(self) -> str:
        return {0: "good", 1: "warning", 2: "error"}.get(self.status, f"unknown({self.status})")


def encode_health(status: int, error_code: int) -> bytes:
    return struct.pack("<BH", status, error_code)


def parse_health(data: bytes) -> HealthInfo:
    if len(data) != HEALTH_LEN:
        raise ValueError(f"health: {len(data)} bytes, expected {HEALTH_LEN}")
    status, code = struct.unpack("<BH", data)
    return HealthInfo(status, code)


@dataclass(frozen=True)
class ScanNode:
    """One measurement as the device reports it (clockwise degrees, millimetres)."""

    start: bool
    quality: int
    angle_deg: float
    distance_mm: float


def encode_node(start: bool, quality: int, angle_deg: float, distance_mm: float) -> bytes:
    """Device side: quantise to q6 degrees and q2 millimetres."""
    angle_q6 = round(angle_deg * 64.0) % _ANGLE_Q6_LIMIT
    dist_q2 = min(max(round(distance_mm * 4.0), 0), 0xFFFF)
    b0 = ((quality & 0x3F) << 2) | (0b01 if start else 0b10)
    return struct.pack("<BHH", b0, (angle_q6 << 1) | 1, dist_q2)


def node_is_valid(window: bytes | bytearray | memoryview) -> bool:
    """The two checks the protocol provides: S != not-S, and the check bit set.

    Angles >= 360 deg are also rejected: the device never sends them, so such a
    window is misaligned and sliding is the right reaction.
    """
    b0, b1, b2 = window[0], window[1], window[2]
    if ((b0 ^ (b0 >> 1)) & 1) == 0:
        return False
    if (b1 & 1) == 0:
        return False
    return ((b1 | (b2 << 8)) >> 1) < _ANGLE_Q6_LIMIT


def decode_node(window: bytes | bytearray | memoryview) -> ScanNode:
    b0, word, dist_q2 = struct.unpack("<BHH", bytes(window[:NODE_LEN]))
    return ScanNode(bool(b0 & 1), b0 >> 2, (word >> 1) / 64.0, dist_q2 / 4.0)


class ScanNodeParser:
    """Streaming scan-node decoder with one-byte-slide resync.

    ``feed`` accepts arbitrary chunks (partial nodes are kept for the next call)
    and returns the nodes that passed validation. It never raises on content.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.nodes_ok = 0
        self.bytes_skipped = 0

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes | bytearray) -> list[ScanNode]:
        self._buf += data
        buf = self._buf
        out: list[ScanNode] = []
        i = 0
        end = len(buf) - NODE_LEN
        while i <= end:
            window = buf[i : i + NODE_LEN]
            if node_is_valid(window):
                out.append(decode_node(window))
                i += NODE_LEN
            else:
                i += 1
                self.bytes_skipped += 1
        del buf[:i]
        self.nodes_ok += len(out)
        return out


MIN_ROTATION_SPAN_DEG = 180.0
"""A rotation boundary is only taken once the current rotation swept this much."""

MAX_NODE_STEP_DEG = 5.0
"""Largest forward angle step between consecutive nodes that is believed.

Nodes come in increasing (clockwise) angle order, about 1 degree apart on an
A1/A2 (2-4 kHz samples at 5.5-10 Hz), no-returns included. A node that jumps
further is almost always a misaligned window after corruption, and is dropped.
"""

MAX_REJECTS_IN_A_ROW = 3
"""After this many consecutive out-of-order nodes, believe the new angle (a real gap)."""


def largest_gap_deg(rotation: list[ScanNode]) -> float:
    """The widest angle (degrees) of a rotation with no node at all, the gap
    across 360/0 included; 360 for fewer than two nodes.

    Why it matters: the device sends a node for every sample, no-returns
    included (distance 0), so a complete rotation has no gap much wider than
    the sample spacing (~1 degree). A wide gap is bytes lost on the wire, and a
    sector with no points would read as free space to the controller's
    obstacle term: the driver drops such a rotation instead (``max_gap_deg``).
    """
    if len(rotation) < 2:
        return 360.0
    angles = sorted(n.angle_deg % 360.0 for n in rotation)
    gaps = [b - a for a, b in itertools.pairwise(angles)]
    gaps.append(angles[0] + 360.0 - angles[-1])
    return max(gaps)


class RotationAssembler:
    """Groups nodes into full rotations.

    A rotation begins at the node with S = 1 or, should that node be lost to
    corruption, at the angle wrap-around (the next node past 0 degrees). A
    boundary is only taken once the current rotation has swept at least
    :data:`MIN_ROTATION_SPAN_DEG`. Nodes whose angle does not follow the previous
    one within :data:`MAX_NODE_STEP_DEG` are dropped as misaligned windows. Nodes
    before the first boundary belong to a partial sweep and are dropped too.
    ``push`` returns a completed rotation (list of nodes) or None.
    """

    def __init__(
        self,
        min_span_deg: float = MIN_ROTATION_SPAN_DEG,
        max_step_deg: float = MAX_NODE_STEP_DEG,
    ) -> None:
        self._min_span = min_span_deg
        self._max_step = max_step_deg
        self._current: list[ScanNode] | None = None
        self._last: float | None = None
        self._swept = 0.0  # degrees swept by believed steps since the rotation began
        self._rejects = 0
        self.nodes_rejected = 0

    def reset(self) -> None:
        self._current = None
        self._last = None
        self._rejects = 0

    def push(self, node: ScanNode) -> list[ScanNode] | None:
        a = node.angle_deg
        if self._last is None:
            self._last = a
            return None
        step = (a - self._last) % 360.0
        if step <= self._max_step:
            wrapped = a < self._last  # crossed 360 -> 0 in a normal step
            swept = step
        else:
            self._rejects += 1
            self.nodes_rejected += 1
            if self._rejects < MAX_REJECTS_IN_A_ROW:
                return None
            # A real gap (lost bytes): believe the new angle; it wrapped if it fell far back.
            wrapped = self._last - a > 180.0
            swept = 0.0
        self._rejects = 0
        self._last = a
        # S = 1 alone is not trusted: one inserted byte can stand in for b0 and carry
        # a random S with an otherwise correct angle. The real S node is the first
        # one past 0 degrees, so it is honoured only there.
        near_zero = a <= self._max_step or a >= 360.0 - self._max_step
        boundary = wrapped or (node.start and near_zero)
        if self._current is None:
            if boundary:
                self._current, self._swept = [node], 0.0
            return None
        if boundary and self._swept >= self._min_span:
            done = self._current
            self._current, self._swept = [node], 0.0
            return done
        self._current.append(node)
        self._swept += swept
        return None

    def push_many(self, nodes: Iterable[ScanNode]) -> list[list[ScanNode]]:
        return [r for r in (self.push(n) for n in nodes) if r is not None]


# ================================================================ models and scan formats
# Express and dense capsules (Slamtec "RPLIDAR Interface Protocol and Application
# Notes" v2.x, EXPRESS_SCAN 0x82; the rplidar SDK's ``_capsuleToNormal`` and
# ``_dense_capsuleToNormal`` decode them and are followed here):
#
# * Request ``A5 82 05 mode 00 00 00 00 xor``: mode 0 is the legacy express scan
#   (answer type 0x82), other ids are the lidar's own scan modes (GET_LIDAR_CONF
#   lists them; "DenseBoost" answers type 0x85). Descriptor ``A5 5A 54 00 00 40 type``.
# * Capsule, 84 bytes: b0 = 0xA << 4 | checksum low nibble, b1 = 0x5 << 4 |
#   checksum high nibble (checksum = XOR of bytes 2..83); u16 LE start angle in
#   q6 degrees with bit 15 = S (first capsule of the scan); then
#   express: 16 cabins of 5 bytes (u16 d1, u16 d2, u8 offsets): distance mm =
#   d >> 2, angle offset q3 = (offsets nibble) | (d & 3) << 4, 2 samples each;
#   dense: 40 u16 LE distances in mm.
# * A capsule's samples lie between its start angle and the *next* capsule's,
#   evenly (32 or 40 of them), each express sample less its offset. So a capsule
#   is decoded when its successor arrives; a lost capsule in between would
#   stretch the angles, so after any skipped byte the pending capsule is dropped.

CMD_EXPRESS_SCAN = 0x82
TYPE_EXPRESS_CAPSULE = 0x82
TYPE_DENSE_CAPSULE = 0x85
CAPSULE_LEN = 84
EXPRESS_CABINS = 16
EXPRESS_SAMPLES = 32
DENSE_SAMPLES = 40
_Q6_FULL = 360 * 64


def express_scan_request(mode_id: int) -> bytes:
    """EXPRESS_SCAN with working mode ``mode_id`` (0 = legacy express)."""
    return encode_request(CMD_EXPRESS_SCAN, bytes((mode_id & 0xFF, 0, 0, 0, 0)))


def capsule_descriptor(data_type: int) -> ResponseDescriptor:
    return ResponseDescriptor(CAPSULE_LEN, SEND_MODE_MULTI, data_type)


@dataclass(frozen=True)
class RplidarModel:
    """One model's facts: GET_INFO major model (model byte >> 4), serial baud,
    the sample rate of the scan mode used, that mode, and how the motor runs."""

    name: str
    major: int
    baud: int
    sample_hz: int
    scan_format: str  # "standard" (5-byte nodes), "express" (0x82), "dense" (0x85)
    scan_mode_id: int  # EXPRESS_SCAN working mode (unused for "standard")
    motor: str  # "dtr" (A1 adapter line), "pwm" (SET_MOTOR_PWM), "self" (spins itself)
    max_range_m: float
    verified: str  # where the numbers come from, and what is unsure


RPLIDAR_MODELS: dict[str, RplidarModel] = {
    "a1": RplidarModel(
        "A1M8", 1, 115200, 2000, "standard", 0, "dtr", 12.0, "datasheet; GET_INFO model 0x18"
    ),
    "a2m8": RplidarModel(
        "A2M8", 2, 115200, 4000, "express", 0, "pwm", 12.0, "datasheet (express 4 kHz)"
    ),
    "a2m12": RplidarModel(
        "A2M12",
        2,
        256000,
        8000,
        "express",
        0,
        "pwm",
        12.0,
        "datasheet baud; 16 kHz needs the ultra capsule (0x84), not implemented",
    ),
    "a3": RplidarModel(
        "A3M1",
        3,
        256000,
        8000,
        "express",
        0,
        "pwm",
        25.0,
        "datasheet baud; its 16 kHz modes need the ultra capsule (0x84), not implemented",
    ),
    "c1": RplidarModel(
        "C1M1",
        4,
        460800,
        5000,
        "standard",
        0,
        "self",
        12.0,
        "datasheet (460800 baud, 5 kHz); rplidar_ros runs it in Standard",
    ),
    "s1": RplidarModel(
        "S1M1",
        6,
        256000,
        9200,
        "dense",
        1,
        "self",
        40.0,
        "GET_LIDAR_CONF of an S1 (model 97): mode 1 DenseBoost, type 0x85, 108 us",
    ),
    "s2": RplidarModel(
        "S2M1",
        7,
        1000000,
        32000,
        "dense",
        1,
        "self",
        30.0,
        "datasheet (1 Mbaud, 32 kHz DenseBoost); mode id 1 assumed as on the S1",
    ),
}
RPLIDAR_MODELS["a2"] = RPLIDAR_MODELS["a2m8"]  # the name earlier configs used


def model_for_major(major: int) -> list[str]:
    return [k for k, m in RPLIDAR_MODELS.items() if m.major == major and k != "a2"]


def capsule_checksum(capsule: bytes | bytearray) -> int:
    c = 0
    for b in capsule[2:CAPSULE_LEN]:
        c ^= b
    return c


def encode_capsule(start_angle_deg: float, start: bool, body: bytes) -> bytes:
    """Device side: sync nibbles, checksum, start angle (q6, bit 15 = S), body (80 bytes)."""
    if len(body) != CAPSULE_LEN - 4:
        raise ValueError("capsule body: 80 bytes")
    q6 = round(start_angle_deg * 64.0) % _Q6_FULL
    rest = struct.pack("<H", q6 | (0x8000 if start else 0)) + body
    c = 0
    for b in rest:
        c ^= b
    return bytes((0xA0 | (c & 0xF), 0x50 | (c >> 4))) + rest


def encode_express_body(dists_mm: list[int], offsets_q3: list[int]) -> bytes:
    """32 samples: distances (mm, < 16384) and angle offsets (q3, 0..63)."""
    out = bytearray()
    for i in range(EXPRESS_CABINS):
        d1, d2 = (min(max(int(d), 0), 0x3FFF) for d in dists_mm[2 * i : 2 * i + 2])
        o1, o2 = (int(o) & 0x3F for o in offsets_q3[2 * i : 2 * i + 2])
        out += struct.pack(
            "<HHB", (d1 << 2) | (o1 >> 4), (d2 << 2) | (o2 >> 4), (o1 & 0xF) | ((o2 & 0xF) << 4)
        )
    return bytes(out)


def encode_dense_body(dists_mm: list[int]) -> bytes:
    return struct.pack("<40H", *(min(max(int(d), 0), 0xFFFF) for d in dists_mm))


def _capsule_start_q8(capsule: bytes | bytearray) -> int:
    return ((capsule[2] | (capsule[3] << 8)) & 0x7FFF) << 2


def decode_capsule_pair(
    prev: bytes | bytearray, cur: bytes | bytearray, dense: bool
) -> list[ScanNode]:
    """The samples of ``prev``, spread up to ``cur``'s start angle (SDK arithmetic)."""
    a_q8 = _capsule_start_q8(prev)
    b_q8 = _capsule_start_q8(cur)
    diff_q8 = b_q8 - a_q8
    if a_q8 > b_q8:
        diff_q8 += 360 << 8
    full_q16 = 360 << 16
    nodes: list[ScanNode] = []
    cur_q16 = a_q8 << 8
    if dense:
        inc_q16 = (diff_q8 << 8) // DENSE_SAMPLES
        dists = struct.unpack_from("<40H", prev, 4)
        for d in dists:
            angle_q6 = (cur_q16 >> 10) % _Q6_FULL
            sync = ((cur_q16 + inc_q16) % full_q16) < inc_q16
            cur_q16 += inc_q16
            nodes.append(ScanNode(sync, 47 if d else 0, angle_q6 / 64.0, float(d)))
        return nodes
    inc_q16 = diff_q8 << 3  # diff / 32 samples, q8 -> q16
    for i in range(EXPRESS_CABINS):
        d1, d2, offs = struct.unpack_from("<HHB", prev, 4 + 5 * i)
        for d, off in ((d1, (offs & 0xF) | ((d1 & 3) << 4)), (d2, (offs >> 4) | ((d2 & 3) << 4))):
            angle_q6 = ((cur_q16 - (off << 13)) >> 10) % _Q6_FULL
            sync = ((cur_q16 + inc_q16) % full_q16) < inc_q16
            cur_q16 += inc_q16
            dist = d >> 2
            nodes.append(ScanNode(sync, 47 if dist else 0, angle_q6 / 64.0, float(dist)))
    return nodes


MAX_CAPSULE_SPAN_DEG = 30.0
"""A capsule pair further apart than this is not consecutive (32-40 samples span
~4-9 degrees at the modes' rates): the pending capsule is dropped, not stretched."""

SPAN_JUMP = 1.5
"""A pair spanning more than this times the previous pair's span means a capsule
was lost whole in between (no byte skipped, e.g. a dropped USB transfer): the
pending capsule is dropped. Three such in a row are believed (the speed changed)."""


class CapsuleParser:
    """Streaming express/dense capsule decoder; same interface as :class:`ScanNodeParser`.

    Hunts for the ``Ax 5x`` sync nibbles, checks the XOR checksum, slides one
    byte on failure; never raises on content.
    """

    def __init__(self, dense: bool) -> None:
        self.dense = dense
        self._buf = bytearray()
        self._prev: bytes | None = None
        self.nodes_ok = 0
        self.bytes_skipped = 0
        self.capsules_ok = 0
        self.checksum_errors = 0
        self.capsules_dropped = 0  # decodable, but not consecutive with their successor
        self._last_span = 0.0
        self._jumps = 0

    def reset(self) -> None:
        self._buf.clear()
        self._prev = None
        self._last_span = 0.0
        self._jumps = 0

    def feed(self, data: bytes | bytearray) -> list[ScanNode]:
        self._buf += data
        buf = self._buf
        out: list[ScanNode] = []
        i = 0
        n = len(buf)
        while n - i >= CAPSULE_LEN:
            if (buf[i] & 0xF0) != 0xA0 or (buf[i + 1] & 0xF0) != 0x50:
                i += 1
                self.bytes_skipped += 1
                self._prev = None
                continue
            cap = bytes(buf[i : i + CAPSULE_LEN])
            want = (cap[0] & 0xF) | ((cap[1] & 0xF) << 4)
            if capsule_checksum(cap) != want or (_capsule_start_q8(cap) >> 8) >= 360:
                self.checksum_errors += 1
                i += 1
                self.bytes_skipped += 1
                self._prev = None
                continue
            i += CAPSULE_LEN
            self.capsules_ok += 1
            if cap[3] & 0x80:  # S: a new scan starts; nothing pending belongs to it
                self._prev = cap
                continue
            prev = self._prev
            self._prev = cap
            if prev is None:
                continue
            span = ((_capsule_start_q8(cap) - _capsule_start_q8(prev)) % (360 << 8)) / 256.0
            if span > MAX_CAPSULE_SPAN_DEG:
                self.capsules_dropped += 1
                continue
            if self._last_span and span > SPAN_JUMP * self._last_span and self._jumps < 2:
                self._jumps += 1
                self.capsules_dropped += 1
                continue
            self._jumps = 0
            self._last_span = span
            out += decode_capsule_pair(prev, cap, self.dense)
        del buf[:i]
        self.nodes_ok += len(out)
        return out
