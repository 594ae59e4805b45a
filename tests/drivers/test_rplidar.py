"""RPLIDAR protocol and driver against a fake device on a pseudo-terminal."""

from __future__ import annotations

import logging
import math
import os
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.base import DriverConfigError, DriverInitError, DriverTimeoutError
from drivers.rplidar import protocol as proto
from drivers.rplidar.driver import RplidarConfig, RplidarHealthError, RplidarSensor
from drivers.rplidar.probe import probe_lidar
from tests.fakes.fake_rplidar import FakeRplidar, RectRoom
from tests.fakes.fast_configs import rplidar_fast_cfg
from tests.fakes.lidar_rig import LidarRig, wait_scans

# An asymmetric room: from the origin the left wall (y = 2) is 4x farther than the right one.
ROOM = RectRoom(-1.0, -0.5, 3.0, 2.0)


# ------------------------------------------------------------------ requests / descriptors
def test_request_bytes_exact():
    assert proto.set_motor_pwm_request(660) == bytes.fromhex("A5 F0 02 94 02 C1")
    assert proto.set_motor_pwm_request(0) == bytes.fromhex("A5 F0 02 00 00 57")
    assert proto.get_info_request() == bytes.fromhex("A5 50")
    assert proto.get_health_request() == bytes.fromhex("A5 52")
    assert proto.scan_request() == bytes.fromhex("A5 20")
    assert proto.stop_request() == bytes.fromhex("A5 25")
    with pytest.raises(ValueError, match="pwm"):
        proto.set_motor_pwm_request(1024)


def test_device_side_request_decoder_drops_bad_checksums():
    buf = bytearray(
        b"\x00\x13"
        + proto.stop_request()
        + bytes.fromhex("A5 F0 02 94 02 C2")  # checksum off by one
        + proto.set_motor_pwm_request(660)
        + b"\xa5"
    )
    reqs = proto.decode_requests(buf)
    assert reqs == [proto.Request(proto.CMD_STOP), proto.Request(0xF0, b"\x94\x02")]
    assert buf == bytearray(b"\xa5")  # incomplete request kept for the next read


def test_descriptor_parsing():
    assert proto.parse_descriptor(bytes.fromhex("A5 5A 14 00 00 00 04")) == proto.INFO_DESCRIPTOR
    assert proto.parse_descriptor(bytes.fromhex("A5 5A 03 00 00 00 06")) == proto.HEALTH_DESCRIPTOR
    scan = proto.parse_descriptor(bytes.fromhex("A5 5A 05 00 00 40 81"))
    assert scan == proto.ResponseDescriptor(5, proto.SEND_MODE_MULTI, 0x81)
    assert proto.encode_descriptor(5, 1, 0x81) == bytes.fromhex("A5 5A 05 00 00 40 81")
    with pytest.raises(ValueError, match="sync"):
        proto.parse_descriptor(bytes.fromhex("A5 A5 05 00 00 40 81"))
    with pytest.raises(ValueError):
        proto.parse_descriptor(bytes.fromhex("A5 5A 05"))


def test_info_and_health_parsing():
    info = proto.parse_info(bytes.fromhex("18 1D 01 07") + bytes(range(16)))
    assert (info.model, info.firmware_major, info.firmware_minor, info.hardware) == (
        0x18,
        1,
        29,
        7,
    )
    assert info.firmware == "1.29"
    assert info.serial == "000102030405060708090A0B0C0D0E0F"
    health = proto.parse_health(bytes.fromhex("02 34 12"))
    assert (health.status, health.error_code, health.status_name) == (2, 0x1234, "error")


# ------------------------------------------------------------------ scan nodes
def test_node_bytes_exact():
    node = proto.encode_node(True, 15, 90.0, 1000.0)
    # b0 = 15 << 2 | S; angle_q6 = 5760 -> (5760 << 1 | 1) = 0x2D01; dist_q2 = 4000 = 0x0FA0
    assert node == bytes.fromhex("3D 01 2D A0 0F")
    assert proto.decode_node(node) == proto.ScanNode(True, 15, 90.0, 1000.0)


def test_parser_rejects_inconsistent_nodes():
    good = proto.encode_node(False, 10, 12.5, 500.0)
    same_s = bytes([good[0] | 0b11]) + good[1:]  # S == not S
    no_check = good[:1] + bytes([good[1] & 0xFE]) + good[2:]  # check bit clear
    for bad in (same_s, no_check):
        assert not proto.node_is_valid(bad)
    parser = proto.ScanNodeParser()
    assert parser.feed(b"\x00\x00\x00\x00\x00" + good) == [proto.decode_node(good)]
    assert parser.bytes_skipped == 5


