"""LDRobot LD06 / LD19 / STL-27L serial protocol: pure byte framing, no I/O.

Facts (LDROBOT "LD06 Development Manual", "LD19 Development Manual v2.3",
"STL-27L Development Manual", and LDROBOT's public ``ldlidar_stl_ros`` driver,
whose CRC table this reproduces; not yet in design/protocols.md):

* The device only talks: after power-up it streams, 8N1, with no request or
  reply (LD06 and LD19 at 230400 baud, STL-27L at 921600). Speed is set by a
  PWM pin or left to the device's own control.
* Packet, 47 bytes, little-endian::

      0x54 | 0x2C | speed u16 (deg/s) | start_angle u16 (0.01 deg)
      | 12 x (distance u16 (mm), intensity u8) | end_angle u16 (0.01 deg)
      | timestamp u16 (ms, wraps at 30000) | CRC8

  ``0x2C`` is VerLen: top 3 bits the packet type (1), low 5 bits the number of
  points (12). Distance 0 means no return.
* CRC8 over the 46 bytes before it: polynomial 0x4D, initial value 0, MSB
  first, no final XOR (the manual's 256-entry table; ``CRC_TABLE[1] == 0x4D``).
* The 12 points are evenly spaced from start to end angle; the end angle may
  have wrapped past 360 degrees (``step = ((end - start) mod 360) / 11``).
  Angles grow clockwise seen from above (the manuals' coordinate figure), as
  on the RPLIDAR, so the same body-frame conversion applies.

The parser never trusts alignment: it hunts for ``54 2C``, needs all 47 bytes,
and a CRC mismatch drops just the header byte and hunts again, so a packet that
starts inside a corrupted one is still found. A packet whose CRC passes but
whose fields are impossible (angle >= 360 deg, a 12-point span over
:data:`MAX_PACKET_SPAN_DEG`) is also dropped: a 1-in-256 CRC collision must
cost points, not produce a phantom obstacle or a free sector. Nothing here
raises on content.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.rplidar.protocol import ScanNode

HEADER = 0x54
VER_LEN = 0x2C
POINTS_PER_PACKET = 12
PACKET_LEN = 47
_BODY = struct.Struct("<HH" + "HB" * POINTS_PER_PACKET + "HH")  # after 54 2C, before CRC

MAX_ANGLE_CENTIDEG = 36000
MAX_PACKET_SPAN_DEG = 30.0
"""Largest start-to-end angle of one packet that is believed: 12 points at 4.5 kHz
(LD06/LD19) and 13 Hz span ~12 degrees; STL-27L's 21.6 kHz far less."""


def _make_crc_table() -> bytes:
    table = bytearray(256)
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = ((crc << 1) ^ 0x4D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[i] = crc
    return bytes(table)


CRC_TABLE = _make_crc_table()


def crc8(data: bytes | bytearray | memoryview) -> int:
    crc = 0
    for b in data:
        crc = CRC_TABLE[crc ^ b]
    return crc


@dataclass(frozen=True)
class Packet:
    speed_deg_s: int
    start_angle_deg: float
    end_angle_deg: float
    timestamp_ms: int
    distances_mm: tuple[int, ...]
    intensities: tuple[int, ...]

    def nodes(self) -> list[ScanNode]:
        """The 12 points as clockwise-degree nodes (``quality`` = intensity 0..255)."""
        span = (self.end_angle_deg - self.start_angle_deg) % 360.0
        step = span / (POINTS_PER_PACKET - 1)
        return [
            ScanNode(False, q, (self.start_angle_deg + i * step) % 360.0, float(d))
            for i, (d, q) in enumerate(zip(self.distances_mm, self.intensities, strict=True))
        ]


def encode_packet(
    speed_deg_s: int,
    start_angle_deg: float,
    end_angle_deg: float,
    distances_mm: list[int] | tuple[int, ...],
    intensities: list[int] | tuple[int, ...],
    timestamp_ms: int = 0,
) -> bytes:
    """Device side (the fake): one 47-byte packet with its CRC."""
    if len(distances_mm) != POINTS_PER_PACKET or len(intensities) != POINTS_PER_PACKET:
        raise ValueError(f"a packet has {POINTS_PER_PACKET} points")
    fields: list[int] = [
        speed_deg_s & 0xFFFF,
        round(start_angle_deg * 100) % MAX_ANGLE_CENTIDEG,
    ]
    for d, q in zip(distances_mm, intensities, strict=True):
        fields += [min(max(int(d), 0), 0xFFFF), min(max(int(q), 0), 0xFF)]
    fields += [round(end_angle_deg * 100) % MAX_ANGLE_CENTIDEG, timestamp_ms % 30000]
    body = bytes((HEADER, VER_LEN)) + _BODY.pack(*fields)
    return body + bytes((crc8(body),))


def decode_packet(frame: bytes | bytearray | memoryview) -> Packet | None:
    """A 47-byte frame -> Packet, or None if its header, CRC or fields are wrong."""
    if len(frame) != PACKET_LEN or frame[0] != HEADER or frame[1] != VER_LEN:
        return None
    if crc8(frame[:-1]) != frame[-1]:
        return None
    f = _BODY.unpack_from(frame, 2)
    speed, start, end, stamp = f[0], f[1], f[-2], f[-1]
    if start >= MAX_ANGLE_CENTIDEG or end >= MAX_ANGLE_CENTIDEG:
        return None
    if ((end - start) % MAX_ANGLE_CENTIDEG) / 100.0 > MAX_PACKET_SPAN_DEG:
        return None
    pts = f[2:-2]
    return Packet(speed, start / 100.0, end / 100.0, stamp, tuple(pts[0::2]), tuple(pts[1::2]))


class PacketParser:
    """Streaming packet decoder with resync; ``feed`` takes any chunking, never raises.

    Counters: ``packets_ok``, ``crc_errors`` (a framed packet that failed its
    CRC or field checks), ``bytes_skipped`` (bytes dropped while hunting).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.packets_ok = 0
        self.crc_errors = 0
        self.bytes_skipped = 0

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes | bytearray) -> list[Packet]:
        self._buf += data
        buf = self._buf
        out: list[Packet] = []
        i = 0
        n = len(buf)
        while True:
            j = buf.find(b"\x54\x2c", i)
            if j < 0:
                # keep a trailing 0x54: it may be the first half of a header
                keep = n - 1 if n and buf[-1] == HEADER else n
                self.bytes_skipped += max(0, keep - i)
                i = max(i, keep)
                break
            self.bytes_skipped += j - i
            i = j
            if n - i < PACKET_LEN:
                break
            pkt = decode_packet(buf[i : i + PACKET_LEN])
            if pkt is None:
                self.crc_errors += 1
                self.bytes_skipped += 1
                i += 1
                continue
            out.append(pkt)
            i += PACKET_LEN
        del buf[:i]
        self.packets_ok += len(out)
        return out
