"""End to end on loopback: a real ``platoon-agent`` on the AmigoBot config against the
fake devices (ARCOS motor board on a pty in its own process, fake RPLIDAR on a pty,
camera replaying rendered views of a ball 8 m ahead), ``platoon-ros2`` for it as a
subprocess (no sim: ``--sense`` defaults to the agent's own odom/scan keys), and a plain
zenoh-python session acting as a ROS 2 node (rmw_zenoh keys, the attachment required,
CDR decoded by rosbags). One run shared by every check (module-scoped fixture).

What must come out: ``/lab/amigo2/scan`` is the RPLIDAR's sweep unresampled (every
range the ray-cast of the fake's room along its own angle), ``/lab/amigo2/odom`` the
motor board's odometry (the robot drives forward towards the ball), and ``/tf`` both
``odom -> base_link`` (equal to the odometry) and ``base_link -> laser`` (the mount).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
from collections import defaultdict
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

from drivers.ros2 import rmw
from tests.support import free_port, wait_until
from tests.system.test_hardware_e2e import REPO, ROOM, Bench, render_frames

rosbags = pytest.importorskip("rosbags.typesys")
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)

pytestmark = pytest.mark.slow

FLEET, RID = "lab", "amigo2"
TOPICS = {
    "scan": (f"/{FLEET}/{RID}/scan", "sensor_msgs/msg/LaserScan"),
    "odom": (f"/{FLEET}/{RID}/odom", "nav_msgs/msg/Odometry"),
    "tf": ("/tf", "tf2_msgs/msg/TFMessage"),
}


def _session(endpoint: str) -> zenoh.Session:
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("connect/endpoints", f'["{endpoint}"]')
    zc.insert_json5("listen/endpoints", "[]")
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(zc)


def _stop(p: subprocess.Popen) -> int | None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            return p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            return p.wait(5)
    return p.returncode


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("ros2robot")
    bench = Bench(tmp)
    got: dict[str, list] = defaultdict(list)
    lock = threading.Lock()
    ros2 = session = None
    subs: list[Any] = []
    files = contextlib.ExitStack()
    try:
        render_frames(tmp / "frames", ball=True)
        config, cfg = bench.write_config(tmp / "frames")
        ros_ep = f"tcp/127.0.0.1:{free_port()}"
        cmd = [sys.executable, "-m", "agent.ros2.cli", "--config", str(config)]
        cmd += ["--listen", ros_ep, "--stats-out", str(tmp / "ros2.json")]
        out = files.enter_context(open(tmp / "ros2.out", "w"))  # noqa: SIM115
        ros2 = subprocess.Popen(
            cmd,
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            start_new_session=True,
        )
        session = _session(ros_ep)
        for kind, (topic, ros_type) in TOPICS.items():

            def cb(sample: zenoh.Sample, kind: str = kind) -> None:
                att = sample.attachment
                rec = (sample.payload.to_bytes(), None if att is None else att.to_bytes())
                with lock:
                    got[kind].append(rec)

            subs.append(session.declare_subscriber(rmw.data_key_any_hash(topic, ros_type), cb))
        bench.start_agent(config)

        def enough() -> bool:
            with lock:
                n = {k: len(v) for k, v in got.items()}
            return n.get("scan", 0) >= 3 and n.get("odom", 0) >= 20 and n.get("tf", 0) >= 20

        wait_until(enough, 90)
        # keep receiving until the robot has driven (odometry has moved on)
        wait_until(lambda: _max_x(got, lock) > 0.02, 30)
        with lock:
            snap = {k: list(v) for k, v in got.items()}
        yield {"got": snap, "cfg": cfg, "tmp": tmp, "agent_rc": bench.stop_agent()}
    finally:
        for s in subs:
            s.undeclare()
        if session is not None:
            session.close()
        if ros2 is not None:
            _stop(ros2)
        bench.close()
        files.close()


def _max_x(got: dict[str, list], lock: threading.Lock) -> float:
    with lock:
        odoms = list(got.get("odom", []))
    xs = [TS.deserialize_cdr(p, "nav_msgs/msg/Odometry").pose.pose.position.x for p, _ in odoms]
    return max(xs, default=0.0)


def _decoded(run: dict[str, Any], kind: str) -> list[Any]:
    out = []
    for payload, att in run["got"][kind]:
        assert rmw.decode_attachment(att) is not None  # an rmw_zenoh subscriber needs it
        out.append(TS.deserialize_cdr(payload, TOPICS[kind][1]))
    return out


def test_scan_is_the_rplidar_sweep_unresampled(run) -> None:
    scans = _decoded(run, "scan")
    assert scans
    lidar = run["cfg"]["drivers"]["lidar"]
    for m in scans:
        assert m.header.frame_id == f"{FLEET}/{RID}/laser"
        n = len(m.ranges)
        assert 300 <= n <= 420  # one rotation's nodes (360 a turn), not a fixed bin grid
        step = m.angle_increment
        assert 0 < step < math.radians(1.2)
        angles = m.angle_min + step * np.arange(n)
        ok = np.isfinite(m.ranges)
        # no echo (inf, REP 117) exactly where the room's wall is out of range (the far
        # wall, 14 m ahead): kept as a ray, not dropped
        far = np.array([ROOM.range_from(0.0, 0.0, a) for a in angles])
        assert ok.mean() > 0.5
        assert (far[~ok] > lidar["max_range"] - 0.1).all(), angles[~ok]
        # each range is the room's wall along its own angle (the fake lidar sits at the
        # origin, yaw 0; angles counter-clockwise): within a node's width of it
        for a, r in zip(angles[ok], np.asarray(m.ranges)[ok], strict=True):
            near = [ROOM.range_from(0.0, 0.0, a + k * step) for k in (-1.5, 0.0, 1.5)]
            assert min(near) - 0.01 <= r <= max(near) + 0.01, (a, r, near)
        assert float(np.nanmin(np.asarray(m.ranges)[ok])) >= lidar["min_range"]


def test_odometry_is_the_motor_boards_and_the_robot_drives(run) -> None:
    odoms = _decoded(run, "odom")
    assert odoms
    for m in odoms:
        assert m.header.frame_id == f"{FLEET}/{RID}/odom"
        assert m.child_frame_id == f"{FLEET}/{RID}/base_link"
        q = m.pose.pose.orientation
        assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-9)
    xs = [m.pose.pose.position.x for m in odoms]
    assert max(xs) > 0.02  # the ball is ahead: it drove forward ...
    assert min(m.twist.twist.linear.x for m in odoms) >= -1e-6  # ... never backwards
    assert max(m.twist.twist.linear.x for m in odoms) > 0.0


def test_tf_has_odom_to_base_link_and_the_laser_mount(run) -> None:
    tfs = [t for m in _decoded(run, "tf") for t in m.transforms]
    base = [t for t in tfs if t.child_frame_id == f"{FLEET}/{RID}/base_link"]
    laser = [t for t in tfs if t.child_frame_id == f"{FLEET}/{RID}/laser"]
    assert base and laser
    assert all(t.header.frame_id == f"{FLEET}/{RID}/odom" for t in base)
    odom_x = {round(m.pose.pose.position.x, 9) for m in _decoded(run, "odom")}
    same = [round(t.transform.translation.x, 9) in odom_x for t in base]
    assert sum(same) >= 0.9 * len(same)  # the odometry's poses (two keys: arrival order)
    lidar = run["cfg"]["drivers"]["lidar"]
    for t in laser:
        assert t.header.frame_id == f"{FLEET}/{RID}/base_link"
        tr = t.transform.translation
        assert (tr.x, tr.y) == pytest.approx((lidar["mount_x"], lidar["mount_y"]))
        yaw = 2 * math.atan2(t.transform.rotation.z, t.transform.rotation.w)
        assert yaw == pytest.approx(lidar["mount_yaw"], abs=1e-9)


def test_agent_stopped_cleanly_and_republished_without_errors(run) -> None:
    assert run["agent_rc"] == 0
    stats = json.loads((run["tmp"] / "stats.json").read_text())
    assert stats["robot_data"]["errors"] == 0
    assert stats["robot_data"]["odom"] > 0 and stats["robot_data"]["scan"] > 0
