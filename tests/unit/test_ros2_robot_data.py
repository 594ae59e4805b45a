"""The agent's odometry/scan publication (agent/link/robot_data.py) and platoon-ros2's
LaserScan from raw rays: layouts round-trip, malformed payloads are refused, the rays
are the driver's nodes (nothing resampled, nothing dropped), and the rates hold."""

from __future__ import annotations

import functools
import itertools
import json
import math
import threading
from typing import Any

import numpy as np
import pytest
import zenoh
from zenoh.ext import UInt8, UInt64, z_serialize

from agent.core.keys import FleetKeys
from agent.link.link import LinkConfig
from agent.link.robot_data import (
    KIND_POINTS,
    KIND_RAYS,
    OdomMsg,
    RobotDataPublisher,
    ScanMsg,
    decode_odom,
    decode_scan,
    scan_msg,
)
from agent.ros2.node import laser_scan_from_rays
from drivers.base import Odometry, Scan
from drivers.ros2 import cdr
from drivers.rplidar.driver import RplidarConfig
from drivers.rplidar.protocol import ScanNode
from drivers.scan_config import body_points, sensor_rays
from tests.support import free_port, wait_until

rosbags = pytest.importorskip("rosbags.typesys")
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)


def _rotation() -> list[ScanNode]:
    """A clockwise sweep with a no-echo node, a too-near node and a weak one."""
    nodes = [ScanNode(i == 0, 40, (i + 0.25) * 1.0, 1000.0 + 10.0 * i) for i in range(360)]
    nodes[5] = ScanNode(False, 40, 5.25, 0.0)  # no echo
    nodes[6] = ScanNode(False, 40, 6.25, 100.0)  # under min_range 0.15 m
    nodes[7] = ScanNode(False, 0, 7.25, 1500.0)  # quality 0 < min_quality
    return nodes


def _cfg() -> RplidarConfig:
    return RplidarConfig(
        port="/dev/null", mount_x=0.1, mount_y=-0.02, mount_yaw=0.3, min_quality=10
    )


def test_rays_keep_every_node_and_agree_with_the_points() -> None:
    cfg, nodes = _cfg(), _rotation()
    rays = sensor_rays(nodes, cfg, cfg.min_quality, clockwise=True)
    assert len(rays.angles) == len(rays.ranges) == len(nodes)
    assert rays.mount == (0.1, -0.02, 0.3)
    assert np.isinf(rays.ranges[[5, 6, 7]]).all()
    ok = np.isfinite(rays.ranges)
    # the same returns, put at the mount: exactly body_points' points (float32 rounding)
    a = rays.angles[ok].astype(np.float64) + cfg.mount_yaw
    r = rays.ranges[ok].astype(np.float64)
    pts = np.column_stack([cfg.mount_x + r * np.cos(a), cfg.mount_y + r * np.sin(a)])
    np.testing.assert_allclose(pts, body_points(nodes, cfg, cfg.min_quality, True), atol=1e-5)
    # clockwise device degrees -> counter-clockwise sensor radians, nothing else
    np.testing.assert_allclose(rays.angles[10], -math.radians(10.25), rtol=1e-6)


def test_layouts_are_zenoh_serialisation_round_trip_and_refuse_malformed() -> None:
    o = OdomMsg("amigo2", 3, 12.5, 1.0, -2.0, 0.5, 0.2, -0.1)
    assert decode_odom(o.encode()) == o
    # the documented tuples, byte for byte as zenoh-ext writes them (a Rust/C peer's view)
    tup = (UInt8(1), "amigo2", UInt64(3), 12.5, 1.0, -2.0, 0.5, 0.2, -0.1)
    assert o.encode() == z_serialize(tup).to_bytes()
    data = np.array([[0.5, 2.0], [-0.5, np.inf]], dtype="<f4")
    sm = ScanMsg("amigo2", 9, 1.5, KIND_RAYS, (0.1, 0.0, -0.3), data)
    tup2 = (UInt8(1), "amigo2", UInt64(9), 1.5, UInt8(1), 0.1, 0.0, -0.3, data.tobytes())
    assert sm.encode() == z_serialize(tup2).to_bytes()
    cfg = _cfg()
    rays = sensor_rays(_rotation(), cfg, cfg.min_quality, clockwise=True)
    m = scan_msg("amigo2", 7, Scan(4.0, np.zeros((0, 2)), rays))
    back = decode_scan(m.encode())
    assert back is not None and back.kind == KIND_RAYS and back.mount == rays.mount
    np.testing.assert_array_equal(back.data[:, 1], rays.ranges)
    pts = scan_msg("amigo2", 8, Scan(4.0, np.array([[1.0, 2.0], [3.0, -1.0]])))
    back = decode_scan(pts.encode())
    assert back is not None and back.kind == KIND_POINTS
    np.testing.assert_array_equal(back.data, [[1.0, 2.0], [3.0, -1.0]])
    good = o.encode()
    nan = OdomMsg("amigo2", 3, 12.5, math.nan, 0.0, 0.0, 0.0, 0.0).encode()
    for bad in (good[:-1], good + b"\x00", b"\x02" + good[1:], nan, b"", "text"):
        assert decode_odom(bad) is None  # type: ignore[arg-type]
    s = m.encode()
    for bad in (s[:-3], s + b"\x00", b"\x09" + s[1:]):
        assert decode_scan(bad) is None


