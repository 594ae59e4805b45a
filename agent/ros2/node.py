"""The republisher behind ``platoon-ros2``: one robot's platoon keys as ROS 2 topics, and
ROS 2's cmd_vel / e-stop into the platoon's own teleop and e-stop keys.

What it reads (and why): the agent publishes its status on ``platoon/<fleet>/<id>/status``
(``Link.publish_tick_status``: mode, q_in, q_out, the measured d and beta, the guarded u
and omega, stale-input flags); that gives ``cmd_vel_out``, ``q``, ``detection`` and
``diagnostics`` on robots and in simulation alike. Odometry and scans are not on any
platoon key the law reads; the agent shares them, rate-limited, on ``<robot>/odom`` and
``<robot>/scan`` (agent/link/robot_data.py: the raw rays of a LiDAR driver, republished
as a LaserScan without resampling) and, in simulation, the sim bridge's sense key
(``sim/<fleet>/<id>/sense``) carries both at every step; ``agent_data`` /
``sim_prefix`` choose the source.

What it writes into the platoon: a ROS 2 ``geometry_msgs/Twist`` on the leader's
``/<fleet>/<leader>/cmd_vel`` becomes a ``TeleopMsg`` on the leader's teleop key, i.e.
exactly what ``platoon-teleop`` sends, so the leader's guard, ``leader.teleop_timeout``
(a silent ROS publisher means zero), the e-stop and the q scaling all apply. A
``std_msgs/Bool`` on ``/<fleet>/estop``: ``true`` engages the fleet e-stop as this
process's operator name (anyone may stop the fleet); ``false`` releases only when the
process was started for an operator (``operator_release``), otherwise it is refused and
counted: release stays an operator's act (docs/safety.md).

Stamps of everything published are the wall clock (epoch) when the platoon sample was
received. Callbacks only decode, encode and put; they never raise (errors are counted).
"""

from __future__ import annotations

import contextlib
import functools
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agent.core.keys import FleetKeys
from agent.link.robot_data import KIND_RAYS, decode_odom, decode_scan
from agent.link.wire import (
    MAX_TELEOP_OMEGA,
    MAX_TELEOP_U,
    EstopMsg,
    Flags,
    StatusMsg,
    TeleopMsg,
    decode_status,
)
from drivers.ros2 import cdr
from drivers.ros2.rmw import (
    Convention,
    NodeName,
    data_key,
    data_key_any_hash,
    decode_attachment,
    encode_attachment,
    gid_of,
    ros_name_problem,
)
from drivers.sim.wire import SenseMsg, SimKeys, decode_sense

