"""ARCOS / AmigoSH / P2OS packet layer: framing, checksum, arguments, SIPs.

Pure functions and one streaming receiver, no I/O, so the byte format is
testable on its own (tests/drivers/test_arcos_packets.py) and shared by the driver.

Facts (from /work/shared/design/protocols.md, which collects them from
AriaCoda ``ArRobotPacket``/``ArRobotPacketReceiver``/``ArCommands.h`` and the
p2os/rosaria drivers):

- Frame ``FA FB | len | data... | ck_hi ck_lo`` with ``len`` = data bytes + 2
  and at most 200 data bytes; ``data[0]`` is the command (client -> robot) or
  the packet type (robot -> client).
- Checksum: the data bytes added pairwise as big-endian 16-bit words, mod
  2^16; an odd leftover byte is XORed into the sum; sent high byte first.
- Integer arguments: ``0x3B`` (positive) or ``0x1B`` (negative, magnitude)
  then the magnitude little-endian; strings ``0x2B`` then a length byte.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum

HEADER = b"\xfa\xfb"
MAX_DATA = 200
"""Most data bytes a frame may carry (protocols.md), so ``len`` <= 202."""

MIN_LEN = 3
"""Smallest valid ``len``: one command/type byte plus the two checksum bytes."""


class Cmd(IntEnum):
    """Client command numbers (ArCommands.h, as listed in protocols.md)."""

    PULSE = 0
    OPEN = 1
    CLOSE = 2
    POLLING = 3
    ENABLE = 4
    SETA = 5
    SETV = 6
    SETO = 7
    MOVE = 8
    ROTATE = 9
    SETRV = 10
    VEL = 11
    HEAD = 12
    DHEAD = 13
    SAY = 15
    CONFIG = 18
    ENCODER = 19
    RVEL = 21
    SETRA = 23
    SONAR = 28
    STOP = 29
    DIGOUT = 30
    VEL2 = 32
    IOREQUEST = 40
    BUMPSTALL = 44
    HOSTBAUD = 50
    ESTOP = 55


SYNC0, SYNC1, SYNC2 = 0, 1, 2
"""The sync steps reuse the numbers of PULSE, OPEN and CLOSE."""

INTARG = 0x3B
NINTARG = 0x1B
STRARG = 0x2B

SIP_STOPPED = 0x32
SIP_MOVING = 0x33
SIP_TYPES = frozenset({SIP_STOPPED, SIP_MOVING})
ROBOT_RESET = 0xFF
"""Packet type a robot sends after a reset; ARIA drops the connection on it."""

HOSTBAUD_INDEX = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}
"""HOSTBAUD argument for each baud rate (protocols.md)."""

VEL2_DIVISOR_MM_S = 20.0
"""VEL2 wheel speed unit, Vel2Divisor in the ARIA parameter files."""

VEL2_LIMIT = 127
"""Largest VEL2 byte magnitude we send.

protocols.md (after ARIA) says clamp to +-128, but the wheel speed travels as
one signed byte: ARIA's +128 becomes 0x80, which the robot reads as -128,
i.e. full reverse. So the clamp here is symmetric at 127.
"""


class PacketError(ValueError):
    """A packet whose contents do not match what its type promises."""


def checksum(data: bytes) -> int:
    """ARCOS checksum of the data bytes (everything between ``len`` and the checksum)."""
    total = 0
    n = len(data)
    for i in range(0, n - 1, 2):
        total = (total + (data[i] << 8 | data[i + 1])) & 0xFFFF
    if n % 2:
        total ^= data[-1]
    return total


def frame(data: bytes) -> bytes:
    """Wrap data bytes into a full frame (header, length, checksum)."""
    if not 1 <= len(data) <= MAX_DATA:
        raise ValueError(f"data must be 1..{MAX_DATA} bytes, got {len(data)}")
    ck = checksum(data)
    return HEADER + bytes([len(data) + 2]) + data + bytes([ck >> 8, ck & 0xFF])


def int_arg(value: int) -> bytes:
    """Signed integer argument: type byte then magnitude, little-endian.

    ARIA's ``comInt`` takes a ``short``, so the range is -32768..32767
    (-32768 travels as ``0x1B 00 80``).
    """
    if not -0x8000 <= value <= 0x7FFF:
        raise ValueError(f"integer argument out of range: {value}")
    kind = INTARG if value >= 0 else NINTARG
    return bytes([kind]) + struct.pack("<H", abs(value))


def str_arg(text: str | bytes) -> bytes:
    """String argument: type byte, length byte, then the bytes (no NUL)."""
    raw = text.encode("ascii") if isinstance(text, str) else bytes(text)
    if len(raw) > MAX_DATA - 3:
        raise ValueError("string argument too long")
    return bytes([STRARG, len(raw)]) + raw


def command(cmd: int, arg: int | str | bytes | None = None) -> bytes:
    """A full client command frame: no argument, an integer or a string."""
    data = bytes([int(cmd) & 0xFF])
    if isinstance(arg, int):
        data += int_arg(arg)
    elif arg is not None:
        data += str_arg(arg)
    return frame(data)


def decode_int_arg(data: bytes) -> int:
    """Inverse of :func:`int_arg` for a command's data (``data[0]`` is the command)."""
    if len(data) != 4 or data[1] not in (INTARG, NINTARG):
        raise PacketError(f"not an integer-argument command: {data.hex(' ')}")
    magnitude = struct.unpack_from("<H", data, 2)[0]
    return magnitude if data[1] == INTARG else -magnitude


