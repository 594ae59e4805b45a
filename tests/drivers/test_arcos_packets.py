"""ARCOS packet layer: byte-exact frames, checksum strength, SIP decoding, resync."""

from __future__ import annotations

import struct

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from drivers.arcos import protocol as ap
from drivers.arcos.driver import ArcosConfig, motion_frames


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# The worked frames of protocols.md, byte for byte.
WORKED = [
    ("PULSE/SYNC0", ap.command(ap.Cmd.PULSE), "FA FB 03 00 00 00"),
    ("SYNC0", ap.command(ap.SYNC0), "FA FB 03 00 00 00"),
    ("SYNC1/OPEN", ap.command(ap.Cmd.OPEN), "FA FB 03 01 00 01"),
    ("SYNC1", ap.command(ap.SYNC1), "FA FB 03 01 00 01"),
    ("SYNC2/CLOSE", ap.command(ap.Cmd.CLOSE), "FA FB 03 02 00 02"),
    ("SYNC2", ap.command(ap.SYNC2), "FA FB 03 02 00 02"),
    ("ENABLE 1", ap.command(ap.Cmd.ENABLE, 1), "FA FB 06 04 3B 01 00 05 3B"),
    ("VEL 200", ap.command(ap.Cmd.VEL, 200), "FA FB 06 0B 3B C8 00 D3 3B"),
    ("RVEL -30", ap.command(ap.Cmd.RVEL, -30), "FA FB 06 15 1B 1E 00 33 1B"),
    ("STOP", ap.command(ap.Cmd.STOP), "FA FB 03 1D 00 1D"),
]

# The other frames the driver sends, checksums worked by hand:
# HOSTBAUD 2: 0x323B + 0x0200 = 0x343B.  ENABLE 0: 0x043B + 0x0000.
# VEL 0 / RVEL 0: 0x0B3B / 0x153B.  VEL2 left 5 right 10: word 0x050A, on the
# wire 0A 05, 0x203B + 0x0A05 = 0x2A40.  VEL2 left -5 right 10: word 0xFB0A is
# the short -1270 -> 1B F6 04, 0x201B + 0xF604 = 0x1161F -> 0x161F.
DRIVER_FRAMES = [
    (
        "HOSTBAUD 38400",
        ap.command(ap.Cmd.HOSTBAUD, ap.HOSTBAUD_INDEX[38400]),
        "FA FB 06 32 3B 02 00 34 3B",
    ),
    ("ENABLE 0", ap.command(ap.Cmd.ENABLE, 0), "FA FB 06 04 3B 00 00 04 3B"),
    ("VEL 0", ap.command(ap.Cmd.VEL, 0), "FA FB 06 0B 3B 00 00 0B 3B"),
    ("RVEL 0", ap.command(ap.Cmd.RVEL, 0), "FA FB 06 15 3B 00 00 15 3B"),
    ("VEL2 5/10", ap.command(ap.Cmd.VEL2, ap.vel2_word(5, 10)), "FA FB 06 20 3B 0A 05 2A 40"),
    ("VEL2 -5/10", ap.command(ap.Cmd.VEL2, ap.vel2_word(-5, 10)), "FA FB 06 20 1B F6 04 16 1F"),
]


@pytest.mark.parametrize(("label", "got", "expected"), WORKED + DRIVER_FRAMES)
def test_frames_are_byte_exact(label: str, got: bytes, expected: str) -> None:
    assert got == h(expected), label


def test_motion_frames_vel_rvel_match_worked_frames() -> None:
    import math

    cfg = ArcosConfig()
    got = motion_frames(cfg, 0.2, math.radians(-30))
    assert got == h("FA FB 06 0B 3B C8 00 D3 3B") + h("FA FB 06 15 1B 1E 00 33 1B")


def test_motion_frames_vel_rvel_clamp_to_device_limits() -> None:
    cfg = ArcosConfig(max_wheel_speed=0.5, max_rot_speed=1.0)
    got = motion_frames(cfg, 3.0, -9.0)
    assert got == ap.command(ap.Cmd.VEL, 500) + ap.command(ap.Cmd.RVEL, -57)  # 1 rad/s = 57.3 deg/s


