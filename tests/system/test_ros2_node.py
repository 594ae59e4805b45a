"""The ROS 2 -> platoon direction of platoon-ros2's node, on loopback without a sim:
a Twist becomes a TeleopMsg, a Bool engages the e-stop, a release needs an operator,
a sample without rmw_zenoh's attachment is refused; and the added latency."""

from __future__ import annotations

import json
import statistics
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from agent.link.wire import StatusMsg, decode_estop, decode_teleop
from agent.ros2.node import Ros2Node, Ros2Options
from drivers.ros2 import cdr, rmw
from tests.support import free_port, wait_until

FLEET = "t"


def _session(listen: list[str], connect: list[str]) -> zenoh.Session:
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("listen/endpoints", json.dumps(listen))
    zc.insert_json5("connect/endpoints", json.dumps(connect))
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(zc)


@pytest.fixture
def pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = _session([ep], [])
    b = _session([], [ep])
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def _node(session, **kw) -> Ros2Node:
    opts = Ros2Options(fleet=FLEET, robots=["leader"], sim_prefix=None, teleop_robot="leader")
    for k, v in kw.items():
        setattr(opts, k, v)
    return Ros2Node(session, opts)


def _collect(session, key: str, decode) -> tuple[list, threading.Lock, object]:
    got: list = []
    lock = threading.Lock()

    def cb(sample: zenoh.Sample) -> None:
        with lock:
            got.append(decode(sample.payload.to_bytes()))

    return got, lock, session.declare_subscriber(key, cb)


def _put(pub, payload: bytes, seq: int, attach: bool = True) -> None:
    att = rmw.encode_attachment(seq, time.time_ns(), b"\x01" * 16) if attach else None
    pub.put(payload, attachment=att)


def _matched(pub) -> bool:
    return bool(pub.matching_status.matching)


def test_twist_and_estop_from_ros2(pair) -> None:
    a, b = pair
    node = _node(a, operator="ros_op")
    try:
        teleop, tl, s1 = _collect(b, f"platoon/{FLEET}/leader/teleop", decode_teleop)
        estop, el, s2 = _collect(b, f"platoon/{FLEET}/estop", decode_estop)
        tw = b.declare_publisher(
            rmw.data_key("rmw_zenoh", f"/{FLEET}/leader/cmd_vel", "geometry_msgs/msg/Twist")
        )
        # a Humble-style key (no type hash) is heard too
        stop = b.declare_publisher(
            f"0/{FLEET}/estop/std_msgs::msg::dds_::Bool_/TypeHashNotSupported"
        )
        wait_until(lambda: _matched(tw) and _matched(stop), 10)
        _put(tw, cdr.encode_twist(0.3, -0.2), 1)
        _put(tw, cdr.encode_twist(9.0, 0.0), 2)  # clipped to the teleop sanity bound
        _put(tw, cdr.encode_twist(0.1, 0.0), 3, attach=False)  # refused: no attachment
        _put(tw, b"\x00\x01\x00\x00garbage", 4)  # refused: not a Twist
        wait_until(lambda: len(teleop) >= 2, 5)
        time.sleep(0.2)
        with tl:
            assert [(m.u, m.omega) for m in teleop] == [(0.3, -0.2), (5.0, 0.0)]
            assert teleop[0].seq < teleop[1].seq
        _put(stop, cdr.encode_bool(True), 1)
        wait_until(lambda: len(estop) >= 1, 5)
        _put(stop, cdr.encode_bool(False), 2)  # no operator_release: refused
        time.sleep(0.3)
        with el:
            assert [(m.engaged, m.operator) for m in estop] == [(True, "ros_op")]
        c = node.counters
        assert c.teleop_forwarded == 2 and c.estop_engaged == 1 and c.estop_released == 0
        assert c.refused == {
            "no rmw_zenoh attachment": 1,
            "bad Twist": 1,
            "release from ROS 2 without an operator": 1,
        }
        for s in (s1, s2, tw, stop):
            s.undeclare()
    finally:
        node.close()


def test_release_from_ros2_only_for_an_operator_process(pair) -> None:
    a, b = pair
    node = _node(a, operator="alice", operator_release=True, convention="bridge")
    try:
        estop, el, s = _collect(b, f"platoon/{FLEET}/estop", decode_estop)
        pub = b.declare_publisher(f"{FLEET}/estop")  # zenoh-bridge-ros2dds key, no attachment
        wait_until(lambda: _matched(pub), 10)
        pub.put(cdr.encode_bool(True))
        wait_until(lambda: len(estop) >= 1, 5)
        pub.put(cdr.encode_bool(False))
        wait_until(lambda: len(estop) >= 2, 5)
        with el:
            assert [(m.engaged, m.operator) for m in estop] == [(True, "alice"), (False, "alice")]
            assert estop[0].seq < estop[1].seq
        s.undeclare()
        pub.undeclare()
    finally:
        node.close()


def test_added_latency_from_platoon_key_to_ros2_key(pair) -> None:
    """Status put on the platoon key -> its q on the rmw_zenoh key, one at a time."""
    a, b = pair
    node = _node(a, teleop_robot=None)
    try:
        lat: list[float] = []
        t_sent = [0.0]
        got = threading.Event()

        def cb(sample: zenoh.Sample) -> None:
            lat.append(time.perf_counter() - t_sent[0])
            got.set()

        q_key = rmw.data_key("rmw_zenoh", f"/{FLEET}/leader/q", "std_msgs/msg/Float64")
        sub = b.declare_subscriber(q_key, cb)
        pub = b.declare_publisher(f"platoon/{FLEET}/leader/status")
        wait_until(lambda: _matched(pub), 10)
        time.sleep(0.3)  # a's publisher learns b's subscriber
        for i in range(200):
            got.clear()
            msg = StatusMsg("leader", i + 1, float(i), "lead", 1.0, 0.5, 0.0, 0.0, 0.2, 0.0)
            t_sent[0] = time.perf_counter()
            pub.put(msg.encode())
            assert got.wait(2.0)
        p50 = statistics.median(lat) * 1e3
        print(f"platoon status -> ROS 2 q, round trip through platoon-ros2: p50 {p50:.3f} ms")
        # the path is two Zenoh hops (b -> a -> b) plus decode/encode; generous on a loaded CI
        assert p50 < 10.0
        sub.undeclare()
        pub.undeclare()
    finally:
        node.close()