def vel2_word(left_units: int, right_units: int) -> int:
    """The VEL2 argument: left wheel in the high byte, right wheel in the low byte.

    Each wheel is a signed byte in units of 20 mm/s. ARIA's ``com2Bytes``
    builds ``(left << 8) + right`` and hands it to ``comInt`` as a ``short``,
    so a negative left wheel makes the word negative and it travels as
    ``0x1B`` + magnitude; the robot reassembles the two's-complement word.
    On the wire (``0x3B`` case) the right wheel byte comes first.
    """
    for v in (left_units, right_units):
        if not -128 <= v <= 127:
            raise ValueError(f"VEL2 wheel value out of a signed byte: {v}")
    word = ((left_units & 0xFF) << 8) | (right_units & 0xFF)
    return word - 0x10000 if word >= 0x8000 else word


def vel2_wheels(word: int) -> tuple[int, int]:
    """Inverse of :func:`vel2_word`: (left_units, right_units)."""
    w = word & 0xFFFF
    left, right = w >> 8, w & 0xFF
    return (left - 256 if left >= 128 else left, right - 256 if right >= 128 else right)


def parse_frame(buf: bytes) -> bytes:
    """Validate one complete frame and return its data bytes, or raise PacketError."""
    if len(buf) < 2 + 1 + MIN_LEN or buf[:2] != HEADER:
        raise PacketError("no header or too short")
    length = buf[2]
    if not MIN_LEN <= length <= MAX_DATA + 2 or len(buf) != 3 + length:
        raise PacketError(f"bad length byte {length} for a {len(buf)}-byte frame")
    data = bytes(buf[3 : 3 + length - 2])
    got = buf[-2] << 8 | buf[-1]
    if got != checksum(data):
        raise PacketError(f"checksum {got:04x} != {checksum(data):04x}")
    return data


def parse_sync2_reply(data: bytes) -> tuple[str, str, str]:
    """Name, type and subtype from the SYNC2 reply (three NUL-terminated strings).

    Missing trailing strings are returned empty; bytes are decoded leniently
    because the name is user-settable in the robot's flash.
    """
    if not data or data[0] != SYNC2:
        raise PacketError("not a SYNC2 reply")
    parts = bytes(data[1:]).split(b"\x00")
    texts = [p.decode("latin-1") for p in parts[:3]]
    texts += [""] * (3 - len(texts))
    return texts[0], texts[1], texts[2]


@dataclass(frozen=True)
class Sip:
    """A standard server information packet, raw robot units.

    Field order is protocols.md's: XPOS, YPOS (15 bits used), THPOS, LVEL,
    RVEL, BATTERY (0.1 V), STALL/BUMPERS, CONTROL, FLAGS, COMPASS, SONARCOUNT
    and (index, range) pairs; ``extra`` holds optional trailing fields.
    """

    type: int
    xpos: int
    ypos: int
    thpos: int
    lvel: int
    rvel: int
    battery: int
    stall_bumpers: int
    control: int
    flags: int
    compass: int
    sonars: tuple[tuple[int, int], ...] = ()
    extra: bytes = b""

    @property
    def stall_left(self) -> bool:
        return bool(self.stall_bumpers & 0x0001)

    @property
    def stall_right(self) -> bool:
        return bool(self.stall_bumpers & 0x0100)

    @property
    def motors_enabled(self) -> bool:
        return bool(self.flags & 0x0001)

    @property
    def estop(self) -> bool:
        return bool(self.flags & 0x0020)