def test_motion_frames_vel2_wheels_right_byte_first() -> None:
    # AmigoBot: half wheelbase = 1/DiffConvFactor = 90.9 mm. u=0.2, omega=0 -> 10/10 units.
    cfg = ArcosConfig(command="vel2")
    assert motion_frames(cfg, 0.2, 0.0) == h("FA FB 06 20 3B 0A 0A") + bytes([0x2A, 0x45])
    # Pure rotation 1.1 rad/s: wheels -/+ 0.1 m/s = -5/+5 units; left in the high byte.
    frame = motion_frames(cfg, 0.0, 1.1)
    assert ap.vel2_wheels(ap.decode_int_arg(ap.parse_frame(frame))) == (-5, 5)
    # Too fast: both wheels scaled together (curvature kept) to max_wheel_speed = 1 m/s.
    frame = motion_frames(cfg, 10.0, 0.0)
    assert ap.vel2_wheels(ap.decode_int_arg(ap.parse_frame(frame))) == (50, 50)


def test_vel2_clamp_never_wraps_to_reverse() -> None:
    # max 2.54 m/s is 127 units; a bigger request must not become 0x80 (= -128).
    cfg = ArcosConfig(command="vel2", max_wheel_speed=2.54)
    frame = motion_frames(cfg, 2.6, 0.0)
    assert ap.vel2_wheels(ap.decode_int_arg(ap.parse_frame(frame))) == (127, 127)


@given(st.integers(-128, 127), st.integers(-128, 127))
def test_vel2_word_round_trips_through_the_wire(left: int, right: int) -> None:
    frame = ap.command(ap.Cmd.VEL2, ap.vel2_word(left, right))
    arg = ap.decode_int_arg(ap.parse_frame(frame))
    assert ap.vel2_wheels(arg) == (left, right)
    if left >= 0:  # positive word: right wheel byte first on the wire
        assert frame[4:7] == bytes([ap.INTARG, right & 0xFF, left])


def test_string_argument_and_int_range() -> None:
    assert ap.command(ap.Cmd.SAY, "ab") == ap.frame(bytes([15, 0x2B, 2]) + b"ab")
    with pytest.raises(ValueError):
        ap.int_arg(40000)
    with pytest.raises(ValueError):
        ap.frame(b"")
    with pytest.raises(ValueError):
        ap.frame(bytes(201))


def test_checksum_known_values() -> None:
    assert ap.checksum(b"\x00") == 0x0000
    assert ap.checksum(b"\x01") == 0x0001  # odd byte XORed into the low byte
    assert ap.checksum(h("04 3B 01 00")) == 0x053B
    assert ap.checksum(h("FF FF 00 02")) == 0x0001  # mod 2^16
    assert ap.checksum(h("12 34 56")) == 0x1234 ^ 0x56


# ---------------------------------------------------------------- checksum strength


def buggy_check(frame: bytes) -> bool:
    """The widely copied check: ``if (chksum == (c1 << 8) | c2)`` in C, which is
    ``(chksum == (c1 << 8)) | c2``: true whenever the low checksum byte is non-zero."""
    data = frame[3:-2]
    c1, c2 = frame[-2], frame[-1]
    return bool((ap.checksum(data) == (c1 << 8)) | c2)


data_st = st.binary(min_size=1, max_size=ap.MAX_DATA)


@settings(max_examples=300)
@given(data=data_st, pos=st.integers(min_value=0), flip=st.integers(1, 255))
def test_any_single_corrupted_byte_is_rejected(data: bytes, pos: int, flip: int) -> None:
    good = ap.frame(data)
    assert ap.parse_frame(good) == data
    bad = bytearray(good)
    pos %= len(bad)
    bad[pos] ^= flip
    bad = bytes(bad)
    # A lone frame: every position, header and length included, is caught.
    with pytest.raises(ap.PacketError):
        ap.parse_frame(bad)
    # In a stream, a corrupted body or checksum byte is dropped, never mis-parsed.
    if pos >= 3:
        rx = ap.PacketReceiver()
        assert rx.feed(bad) == []
        assert rx.stats.bad_checksum >= 1


