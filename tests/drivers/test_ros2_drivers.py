"""ros2_twist / ros2_scan against a fake ROS 2 base: a zenoh-python session that speaks
rmw_zenoh's keys (attachment on every sample), CDR by rosbags."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest
import zenoh

from drivers.registry import driver_class
from drivers.ros2 import rmw
from drivers.ros2.driver import Ros2ScanConfig, Ros2TwistConfig
from tests.support import free_port, wait_until

rosbags = pytest.importorskip("rosbags.typesys")
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)
T = TS.types


class FakeBase:
    """The ROS 2 side: publishes odom and scan under /tb1, hears cmd_vel."""

    def __init__(self) -> None:
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        zc = zenoh.Config()
        zc.insert_json5("mode", '"peer"')
        zc.insert_json5("listen/endpoints", json.dumps([self.ep]))
        zc.insert_json5("scouting/multicast/enabled", "false")
        self.s = zenoh.open(zc)
        self.twists: list = []
        self.atts: list = []
        self.lock = threading.Lock()

        def on_twist(sample: zenoh.Sample) -> None:
            with self.lock:
                self.atts.append(rmw.decode_attachment(sample.attachment.to_bytes()))
                self.twists.append(
                    TS.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/Twist")
                )

        self.sub = self.s.declare_subscriber(
            rmw.data_key_any_hash("/tb1/cmd_vel", "geometry_msgs/msg/Twist"), on_twist
        )
        self.odom = self.s.declare_publisher(
            rmw.data_key("rmw_zenoh", "/tb1/odom", "nav_msgs/msg/Odometry")
        )
        self.scan = self.s.declare_publisher(
            rmw.data_key("rmw_zenoh", "/tb1/scan", "sensor_msgs/msg/LaserScan")
        )
        self.seq = 0

    def _att(self) -> bytes:
        self.seq += 1
        return rmw.encode_attachment(self.seq, time.time_ns(), b"\x07" * 16)

    def put_odom(self, x: float, y: float, th: float, u: float, w: float) -> None:
        from drivers.ros2 import cdr

        st = cdr.Stamp.from_epoch(time.time())
        self.odom.put(
            cdr.encode_odometry(st, "odom", "base_link", x, y, th, u, w), attachment=self._att()
        )

    def put_scan(self, ranges: list[float]) -> None:
        from drivers.ros2 import cdr

        st = cdr.Stamp.from_epoch(time.time())
        inc = 2 * math.pi / len(ranges)
        payload = cdr.encode_laser_scan(
            st, "laser", 0.0, 2 * math.pi - inc, inc, 0.0, 0.1, 0.15, 12.0, np.array(ranges)
        )
        self.scan.put(payload, attachment=self._att())
        self.scan.put(payload)  # no attachment: a rmw_zenoh subscriber drops it

    def close(self) -> None:
        self.sub.undeclare()
        self.odom.undeclare()
        self.scan.undeclare()
        self.s.close()


@pytest.fixture
def base():
    b = FakeBase()
    try:
        yield b
    finally:
        b.close()


def test_registry_names_the_ros2_drivers() -> None:
    assert driver_class("motor", "ros2_twist").config_type is Ros2TwistConfig
    assert driver_class("lidar", "ros2_scan").config_type is Ros2ScanConfig
    with pytest.raises(ValueError, match="convention"):
        Ros2TwistConfig(convention="dds").validate()


def test_twist_motor_publishes_cmd_vel_and_reads_odom(base) -> None:
    cls = driver_class("motor", "ros2_twist")
    m = cls(Ros2TwistConfig(connect=[base.ep], namespace="/tb1", timeout_s=0.3))
    with m:
        assert m.status().connected is False  # no odometry yet
        wait_until(lambda: base.odom.matching_status.matching, 10)
        wait_until(lambda: m._put is not None, 5)
        time.sleep(0.3)
        base.put_odom(1.0, 2.0, 0.5, 0.2, -0.1)
        wait_until(lambda: m.odometry() is not None, 5)
        o = m.odometry()
        assert (o.x, o.y, o.u, o.omega) == (1.0, 2.0, 0.2, -0.1)
        assert abs(o.theta - 0.5) < 1e-12
        assert m.status().connected
        m.command(0.25, 0.3)
        m.command(math.nan, 0.3)  # never forwarded as NaN: zero
        wait_until(lambda: len(base.twists) >= 2, 5)
        time.sleep(0.4)
        assert m.status().connected is False  # odometry went stale
    with base.lock:
        got = [(t.linear.x, t.angular.z) for t in base.twists]
        seqs = [a.seq for a in base.atts]
    assert got[:2] == [(0.25, 0.3), (0.0, 0.0)]
    assert got[-1] == (0.0, 0.0)  # close() sends zero
    assert seqs == list(range(1, len(seqs) + 1))


def test_scan_sensor_keeps_raw_returns_as_points(base) -> None:
    cls = driver_class("lidar", "ros2_scan")
    s = cls(Ros2ScanConfig(connect=[base.ep], namespace="/tb1", mount_x=0.1))
    with s:
        wait_until(lambda: base.scan.matching_status.matching, 10)
        time.sleep(0.3)
        base.put_scan([1.0, math.inf, 0.05, 2.0])  # 0.05 < range_min: dropped
        wait_until(lambda: s.latest() is not None, 5)
        pts = s.latest().points
        time.sleep(0.2)
        assert s._ep.dropped == 1  # the copy without an attachment
    np.testing.assert_allclose(pts, [[1.1, 0.0], [0.1, -2.0]], atol=1e-6)


def test_turtlebot4_config_loads_with_the_ros2_drivers() -> None:
    from agent.core.config import load_robot_config
    from agent.core.sections import load_driver_config
    from sim_bridge.paths import CONFIGS

    cfg = load_robot_config(CONFIGS / "turtlebot4.yaml", [])
    motor = load_driver_config("motor", cfg.drivers["motor"], "drivers.motor")
    lidar = load_driver_config("lidar", cfg.drivers["lidar"], "drivers.lidar")
    assert isinstance(motor, Ros2TwistConfig) and motor.topic(motor.cmd_vel_topic) == "/cmd_vel"
    assert isinstance(lidar, Ros2ScanConfig) and lidar.max_range == 12.0
    assert cfg.geometry.max_wheel_speed == 0.306
    cam = load_driver_config("camera", cfg.drivers["camera"], "drivers.camera")
    assert cam.ros.connect == ["tcp/127.0.0.1:7447"] and cam.image_topic == "oakd/rgb/image_raw"


@pytest.mark.parametrize("compressed", [False, True])
def test_image_source_feeds_the_ball_detector(base, compressed: bool) -> None:
    import cv2

    from drivers.camera.detector import CameraCalibration
    from drivers.camera.render import GREEN_BGR, render_ball_view
    from drivers.ros2.driver import Ros2BaseConfig
    from drivers.ros2.image import Ros2ImageCamera, Ros2ImageConfig

    w, h, f = 640, 480, 710.0
    calib = CameraCalibration(
        np.array([[f, 0, 319.5], [0, f, 239.5], [0, 0, 1]]), np.zeros(5), w, h
    )
    assert driver_class("camera", "ros2_image") is Ros2ImageCamera
    topic = "/tb1/oakd/rgb/image" + ("/compressed" if compressed else "")
    ros_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    pub = base.s.declare_publisher(rmw.data_key("rmw_zenoh", topic, ros_type))
    cfg = Ros2ImageConfig(
        width=w,
        height=h,
        mount_x_m=0.1,
        max_age_s=5.0,
        ros=Ros2BaseConfig(connect=[base.ep], namespace="/tb1"),
        image_topic="oakd/rgb/image" + ("/compressed" if compressed else ""),
        compressed=compressed,
    )
    frame = render_ball_view(calib, [(1.5, 0.2, 0.0, 0.05, GREEN_BGR)], 0.0)
    hdr = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="oakd"
    )
    if compressed:
        _ok, jpg = cv2.imencode(".png", frame)
        msg = T[ros_type](header=hdr, format="png", data=np.asarray(jpg, dtype=np.uint8).ravel())
    else:
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        msg = T[ros_type](
            header=hdr,
            height=h,
            width=w,
            encoding="rgb8",
            is_bigendian=0,
            step=w * 3,
            data=rgb.ravel(),
        )
    payload = bytes(TS.serialize_cdr(msg, ros_type))
    cam = Ros2ImageCamera(cfg, calibration=calib)
    try:
        with cam:
            wait_until(lambda: pub.matching_status.matching, 10)
            time.sleep(0.3)
            pub.put(payload, attachment=rmw.encode_attachment(1, time.time_ns(), b"\x01" * 16))
            wait_until(lambda: cam.latest() is not None, 10)
            det = cam.latest()
    finally:
        pub.undeclare()
    assert abs(det.x - 1.6) < 0.1 and abs(det.y - 0.2) < 0.05, det