def test_laser_scan_from_rays_is_the_sweep_unresampled() -> None:
    """platoon-ros2's LaserScan (rosbags-decoded): the ranges are the driver's, in order
    of increasing angle, on the grid from the first node's angle to the last's."""
    cfg = _cfg()
    rays = sensor_rays(_rotation(), cfg, cfg.min_quality, clockwise=True)
    data = np.column_stack([rays.angles, rays.ranges]).astype(np.float32)
    payload = laser_scan_from_rays(cdr.Stamp(1, 2), "lab/amigo2/laser", data, 0.15, 12.0)
    m = TS.deserialize_cdr(payload, "sensor_msgs/msg/LaserScan")
    np.testing.assert_array_equal(m.ranges, rays.ranges[::-1])  # clockwise: reversed
    assert m.angle_min == pytest.approx(float(rays.angles[-1]), abs=1e-6)
    assert m.angle_max == pytest.approx(float(rays.angles[0]), abs=1e-6)
    grid = m.angle_min + m.angle_increment * np.arange(len(m.ranges))
    np.testing.assert_allclose(grid, rays.angles[::-1], atol=1e-5)


def _pair() -> tuple[zenoh.Session, zenoh.Session]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = []
    for listen, connect in (([ep], []), ([], [ep])):
        zc = zenoh.Config()
        zc.insert_json5("mode", '"peer"')
        zc.insert_json5("listen/endpoints", json.dumps(listen))
        zc.insert_json5("connect/endpoints", json.dumps(connect))
        zc.insert_json5("scouting/multicast/enabled", "false")
        out.append(zenoh.open(zc))
    return out[0], out[1]


def _matched(pub: Any) -> bool:
    return bool(pub.matching_status.matching)


def test_publisher_rates_new_scans_only_and_off() -> None:
    a, b = _pair()
    keys = FleetKeys("lab")
    got: dict[str, list] = {"odom": [], "scan": []}
    lock = threading.Lock()

    def rec(kind, decode):
        def cb(sample: zenoh.Sample) -> None:
            with lock:
                got[kind].append(decode(sample.payload.to_bytes()))

        return cb

    subs = [
        b.declare_subscriber(keys.odom("r1"), rec("odom", decode_odom)),
        b.declare_subscriber(keys.scan("r1"), rec("scan", decode_scan)),
    ]
    pub = RobotDataPublisher(a, keys, "r1", odom_hz=10.0, scan_hz=5.0)
    off = RobotDataPublisher(a, FleetKeys("lab"), "r2", odom_hz=0.0, scan_hz=0.0)
    try:
        for p in pub._pubs:
            wait_until(functools.partial(_matched, p), 10)
        scan = Scan(0.0, np.array([[1.0, 0.0]]))
        for k in range(100):  # 1 s of a 100 Hz loop; the scan changes every 10th tick
            t = k * 0.01
            if k % 10 == 0:
                scan = Scan(t, np.array([[1.0 + t, 0.0]]))
            odo = Odometry(t, t, 0.0, 0.0, 0.1, 0.0)
            pub.publish(t, odo, scan)
            off.publish(t, odo, scan)
            wait_until(pub.idle, 5)  # a loop's tick period: the sender keeps up
        assert pub.sent == {"odom": 10, "scan": 5} and pub.errors == 0
        assert pub.superseded == 0
        assert off.sent == {"odom": 0, "scan": 0}
        wait_until(lambda: len(got["odom"]) >= 10 and len(got["scan"]) >= 5, 10)
        with lock:
            stamps = [m.stamp for m in got["odom"]]
            assert [m.seq for m in got["odom"]] == list(range(1, 11))
            assert all(t1 - t0 >= 0.1 - 1e-6 for t0, t1 in itertools.pairwise(stamps))
            assert [m.seq for m in got["scan"]] == list(range(1, 6))
            assert len({m.stamp for m in got["scan"]}) == 5  # each a new scan
        pub.close()
        pub.publish(5.0, Odometry(5.0, 0, 0, 0, 0, 0), None)  # after close: a no-op
        assert pub.errors == 0
    finally:
        pub.close()
        off.close()
        for s in subs:
            s.undeclare()
        b.close()
        a.close()


def test_link_config_checks_the_rates() -> None:
    LinkConfig(listen=["tcp/127.0.0.1:7447"], odom_hz=0.0, scan_hz=100.0).validate()
    for bad in ({"odom_hz": -1.0}, {"scan_hz": math.inf}, {"odom_hz": 101.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LinkConfig(listen=["tcp/127.0.0.1:7447"], **bad).validate()  # type: ignore[arg-type]


def test_node_attachment_is_rmw_zenohs() -> None:
    """platoon-ros2 joins the attachment from a packed (seq, stamp) and a constant GID
    tail; that must stay byte-identical to rmw.encode_attachment (golden-tested)."""
    from agent.ros2.node import _SEQ_STAMP
    from drivers.ros2.rmw import encode_attachment

    gid = bytes(range(16))
    tail = encode_attachment(0, 0, gid)[16:]
    for seq, ns in ((1, 0), (42, 1_765_000_000_123_456_789), (2**62, 7)):
        assert _SEQ_STAMP.pack(seq, ns) + tail == encode_attachment(seq, ns, gid)


def test_scan_binning_keeps_the_nearest_return_per_bin() -> None:
    from agent.ros2.node import bin_nearest

    rng = np.random.default_rng(4)
    idx = rng.integers(0, 50, 400)
    r = rng.uniform(0.2, 8.0, 400).astype(np.float32)
    got = bin_nearest(idx, r, np.full(50, np.inf, dtype=np.float32))
    want = np.full(50, np.inf, dtype=np.float32)
    np.minimum.at(want, idx, r)
    np.testing.assert_array_equal(got, want)