OUT_TOPICS: dict[str, str] = {
    "scan": "sensor_msgs/msg/LaserScan",
    "odom": "nav_msgs/msg/Odometry",
    "detection": "geometry_msgs/msg/PointStamped",
    "cmd_vel_out": "geometry_msgs/msg/Twist",
    "q": "std_msgs/msg/Float64",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
TF_TYPE = "tf2_msgs/msg/TFMessage"
_SEQ_STAMP = struct.Struct("<qq")
"""The attachment's i64 sequence number and i64 source time (rmw.encode_attachment)."""
TWIST = "geometry_msgs/msg/Twist"
BOOL = "std_msgs/msg/Bool"

_FLAG_NAMES = {
    Flags.DETECTION_STALE: "detection stale",
    Flags.SCAN_STALE: "scan stale",
    Flags.Q_IN_STALE: "q_in stale",
    Flags.ODOMETRY_STALE: "odometry stale",
    Flags.POSE_STALE: "pose stale",
    Flags.MOTOR_FAULT: "motor fault",
    Flags.ESTOP: "e-stop",
    Flags.FOLLOWER_DEAD: "follower dead",
    Flags.NO_PROGRESS: "no progress",
}
_ERROR_FLAGS = Flags.MOTOR_FAULT | Flags.ESTOP


@dataclass
class Ros2Options:
    fleet: str
    robots: list[str]
    convention: Convention = "rmw_zenoh"
    domain: int = 0
    prefix: str = "platoon"
    sim_prefix: str | None = "sim"
    """Read odometry and scans from the sim bridge's sense keys (None: not in simulation)."""
    agent_data: bool = False
    """Read odometry and scans from the agent's own ``<robot>/odom`` and ``<robot>/scan``
    keys (agent/link/robot_data.py): a real robot's, or an agent on ``ros2_*`` drivers."""
    teleop_robot: str | None = None
    """The leader whose cmd_vel is taken from ROS 2 (None: no ROS 2 tele-operation)."""
    operator: str = "ros2"
    operator_release: bool = False
    scan_resolution: float = math.radians(1.0)
    range_min: float = 0.05
    range_max: float = 12.0
    node_name: str = "platoon_ros2"

    def problems(self) -> list[str]:
        """ROS 2 name problems of the fleet and robot ids (empty: all fine)."""
        out = []
        for what, chunk in [("fleet", self.fleet)] + [("robot", r) for r in self.robots]:
            p = ros_name_problem(chunk)
            if p:
                out.append(f"{what} {p}")
        return out


@dataclass
class Counters:
    published: dict[str, int] = field(default_factory=dict)
    teleop_forwarded: int = 0
    estop_engaged: int = 0
    estop_released: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    errors: int = 0


class _Topic:
    """One ROS 2 publisher: its Zenoh publisher, rmw_zenoh sequence and GID."""

    def __init__(self, node: Ros2Node, topic: str, ros_type: str) -> None:
        self.topic = topic
        self.key = data_key(node.opts.convention, topic, ros_type, node.opts.domain)
        self.rmw = node.opts.convention == "rmw_zenoh"
        self.pub = node.session.declare_publisher(self.key)
        self.seq = 0
        self.lock = threading.Lock()
        self.gid = b"\x00" * 16
        self.token = None
        if self.rmw:
            lv = node.name.endpoint_token(node.next_entity_id(), "MP", topic, ros_type)
            self.gid = gid_of(lv)
            self.token = node.session.liveliness().declare_token(lv)
        self.tail = encode_attachment(0, 0, self.gid)[16:]
        """The attachment's GID as a Zenoh sequence (length 16, the bytes)."""

    def put(self, payload: bytes) -> None:
        if not self.rmw:
            self.pub.put(payload)
            return
        with self.lock:  # several robots' callbacks share /tf: seq order is wire order
            self.seq += 1
            # encode_attachment's bytes, with the constant GID tail joined once
            self.pub.put(payload, attachment=_SEQ_STAMP.pack(self.seq, time.time_ns()) + self.tail)

    def close(self) -> None:
        if self.token is not None:
            self.token.undeclare()
        self.pub.undeclare()


class Ros2Node:
    """The ROS 2 face of one or more robots of a fleet, on a session the caller owns."""

    def __init__(
        self, session: Any, opts: Ros2Options, clock: Callable[[], float] = time.time
    ) -> None:
        probs = opts.problems()
        if probs:
            raise ValueError(probs[0])
        self.session = session
        self.opts = opts
        self.clock = clock
        self.counters = Counters()
        self._lock = threading.Lock()
        self._entity = 0
        self._teleop_seq = 0
        self._closed = False
        self.name = NodeName(opts.domain, str(session.info.zid()), 0, opts.node_name)
        self._closers: list[Callable[[], None]] = []
        self._templates: dict[str, tuple[cdr.OdometryTemplate, cdr.TfTemplate]] = {}
        try:
            self._open()
        except Exception:
            self.close()
            raise

    def next_entity_id(self) -> int:
        with self._lock:
            self._entity += 1
            return self._entity

    def _open(self) -> None:
        o = self.opts
        rmw = o.convention == "rmw_zenoh"
        if rmw:
            tok = self.session.liveliness().declare_token(self.name.node_token())
            self._closers.append(tok.undeclare)
        keys = FleetKeys(o.fleet, o.prefix)
        self.topics: dict[tuple[str, str], _Topic] = {}
        self.tf = self._topic("/tf", TF_TYPE)
        for rid in o.robots:
            for leaf, ros_type in OUT_TOPICS.items():
                self.topics[(rid, leaf)] = self._topic(f"/{o.fleet}/{rid}/{leaf}", ros_type)
            self._subscribe(keys.status(rid), functools.partial(self._on_status, rid))
            if o.sim_prefix is not None:
                sim = SimKeys(o.fleet, o.sim_prefix)
                self._subscribe(sim.sense(rid), functools.partial(self._on_sense, rid))
            if o.agent_data:
                self._subscribe(keys.odom(rid), functools.partial(self._on_agent_odom, rid))
                self._subscribe(keys.scan(rid), functools.partial(self._on_agent_scan, rid))
        self.estop_pub = self.session.declare_publisher(keys.estop())
        self._closers.append(self.estop_pub.undeclare)
        self._ros_subscription(f"/{o.fleet}/estop", BOOL, self._on_estop)
        if o.teleop_robot is not None:
            self.teleop_pub = self.session.declare_publisher(
                keys.teleop(o.teleop_robot), express=True
            )
            self._closers.append(self.teleop_pub.undeclare)
            self._ros_subscription(f"/{o.fleet}/{o.teleop_robot}/cmd_vel", TWIST, self._on_twist)

    def _topic(self, topic: str, ros_type: str) -> _Topic:
        t = _Topic(self, topic, ros_type)
        self._closers.append(t.close)
        return t

    def _subscribe(self, key: str, cb: Callable[[Any], None]) -> None:
        def guarded(sample: Any) -> None:
            try:
                cb(sample)
            except Exception:
                with self._lock:
                    self.counters.errors += 1

        sub = self.session.declare_subscriber(key, guarded)
        self._closers.append(sub.undeclare)

    def _ros_subscription(self, topic: str, ros_type: str, cb: Callable[[bytes], None]) -> None:
        o = self.opts
        if o.convention == "rmw_zenoh":
            key = data_key_any_hash(topic, ros_type, o.domain)
            lv = self.name.endpoint_token(self.next_entity_id(), "MS", topic, ros_type)
            tok = self.session.liveliness().declare_token(lv)
            self._closers.append(tok.undeclare)
        else:
            key = data_key("bridge", topic, ros_type)

        def on_sample(sample: Any) -> None:
            if o.convention == "rmw_zenoh":
                att = sample.attachment
                if decode_attachment(None if att is None else att.to_bytes()) is None:
                    self._refuse("no rmw_zenoh attachment")
                    return
            cb(sample.payload.to_bytes())

        self._subscribe(key, on_sample)

    def _refuse(self, why: str) -> None:
        with self._lock:
            self.counters.refused[why] = self.counters.refused.get(why, 0) + 1

    def _put(self, t: _Topic, payload: bytes) -> None:
        t.put(payload)
        with self._lock:
            self.counters.published[t.topic] = self.counters.published.get(t.topic, 0) + 1

    # -- platoon -> ROS 2 ------------------------------------------------------------------

    def _frame(self, rid: str, leaf: str) -> str:
        return f"{self.opts.fleet}/{rid}/{leaf}"

    def _on_status(self, rid: str, sample: Any) -> None:
        msg = decode_status(sample.payload.to_bytes())
        if msg is None or msg.robot != rid:
            self._refuse("bad status")
            return
        # q first: it is the one a ROS 2 side may act on, and the only one whose latency
        # the benchmark holds to a target; the diagnostics (~50 us to encode) go last
        self._put(self.topics[(rid, "q")], cdr.encode_float64(msg.q_out))
        self._put(self.topics[(rid, "cmd_vel_out")], cdr.encode_twist(msg.u, msg.omega))
        stamp = cdr.Stamp.from_epoch(self.clock())
        if not msg.flags & Flags.DETECTION_STALE and msg.mode == "follow":
            x, y = msg.d * math.cos(msg.beta), msg.d * math.sin(msg.beta)
            self._put(
                self.topics[(rid, "detection")],
                cdr.encode_point_stamped(stamp, self._frame(rid, "base_link"), x, y, 0.0),
            )
        self._put(
            self.topics[(rid, "diagnostics")],
            cdr.encode_diagnostic_array(stamp, "", [diagnostic_status(self.opts.fleet, msg)]),
        )

    def _on_sense(self, rid: str, sample: Any) -> None:
        msg = decode_sense(sample.payload.to_bytes())
        if msg is None:
            self._refuse("bad sense")
            return
        stamp = cdr.Stamp.from_epoch(self.clock())
        if msg.odom is not None:
            self._odom(rid, stamp, *msg.odom)
        if msg.scan is not None:
            self._put(self.topics[(rid, "scan")], self.scan_payload(rid, stamp, msg))

    def _on_agent_odom(self, rid: str, sample: Any) -> None:
        msg = decode_odom(sample.payload.to_bytes())
        if msg is None or msg.robot != rid:
            self._refuse("bad odom")
            return
        self._odom(
            rid, cdr.Stamp.from_epoch(self.clock()), msg.x, msg.y, msg.theta, msg.u, msg.omega
        )

    def _on_agent_scan(self, rid: str, sample: Any) -> None:
        msg = decode_scan(sample.payload.to_bytes())
        if msg is None or msg.robot != rid:
            self._refuse("bad scan")
            return
        stamp = cdr.Stamp.from_epoch(self.clock())
        if msg.kind == KIND_RAYS:
            laser = self._frame(rid, "laser")
            x, y, yaw = msg.mount
            tf = cdr.Transform(stamp, self._frame(rid, "base_link"), laser, x, y, yaw)
            self._put(self.tf, cdr.encode_tf([tf]))
            o = self.opts
            scan = laser_scan_from_rays(stamp, laser, msg.data, o.range_min, o.range_max)
            self._put(self.topics[(rid, "scan")], scan)
        else:
            self._put(self.topics[(rid, "scan")], self.points_payload(rid, stamp, msg.data))

    def _odom(
        self, rid: str, stamp: cdr.Stamp, x: float, y: float, th: float, u: float, w: float
    ) -> None:
        tpl = self._templates.get(rid)
        if tpl is None:  # the frames are fixed per robot: their layout is built once
            odom, base = self._frame(rid, "odom"), self._frame(rid, "base_link")
            tpl = self._templates[rid] = (
                cdr.OdometryTemplate(odom, base),
                cdr.TfTemplate(odom, base),
            )
        self._put(self.topics[(rid, "odom")], tpl[0].encode(stamp, x, y, th, u, w))
        self._put(self.tf, tpl[1].encode(stamp, x, y, th))

    def scan_payload(self, rid: str, stamp: cdr.Stamp, msg: SenseMsg) -> bytes:
        """The sim sense message's scan (body-frame points) as a binned LaserScan."""
        pts = np.asarray(msg.scan, dtype=np.float64).reshape(-1, 2)
        return self.points_payload(rid, stamp, pts)

    def points_payload(self, rid: str, stamp: cdr.Stamp, points: np.ndarray) -> bytes:
        """The sim scan's body-frame points as a LaserScan on a uniform angle grid.

        The sim bridge sends returns as points, not rays; each lands in the bin of its
        bearing (``scan_resolution``; the nearest return wins), empty bins are +inf
        (REP 117: no return).
        """
        o = self.opts
        n = max(1, round(2 * math.pi / o.scan_resolution))
        inc = 2 * math.pi / n
        ranges = np.full(n, np.inf, dtype=np.float32)
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(pts):
            r = np.hypot(pts[:, 0], pts[:, 1])
            idx = np.rint((np.arctan2(pts[:, 1], pts[:, 0]) + math.pi) / inc).astype(int) % n
            ranges = bin_nearest(idx, r.astype(np.float32), ranges)
        return cdr.encode_laser_scan(
            stamp,
            self._frame(rid, "laser"),
            -math.pi,
            math.pi - inc,
            inc,
            0.0,
            0.0,
            o.range_min,
            o.range_max,
            ranges,
        )

    # -- ROS 2 -> platoon ------------------------------------------------------------------

    def _on_twist(self, payload: bytes) -> None:
        tw = cdr.decode_twist(payload)
        if tw is None:
            self._refuse("bad Twist")
            return
        u = min(MAX_TELEOP_U, max(-MAX_TELEOP_U, tw[0]))
        w = min(MAX_TELEOP_OMEGA, max(-MAX_TELEOP_OMEGA, tw[5]))
        with self._lock:
            self._teleop_seq += 1
            seq = self._teleop_seq
            self.counters.teleop_forwarded += 1
        # the same message platoon-teleop sends: the leader's guard and timeout judge it
        self.teleop_pub.put(TeleopMsg(seq, time.monotonic(), u, w).encode())

    def _on_estop(self, payload: bytes) -> None:
        v = cdr.decode_bool(payload)
        if v is None:
            self._refuse("bad Bool")
            return
        if not v and not self.opts.operator_release:
            self._refuse("release from ROS 2 without an operator")
            return
        msg = EstopMsg(v, time.time_ns() // 1000, time.time(), self.opts.operator)
        self.estop_pub.put(msg.encode())
        with self._lock:
            if v:
                self.counters.estop_engaged += 1
            else:
                self.counters.estop_released += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for c in reversed(self._closers):
            with contextlib.suppress(Exception):
                c()


def diagnostic_status(fleet: str, msg: StatusMsg) -> cdr.DiagStatus:
    """One robot's DiagnosticStatus: OK, WARN on any stale input, ERROR on e-stop/fault."""
    flags = Flags(msg.flags)
    held = [name for f, name in _FLAG_NAMES.items() if flags & f]
    level = 2 if flags & _ERROR_FLAGS else (1 if held else 0)
    return cdr.DiagStatus(
        level,
        f"{fleet}/{msg.robot}",
        ", ".join(held) if held else msg.mode,
        msg.robot,
        (
            ("mode", msg.mode),
            ("q_in", f"{msg.q_in:.6g}"),
            ("q_out", f"{msg.q_out:.6g}"),
            ("d", f"{msg.d:.6g}"),
            ("beta", f"{msg.beta:.6g}"),
            ("u", f"{msg.u:.6g}"),
            ("omega", f"{msg.omega:.6g}"),
            ("flags", str(int(msg.flags))),
        ),
    )


def laser_scan_from_rays(
    stamp: cdr.Stamp, frame: str, rays: np.ndarray, range_min: float, range_max: float
) -> bytes:
    """A raw sweep ((N, 2) angle, range) as a LaserScan, nothing resampled: every range
    in device order on the grid from the first node's angle to the last one's (what
    rplidar_ros does); a clockwise sweep is reversed so the increment is positive."""
    a, r = rays[:, 0], rays[:, 1]
    if len(a) >= 2 and a[-1] < a[0]:
        a, r = a[::-1], r[::-1]
    n = len(a)
    lo = float(a[0]) if n else 0.0
    hi = float(a[-1]) if n else 0.0
    inc = (hi - lo) / (n - 1) if n >= 2 else 0.0
    return cdr.encode_laser_scan(stamp, frame, lo, hi, inc, 0.0, 0.0, range_min, range_max, r)


def bin_nearest(idx: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out`` with ``out[i]`` = the smallest ``r`` whose ``idx`` is ``i`` (bins without
    one keep their value): sorted by (bin, range), the first of each bin is written,
    so every index is assigned once (np.minimum.at does the same at ~3x the cost)."""
    order = np.lexsort((r, idx))
    i, v = idx[order], r[order]
    first = np.ones(len(i), dtype=bool)
    first[1:] = i[1:] != i[:-1]
    out[i[first]] = v[first]
    return out
