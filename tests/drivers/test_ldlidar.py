"""LDRobot LD06 / LD19 / STL-27L: packet framing, CRC8, resync, fuzzing, and the
driver against a fake device on a pty (garbage, flipped bits, a cut cable)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.base import DriverConfigError, DriverInitError, DriverTimeoutError
from drivers.ldlidar import protocol as proto
from drivers.ldlidar.driver import LD_MODELS, LdlidarConfig, LdlidarSensor
from drivers.rplidar.protocol import RotationAssembler
from tests.fakes.fake_ldlidar import FakeLdlidar
from tests.fakes.fake_rplidar import RectRoom
from tests.fakes.lidar_rig import LidarRig, feed_in_pieces, wait_scans

ROOM = RectRoom(-2.0, -0.5, 3.0, 2.0)

# The example packet printed in LDROBOT's LD06 development manual: an outside
# check of the CRC table (its last byte, 0x50, is the CRC the manual gives).
MANUAL_PACKET = bytes.fromhex(
    "542C6808AB7EE000E4DC00E2D900E5D500E3D300E4D000E9CD00E4CA00E2C700E9C500E5C200E5C000E5BE823A1A50"
)


# ------------------------------------------------------------------ protocol
def test_crc_table_and_the_manuals_example_packet():
    assert proto.CRC_TABLE[:4] == bytes((0x00, 0x4D, 0x9A, 0xD7))
    assert proto.crc8(MANUAL_PACKET[:-1]) == 0x50
    pkt = proto.decode_packet(MANUAL_PACKET)
    assert pkt is not None
    assert (pkt.speed_deg_s, pkt.start_angle_deg, pkt.end_angle_deg) == (2152, 324.27, 334.7)
    assert pkt.distances_mm[:3] == (224, 220, 217) and pkt.intensities[0] == 228
    nodes = pkt.nodes()
    assert nodes[0].angle_deg == pytest.approx(324.27)
    assert nodes[-1].angle_deg == pytest.approx(334.7)
    assert np.allclose(np.diff([n.angle_deg for n in nodes]), (334.7 - 324.27) / 11)


def test_encode_decode_round_trip_and_angle_wrap():
    d = list(range(1000, 1012))
    q = list(range(100, 112))
    raw = proto.encode_packet(3600, 355.0, 4.9, d, q, timestamp_ms=12345)
    assert len(raw) == proto.PACKET_LEN and raw[:2] == b"\x54\x2c"
    pkt = proto.decode_packet(raw)
    assert pkt is not None and pkt.distances_mm == tuple(d) and pkt.intensities == tuple(q)
    angles = [n.angle_deg for n in pkt.nodes()]
    assert angles[0] == pytest.approx(355.0) and angles[-1] == pytest.approx(4.9)
    assert all(0.0 <= a < 360.0 for a in angles)
    assert np.allclose(np.diff(np.unwrap(np.radians(angles))), np.radians(9.9 / 11))


def test_every_single_bit_flip_is_rejected():
    raw = proto.encode_packet(3600, 10.0, 18.0, [500] * 12, [200] * 12)
    for byte in range(proto.PACKET_LEN):
        for bit in range(8):
            bad = bytearray(raw)
            bad[byte] ^= 1 << bit
            assert proto.decode_packet(bytes(bad)) is None, (byte, bit)


def test_crc_valid_but_impossible_fields_are_dropped():
    # start angle 400 deg cannot be encoded; build the bytes by hand with a right CRC.
    raw = bytearray(proto.encode_packet(3600, 10.0, 18.0, [500] * 12, [200] * 12))
    raw[4:6] = (40000).to_bytes(2, "little")
    raw[-1] = proto.crc8(raw[:-1])
    assert proto.decode_packet(bytes(raw)) is None
    wide = proto.encode_packet(3600, 10.0, 60.0, [500] * 12, [200] * 12)  # 50 deg per packet
    assert proto.decode_packet(wide) is None


def _stream(n: int, start: float = 0.0, step: float = 0.8) -> list[bytes]:
    out = []
    a = start
    for k in range(n):
        out.append(
            proto.encode_packet(3600, a % 360, (a + 11 * step) % 360, [1000 + k] * 12, [200] * 12)
        )
        a += 12 * step
    return out


def test_parser_resyncs_after_known_garbage_and_a_fake_header():
    pkts = _stream(5)
    garbage = b"\x54\x2c\x00\x01" + bytes(range(60)) + b"\x54"
    data = garbage + pkts[0] + b"\xff\x54" + pkts[1] + pkts[2][:20] + pkts[3] + pkts[4]
    p = proto.PacketParser()
    got = p.feed(data)
    # pkts[2] was cut (its tail lost): 0, 1, 3, 4 survive; the cut one is not invented.
    assert [g.distances_mm[0] for g in got] == [1000, 1001, 1003, 1004]
    assert p.bytes_skipped > 0 and p.crc_errors >= 1


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=800), cuts=st.lists(st.integers(0, 800), max_size=8))
def test_parser_never_raises_and_chunking_does_not_matter(data, cuts):
    whole = proto.PacketParser().feed(data)
    assert feed_in_pieces(proto.PacketParser(), data, cuts) == whole


@settings(max_examples=200, deadline=None, derandomize=True)
@given(data=st.binary(min_size=0, max_size=2000))
def test_random_bytes_yield_no_scan(data):
    """No motion from bad input: garbage never becomes a rotation of points."""
    p = proto.PacketParser()
    asm = RotationAssembler()
    nodes = [n for pkt in p.feed(data) for n in pkt.nodes()]
    assert asm.push_many(nodes) == []


@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    garbage=st.lists(st.binary(max_size=60), min_size=6, max_size=6),
    flips=st.lists(
        st.tuples(st.integers(0, 5), st.integers(0, 46 * 8 - 1)), max_size=3, unique=True
    ),
)
def test_mutated_streams_recover_every_intact_packet_and_no_damaged_one(garbage, flips):
    pkts = [bytearray(b) for b in _stream(6)]
    damaged = set()
    for k, bit in flips:
        pkts[k][bit // 8] ^= 1 << (bit % 8)
        damaged.add(k)
    data = b"".join(g + bytes(p) for g, p in zip(garbage, pkts, strict=True))
    got = proto.PacketParser().feed(data)
    want = [1000 + k for k in range(6) if k not in damaged]
    assert [g.distances_mm[0] for g in got] == want


# ------------------------------------------------------------------ config
def test_model_table_and_config_validation():
    assert LD_MODELS["ld06"].baud == LD_MODELS["ld19"].baud == 230400
    assert LD_MODELS["stl27l"].baud == 921600
    assert LdlidarConfig(model="stl27l").effective_baud == 921600
    assert LdlidarConfig(model="ld06", baud=115200).effective_baud == 115200
    for kw, field in [
        ({"model": "ld08"}, "model"),
        ({"port": ""}, "port"),
        ({"max_range": 0.01}, "max_range"),
        ({"min_intensity": 300}, "min_intensity"),
        ({"stall_timeout_s": 0}, "stall_timeout_s"),
        ({"mount_yaw": math.nan}, "mount_yaw"),
    ]:
        with pytest.raises(DriverConfigError) as e:
            LdlidarConfig(**kw).validate()
        assert e.value.field == field


# ------------------------------------------------------------------ driver + fake
@pytest.fixture
def rig():
    made = LidarRig()

    def make(fake_kw=None, **cfg_kw):
        f = made.fake(FakeLdlidar(ROOM, **(fake_kw or {})))
        base = dict(port=f.port, model="ld19", stall_timeout_s=0.3, reopen_period_s=0.1)
        base.update(cfg_kw)
        s = made.sensor(LdlidarSensor(LdlidarConfig(**base)))
        return f, s

    yield make
    made.close()


def wall_error(points: np.ndarray, pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    x0, y0, th = pose
    c, s = math.cos(th), math.sin(th)
    wx = x0 + c * points[:, 0] - s * points[:, 1]
    wy = y0 + s * points[:, 0] + c * points[:, 1]
    return np.array([ROOM.wall_distance(x, y) for x, y in zip(wx, wy, strict=True)])


def test_fake_stream_becomes_full_rotations_on_the_walls(rig):
    f, s = rig()
    s.start()
    scan = wait_scans(s, 3)
    n = f.points_per_rotation
    assert abs(len(scan.points) - n) <= 12  # a whole turn (packets straddle 0 deg)
    assert wall_error(scan.points).max() < 0.003
    # Counter-clockwise body frame: the far wall (2 m) on the left, the near (0.5 m) right.
    pts = scan.points
    left = pts[(np.abs(pts[:, 0]) < 0.05) & (pts[:, 1] > 0)]
    right = pts[(np.abs(pts[:, 0]) < 0.05) & (pts[:, 1] < 0)]
    assert np.allclose(left[:, 1], 2.0, atol=0.005) and np.allclose(right[:, 1], -0.5, atol=0.005)
    assert s.speed_deg_s == 3600


def test_mounting_offset_and_yaw(rig):
    mount = (0.1, -0.05, math.pi)
    # Lidar centre in the room = robot at origin plus the mount (robot frame = room frame).
    _, s = rig(fake_kw={"pose": mount}, mount_x=mount[0], mount_y=mount[1], mount_yaw=mount[2])
    s.start()
    assert wall_error(wait_scans(s, 2).points).max() < 0.003


def test_garbage_and_corrupt_bytes_cost_points_not_correctness(rig):
    f, s = rig(fake_kw={"corrupt_rate": 0.03, "flip_rate": 0.03, "seed": 3})
    s.start()
    wait_scans(s, 2)
    f.inject_garbage(bytes(range(256)) * 3 + b"\x54\x2c" * 40)
    n = s.scans_completed
    scans = []
    seen = s.latest()
    while len(scans) < 4:
        wait_scans(s, n + 1)
        cur = s.latest()
        if cur is not seen:
            scans.append(cur)
            seen = cur
        n = s.scans_completed
    assert f.corrupted_packets > 10 and s.parser.crc_errors > 0 and s.parser.bytes_skipped > 0
    for scan in scans:
        # No phantom points: every published point lies on a wall.
        assert wall_error(scan.points).max() < 0.003
        assert len(scan.points) >= 0.8 * f.points_per_rotation


def test_cut_cable_goes_stale_then_resumes(rig):
    f, s = rig()
    s.start()
    wait_scans(s, 2)
    f.mute = True  # the data wire is cut: nothing arrives
    end = time.monotonic() + 2.0
    while not s.error and time.monotonic() < end:
        time.sleep(0.01)
    assert "no valid packet" in s.error
    stamp, n = s.latest().stamp, s.scans_completed
    time.sleep(0.3)
    assert s.scans_completed == n and s.latest().stamp == stamp  # stale: the guard stops
    f.mute = False
    wait_scans(s, n + 2)
    assert s.restarts >= 1 and s.error == ""


def test_unplugged_lidar_is_reopened_through_its_symlink(rig, tmp_path):
    link = tmp_path / "ldlidar"
    first, _ = rig()
    link.symlink_to(first.port)
    _, s = rig(port=str(link))
    s.start()
    wait_scans(s, 2)
    first.unplug()
    end = time.monotonic() + 2.0
    while not s.error and time.monotonic() < end:
        time.sleep(0.01)
    assert s.error
    n = s.scans_completed
    second, _ = rig()
    link.unlink()
    link.symlink_to(second.port)
    wait_scans(s, n + 2)
    assert s.error == ""


def test_a_silent_port_is_an_init_error_caused_by_a_timeout(rig):
    f, s = rig(response_timeout_s=0.3)
    f.mute = True
    with pytest.raises(DriverInitError, match="no bytes at all") as e:
        s.start()
    assert isinstance(e.value.__cause__, DriverTimeoutError)
    assert s.closed


def test_noise_at_the_wrong_baud_is_named(rig):
    f, s = rig(response_timeout_s=0.3)
    f.mute = True
    f.inject_garbage(bytes(range(1, 200)) * 5)
    with pytest.raises(DriverInitError, match="no packet with a valid CRC"):
        s.start()


def test_missing_port_is_an_init_error(tmp_path):
    s = LdlidarSensor(LdlidarConfig(port=str(tmp_path / "nope")))
    with pytest.raises(DriverInitError, match="cannot open"):
        s.start()
    assert s.closed