def test_parser_resyncs_exactly_after_known_garbage():
    nodes = [proto.encode_node(i == 0, 40, i * 1.0 + 0.5, 800.0 + 3 * i) for i in range(10)]
    parser = proto.ScanNodeParser()
    got = parser.feed(b"\x00\xfc\x13" + b"".join(nodes[:5]) + b"\x00" + b"".join(nodes[5:]))
    assert got == [proto.decode_node(n) for n in nodes]


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=600), cuts=st.lists(st.integers(0, 600), max_size=8))
def test_parser_never_raises_and_chunking_does_not_matter(data, cuts):
    whole = proto.ScanNodeParser().feed(data)
    chunked_parser = proto.ScanNodeParser()
    chunked = []
    prev = 0
    for c in [*sorted(cuts), len(data)]:
        chunked += chunked_parser.feed(data[prev : max(prev, c)])
        prev = max(prev, c)
    assert chunked == whole
    for n in whole:
        assert 0 <= n.quality <= 63
        assert 0.0 <= n.angle_deg < 360.0
        assert 0.0 <= n.distance_mm <= 0xFFFF / 4


sweep = st.tuples(
    st.floats(0.0, 359.0),  # first angle
    st.floats(0.2, 3.0),  # angular step (deg)
    st.lists(st.floats(0.0, 16000.0), min_size=30, max_size=80),  # distances (mm)
    st.integers(0, 63),
)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(garbage=st.binary(max_size=300), sw=sweep)
def test_valid_nodes_after_garbage_are_recovered(garbage, sw):
    start, step, dists, quality = sw
    raw = [
        proto.encode_node(False, quality, (start + i * step) % 360.0, d)
        for i, d in enumerate(dists)
    ]
    want = [proto.decode_node(n) for n in raw]
    got = proto.ScanNodeParser().feed(garbage + b"".join(raw))
    # Re-lock happens within a few nodes; from then on every node comes back exactly.
    tail = len(want) - 12
    assert got[-tail:] == want[-tail:]


def _sweep(n: int = 180, step: float = 2.0) -> list[proto.ScanNode]:
    return [proto.ScanNode(i == 0, 30, i * step + 0.5, 1000.0 + i) for i in range(n)]


def test_rotation_assembler_splits_robustly():
    asm = proto.RotationAssembler()
    partial = [proto.ScanNode(False, 30, 310.5 + i, 1000.0) for i in range(50)]  # ends at 359.5
    r1 = _sweep()
    r1[40] = proto.ScanNode(True, 30, r1[40].angle_deg, 1000.0)  # stray S = 1 mid-sweep
    r2 = _sweep()
    bogus = proto.ScanNode(False, 30, 200.0, 55.0)  # out-of-order node (misaligned window)
    r3 = _sweep()
    r3[0] = proto.ScanNode(False, 30, r3[0].angle_deg, 1000.0)  # S node lost: wrap still splits
    r4 = _sweep()
    done = asm.push_many(partial + r1 + r2[:60] + [bogus] + r2[60:] + r3 + r4 + _sweep()[:1])
    assert done == [r1, r2, r3, r4]
    assert asm.nodes_rejected == 1


def test_rotation_assembler_survives_a_real_gap():
    asm = proto.RotationAssembler()
    r1 = _sweep()
    r2 = _sweep()
    gapped = r2[:50] + r2[70:]  # 40 degrees of nodes lost on the wire
    done = asm.push_many(_sweep()[-1:] + r1 + gapped + _sweep()[:1])
    assert done[0] == r1
    assert done[1] == r2[:50] + r2[72:]  # two nodes after the gap are spent re-believing


# ------------------------------------------------------------------ driver on the fake device
@pytest.fixture
def fakes():
    made = LidarRig()

    def make(room=ROOM, pose=(0.0, 0.0, 0.0), **kw):
        kw.setdefault("rotation_hz", 10.0)
        return made.fake(FakeRplidar(room, pose, **kw))

    make.sensors = made.sensors
    yield make
    made.close()