def test_the_buggy_check_would_accept_corruptions_ours_rejects() -> None:
    """Shows the property test above can fail: the buggy check accepts most of them."""
    good = ap.frame(h("0B 3B C8 00"))  # VEL 200, checksum D3 3B
    accepted_by_buggy = 0
    for pos in range(3, len(good)):
        for flip in (0x01, 0x10, 0x80):
            bad = bytearray(good)
            bad[pos] ^= flip
            accepted_by_buggy += buggy_check(bytes(bad))
            with pytest.raises(ap.PacketError):
                ap.parse_frame(bytes(bad))
    assert accepted_by_buggy >= 15  # of 18


# ---------------------------------------------------------------- receiver resync

packets_st = st.lists(st.binary(min_size=1, max_size=60), min_size=1, max_size=8)


@settings(max_examples=200)
@given(
    packets=packets_st,
    garbage=st.lists(st.binary(max_size=30).map(lambda b: b.replace(b"\xfa", b"\x00")), min_size=9),
    cuts=st.lists(st.integers(1, 40), min_size=1, max_size=50),
)
def test_receiver_recovers_every_packet_from_garbage_without_headers(
    packets: list[bytes], garbage: list[bytes], cuts: list[int]
) -> None:
    stream = b"".join(garbage[i] + ap.frame(p) for i, p in enumerate(packets)) + garbage[-1]
    rx = ap.PacketReceiver()
    out: list[bytes] = []
    i = 0
    k = 0
    while i < len(stream):  # arbitrary read sizes, as the serial port delivers them
        n = cuts[k % len(cuts)]
        out += rx.feed(stream[i : i + n])
        i += n
        k += 1
    assert out == packets


header_junk = st.one_of(
    st.binary(max_size=20),
    st.tuples(st.integers(0, 255), st.binary(max_size=8)).map(
        lambda t: b"\xfa\xfb" + bytes([t[0]]) + t[1]
    ),
    st.just(b"\xfa"),
    st.just(b"\xfa\xfa\xfb"),
)


def _accidental_frame_in_garbage(stream: bytes, real_starts: set[int]) -> bool:
    """Does a false header, with the bytes after it, happen to form a valid frame?

    Then the protocol itself cannot tell it from a real one (16-bit sum, no
    escaping); such streams are excluded from the exact-recovery property.
    """
    for j in range(len(stream) - 1):
        if j in real_starts or stream[j : j + 2] != ap.HEADER or j + 2 >= len(stream):
            continue
        candidate = stream[j : j + 3 + stream[j + 2]]
        try:
            ap.parse_frame(candidate)
        except ap.PacketError:
            continue
        return True
    return False


@settings(max_examples=300)
@given(packets=packets_st, garbage=st.lists(header_junk, min_size=9))
def test_receiver_resyncs_after_false_headers(packets: list[bytes], garbage: list[bytes]) -> None:
    """Garbage with false ``FA FB`` headers and bogus lengths in front of real
    packets: the hunt resumes one byte after a bad candidate, so no real packet
    is swallowed by a fake header's length."""
    stream = b""
    starts = set()
    for i, p in enumerate(packets):
        stream += garbage[i]
        starts.add(len(stream))
        stream += ap.frame(p)
    rx = ap.PacketReceiver(body_timeout=0.2)
    out = rx.feed(stream, now=0.0)
    out += rx.poll(1.0)  # the line goes quiet: false headers at the end time out
    for p in out:  # never a packet that was not framed in the stream
        assert ap.frame(p) in stream
    if _accidental_frame_in_garbage(stream, starts):
        event("accidental valid frame in garbage")
    else:
        assert out == packets


