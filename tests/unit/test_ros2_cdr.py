"""Golden: our CDR encoders against rosbags' serialisation of the same ROS 2 messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.ros2 import cdr

rosbags = pytest.importorskip("rosbags.typesys")
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)
T = TS.types

STAMP = cdr.Stamp(1_765_000_000, 123_456_789)


def _ser(msg, typename: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, typename))


def _header(frame: str):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=STAMP.sec, nanosec=STAMP.nanosec),
        frame_id=frame,
    )


def _vec(x=0.0, y=0.0, z=0.0):
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _quat(theta: float):
    x, y, z, w = cdr.yaw_quaternion(theta)
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def test_stamp_from_epoch_splits_seconds_and_nanoseconds() -> None:
    assert cdr.Stamp.from_epoch(1.5) == cdr.Stamp(1, 500_000_000)
    assert cdr.Stamp.from_epoch(1765000000.123456789).sec == 1765000000


@pytest.mark.parametrize("v", [0.0, 0.37, -1.0e300])
def test_float64_bool_string_match_rosbags(v: float) -> None:
    assert cdr.encode_float64(v) == _ser(T["std_msgs/msg/Float64"](data=v), "std_msgs/msg/Float64")
    for b in (True, False):
        assert cdr.encode_bool(b) == _ser(T["std_msgs/msg/Bool"](data=b), "std_msgs/msg/Bool")
    for s in ("", "hello", "ünï"):
        assert cdr.encode_string(s) == _ser(T["std_msgs/msg/String"](data=s), "std_msgs/msg/String")


def test_twist_matches_rosbags_and_decodes_back() -> None:
    ros = T["geometry_msgs/msg/Twist"](linear=_vec(0.3), angular=_vec(z=-0.2))
    ours = cdr.encode_twist(0.3, -0.2)
    assert ours == _ser(ros, "geometry_msgs/msg/Twist")
    assert cdr.decode_twist(ours) == (0.3, 0.0, 0.0, 0.0, 0.0, -0.2)
    # rosbags' big-endian CDR decodes too; garbage, NaN and truncations do not
    be = bytes(TS.serialize_cdr(ros, "geometry_msgs/msg/Twist", little_endian=False))
    assert cdr.decode_twist(be) == (0.3, 0.0, 0.0, 0.0, 0.0, -0.2)
    nan = cdr.encode_twist(math.nan, 0.0)
    assert cdr.decode_twist(nan) is None
    assert cdr.decode_twist(ours[:-1]) is None
    assert cdr.decode_twist(ours + b"\x01") is None
    assert cdr.decode_twist(b"") is None
    assert cdr.decode_bool(cdr.encode_bool(True)) is True
    assert cdr.decode_bool(cdr.encode_bool(False)) is False
    assert cdr.decode_bool(b"\x00\x01\x00\x00\x02") is None


def test_point_stamped_matches_rosbags() -> None:
    ros = T["geometry_msgs/msg/PointStamped"](
        header=_header("sim/f1/base_link"), point=T["geometry_msgs/msg/Point"](x=1.2, y=-0.1, z=0.0)
    )
    ours = cdr.encode_point_stamped(STAMP, "sim/f1/base_link", 1.2, -0.1, 0.0)
    assert ours == _ser(ros, "geometry_msgs/msg/PointStamped")


@pytest.mark.parametrize("n", [0, 1, 360])
def test_laser_scan_matches_rosbags(n: int) -> None:
    rng = np.random.default_rng(n)
    ranges = rng.uniform(0.1, 8.0, n).astype(np.float32)
    if n:
        ranges[0] = np.inf
    inc = 2 * math.pi / max(n, 1)
    ros = T["sensor_msgs/msg/LaserScan"](
        header=_header("sim/f1/laser"),
        angle_min=-math.pi,
        angle_max=math.pi - inc,
        angle_increment=inc,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.05,
        range_max=12.0,
        ranges=ranges,
        intensities=np.zeros(0, dtype=np.float32),
    )
    ours = cdr.encode_laser_scan(
        STAMP, "sim/f1/laser", -math.pi, math.pi - inc, inc, 0.0, 0.1, 0.05, 12.0, ranges
    )
    assert ours == _ser(ros, "sensor_msgs/msg/LaserScan")


def test_odometry_and_tf_match_rosbags() -> None:
    x, y, th, u, w = 1.0, -2.5, 0.7, 0.4, -0.3
    zeros = np.zeros(36, dtype=np.float64)
    ros = T["nav_msgs/msg/Odometry"](
        header=_header("sim/f1/odom"),
        child_frame_id="sim/f1/base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=_quat(th)
            ),
            covariance=zeros,
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vec(u), angular=_vec(z=w)),
            covariance=zeros,
        ),
    )
    ours = cdr.encode_odometry(STAMP, "sim/f1/odom", "sim/f1/base_link", x, y, th, u, w)
    assert ours == _ser(ros, "nav_msgs/msg/Odometry")
    ts = T["geometry_msgs/msg/TransformStamped"](
        header=_header("sim/f1/odom"),
        child_frame_id="sim/f1/base_link",
        transform=T["geometry_msgs/msg/Transform"](translation=_vec(x, y), rotation=_quat(th)),
    )
    tf = cdr.encode_tf([cdr.Transform(STAMP, "sim/f1/odom", "sim/f1/base_link", x, y, th)] * 2)
    assert tf == _ser(T["tf2_msgs/msg/TFMessage"](transforms=[ts, ts]), "tf2_msgs/msg/TFMessage")


def test_diagnostic_array_matches_rosbags() -> None:
    values = (("mode", "follow"), ("q_out", "0.8"))
    ours = cdr.encode_diagnostic_array(
        STAMP,
        "",
        [cdr.DiagStatus(1, "sim/f1", "scan stale", "f1", values), cdr.DiagStatus(0, "a", "", "")],
    )
    KV = T["diagnostic_msgs/msg/KeyValue"]
    DS = T["diagnostic_msgs/msg/DiagnosticStatus"]
    ros = T["diagnostic_msgs/msg/DiagnosticArray"](
        header=_header(""),
        status=[
            DS(
                level=1,
                name="sim/f1",
                message="scan stale",
                hardware_id="f1",
                values=[KV(key=k, value=v) for k, v in values],
            ),
            DS(level=0, name="a", message="", hardware_id="", values=[]),
        ],
    )
    assert ours == _ser(ros, "diagnostic_msgs/msg/DiagnosticArray")


def test_odometry_and_tf_templates_are_the_generic_encoders_bytes() -> None:
    """platoon-ros2 packs odometry and /tf into a layout built once per robot; the bytes
    must stay those of encode_odometry / encode_tf (golden-tested against rosbags)."""
    odo = cdr.OdometryTemplate("lab/amigo2/odom", "lab/amigo2/base_link")
    tf = cdr.TfTemplate("lab/amigo2/odom", "lab/amigo2/base_link")
    for frame in ("o", "odom_", "a/b/c/odom"):  # string lengths move the padding
        assert cdr.OdometryTemplate(frame, "b").encode(cdr.Stamp(1, 2), 1, 2, 3, 4, 5) == (
            cdr.encode_odometry(cdr.Stamp(1, 2), frame, "b", 1, 2, 3, 4, 5)
        )
    for st, x, y, th, u, w in (
        (cdr.Stamp(0, 0), 0.0, 0.0, 0.0, 0.0, 0.0),
        (cdr.Stamp(1_765_000_000, 999_999_999), 1.5, -2.25, 3.0, 0.3, -0.5),
        (cdr.Stamp(7, 5), -1e3, 1e-9, -3.14159, -0.2, 0.56),
    ):
        want = cdr.encode_odometry(st, "lab/amigo2/odom", "lab/amigo2/base_link", x, y, th, u, w)
        assert odo.encode(st, x, y, th, u, w) == want
        t = cdr.Transform(st, "lab/amigo2/odom", "lab/amigo2/base_link", x, y, th)
        assert tf.encode(st, x, y, th) == cdr.encode_tf([t])
