"""The robot's odometry and range scans on platoon keys, for observers.

Why: ``platoon-ros2`` shows a robot to ROS 2 (``/<fleet>/<id>/odom``, ``/tf``,
``/<fleet>/<id>/scan``), but on hardware nothing else carries odometry or scans
off the robot (in simulation the sim bridge's sense key does). No robot of the
platoon reads these keys: the law uses only q and its own sensors, so they are
telemetry, published at a limited rate (``link.odom_hz``, ``link.scan_hz``; 0 = off)
after the tick's command is out (:meth:`agent.runtime.act.Actuator.report`), with
``DROP`` congestion control and low priority, and never raising into the loop.

Layouts (Zenoh serialisation, :mod:`drivers.codec`; little-endian):

=========  ==================================================================
OdomMsg    u8 ver=1, str<=64 robot, u64 seq, f64 stamp, f64 x, f64 y,
           f64 theta, f64 u, f64 omega
ScanMsg    u8 ver=1, str<=64 robot, u64 seq, f64 stamp, u8 kind, f64 mount_x,
           f64 mount_y, f64 mount_yaw, bytes data
=========  ==================================================================

``stamp`` is the agent's clock (monotonic on a robot, sim time in simulation).
``ScanMsg.kind`` 1 (``rays``): ``data`` is float32 pairs (angle, range) of every
node of the sweep in device order, angles counter-clockwise in the sensor frame,
``inf`` = no echo or filtered (:class:`drivers.base.Rays`, nothing resampled);
kind 0 (``points``): float32 (x, y) body-frame points (a driver without rays, e.g.
the simulator's), mount zero.
"""

from __future__ import annotations

import contextlib
import functools
import math
import struct
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.core.keys import FleetKeys, validate_id
from drivers.base import Odometry, Rays, Scan
from drivers.codec import DecodeError, Reader, Writer, varint

VERSION = 1
MAX_ID_BYTES = 64
MAX_SCAN_NODES = 8192
"""An RPLIDAR A3 at 10 Hz has 1600 nodes a rotation; the cap only bounds decoding."""
KIND_POINTS = 0
KIND_RAYS = 1


_ODOM = struct.Struct("<Q6d")
_SCAN = struct.Struct("<QdB3d")


@functools.lru_cache(maxsize=64)
def _head(robot: str) -> bytes:
    """Version byte and robot id (a Zenoh-serialised str), the same for every message
    of a robot: encoded once (``Writer`` per field costs ~15 us a message)."""
    return bytes(Writer().u8(VERSION).string(robot))


@dataclass(frozen=True)
class OdomMsg:
    robot: str
    seq: int
    stamp: float
    x: float
    y: float
    theta: float
    u: float
    omega: float

    def encode(self) -> bytes:
        return _head(self.robot) + _ODOM.pack(
            self.seq, self.stamp, self.x, self.y, self.theta, self.u, self.omega
        )


@dataclass(frozen=True)
class ScanMsg:
    robot: str
    seq: int
    stamp: float
    kind: int
    mount: tuple[float, float, float]
    data: np.ndarray
    """(N, 2) float32: (angle, range) for ``rays``, (x, y) for ``points``."""

    def encode(self) -> bytes:
        raw = np.ascontiguousarray(self.data, dtype="<f4").tobytes()
        return b"".join(
            (
                _head(self.robot),
                _SCAN.pack(self.seq, self.stamp, self.kind, *self.mount),
                varint(len(raw)),
                raw,
            )
        )


def scan_msg(robot: str, seq: int, scan: Scan) -> ScanMsg:
    """A scan as sent: its raw rays when the driver kept them, else its points."""
    rays: Rays | None = scan.rays
    if rays is not None:
        data = np.empty((len(rays.angles), 2), dtype="<f4")
        data[:, 0] = rays.angles
        data[:, 1] = rays.ranges
        return ScanMsg(robot, seq, scan.stamp, KIND_RAYS, rays.mount, data)
    pts = np.asarray(scan.points, dtype="<f4").reshape(-1, 2)
    return ScanMsg(robot, seq, scan.stamp, KIND_POINTS, (0.0, 0.0, 0.0), pts)


def _reader(payload: object) -> Reader:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError("not bytes")
    r = Reader(payload)
    if r.u8() != VERSION:
        raise DecodeError("unknown version")
    return r


def decode_odom(payload: bytes) -> OdomMsg | None:
    """Never raises: None for anything malformed (version, truncation, NaN, bad id)."""
    try:
        r = _reader(payload)
        robot = validate_id(r.string(MAX_ID_BYTES), "robot")
        seq = r.u64()
        f = r.finite_f64
        msg = OdomMsg(robot, seq, f(), f(), f(), f(), f(), f())
        r.end()
        return msg
    except Exception:
        return None


def decode_scan(payload: bytes) -> ScanMsg | None:
    """Never raises: None for anything malformed; ranges may be +inf (no return)."""
    try:
        r = _reader(payload)
        robot = validate_id(r.string(MAX_ID_BYTES), "robot")
        seq, stamp, kind = r.u64(), r.finite_f64(), r.u8()
        mount = (r.finite_f64(), r.finite_f64(), r.finite_f64())
        raw = r.raw(8 * MAX_SCAN_NODES)
        r.end()
        if kind not in (KIND_POINTS, KIND_RAYS) or len(raw) % 8:
            return None
        data = np.frombuffer(raw, dtype="<f4").reshape(-1, 2)
        if np.isnan(data).any() or (kind == KIND_POINTS and not np.isfinite(data).all()):
            return None
        if kind == KIND_RAYS and not np.isfinite(data[:, 0]).all():
            return None
        return ScanMsg(robot, seq, stamp, kind, mount, data)
    except Exception:
        return None


