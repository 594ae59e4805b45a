"""A fake ROS 2 base on rmw_zenoh keys: one robot of a platoon-sim scenario, in real time.

Why: the ``ros2_twist`` / ``ros2_scan`` / ``ros2_image`` drivers must drive the same
follower the sim drivers do. This process plays a TurtleBot-class base the way
rmw_zenoh would show it (data keys with type hashes, the 33-byte attachment on every
sample, CDR), with the simulator's own world model so the two runs are comparable:

- subscribes ``/cmd_vel`` (``geometry_msgs/Twist``; a sample without an attachment is
  ignored, as rmw_zenoh does) and integrates the unicycle exactly as the sim's stepper
  does (``integrate_unicycle``, the arc), every ``dt`` of wall time;
- publishes ``/odom`` (``nav_msgs/Odometry``) every step, in the robot's start frame
  like the sim's odometry;
- publishes ``/scan`` (``sensor_msgs/LaserScan``) at the scenario's LiDAR rate: the
  sim's ray cast (``simulate_scan``'s beams, -pi + 2 pi k / K; other robots are discs),
  ``inf`` where there is no echo;
- publishes ``/camera/image_raw`` (``sensor_msgs/Image``, bgr8) at the scenario's
  ``rendered_camera.rate_hz``: the predecessor's ball rendered through the scenario's
  calibration (``render_ball_view``), i.e. the image the sim's rendered camera detects on.

The other robots of the scenario stand still at their start poses. At the end (SIGTERM
or ``--duration``) it writes the true poses it integrated to ``--trace`` (JSON,
atomically).

    python -m tests.fakes.fake_ros2_base --listen tcp/127.0.0.1:7447 \\
        --scenario run.yaml --robot f1 --trace trace.json
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from agent.core.stop_signals import set_on_signals
from drivers.ros2 import cdr, rmw

TWIST = "geometry_msgs/msg/Twist"
OUT = {
    "odom": "nav_msgs/msg/Odometry",
    "scan": "sensor_msgs/msg/LaserScan",
    "camera/image_raw": "sensor_msgs/msg/Image",
}


def encode_image_bgr8(stamp: cdr.Stamp, frame: str, img: np.ndarray) -> bytes:
    """sensor_msgs/msg/Image (bgr8): header, height, width, encoding, is_bigendian,
    step, data (a uint8 sequence)."""
    h, w = img.shape[:2]
    cw = cdr.CdrWriter()
    cw.i32(stamp.sec).u32(stamp.nanosec).string(frame)
    cw.u32(h).u32(w).string("bgr8").u8(0).u32(w * 3).u32(h * w * 3)
    cw.buf += np.ascontiguousarray(img, dtype=np.uint8).tobytes()
    return cw.bytes_()


class FakeRos2Base:
    """The base's Zenoh side: one publisher per topic, the cmd_vel subscriber."""

    def __init__(self, listen: str) -> None:
        import zenoh

        zc = zenoh.Config()
        zc.insert_json5("mode", '"peer"')
        zc.insert_json5("listen/endpoints", json.dumps([listen]))
        zc.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(zc)
        self.lock = threading.Lock()
        self.cmd = (0.0, 0.0)
        self.twists = 0
        self.refused = 0
        self.seq = 0
        self.gid = rmw.gid_of("fake_ros2_base")

        def on_twist(sample: Any) -> None:
            att = sample.attachment
            if rmw.decode_attachment(None if att is None else att.to_bytes()) is None:
                self.refused += 1
                return
            tw = cdr.decode_twist(sample.payload.to_bytes())
            if tw is None:
                self.refused += 1
                return
            with self.lock:
                self.cmd = (tw[0], tw[5])
                self.twists += 1

        self.sub = self.session.declare_subscriber(
            rmw.data_key_any_hash("/cmd_vel", TWIST), on_twist
        )
        self.pubs = {
            leaf: self.session.declare_publisher(rmw.data_key("rmw_zenoh", f"/{leaf}", t))
            for leaf, t in OUT.items()
        }

    def put(self, leaf: str, payload: bytes) -> None:
        self.seq += 1
        att = rmw.encode_attachment(self.seq, time.time_ns(), self.gid)
        self.pubs[leaf].put(payload, attachment=att)

    def close(self) -> None:
        self.sub.undeclare()
        for p in self.pubs.values():
            p.undeclare()
        self.session.close()


