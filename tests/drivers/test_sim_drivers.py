"""Sim drivers against a fake bridge speaking the real sim wire over loopback Zenoh."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest
import zenoh

from drivers.base import Detection, DriverConfigError, Odometry, Pose2D
from drivers.sim.driver import (
    SimCamera,
    SimConnection,
    SimDriverConfig,
    SimLidar,
    SimMotorBoard,
    SimPose,
)
from drivers.sim.wire import CmdVelMsg, SenseMsg, SimKeys, decode_cmd_vel
from tests.support import free_port, wait_until

FLEET = "s"


def zcfg(listen: list[str], connect: list[str]) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


class FakeBridge:
    """Plays the sim bridge for one robot: publishes sense, records cmd_vel."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        keys = SimKeys(FLEET)
        self.cmds: list[CmdVelMsg | None] = []
        self.cond = threading.Condition()
        self.pub = session.declare_publisher(keys.sense(robot))
        self.sub = session.declare_subscriber(keys.cmd_vel(robot), self._on_cmd)

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.cmds.append(decode_cmd_vel(sample.payload.to_bytes()))
            self.cond.notify_all()

    def send(self, msg: SenseMsg | bytes) -> None:
        self.pub.put(msg if isinstance(msg, bytes) else msg.encode())

    def wait_cmd(self, n: int, timeout: float = 5.0) -> list[CmdVelMsg | None]:
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.cmds) >= n, timeout), self.cmds
            return list(self.cmds)

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()


@pytest.fixture
def rig():
    """(bridge, connection) on two sessions, each knowing the other's subscriber."""
    port = free_port()
    bridge_session = zenoh.open(zcfg([f"tcp/127.0.0.1:{port}"], []))
    agent_session = None
    bridge = conn = None
    try:
        agent_session = zenoh.open(zcfg([], [f"tcp/127.0.0.1:{port}"]))
        bridge = FakeBridge(bridge_session, "r1")
        conn = SimConnection(agent_session, FLEET, "r1", SimDriverConfig(connected_timeout_s=0.3))
        wait_until(lambda: bridge.pub.matching_status.matching and conn.bridge_listening())
        yield bridge, conn
    finally:
        if conn is not None:
            conn.close()
        if bridge is not None:
            bridge.close()
        if agent_session is not None:
            agent_session.close()
        bridge_session.close()


SCAN = np.array([[1.0, 0.5], [2.0, -0.25]])


def test_sensors_latched_with_sim_time_stamps(rig):
    bridge, conn = rig
    lidar, cam, pose = SimLidar(conn), SimCamera(conn), SimPose(conn)
    motor = SimMotorBoard(conn)
    for d in (lidar, cam, pose, motor):
        d.start()
    assert lidar.latest() is None and cam.latest() is None and pose.latest() is None
    assert conn.sim_time() == 0.0
    bridge.send(
        SenseMsg(
            1,
            0.01,
            odom=(0.1, 0.2, 0.3, 0.4, 0.5),
            leader_pose=(5.0, 6.0, 0.7),
            detection=(1.2, -0.1, 0.8),
            scan=SCAN,
        )
    )
    assert conn.wait_step(0, timeout=5.0).step == 1
    assert conn.sim_time() == 0.01
    np.testing.assert_array_equal(lidar.latest().points, SCAN)
    assert lidar.latest().stamp == 0.01
    assert cam.latest() == Detection(0.01, 1.2, -0.1, 0.8)
    assert pose.latest() == Pose2D(0.01, 5.0, 6.0, 0.7)
    assert motor.odometry() == Odometry(0.01, 0.1, 0.2, 0.3, 0.4, 0.5)
    # a step with no new scan and no detection keeps the older ones (with their stamps)
    bridge.send(SenseMsg(2, 0.02, odom=(0.2, 0.2, 0.3, 0.4, 0.5)))
    assert conn.wait_step(1, timeout=5.0).step == 2
    assert conn.sim_time() == 0.02
    assert lidar.latest().stamp == 0.01 and cam.latest().stamp == 0.01
    assert motor.odometry().stamp == 0.02
    # an empty scan is a new scan with no returns
    bridge.send(SenseMsg(3, 0.03, scan=np.zeros((0, 2))))
    conn.wait_step(2, timeout=5.0)
    assert lidar.latest().stamp == 0.03 and lidar.latest().points.shape == (0, 2)


