"""A ROS 2 base as platoon member: ``ros2_twist`` (motor board) and ``ros2_scan`` (range
sensor), reached over Zenoh with rmw_zenoh's or zenoh-bridge-ros2dds' keys; no ROS needed.

- ``ros2_twist`` publishes ``geometry_msgs/msg/Twist`` on ``<namespace>/cmd_vel`` (what the
  guard let through: the agent calls :meth:`command` only with guarded values) and reads
  ``nav_msgs/msg/Odometry`` from ``<namespace>/odom``. ``status().connected`` is false
  once no odometry arrived for ``timeout_s`` (the agent then stops, as for any motor
  board that went quiet); ``stop()`` and ``close()`` publish a zero Twist.
- ``ros2_scan`` reads ``sensor_msgs/msg/LaserScan`` from ``<namespace>/scan`` and keeps
  every finite return inside [range_min, range_max] of the message (and of the config)
  as a body-frame point (the laser's mount pose from the config; nothing is resampled).

Incoming CDR is decoded with ``rosbags`` (the ``ros2`` extra); a sample that does not
decode, or (rmw_zenoh) carries no attachment, is dropped and counted. Each driver opens
its own Zenoh session from its section (explicit endpoints, multicast scouting off).
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from drivers.base import (
    Clock,
    DriverConfigError,
    MotorBoard,
    MotorStatus,
    Odometry,
    Rays,
    Scan,
    Sensor,
    monotonic_clock,
)
from drivers.ros2 import cdr
from drivers.ros2.rmw import (
    CONVENTIONS,
    Convention,
    NodeName,
    data_key,
    data_key_any_hash,
    decode_attachment,
    encode_attachment,
    gid_of,
)

TWIST = "geometry_msgs/msg/Twist"
ODOM = "nav_msgs/msg/Odometry"
LASER = "sensor_msgs/msg/LaserScan"


@dataclass
class Ros2BaseConfig:
    """Shared by the ros2_* drivers: how to reach the ROS 2 graph."""

    type: str = ""
    connect: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = field(default_factory=list)
    convention: str = "rmw_zenoh"
    domain: int = 0
    namespace: str = ""
    """ROS 2 namespace of the base's topics, e.g. ``/robot1`` (TurtleBot 4 with a namespace)."""
    timeout_s: float = 0.5

    def validate(self) -> None:
        if self.convention not in CONVENTIONS:
            raise DriverConfigError("convention", f"{self.convention!r} not one of {CONVENTIONS}")
        if not isinstance(self.domain, int) or not 0 <= self.domain <= 232:
            raise DriverConfigError("domain", "must be an integer in [0, 232]")
        if not isinstance(self.namespace, str) or "//" in self.namespace:
            raise DriverConfigError("namespace", "must be a ROS 2 namespace such as /robot1")
        if not self.connect and not self.listen:
            raise DriverConfigError("connect", "needs at least one endpoint (or listen)")
        for name in ("connect", "listen"):
            for ep in getattr(self, name):
                if not isinstance(ep, str) or "/" not in ep:
                    raise DriverConfigError(name, f"{ep!r} is not a Zenoh endpoint")
        if not (isinstance(self.timeout_s, int | float) and 0 < self.timeout_s < math.inf):
            raise DriverConfigError("timeout_s", "must be a finite number > 0")

    def topic(self, leaf: str) -> str:
        return f"{self.namespace.rstrip('/')}/{leaf}" if self.namespace else f"/{leaf}"


@dataclass
class Ros2TwistConfig(Ros2BaseConfig):
    type: str = "ros2_twist"
    cmd_vel_topic: str = "cmd_vel"
    odom_topic: str = "odom"


@dataclass
class Ros2ScanConfig(Ros2BaseConfig):
    type: str = "ros2_scan"
    scan_topic: str = "scan"
    mount_x: float = 0.0
    mount_y: float = 0.0
    mount_yaw: float = 0.0
    min_range: float = 0.0
    max_range: float = math.inf


def _open_session(cfg: Ros2BaseConfig) -> Any:
    import zenoh

    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    zc.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(zc)


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