_SIP_HEAD = struct.Struct("<BHHhhhBHhHBB")
"""type, XPOS, YPOS, THPOS, LVEL, RVEL, BATTERY, STALL, CONTROL, FLAGS, COMPASS, SONARCOUNT."""


def parse_sip(data: bytes) -> Sip:
    """Decode a standard SIP's data bytes (``data[0]`` is 0x32 or 0x33)."""
    if not data or data[0] not in SIP_TYPES:
        raise PacketError(f"not a standard SIP (type {data[:1].hex()})")
    if len(data) < _SIP_HEAD.size:
        raise PacketError(f"SIP too short: {len(data)} < {_SIP_HEAD.size} bytes")
    (kind, x, y, th, lv, rv, batt, stall, control, flags, compass, count) = _SIP_HEAD.unpack_from(
        data
    )
    end = _SIP_HEAD.size + 3 * count
    if len(data) < end:
        raise PacketError(f"SIP announces {count} sonar readings but is {len(data)} bytes")
    sonars = tuple(
        (data[i], struct.unpack_from("<H", data, i + 1)[0]) for i in range(_SIP_HEAD.size, end, 3)
    )
    return Sip(
        type=kind,
        xpos=x & 0x7FFF,
        ypos=y & 0x7FFF,
        thpos=th,
        lvel=lv,
        rvel=rv,
        battery=batt,
        stall_bumpers=stall,
        control=control,
        flags=flags,
        compass=compass,
        sonars=sonars,
        extra=bytes(data[end:]),
    )


@dataclass
class ReceiverStats:
    """Why bytes were thrown away; the driver exposes these for diagnosis."""

    packets: int = 0
    garbage_bytes: int = 0
    bad_checksum: int = 0
    bad_length: int = 0
    timeouts: int = 0


@dataclass
class PacketReceiver:
    """Turns a byte stream into validated packets' data bytes, resyncing on errors.

    Hunts for ``FA`` then ``FB``; reads ``len``; waits for the body, but no
    longer than ``body_timeout`` seconds after the last byte arrived (so a
    frame cut short by a glitch cannot swallow the packets behind it). A bad
    length or checksum drops the candidate and the hunt resumes at the byte
    after its ``FA``, not after its claimed end: a garbage ``FA FB`` with a big
    length would otherwise eat real packets.
    """

    body_timeout: float = 0.2
    stats: ReceiverStats = field(default_factory=ReceiverStats)
    _buf: bytearray = field(default_factory=bytearray)
    _last_rx: float = 0.0

    def reset(self) -> None:
        """Forget any partial frame (after a reconnect or a baud change)."""
        self._buf.clear()

    def feed(self, chunk: bytes, now: float | None = None) -> list[bytes]:
        """Add received bytes; return the data of every complete valid packet."""
        out = self.poll(now) if now is not None else []
        if chunk:
            self._buf += chunk
            if now is not None:
                self._last_rx = now
        return out + self._drain()

    def poll(self, now: float) -> list[bytes]:
        """Apply the inter-byte timeout when no bytes arrived; may release packets behind.

        Every buffered byte is older than the timeout here, so each incomplete
        candidate in turn is dropped (one byte, then re-hunt) until none is left.
        """
        out: list[bytes] = []
        while len(self._buf) >= 2 and now - self._last_rx > self.body_timeout:
            self.stats.timeouts += 1
            self.stats.garbage_bytes += 1
            del self._buf[:1]  # resume the hunt inside the stale bytes
            out += self._drain()
        return out

    def _drain(self) -> list[bytes]:
        out: list[bytes] = []
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # Keep a trailing FA: it may be the first half of a header.
                keep = 1 if buf[-1:] == HEADER[:1] else 0
                self.stats.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                return out
            if start:
                self.stats.garbage_bytes += start
                del buf[:start]
            if len(buf) < 3:
                return out
            length = buf[2]
            if not MIN_LEN <= length <= MAX_DATA + 2:
                self.stats.bad_length += 1
                self.stats.garbage_bytes += 1
                del buf[:1]
                continue
            if len(buf) < 3 + length:
                return out
            data = bytes(buf[3 : 3 + length - 2])
            got = buf[1 + length] << 8 | buf[2 + length]
            if got != checksum(data):
                self.stats.bad_checksum += 1
                self.stats.garbage_bytes += 1
                del buf[:1]
                continue
            del buf[: 3 + length]
            self.stats.packets += 1
            out.append(data)