def test_malformed_and_stale_sense_dropped_and_counted(rig):
    bridge, conn = rig
    bridge.send(SenseMsg(5, 0.05, detection=(1.0, 0.0, 1.0)))
    conn.wait_step(-1, timeout=5.0)
    bad = SenseMsg(9, 0.09, detection=(2.0, 0.0, 1.0)).encode()
    for payload in (b"", b"\x02" + bad[1:], bad[:-1], bad + b"\x00", b"\x01" + b"\xff" * 20):
        bridge.send(payload)
    bridge.send(SenseMsg(4, 0.04, detection=(3.0, 0.0, 1.0)))  # older step
    wait_until(lambda: conn.counters()["received"] == 7)
    assert conn.counters() == {
        "received": 7,
        "accepted": 1,
        "malformed": 5,
        "out_of_order": 1,
        "errors": 0,
    }
    assert conn.latest_sense().step == 5 and SimCamera(conn).latest().x == 1.0


def test_wait_step_blocks_until_newer_step_or_timeout(rig):
    bridge, conn = rig
    t0 = time.monotonic()
    assert conn.wait_step(-1, timeout=0.1) is None
    assert time.monotonic() - t0 >= 0.1
    timer = threading.Timer(0.1, bridge.send, args=(SenseMsg(1, 0.01),))
    timer.start()
    try:
        msg = conn.wait_step(0, timeout=5.0)
    finally:
        timer.join()
    assert msg is not None and msg.step == 1
    assert conn.wait_step(1, timeout=0.05) is None  # no newer step yet
    # close wakes a waiter at once
    waker = threading.Timer(0.1, conn.close)
    waker.start()
    t0 = time.monotonic()
    try:
        assert conn.wait_step(1, timeout=5.0) is None
    finally:
        waker.join()
    assert time.monotonic() - t0 < 1.0


def test_lockstep_commands_answer_the_step_in_hand(rig):
    """One control step per sense message: the bridge advances only on the answer."""
    bridge, conn = rig
    motor = SimMotorBoard(conn)
    motor.start()
    n = 20
    done = threading.Event()

    def agent_loop() -> None:
        last = -1
        while not done.is_set():
            msg = conn.wait_step(last, timeout=2.0)
            if msg is None:
                return
            last = msg.step
            motor.command(0.01 * msg.step, -0.02 * msg.step)

    agent = threading.Thread(target=agent_loop)
    agent.start()
    try:
        for step in range(n):
            bridge.send(SenseMsg(step, step * 0.01))
            bridge.wait_cmd(step + 1)
    finally:
        done.set()
        agent.join(timeout=5)
    cmds = bridge.wait_cmd(n)
    assert [c.step for c in cmds] == list(range(n))
    for c in cmds:
        assert c.sim_time == c.step * 0.01
        assert (c.u, c.omega) == (0.01 * c.step, -0.02 * c.step)


def test_motor_zeroes_bad_commands_stops_and_reports_link(rig):
    bridge, conn = rig
    motor = SimMotorBoard(conn)
    motor.command(0.5, 0.0)  # not started: nothing is sent
    bridge.send(SenseMsg(1, 0.01))
    conn.wait_step(0, timeout=5.0)
    motor.start()
    status = motor.status()
    assert status.connected and status.motors_enabled and status.fault == ""
    assert status.stamp == 0.01
    motor.command(0.3, 0.1)
    motor.command(math.nan, 0.1)
    motor.command(0.2, math.inf)
    motor.command(50.0, 0.0)
    motor.stop()
    cmds = bridge.wait_cmd(5)
    assert [(c.u, c.omega) for c in cmds] == [(0.3, 0.1), (0, 0), (0, 0), (0, 0), (0, 0)]
    assert all(c.step == 1 for c in cmds)
    assert motor.status().fault == "command out of range"
    motor.close()
    motor.close()
    motor.command(0.3, 0.0)  # ignored after close
    cmds = bridge.wait_cmd(6)
    time.sleep(0.05)
    assert len(bridge.cmds) == 6 and (cmds[5].u, cmds[5].omega) == (0.0, 0.0)
    # no sense for longer than connected_timeout_s: disconnected
    wait_until(lambda: not motor.status().connected, timeout=2.0)
    assert motor.status().fault == "command out of range"
    assert not SimMotorBoard(conn).status().connected


def test_sim_driver_config_validation():
    SimDriverConfig().validate()
    for kwargs, field in [
        ({"type": "arcos"}, "type"),
        ({"prefix": "a/*"}, "prefix"),
        ({"connected_timeout_s": 0.0}, "connected_timeout_s"),
        ({"seq_reset_s": math.inf}, "seq_reset_s"),
    ]:
        with pytest.raises(ValueError, match=f"^{field}"):
            SimDriverConfig(**kwargs).validate()


def test_sim_driver_config_errors_name_their_field():
    with pytest.raises(DriverConfigError) as info:
        SimDriverConfig(prefix="a/*").validate()
    assert info.value.field == "prefix"
    assert "must not contain '*'" in info.value.reason