def lidar_world_pose(robot, mount):
    rx, ry, rt = robot
    mx, my, myaw = mount
    return (
        rx + math.cos(rt) * mx - math.sin(rt) * my,
        ry + math.sin(rt) * mx + math.cos(rt) * my,
        rt + myaw,
    )


def to_world(points: np.ndarray, robot) -> np.ndarray:
    rx, ry, rt = robot
    c, s = math.cos(rt), math.sin(rt)
    return np.column_stack(
        [rx + c * points[:, 0] - s * points[:, 1], ry + s * points[:, 0] + c * points[:, 1]]
    )


def test_scan_points_lie_on_the_room_walls_with_mounting_offset(fakes):
    robot = (0.4, 0.3, 0.5)
    mount = (0.10, -0.05, math.pi)  # mounted backwards, off-centre
    f = fakes(pose=lidar_world_pose(robot, mount))
    s = RplidarSensor(rplidar_fast_cfg(f, mount_x=mount[0], mount_y=mount[1], mount_yaw=mount[2]))
    fakes.sensors.append(s)
    s.start()
    scan = wait_scans(s, 2)
    assert scan.points.shape == (360, 2) and scan.points.dtype == np.float64
    world = to_world(scan.points, robot)
    err = np.array([ROOM.wall_distance(x, y) for x, y in world])
    assert err.max() < 0.01
    # Coverage: as seen from the lidar centre, every 10-degree sector has points.
    lx, ly, _ = lidar_world_pose(robot, mount)
    bearings = np.degrees(np.arctan2(world[:, 1] - ly, world[:, 0] - lx)) % 360.0
    assert len(np.unique((bearings // 10).astype(int))) == 36


def test_counter_clockwise_convention_in_asymmetric_room(fakes):
    f = fakes(pose=(0.0, 0.0, 0.0))
    s = RplidarSensor(rplidar_fast_cfg(f))
    fakes.sensors.append(s)
    s.start()
    pts = wait_scans(s, 2).points
    left = pts[(np.abs(pts[:, 0]) < 0.05) & (pts[:, 1] > 0)]
    right = pts[(np.abs(pts[:, 0]) < 0.05) & (pts[:, 1] < 0)]
    # Robot frame: y to the left. The far wall (2 m) is on the left, the near one (0.5 m) right.
    assert len(left) and len(right)
    assert np.allclose(left[:, 1], 2.0, atol=0.005)
    assert np.allclose(right[:, 1], -0.5, atol=0.005)
    ahead = pts[(np.abs(pts[:, 1]) < 0.05) & (pts[:, 0] > 0)]
    assert np.allclose(ahead[:, 0], 3.0, atol=0.005)


def test_no_return_is_omitted_and_range_filter_applies(fakes):
    # The device sees nothing beyond 2.5 m: the front wall (3 m) yields distance 0.
    f = fakes(device_max_range_m=2.5)
    s = RplidarSensor(rplidar_fast_cfg(f, min_range=0.6))
    fakes.sensors.append(s)
    s.start()
    pts = wait_scans(s, 2).points
    r = np.hypot(pts[:, 0], pts[:, 1])
    assert r.min() >= 0.6 and r.max() <= 2.5
    assert not np.any((np.abs(pts[:, 1]) < 0.3) & (pts[:, 0] > 0))  # front: no return
    assert not np.any((np.abs(pts[:, 0]) < 0.1) & (pts[:, 1] < 0))  # right wall 0.5 m < min_range
    assert np.any((np.abs(pts[:, 0]) < 0.1) & (pts[:, 1] > 0))


def test_corrupted_bytes_still_yield_correct_points(fakes):
    f = fakes(corrupt_rate=0.03, seed=7)
    s = RplidarSensor(rplidar_fast_cfg(f))
    fakes.sensors.append(s)
    s.start()
    wait_scans(s, 6)
    scans = []
    seen = s.latest()
    while len(scans) < 4:
        cur = s.latest()
        if cur is not seen:
            scans.append(cur)
            seen = cur
        time.sleep(0.005)
    assert f.corrupt_bytes_inserted > 30
    assert s.parser.bytes_skipped > 0
    for scan in scans:
        err = np.array([ROOM.wall_distance(x, y) for x, y in scan.points])
        good = err < 0.01
        # ~3 % of nodes are hit; each costs that node and rarely one bogus node.
        assert good.sum() >= 0.9 * 360
        assert (~good).sum() <= 0.03 * 360


def test_starts_on_a_lidar_left_streaming_and_sends_stop_first(fakes):
    f = fakes(streaming_at_start=True)
    time.sleep(0.1)  # the pty fills with nodes nobody reads
    s = RplidarSensor(rplidar_fast_cfg(f))
    fakes.sensors.append(s)
    s.start()
    assert f.commands()[:4] == [proto.CMD_STOP, proto.CMD_GET_INFO, proto.CMD_GET_HEALTH, 0x20]
    assert s.info is not None and s.info.serial == bytes(range(0x10, 0x20)).hex().upper()
    wait_scans(s, 2)


def test_refuses_to_run_on_error_health(fakes):
    f = fakes(health_status=proto.HEALTH_ERROR, health_code=0x8001)
    s = RplidarSensor(rplidar_fast_cfg(f))
    with pytest.raises(RplidarHealthError, match=r"health ERROR.*0x8001"):
        s.start()
    time.sleep(0.05)
    assert proto.CMD_SCAN not in f.commands()
    assert f.commands()[-1] == proto.CMD_STOP  # left stopped
    s.close()  # still safe


def test_warning_health_runs_and_logs(fakes, caplog):
    f = fakes(health_status=proto.HEALTH_WARNING, health_code=3)
    s = RplidarSensor(rplidar_fast_cfg(f))
    fakes.sensors.append(s)
    with caplog.at_level(logging.WARNING, logger="drivers.rplidar.driver"):
        s.start()
    assert "WARNING" in caplog.text
    wait_scans(s, 1)


def test_a2_motor_pwm_and_idempotent_close(fakes):
    f = fakes(model=0x28)
    s = RplidarSensor(rplidar_fast_cfg(f, model="a2", motor_pwm=660, scan_format="standard"))
    s.start()
    assert f.motor_pwm == 660
    assert f.commands().index(0xF0) < f.commands().index(proto.CMD_SCAN)
    wait_scans(s, 1)
    s.close()
    s.close()
    time.sleep(0.05)
    assert f.commands()[-2:] == [proto.CMD_STOP, 0xF0]
    assert f.motor_pwm == 0 and not f.scanning


def test_stalled_stream_is_restarted(fakes):
    f = fakes()
    s = RplidarSensor(rplidar_fast_cfg(f, stall_timeout_s=0.3))
    fakes.sensors.append(s)
    s.start()
    wait_scans(s, 2)
    f.mute = True  # the lidar goes quiet (e.g. a brown-out reset)
    time.sleep(0.5)
    n = s.scans_completed
    wait_scans(s, n + 2)
    assert s.restarts >= 1
    assert f.commands().count(proto.CMD_SCAN) >= 2


def test_unplugged_lidar_is_reopened_through_its_symlink(fakes, tmp_path):
    link = tmp_path / "rplidar"  # like a udev rule's /dev/rplidar
    first = fakes()
    link.symlink_to(first.port)
    s = RplidarSensor(rplidar_fast_cfg(first, port=str(link), reopen_period_s=0.1))
    fakes.sensors.append(s)
    s.start()
    wait_scans(s, 2)
    first.close()  # unplugged: reads fail with EIO
    wait_for_error = time.monotonic() + 2.0
    while not s.error and time.monotonic() < wait_for_error:
        time.sleep(0.01)
    assert "failed" in s.error
    stale = s.scans_completed
    second = fakes()  # plugged back in, new tty name
    link.unlink()
    link.symlink_to(second.port)
    wait_scans(s, stale + 2)
    assert s.error == "" and s.restarts >= 1
    assert proto.CMD_SCAN in second.commands()


def test_config_validation():
    RplidarConfig().validate()
    for kw, field in [
        ({"model": "a4"}, "model"),
        ({"scan_format": "ultra"}, "scan_format"),
        ({"motor_pwm": 2000}, "motor_pwm"),
        ({"max_range": 0.1}, "max_range"),
        ({"min_quality": 64}, "min_quality"),
        ({"mount_yaw": float("nan")}, "mount_yaw"),
    ]:
        with pytest.raises(ValueError, match=f"^{field}:"):
            RplidarConfig(**kw).validate()


# ------------------------------------------------------------------ probe
def test_probe_reports_identity_rate_and_points(fakes):
    f = fakes(rotation_hz=10.0)
    lines: list[str] = []
    assert probe_lidar(rplidar_fast_cfg(f), 0.8, out=lines.append) == 0
    text = "\n".join(lines)
    assert "model 0x18" in text and "firmware 1.29" in text and "hardware 7" in text
    assert "health good" in text
    rate = float(text.split("rate ")[1].split(" Hz")[0])
    # against the rate the fake really sent at (its own clock), not the nominal
    # 10 Hz: on a loaded machine the fake's writer thread itself runs late
    times = f.rotation_times
    sent = (len(times) - 1) / (times[-1] - times[0])
    assert abs(rate - sent) < 0.2 * sent, (rate, sent)
    assert "mean 360" in text


def test_probe_failures_have_one_line_reasons(fakes, tmp_path):
    lines: list[str] = []
    assert probe_lidar(RplidarConfig(port=str(tmp_path / "nope")), 0.2, out=lines.append) == 2
    assert len(lines) == 1 and "does not exist" in lines[0]
    lines.clear()
    bad = fakes(health_status=proto.HEALTH_ERROR)
    assert probe_lidar(rplidar_fast_cfg(bad), 0.2, out=lines.append) == 3
    assert len(lines) == 1 and "health ERROR" in lines[0]
    lines.clear()
    silent = fakes()
    silent.rotation_hz = 0.0  # motor never turns: descriptor but no nodes
    assert probe_lidar(rplidar_fast_cfg(silent), 0.3, out=lines.append) == 4
    assert lines[-1].startswith("FAIL: no full scan")


@given(
    n=st.integers(20, 720),
    start=st.integers(0, 719),
    lost=st.integers(0, 60),
)
def test_largest_gap_is_the_widest_run_of_lost_nodes(n: int, start: int, lost: int) -> None:
    """A whole sweep of n nodes has a gap of one spacing; losing ``lost``
    consecutive nodes (wrapping round 360) widens it to (lost + 1) spacings."""
    step = 360.0 / n
    sweep = [proto.ScanNode(i == 0, 30, i * step, 1000.0) for i in range(n)]
    lost = min(lost, n - 2)
    gone = {(start + k) % n for k in range(lost)}
    kept = [node for i, node in enumerate(sweep) if i not in gone]
    assert proto.largest_gap_deg(kept) == pytest.approx((lost + 1) * step, abs=1e-9)
    assert proto.largest_gap_deg(kept[:1]) == 360.0


def test_max_gap_deg_is_validated() -> None:
    for bad in (0.0, -1.0, 361.0, math.nan):
        with pytest.raises(ValueError, match="max_gap_deg"):
            RplidarConfig(max_gap_deg=bad).validate()


# ------------------------------------------------------------------ base-class contract
def test_a_missing_port_is_an_init_error_and_leaves_the_sensor_closed(tmp_path):
    s = RplidarSensor(RplidarConfig(port=str(tmp_path / "nope")))
    with pytest.raises(DriverInitError, match="cannot open RPLIDAR port"):
        s.start()
    assert s.closed and not s.started and s.latest() is None
    s.close()  # still safe


def test_a_silent_device_is_an_init_error_caused_by_a_timeout():
    """A port with nothing behind it: the handshake times out (twice: GET_INFO is
    retried once), start() raises DriverInitError with the timeout as its cause."""
    master, slave = os.openpty()
    try:
        cfg = RplidarConfig(port=os.ttyname(slave), stop_settle_s=0.0, response_timeout_s=0.15)
        s = RplidarSensor(cfg)
        with pytest.raises(DriverInitError, match="timeout") as info:
            s.start()
        assert isinstance(info.value.__cause__, DriverTimeoutError)
        assert s.closed
    finally:
        os.close(master)
        os.close(slave)


def test_health_error_is_a_kind_of_init_error():
    assert issubclass(RplidarHealthError, DriverInitError)


def test_with_statement_scans_then_stops_the_lidar(fakes):
    f = fakes()
    with RplidarSensor(rplidar_fast_cfg(f)) as s:
        assert wait_scans(s, 1) is not None
    assert s.closed
    deadline = time.monotonic() + 1.0
    while f.commands()[-1] != proto.CMD_STOP and time.monotonic() < deadline:
        time.sleep(0.01)
    assert f.commands()[-1] == proto.CMD_STOP


def test_config_errors_name_their_field():
    with pytest.raises(DriverConfigError) as info:
        RplidarConfig(min_quality=64).validate()
    assert (info.value.field, info.value.reason) == ("min_quality", "64 outside 0..63")