class _Ros2Endpoint:
    """A session, a node token and helpers for one driver."""

    def __init__(self, cfg: Ros2BaseConfig, node: str) -> None:
        self.cfg = cfg
        self.session = _open_session(cfg)
        self.rmw = cfg.convention == "rmw_zenoh"
        self.name = NodeName(cfg.domain, str(self.session.info.zid()), 0, node)
        self._n = 0
        self._closers: list[Any] = []
        if self.rmw:
            self._closers.append(self.session.liveliness().declare_token(self.name.node_token()))
        self.dropped = 0

    def _next(self) -> int:
        self._n += 1
        return self._n

    def publisher(self, topic: str, ros_type: str) -> Any:
        conv: Convention = "rmw_zenoh" if self.rmw else "bridge"
        pub = self.session.declare_publisher(data_key(conv, topic, ros_type, self.cfg.domain))
        gid = b"\x00" * 16
        if self.rmw:
            lv = self.name.endpoint_token(self._next(), "MP", topic, ros_type)
            gid = gid_of(lv)
            self._closers.append(self.session.liveliness().declare_token(lv))
        seq = [0]
        lock = threading.Lock()

        def put(payload: bytes) -> None:
            if not self.rmw:
                pub.put(payload)
                return
            with lock:
                seq[0] += 1
                pub.put(payload, attachment=encode_attachment(seq[0], time.time_ns(), gid))

        self._closers.append(pub)
        return put

    def subscribe(self, topic: str, ros_type: str, cb: Any) -> None:
        if self.rmw:
            key = data_key_any_hash(topic, ros_type, self.cfg.domain)
            lv = self.name.endpoint_token(self._next(), "MS", topic, ros_type)
            self._closers.append(self.session.liveliness().declare_token(lv))
        else:
            key = data_key("bridge", topic, ros_type)

        def on(sample: Any) -> None:
            try:
                if self.rmw:
                    att = sample.attachment
                    if decode_attachment(None if att is None else att.to_bytes()) is None:
                        self.dropped += 1
                        return
                cb(sample.payload.to_bytes())
            except Exception:
                self.dropped += 1

        self._closers.append(self.session.declare_subscriber(key, on))

    def close(self) -> None:
        for c in reversed(self._closers):
            with contextlib.suppress(Exception):
                c.undeclare()
        self.session.close()


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class Ros2TwistMotor(MotorBoard):
    """A ROS 2 base's ``cmd_vel`` / ``odom`` as a motor board."""

    config_type: ClassVar[type[Any] | None] = Ros2TwistConfig

    def __init__(self, cfg: Ros2TwistConfig, clock: Clock = monotonic_clock) -> None:
        cfg.validate()
        self.cfg = cfg
        self.clock = clock
        self._lock = threading.Lock()
        self._odom: Odometry | None = None
        self._ep: _Ros2Endpoint | None = None
        self._put: Any = None

    def _open(self) -> None:
        ts = _typestore()
        self._ep = _Ros2Endpoint(self.cfg, "platoon_ros2_twist")
        self._put = self._ep.publisher(self.cfg.topic(self.cfg.cmd_vel_topic), TWIST)

        def on_odom(payload: bytes) -> None:
            m = ts.deserialize_cdr(payload, ODOM)
            p, t = m.pose.pose, m.twist.twist
            vals = (p.position.x, p.position.y, _yaw(p.orientation), t.linear.x, t.angular.z)
            if not all(math.isfinite(v) for v in vals):
                raise ValueError("non-finite odometry")
            with self._lock:
                self._odom = Odometry(self.clock(), *vals)

        self._ep.subscribe(self.cfg.topic(self.cfg.odom_topic), ODOM, on_odom)

    def command(self, u: float, omega: float) -> None:
        if self._put is None or self.closed:
            return
        if not (math.isfinite(u) and math.isfinite(omega)):
            u = omega = 0.0
        self._put(cdr.encode_twist(float(u), float(omega)))

    def stop(self) -> None:
        self.command(0.0, 0.0)

    def odometry(self) -> Odometry | None:
        with self._lock:
            return self._odom

    def status(self) -> MotorStatus | None:
        o = self.odometry()
        now = self.clock()
        fresh = o is not None and now - o.stamp <= self.cfg.timeout_s
        return MotorStatus(now, connected=fresh, motors_enabled=fresh)

    @property
    def dropped(self) -> int:
        return 0 if self._ep is None else self._ep.dropped

    def _shutdown(self) -> None:
        if self._ep is not None:
            try:
                self.stop()
            finally:
                self._put = None
                self._ep.close()


class Ros2ScanSensor(Sensor[Scan]):
    """A ROS 2 LaserScan as the range sensor."""

    config_type: ClassVar[type[Any] | None] = Ros2ScanConfig

    def __init__(self, cfg: Ros2ScanConfig, clock: Clock = monotonic_clock) -> None:
        cfg.validate()
        self.cfg = cfg
        self.clock = clock
        self._lock = threading.Lock()
        self._scan: Scan | None = None
        self._ep: _Ros2Endpoint | None = None

    def _open(self) -> None:
        ts = _typestore()
        self._ep = _Ros2Endpoint(self.cfg, "platoon_ros2_scan")
        self._ep.subscribe(self.cfg.topic(self.cfg.scan_topic), LASER, lambda p: self._latch(ts, p))

    def _latch(self, ts: Any, payload: bytes) -> None:
        m = ts.deserialize_cdr(payload, LASER)
        self._scan = Scan(self.clock(), scan_points(m, self.cfg), scan_rays(m, self.cfg))

    def latest(self) -> Scan | None:
        return self._scan

    def _shutdown(self) -> None:
        if self._ep is not None:
            self._ep.close()


def scan_points(m: Any, cfg: Ros2ScanConfig) -> np.ndarray:
    """Body-frame (N, 2) points of a LaserScan: every finite return within both ranges."""
    r = np.asarray(m.ranges, dtype=np.float64)
    a = m.angle_min + m.angle_increment * np.arange(len(r)) + cfg.mount_yaw
    lo = max(float(m.range_min), cfg.min_range)
    hi = min(float(m.range_max), cfg.max_range)
    ok = np.isfinite(r) & (r >= lo) & (r <= hi)
    r, a = r[ok], a[ok]
    return np.column_stack([cfg.mount_x + r * np.cos(a), cfg.mount_y + r * np.sin(a)])


def scan_rays(m: Any, cfg: Ros2ScanConfig) -> Rays:
    """The LaserScan's own rays (its angle grid and every range, unfiltered), so
    an observer sees exactly what the base published."""
    r = np.asarray(m.ranges, dtype=np.float32)
    a = (m.angle_min + m.angle_increment * np.arange(len(r))).astype(np.float32)
    return Rays(a, r, (cfg.mount_x, cfg.mount_y, cfg.mount_yaw))
