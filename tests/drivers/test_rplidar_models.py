"""RPLIDAR models and scan formats: the model table, GET_INFO model check, and the
express (0x82) and dense (0x85) capsule formats, parsed from a fake device on a
pty (with corrupted bytes) into points on the room's walls, and fuzzed."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.rplidar import protocol as proto
from drivers.rplidar.driver import RplidarConfig, RplidarModelError, RplidarSensor
from tests.fakes.fake_rplidar import FakeRplidar, RectRoom
from tests.fakes.fast_configs import rplidar_fast_cfg
from tests.fakes.lidar_rig import LidarRig, feed_in_pieces

ROOM = RectRoom(-2.0, -0.5, 3.0, 2.0)

# GET_INFO model bytes: A1 0x18 and S1 97 (0x61) as printed by real devices;
# the others are major << 4 (the SDK compares the major nibble only).
MODEL_BYTE = {
    "a1": 0x18,
    "a2m8": 0x28,
    "a2m12": 0x2C,
    "a3": 0x31,
    "c1": 0x41,
    "s1": 0x61,
    "s2": 0x71,
}


def test_model_table():
    m = proto.RPLIDAR_MODELS
    assert set(MODEL_BYTE) <= set(m)
    assert [m[k].baud for k in ("a1", "a2m8", "a2m12", "a3", "c1", "s1", "s2")] == [
        115200,
        115200,
        256000,
        256000,
        460800,
        256000,
        1000000,
    ]
    assert (m["s1"].scan_format, m["s2"].scan_format) == ("dense", "dense")
    assert (m["a2m8"].scan_format, m["a1"].scan_format, m["c1"].scan_format) == (
        "express",
        "standard",
        "standard",
    )
    assert m["a2"] is m["a2m8"]
    for k, byte in MODEL_BYTE.items():
        assert m[k].major == byte >> 4
        # bytes per second of the mode's format fit the baud rate (10 bits per byte)
        per_sample = {"standard": 5, "express": 84 / 32, "dense": 84 / 40}[m[k].scan_format]
        assert m[k].sample_hz * per_sample * 10 < m[k].baud, k
    assert RplidarConfig(model="s2").effective_baud == 1000000
    assert RplidarConfig(model="s2", baud=115200).effective_baud == 115200


# ------------------------------------------------------------------ capsule bytes
def _express_pair(start_a: float, start_b: float, dists, offs):
    a = proto.encode_capsule(start_a, False, proto.encode_express_body(dists, offs))
    b = proto.encode_capsule(start_b, False, proto.encode_express_body([0] * 32, [0] * 32))
    return a, b


def test_express_capsule_layout_and_decode():
    dists = [1000 + 10 * i for i in range(32)]
    offs = [i % 64 for i in range(32)]
    a, b = _express_pair(10.0, 14.0, dists, offs)
    assert len(a) == proto.CAPSULE_LEN and a[0] >> 4 == 0xA and a[1] >> 4 == 0x5
    assert (a[0] & 0xF) | ((a[1] & 0xF) << 4) == proto.capsule_checksum(a)
    assert int.from_bytes(a[2:4], "little") == 10 * 64  # q6, S clear
    # cabin 0: d1 = 1000 mm << 2 | offset bits 5..4
    assert int.from_bytes(a[4:6], "little") == (1000 << 2) | (offs[0] >> 4)
    nodes = proto.decode_capsule_pair(a, b, dense=False)
    assert len(nodes) == 32
    assert [n.distance_mm for n in nodes] == dists
    for j, n in enumerate(nodes):
        assert n.angle_deg == pytest.approx((10.0 + j * 4.0 / 32 - offs[j] / 8.0) % 360, abs=0.02)


def test_dense_capsule_decode_across_zero():
    dists = list(range(500, 540))
    a = proto.encode_capsule(358.0, False, proto.encode_dense_body(dists))
    b = proto.encode_capsule(2.0, False, proto.encode_dense_body([0] * 40))
    nodes = proto.decode_capsule_pair(a, b, dense=True)
    assert [n.distance_mm for n in nodes] == dists
    angles = np.unwrap(np.radians([n.angle_deg for n in nodes]))
    assert np.allclose(np.degrees(np.diff(angles)), 0.1, atol=0.01)
    starts = [n for n in nodes if n.start]  # the SDK flags the sample at the 0-degree crossing
    assert len(starts) == 1 and min(starts[0].angle_deg, 360 - starts[0].angle_deg) < 0.2


def _dense_stream(n: int, start: float = 0.0, span: float = 4.0) -> list[bytes]:
    return [
        proto.encode_capsule(
            (start + k * span) % 360, False, proto.encode_dense_body([1000 + k] * 40)
        )
        for k in range(n)
    ]


def test_capsule_parser_resyncs_and_never_stretches_across_a_lost_capsule():
    caps = _dense_stream(7)
    p = proto.CapsuleParser(dense=True)
    stream = b"\xa5\x5a\x00" + caps[0] + caps[1] + caps[2] + b"\x13" + caps[3] + caps[4]
    nodes = p.feed(stream + caps[6])  # capsule 5 lost whole: no byte skipped before 6
    dists = sorted({n.distance_mm for n in nodes})
    # (0,1), (1,2), (3,4) decode; 2 is dropped (a skipped byte after it, successor
    # unknown), 4 is dropped (its successor 6 spans two capsules' angle).
    assert dists == [1000, 1001, 1003]
    assert p.bytes_skipped == 4 and p.capsules_dropped == 1


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.binary(max_size=900),
    cuts=st.lists(st.integers(0, 900), max_size=8),
    dense=st.booleans(),
)
def test_capsule_parser_never_raises_and_chunking_does_not_matter(data, cuts, dense):
    whole = proto.CapsuleParser(dense).feed(data)
    assert feed_in_pieces(proto.CapsuleParser(dense), data, cuts) == whole


@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    garbage=st.lists(st.binary(max_size=90), min_size=8, max_size=8),
    dense=st.booleans(),
)
def test_valid_capsule_pairs_after_garbage_decode_exactly(garbage, dense):
    # Each group of two consecutive capsules, preceded by garbage: the first of the
    # pair is always decoded, with the right distances; no node comes from garbage.
    body = proto.encode_dense_body if dense else (lambda d: proto.encode_express_body(d, [0] * 32))
    n = 40 if dense else 32
    data = b""
    for k, g in enumerate(garbage):
        a = proto.encode_capsule(k * 20.0, False, body([1000 + k] * n))
        b = proto.encode_capsule(k * 20.0 + 4.0, False, body([5000 + k] * n))
        data += g + a + b
    nodes = proto.CapsuleParser(dense).feed(data)
    dists = {n.distance_mm for n in nodes}
    assert {1000.0 + k for k in range(8)} <= dists
    assert dists <= {1000.0 + k for k in range(8)} | {5000.0 + k for k in range(8)}


# ------------------------------------------------------------------ fake device
@pytest.fixture
def rig():
    made = LidarRig()

    def make(model: str, fake_kw=None, **cfg_kw):
        kw = dict(rotation_hz=10.0, model=MODEL_BYTE[model])
        kw.update(fake_kw or {})
        f = made.fake(FakeRplidar(ROOM, (0.0, 0.0, 0.0), **kw))
        s = made.sensor(RplidarSensor(rplidar_fast_cfg(f, model=model, **cfg_kw)))
        return f, s

    yield make
    made.close()


def wait_new_scans(s, k: int, timeout: float = 4.0):
    out, seen = [], s.latest()
    end = time.monotonic() + timeout
    while len(out) < k:
        assert time.monotonic() < end, f"{len(out)} scans only"
        cur = s.latest()
        if cur is not None and cur is not seen:
            out.append(cur)
            seen = cur
        time.sleep(0.005)
    return out


def wall_err(points):
    return np.array([ROOM.wall_distance(x, y) for x, y in points])


@pytest.mark.parametrize(
    ("model", "fmt", "npr"),
    [("a2m8", "express", 400), ("s2", "dense", 800), ("s1", "dense", 920), ("c1", "standard", 500)],
)
def test_each_scan_format_from_the_fake_device_with_corruption(rig, model, fmt, npr):
    f, s = rig(
        model,
        fake_kw={"nodes_per_rotation": npr, "scan_format": fmt, "corrupt_rate": 0.02, "seed": 5},
    )
    s.start()
    assert s.cfg.effective_format == fmt
    if fmt == "standard":
        assert proto.CMD_SCAN in f.commands()
    else:
        assert f.express_modes == [proto.RPLIDAR_MODELS[model].scan_mode_id]
    scans = wait_new_scans(s, 4)
    assert f.corrupt_bytes_inserted > 0
    for scan in scans:
        err = wall_err(scan.points)
        if fmt == "standard":
            # 5-byte nodes have only two check bits: an inserted byte can rarely
            # pass as one bogus node (tests/drivers/test_rplidar.py bounds it).
            assert (err >= 0.01).sum() <= 0.03 * npr
        else:  # capsules carry a checksum: no phantom point at all
            assert err.max() < 0.01, f"phantom point {err.max():.3f} m off the walls"
        assert (err < 0.01).sum() >= 0.85 * npr
    # counter-clockwise body frame: far wall (2 m) left, near (0.5 m) right
    pts = scans[-1].points
    left = pts[(np.abs(pts[:, 0]) < 0.05) & (pts[:, 1] > 0)]
    right = pts[(np.abs(pts[:, 0]) < 0.05) & (pts[:, 1] < 0)]
    assert np.allclose(left[:, 1], 2.0, atol=0.01) and np.allclose(right[:, 1], -0.5, atol=0.01)
    assert s.parser.bytes_skipped > 0


def test_configured_model_disagreeing_with_get_info_is_refused(rig):
    f, s = rig("c1", fake_kw={"model": 0x18})
    with pytest.raises(RplidarModelError, match=r"'c1'.*model 0x18 \(major 1: a1\)"):
        s.start()
    assert s.closed
    assert proto.CMD_SCAN not in f.commands()  # refused before scanning


def test_model_check_can_be_switched_off(rig):
    _, s = rig("c1", fake_kw={"model": 0x18}, check_model=False)
    s.start()
    wait_new_scans(s, 1)


def test_self_spinning_models_send_no_motor_command(rig):
    f, s = rig("s2", fake_kw={"scan_format": "dense", "nodes_per_rotation": 800})
    s.start()
    wait_new_scans(s, 1)
    assert proto.CMD_SET_MOTOR_PWM not in f.commands()


def test_dense_mounting_yaw(rig):
    mount = (0.0, 0.0, math.pi / 2)
    f, s = rig(
        "s2", fake_kw={"scan_format": "dense", "nodes_per_rotation": 800}, mount_yaw=mount[2]
    )
    f.pose = (0.0, 0.0, math.pi / 2)
    s.start()
    for scan in wait_new_scans(s, 2):
        assert wall_err(scan.points).max() < 0.01


@settings(max_examples=200, deadline=None, derandomize=True)
@given(data=st.binary(max_size=3000), dense=st.booleans())
def test_random_bytes_yield_no_capsule_rotation(data, dense):
    """No motion from bad input: garbage never becomes a rotation of points."""
    nodes = proto.CapsuleParser(dense).feed(data)
    assert proto.RotationAssembler().push_many(nodes) == []
