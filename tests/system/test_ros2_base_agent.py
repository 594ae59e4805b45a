"""platoon-agent on configs/turtlebot4.yaml (ros2_twist + ros2_scan + ros2_image) against a
fake ROS 2 base on loopback: the fake integrates the unicycle from the cmd_vel it hears,
publishes odom, scan and the rendered camera view of a ball ahead the rmw_zenoh way.
The follower closes in on the ball under the APC law, and odometry going quiet stops it."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh

from drivers.ros2 import cdr, rmw
from sim_bridge.paths import CONFIGS
from tests.support import free_port

rosbags = pytest.importorskip("rosbags.typesys")
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)
T = TS.types
REPO = Path(__file__).resolve().parents[2]
BALL_X = 1.8  # the predecessor's ball, world frame, on the robot's axis

pytestmark = pytest.mark.slow


class FakeBase:
    def __init__(self, ep: str) -> None:
        zc = zenoh.Config()
        zc.insert_json5("mode", '"peer"')
        zc.insert_json5("listen/endpoints", json.dumps([ep]))
        zc.insert_json5("scouting/multicast/enabled", "false")
        self.s = zenoh.open(zc)
        self.lock = threading.Lock()
        self.cmd = (0.0, 0.0)
        self.twists: list[tuple[float, float, float]] = []

        def on_twist(sample: zenoh.Sample) -> None:
            if rmw.decode_attachment(sample.attachment.to_bytes()) is None:
                return
            t = TS.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/Twist")
            with self.lock:
                self.cmd = (t.linear.x, t.angular.z)
                self.twists.append((time.monotonic(), t.linear.x, t.angular.z))

        self.sub = self.s.declare_subscriber(
            rmw.data_key_any_hash("/cmd_vel", "geometry_msgs/msg/Twist"), on_twist
        )
        self.pubs = {
            leaf: self.s.declare_publisher(rmw.data_key("rmw_zenoh", f"/{leaf}", ros_type))
            for leaf, ros_type in (
                ("odom", "nav_msgs/msg/Odometry"),
                ("scan", "sensor_msgs/msg/LaserScan"),
                ("oakd/rgb/image_raw", "sensor_msgs/msg/Image"),
            )
        }
        self.seq = 0

    def put(self, leaf: str, payload: bytes) -> None:
        self.seq += 1
        att = rmw.encode_attachment(self.seq, time.time_ns(), b"\x05" * 16)
        self.pubs[leaf].put(payload, attachment=att)

    def close(self) -> None:
        self.sub.undeclare()
        for p in self.pubs.values():
            p.undeclare()
        self.s.close()


def test_turtlebot4_config_follows_a_ball_through_the_ros2_drivers(tmp_path) -> None:
    import cv2

    from drivers.camera.detector import CameraCalibration
    from drivers.camera.render import GREEN_BGR, render_ball_view

    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = yaml.safe_load((CONFIGS / "turtlebot4.yaml").read_text())
    for sec in ("motor", "lidar"):
        cfg["drivers"][sec]["connect"] = [ep]
    cfg["drivers"]["camera"]["ros"]["connect"] = [ep]
    # 640x480 frames: a quarter of the pixels to render and ship each step
    calib_path = REPO / "configs/camera/c270_640x480.yaml"
    cfg["drivers"]["camera"].update(calibration_file=str(calib_path), width=640, height=480)
    cfg["link"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    p = tmp_path / "tb.yaml"
    p.write_text(yaml.safe_dump(cfg))
    calib = CameraCalibration.load(calib_path)
    base = FakeBase(ep)
    agent = None
    x = y = th = 0.0
    log = open(tmp_path / "agent.out", "w")  # noqa: SIM115 - closed in the finally
    try:
        agent = subprocess.Popen(
            [sys.executable, "-m", "agent.runtime.cli", "--config", str(p)],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            start_new_session=True,
        )
        dt = 0.05
        t0 = time.monotonic()
        t_quiet = None
        while time.monotonic() - t0 < 25:
            with base.lock:
                u, w = base.cmd
            x += u * dt * math.cos(th)
            y += u * dt * math.sin(th)
            th += w * dt
            st = cdr.Stamp.from_epoch(time.time())
            # body-frame ball: ahead by BALL_X - x
            bx, by = (BALL_X - x) * math.cos(th), -(BALL_X - x) * math.sin(th)
            if t_quiet is None:
                base.put("odom", cdr.encode_odometry(st, "odom", "base_link", x, y, th, u, w))
            base.put(
                "scan",
                cdr.encode_laser_scan(
                    st,
                    "laser",
                    -math.pi,
                    math.pi,
                    math.pi / 2,
                    0.0,
                    0.1,
                    0.15,
                    12.0,
                    np.array([5.0, 5.0, 5.0, 5.0, 5.0]),
                ),
            )
            frame = render_ball_view(calib, [(bx, by, 0.0, 0.05, GREEN_BGR)], 0.0)
            rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            img = T["sensor_msgs/msg/Image"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=st.sec, nanosec=st.nanosec),
                    frame_id="oakd",
                ),
                height=calib.height,
                width=calib.width,
                encoding="rgb8",
                is_bigendian=0,
                step=calib.width * 3,
                data=rgb.ravel(),
            )
            base.put("oakd/rgb/image_raw", bytes(TS.serialize_cdr(img, "sensor_msgs/msg/Image")))
            if t_quiet is None and x > 0.1:
                t_quiet = time.monotonic()  # the base's odometry falls silent
            if t_quiet is not None and time.monotonic() - t_quiet > 1.6:
                break
            time.sleep(dt)
        assert t_quiet is not None, f"the follower did not close in: x = {x:.3f}"
        os.killpg(agent.pid, signal.SIGTERM)
        assert agent.wait(15) == 0
        with base.lock:
            tw = list(base.twists)
        print(
            f"ros2 base: closed in to x = {x:.3f} m in {t_quiet - t0:.1f} s, max u "
            f"{max(u for _, u, _ in tw):.3f} m/s, {len(tw)} Twists, "
            f"first at {tw[0][0] - t0:.1f} s, "
            f"first moving at {next(t for t, u, _ in tw if u > 0) - t0:.1f} s"
        )
        assert max(u for _, u, _ in tw) > 0.05
        late = [u for t, u, _ in tw if t > t_quiet + 1.0]
        assert late and all(u == 0.0 for u in late), late[-5:]  # stale odometry: zero
        assert tw[-1][1:] == (0.0, 0.0)
    finally:
        if agent is not None and agent.poll() is None:
            os.killpg(agent.pid, signal.SIGKILL)
            agent.wait(5)
        base.close()
        log.close()