_SLACK_S = 1e-6
"""A tick this close to its due time is on time (a 100 Hz clock's float steps)."""


def _next(due: float, now: float, period: float) -> float:
    """The next due time on the ``period`` grid (so 10 Hz stays 10 Hz on a 100 Hz
    loop), restarted from ``now`` after a pause longer than a period."""
    nxt = due + period
    return nxt if nxt > now else now + period


class RobotDataPublisher:
    """Publishes a robot's odometry and new scans at their rates, on its session.

    :meth:`publish` is called once a tick with what the tick sensed. On the ticks
    where nothing is due it is one comparison; when something is due it only hands
    the (immutable) odometry and scan to a sender thread, which encodes and puts them
    while the loop waits for its next tick: a put of a 3 KB scan costs ~0.1 ms on a
    loaded machine right after a sleep, which the tick must not pay
    (``python -m benchmarks.ros2_bench``). A scan is sent only when it is new (its
    stamp changed); a hand-off not yet sent is replaced by the newer one (counted in
    ``superseded``). Errors are counted, never raised.
    """

    def __init__(
        self,
        session: Any,
        keys: FleetKeys,
        robot_id: str,
        odom_hz: float,
        scan_hz: float,
    ) -> None:
        import zenoh

        self.robot_id = validate_id(robot_id, "robot_id")
        self.odom_period = 1.0 / odom_hz if odom_hz > 0 else math.inf
        self.scan_period = 1.0 / scan_hz if scan_hz > 0 else math.inf
        self._odom_next = -math.inf
        self._scan_next = -math.inf
        self._scan_stamp: float | None = None
        self._seq_odom = 0
        self._seq_scan = 0
        self.sent = {"odom": 0, "scan": 0}
        self.errors = 0
        self.superseded = 0
        self._cv = threading.Condition()
        self._odom_due: Odometry | None = None
        self._scan_due: Scan | None = None
        self._closed = False
        self._pubs: list[Any] = []
        opts: dict[str, Any] = {
            "priority": zenoh.Priority.DATA_LOW,
            "congestion_control": zenoh.CongestionControl.DROP,
        }
        self._pub_odom = None
        self._pub_scan = None
        if odom_hz > 0:
            self._pub_odom = session.declare_publisher(keys.odom(robot_id), **opts)
            self._pubs.append(self._pub_odom)
        if scan_hz > 0:
            self._pub_scan = session.declare_publisher(keys.scan(robot_id), **opts)
            self._pubs.append(self._pub_scan)
        self._thread: threading.Thread | None = None
        if self._pubs:
            self._thread = threading.Thread(
                target=self._send_loop, name=f"robot-data-{robot_id}", daemon=True
            )
            self._thread.start()

    def publish(self, now: float, odometry: Odometry | None, scan: Scan | None) -> None:
        """Hand what is due to the sender (never blocks on I/O, never raises)."""
        due = now + _SLACK_S
        if due < self._odom_next and due < self._scan_next:
            return  # the common tick: nothing due
        odo = None
        if odometry is not None and self._pub_odom is not None and due >= self._odom_next:
            self._odom_next = _next(self._odom_next, now, self.odom_period)
            odo = odometry
        new_scan = None
        if (
            scan is not None
            and self._pub_scan is not None
            and due >= self._scan_next
            and scan.stamp != self._scan_stamp
        ):
            self._scan_next = _next(self._scan_next, now, self.scan_period)
            self._scan_stamp = scan.stamp
            new_scan = scan
        if odo is None and new_scan is None:
            return
        with self._cv:
            if odo is not None:
                self.superseded += self._odom_due is not None
                self._odom_due = odo
            if new_scan is not None:
                self.superseded += self._scan_due is not None
                self._scan_due = new_scan
            self._cv.notify()

    def _send_loop(self) -> None:
        while True:
            with self._cv:
                while self._odom_due is None and self._scan_due is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                odo, scan = self._odom_due, self._scan_due
                self._odom_due = self._scan_due = None
            self._send(odo, scan)

    def _send(self, o: Odometry | None, scan: Scan | None) -> None:
        try:  # a closed session, a NaN pose: telemetry never stops the loop
            if o is not None and self._pub_odom is not None:
                self._seq_odom += 1
                msg = OdomMsg(
                    self.robot_id, self._seq_odom, o.stamp, o.x, o.y, o.theta, o.u, o.omega
                )
                self._pub_odom.put(msg.encode())
                self.sent["odom"] += 1
            if scan is not None and self._pub_scan is not None:
                self._seq_scan += 1
                self._pub_scan.put(scan_msg(self.robot_id, self._seq_scan, scan).encode())
                self.sent["scan"] += 1
        except Exception:
            self.errors += 1

    def idle(self) -> bool:
        """Nothing handed over is waiting to be sent (tests, benchmarks)."""
        with self._cv:
            return self._odom_due is None and self._scan_due is None

    def counters(self) -> dict[str, int]:
        return {**self.sent, "errors": self.errors, "superseded": self.superseded}

    def close(self) -> None:
        """Stop the sender (what it has not sent is dropped), undeclare. Idempotent."""
        with self._cv:
            self._closed = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        pubs, self._pubs = self._pubs, []
        self._pub_odom = self._pub_scan = None
        for p in pubs:
            with contextlib.suppress(Exception):
                p.undeclare()