def run(args: argparse.Namespace) -> int:
    from drivers.camera.detector import CameraCalibration
    from drivers.camera.render import GREEN_BGR, render_ball_view
    from sim_bridge.scenario import load_scenario
    from sim_bridge.world.kinematics import integrate_unicycle
    from sim_bridge.world.sensors import beam_angles, simulate_scan

    ls = load_scenario(args.scenario)
    sc = ls.scenario
    i = ls.ids.index(args.robot)
    poses = ls.start_poses()
    start = poses[i].copy()
    radii = np.array([c.geometry.radius for c in ls.configs])
    rc = sc.rendered_camera
    calib = CameraCalibration.load((ls.path.parent / rc.calibration).resolve())
    ball_r = rc.detector.ball_radius_m
    angles = beam_angles(sc.lidar)
    rng = np.random.default_rng(sc.seed)
    dt = sc.dt
    scan_every = max(1, round(1.0 / (sc.lidar.rate_hz * dt)))
    cam_every = max(1, round(1.0 / (rc.rate_hz * dt)))
    stop = threading.Event()
    set_on_signals(stop, (signal.SIGTERM,))  # a handler that takes no lock
    base = FakeRos2Base(args.listen)
    trace: list[list[float]] = []
    try:
        print("READY", flush=True)
        t0 = time.monotonic()
        k = 0
        u = w = 0.0
        while not stop.is_set() and (args.duration <= 0 or k * dt < args.duration):
            st = cdr.Stamp.from_epoch(time.time())
            # odometry in the start frame, as the sim's (stepper.odometry)
            dx, dy = poses[i, 0] - start[0], poses[i, 1] - start[1]
            c, s = math.cos(start[2]), math.sin(start[2])
            th = math.atan2(math.sin(poses[i, 2] - start[2]), math.cos(poses[i, 2] - start[2]))
            ox, oy = c * dx + s * dy, -s * dx + c * dy
            base.put("odom", cdr.encode_odometry(st, "odom", "base_link", ox, oy, th, u, w))
            trace.append([time.monotonic() - t0, float(poses[i, 0]), float(poses[i, 1]), th])
            if k % scan_every == 0:
                ranges = np.full(len(angles), np.inf, dtype=np.float32)
                pts = simulate_scan(ls.world, poses, radii, sc.lidar, rng)[i]
                if len(pts):  # back to beams: each point lies on its own beam
                    bearing = np.arctan2(pts[:, 1], pts[:, 0]) + math.pi
                    idx = np.rint(bearing * len(angles) / (2 * math.pi)).astype(int) % len(angles)
                    ranges[idx] = np.hypot(pts[:, 0], pts[:, 1])
                inc = 2 * math.pi / len(angles)
                base.put(
                    "scan",
                    cdr.encode_laser_scan(
                        st,
                        "laser",
                        -math.pi,
                        math.pi - inc,
                        inc,
                        0.0,
                        1.0 / sc.lidar.rate_hz,
                        0.0,
                        sc.lidar.max_range,
                        ranges,
                    ),
                )
            if k % cam_every == 0 and i > 0:
                p, q = poses[i], poses[i - 1]
                ddx, ddy = q[0] - p[0], q[1] - p[1]
                cs, sn = math.cos(p[2]), math.sin(p[2])
                bx, by = cs * ddx + sn * ddy, -sn * ddx + cs * ddy
                balls = [(bx, by, rc.ball_height_m, ball_r, GREEN_BGR)] if bx > ball_r else []
                img = render_ball_view(calib, balls, rc.noise_std, rng)
                base.put("camera/image_raw", encode_image_bgr8(st, "camera", img))
            with base.lock:
                u, w = base.cmd
            poses[i] = integrate_unicycle(poses[i : i + 1], u, w, dt)[0]
            k += 1
            time.sleep(max(0.0, t0 + k * dt - time.monotonic()))
    finally:
        base.close()
        if args.trace:
            from agent.core.files import write_json

            write_json(
                args.trace,
                {"dt": dt, "trace": trace, "twists": base.twists, "refused": base.refused},
            )
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.fakes.fake_ros2_base", description=__doc__)
    ap.add_argument("--listen", required=True, help="Zenoh endpoint the agent's drivers reach")
    ap.add_argument("--scenario", required=True, type=Path, help="a platoon-sim scenario YAML")
    ap.add_argument("--robot", required=True, help="the scenario robot this base plays")
    ap.add_argument("--duration", type=float, default=0.0, help="seconds (0: until SIGTERM)")
    ap.add_argument("--trace", default=None, help="write the integrated poses here (JSON)")
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