def test_receiver_inter_byte_timeout_releases_packets_behind_a_cut_frame() -> None:
    cut = h("FA FB 40 0B 3B")  # claims 64 bytes, then the line glitches
    good = ap.command(ap.Cmd.STOP)
    rx = ap.PacketReceiver(body_timeout=0.2)
    assert rx.feed(cut + good, now=10.0) == []  # still waiting for the big body
    assert rx.poll(10.1) == []
    assert rx.poll(10.5) == [ap.parse_frame(good)]
    assert rx.stats.timeouts == 1


def test_receiver_keeps_a_split_header() -> None:
    rx = ap.PacketReceiver()
    f = ap.command(ap.Cmd.VEL, 200)
    assert rx.feed(b"\x00\x11" + f[:1]) == []
    assert rx.feed(f[1:]) == [h("0B 3B C8 00")]
    assert rx.stats.garbage_bytes == 2


# ---------------------------------------------------------------- SIP and SYNC2


def _sip_bytes() -> bytes:
    """A SIP built field by field with struct (independent of parse_sip's layout)."""
    out = bytes([0x33])
    out += struct.pack("<H", 1000)  # XPOS
    out += struct.pack("<H", 0x8000 | 0x7FFF)  # YPOS: the 16th bit must be ignored
    out += struct.pack("<h", -100)  # THPOS
    out += struct.pack("<h", -200)  # LVEL
    out += struct.pack("<h", 300)  # RVEL
    out += struct.pack("<B", 125)  # BATTERY 12.5 V
    out += struct.pack("<H", 0x0101)  # STALL: left and right
    out += struct.pack("<h", -5)  # CONTROL
    out += struct.pack("<H", 0x0021)  # FLAGS: motors enabled, e-stop
    out += struct.pack("<B", 7)  # COMPASS
    out += struct.pack("<B", 2)  # SONARCOUNT
    out += struct.pack("<BH", 0, 1500) + struct.pack("<BH", 7, 300)
    out += b"\x01\x02"  # optional trailing fields
    return out


def test_parse_sip_known_values() -> None:
    sip = ap.parse_sip(_sip_bytes())
    assert (sip.type, sip.xpos, sip.ypos, sip.thpos) == (0x33, 1000, 0x7FFF, -100)
    assert (sip.lvel, sip.rvel, sip.battery, sip.control, sip.compass) == (-200, 300, 125, -5, 7)
    assert sip.stall_left and sip.stall_right and sip.motors_enabled and sip.estop
    assert sip.sonars == ((0, 1500), (7, 300))
    assert sip.extra == b"\x01\x02"


def test_parse_sip_flag_bits_individually() -> None:
    raw = bytearray(_sip_bytes())
    raw[12:14] = struct.pack("<H", 0x0100)  # right stall only
    raw[16:18] = struct.pack("<H", 0x0020)  # e-stop, motors disabled
    sip = ap.parse_sip(bytes(raw))
    assert (sip.stall_left, sip.stall_right, sip.motors_enabled, sip.estop) == (
        False,
        True,
        False,
        True,
    )


def test_parse_sip_rejects_short_and_inconsistent_packets() -> None:
    raw = _sip_bytes()
    with pytest.raises(ap.PacketError):
        ap.parse_sip(raw[:10])
    with pytest.raises(ap.PacketError):
        ap.parse_sip(raw[:22])  # SONARCOUNT says 2, only one reading present
    with pytest.raises(ap.PacketError):
        ap.parse_sip(b"\x20" + raw[1:])  # a CONFIG packet is not a SIP


def test_parse_sync2_reply() -> None:
    assert ap.parse_sync2_reply(b"\x02Amigo\x00Pioneer\x00amigo\x00") == (
        "Amigo",
        "Pioneer",
        "amigo",
    )
    assert ap.parse_sync2_reply(b"\x02Only") == ("Only", "", "")
    with pytest.raises(ap.PacketError):
        ap.parse_sync2_reply(b"\x01")
