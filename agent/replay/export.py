"""``platoon-export RUN --mcap FILE``: a run's tick logs as ROS 2 messages in MCAP.

CDR-serialised with ``rosbags`` (no ROS install needed), written with the
``mcap`` library (profile ``ros2``, schemas ``ros2msg``), so the run opens in
Foxglove Studio or ``ros2 bag``. Per robot ``<id>``:

* ``/<id>/cmd_vel`` geometry_msgs/msg/Twist: the command after the guard, every tick;
* ``/<id>/q`` std_msgs/msg/Float64: q out, every tick (followers; the leader sends none);
* ``/<id>/odom`` nav_msgs/msg/Odometry: the motor board's odometry (frame ``<id>/odom``);
* ``/<id>/detection`` geometry_msgs/msg/PointStamped: the predecessor in the body
  frame, on every tick that had one;
* ``/<id>/scan`` sensor_msgs/msg/LaserScan: every new scan (not every tick),
  binned into ``--beams`` beams over [-pi, pi) (a beam with no return is +inf);
* ``/tf`` tf2_msgs/msg/TFMessage: ``<id>/odom -> <id>`` every tick (the sim's
  odometry is exact: ground truth), ``/tf_static`` ``world -> <id>/odom`` from the
  scenario's start poses (in-process logs: odometry is already in the world frame).

Stamps: a message's header stamp and its MCAP log time are the robot's clock
mapped onto the wall-clock epoch. In simulation all robots share one clock, so
one offset (the earliest ``wall - now`` of any robot) keeps them aligned; on
hardware each robot's monotonic clock gets its own offset (its first tick's).
Both the robot's own stamp and the epoch stamp are in the log (``now``, ``wall``).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agent.core.cliargs import EXIT_BAD_CONFIG, OneLineParser
from agent.replay.ticklog import Segment, Tick, iter_robot_segments, segments_of

TYPES = {
    "scan": "sensor_msgs/msg/LaserScan",
    "cmd_vel": "geometry_msgs/msg/Twist",
    "odom": "nav_msgs/msg/Odometry",
    "detection": "geometry_msgs/msg/PointStamped",
    "q": "std_msgs/msg/Float64",
}
TF = "tf2_msgs/msg/TFMessage"

_MISSING = "platoon-export needs mcap and rosbags: pip install 'platoon[replay]'"


def _is_sim(seg: Segment) -> bool:
    if seg.header.get("source") == "inprocess":
        return True
    drivers = (seg.header.get("config") or {}).get("drivers") or {}
    return bool(drivers) and all(d.get("type") == "sim" for d in drivers.values())


def scan_ranges(points: np.ndarray, beams: int) -> np.ndarray:
    """Body-frame points -> ``beams`` ranges over [-pi, pi) (nearest per beam, inf: none)."""
    out = np.full(beams, np.inf, dtype=np.float32)
    if len(points) == 0:
        return out
    r = np.hypot(points[:, 0], points[:, 1])
    inc = 2.0 * math.pi / beams
    k = np.round((np.arctan2(points[:, 1], points[:, 0]) + math.pi) / inc).astype(int) % beams
    order = np.argsort(-r)  # nearest last: it wins the assignment
    out[k[order]] = r[order].astype(np.float32)
    return out


def _start_poses(run: Path, ids: list[str], scenario: str | None) -> dict[str, tuple[float, ...]]:
    """World pose of each robot's odometry frame: the start poses ``platoon-sim``
    wrote into ``summary.json`` (or into the summary named by ``scenario``).

    Read from the run, not from the scenario file: the exporter is a tool of the
    robot side and loads nothing of the simulator (tests/unit/test_layering.py)."""
    import json

    path = Path(scenario) if scenario else run / "summary.json"
    try:
        poses = json.loads(path.read_text())["start_poses"]
        return {rid: tuple(float(v) for v in poses[rid]) for rid in ids if rid in poses}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


class _Messages:
    """The ROS 2 message constructors export needs, built once from one typestore.

    Kept apart from the writing so each topic's message is one small method and
    the per-tick loop reads as "which topics does this tick feed"."""

    def __init__(self, ts: Any) -> None:
        self.T = T = ts.types
        self.Time = T["builtin_interfaces/msg/Time"]
        self.Header = T["std_msgs/msg/Header"]
        self.Vector3 = T["geometry_msgs/msg/Vector3"]
        self.Point = T["geometry_msgs/msg/Point"]
        self.Quat = T["geometry_msgs/msg/Quaternion"]
        self.Pose = T["geometry_msgs/msg/Pose"]
        self.Twist = T["geometry_msgs/msg/Twist"]
        self.Transform = T["geometry_msgs/msg/Transform"]
        self.TransformStamped = T["geometry_msgs/msg/TransformStamped"]
        self.cov = np.zeros(36, dtype=np.float64)

    def stamp(self, t: float) -> Any:
        sec = math.floor(t)
        return self.Time(sec=int(sec), nanosec=min(round((t - sec) * 1e9), 999_999_999))

    def header(self, t: float, frame: str) -> Any:
        return self.Header(stamp=self.stamp(t), frame_id=frame)

    def quat(self, th: float) -> Any:
        return self.Quat(x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))

    def tf(self, t: float, parent: str, child: str, x: float, y: float, th: float) -> Any:
        return self.TransformStamped(
            header=self.header(t, parent),
            child_frame_id=child,
            transform=self.Transform(
                translation=self.Vector3(x=x, y=y, z=0.0), rotation=self.quat(th)
            ),
        )

    def twist(self, u: float, w: float) -> Any:
        return self.Twist(
            linear=self.Vector3(x=u, y=0.0, z=0.0),
            angular=self.Vector3(x=0.0, y=0.0, z=w),
        )

    def odometry(self, o: Any, t: float, rid: str) -> Any:
        T = self.T
        return T[TYPES["odom"]](
            header=self.header(t, f"{rid}/odom"),
            child_frame_id=rid,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.Pose(
                    position=self.Point(x=o.x, y=o.y, z=0.0), orientation=self.quat(o.theta)
                ),
                covariance=self.cov,
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.twist(o.u, o.omega), covariance=self.cov
            ),
        )

    def scan(self, points: np.ndarray, t: float, rid: str, beams: int) -> Any:
        ranges = scan_ranges(points, beams)
        finite = ranges[np.isfinite(ranges)]
        return self.T[TYPES["scan"]](
            header=self.header(t, rid),
            angle_min=-math.pi,
            angle_max=math.pi - 2 * math.pi / beams,
            angle_increment=2 * math.pi / beams,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.0,
            range_max=float(finite.max()) if len(finite) else 0.0,
            ranges=ranges,
            intensities=np.zeros(0, dtype=np.float32),
        )


class _McapOut:
    """An MCAP writer that registers a schema and a channel on a topic's first
    message and counts the messages per topic (what export returns)."""

    def __init__(self, writer: Any, ts: Any) -> None:
        self.w = writer
        self.ts = ts
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, typename: str) -> int:
        if typename not in self.schemas:
            text, _ = self.ts.generate_msgdef(typename, ros_version=2)
            self.schemas[typename] = self.w.register_schema(typename, "ros2msg", text.encode())
        if topic not in self.channels:
            self.channels[topic] = self.w.register_channel(topic, "cdr", self.schemas[typename])
            self.counts[topic] = 0
        return self.channels[topic]

    def put(self, topic: str, typename: str, msg: Any, t: float) -> None:
        ch = self.channel(topic, typename)
        ns = round(t * 1e9)
        data = bytes(self.ts.serialize_cdr(msg, typename))
        self.w.add_message(ch, log_time=ns, data=data, publish_time=ns)
        self.counts[topic] += 1


def _clock_offsets(robots: list[tuple[str, list[Segment]]]) -> dict[str, float]:
    """Per robot, what maps its clock onto the wall-clock epoch: its first tick's
    ``wall - now``; in simulation (one shared clock) the earliest of them for all,
    so the robots stay aligned."""
    sim = all(_is_sim(s[0]) for _, s in robots)
    offsets: dict[str, float] = {}
    for rid, segs in robots:
        first = next((t for s in segs for t in s.ticks), None)
        offsets[rid] = 0.0 if first is None else first.wall - first.inputs.now
    if sim and offsets:
        common = min(offsets.values())
        offsets = dict.fromkeys(offsets, common)
    return offsets


def _put_tf_static(
    out: _McapOut,
    m: _Messages,
    robots: list[tuple[str, list[Segment]]],
    offsets: dict[str, float],
    starts: dict[str, tuple[float, ...]],
) -> None:
    """``world -> <id>/odom`` for every robot, stamped at the earliest first tick."""
    t0 = min(
        (t.inputs.now + offsets[rid] for rid, segs in robots for s in segs for t in s.ticks[:1]),
        default=0.0,
    )
    statics = []
    for rid, _ in robots:
        sx, sy, sth = starts.get(rid, (0.0, 0.0, 0.0))
        statics.append(m.tf(t0, "world", f"{rid}/odom", sx, sy, sth))
    out.put("/tf_static", TF, m.T[TF](transforms=statics), t0)


def _put_tick(
    out: _McapOut,
    m: _Messages,
    rid: str,
    tick: Tick,
    off: float,
    beams: int,
    last_scan: float | None,
) -> float | None:
    """One tick's messages, in a fixed order (cmd_vel, q, odom, tf, detection,
    scan: the order channels get registered in, so the file is reproducible).
    Returns the stamp of the last scan written (a segment's first tick repeats it)."""
    x, rec = tick.inputs, tick.record
    t = x.now + off
    out.put(f"/{rid}/cmd_vel", TYPES["cmd_vel"], m.twist(float(rec["u"]), float(rec["w"])), t)
    if rec["q_out"] is not None:
        out.put(f"/{rid}/q", TYPES["q"], m.T[TYPES["q"]](data=float(rec["q_out"])), t)
    o = x.odometry
    if o is not None:
        to = o.stamp + off
        out.put(f"/{rid}/odom", TYPES["odom"], m.odometry(o, to, rid), to)
        tfm = m.T[TF](transforms=[m.tf(to, f"{rid}/odom", rid, o.x, o.y, o.theta)])
        out.put("/tf", TF, tfm, to)
    d = x.detection
    if d is not None:
        pt = m.T[TYPES["detection"]](
            header=m.header(d.stamp + off, rid), point=m.Point(x=d.x, y=d.y, z=0.0)
        )
        out.put(f"/{rid}/detection", TYPES["detection"], pt, d.stamp + off)
    sc = x.scan
    if sc is not None and sc.stamp != last_scan:
        last_scan = sc.stamp
        out.put(
            f"/{rid}/scan",
            TYPES["scan"],
            m.scan(sc.points, sc.stamp + off, rid, beams),
            sc.stamp + off,
        )
    return last_scan


def export_mcap(
    run: str | Path, out: str | Path, beams: int = 360, scenario: str | None = None
) -> dict[str, int]:
    """Write the MCAP file; returns the message count per topic."""
    try:
        from mcap.writer import Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise SystemExit(_MISSING) from None
    from agent.core.files import atomic_output

    run = Path(run)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    m = _Messages(ts)
    robots = list(iter_robot_segments(run))
    offsets = _clock_offsets(robots)
    inprocess = all(s[0].header.get("source") == "inprocess" for _, s in robots)
    starts = {} if inprocess else _start_poses(run, [r for r, _ in robots], scenario)

    with atomic_output(out) as f:
        w = Writer(f)
        w.start(profile="ros2", library="platoon-export")
        mc = _McapOut(w, ts)
        _put_tf_static(mc, m, robots, offsets, starts)
        for rid, segs in robots:
            last_scan: float | None = None  # stamp: a segment's first tick repeats its scan
            for seg in segs:
                for tick in seg.ticks:
                    last_scan = _put_tick(mc, m, rid, tick, offsets[rid], beams, last_scan)
        w.finish()
    return mc.counts


def main(argv: Sequence[str] | None = None) -> int:
    p = OneLineParser(
        prog="platoon-export",
        description=(
            "Write a run's tick logs as ROS 2 messages (CDR) in an MCAP file for Foxglove "
            "Studio / ros2 bag: per robot /<id>/scan, /cmd_vel, /odom, /detection, /q, and "
            "/tf, /tf_static. Needs the replay extra (mcap, rosbags)."
        ),
    )
    p.add_argument(
        "run",
        metavar="RUN",
        help="a run directory (with ticks/), a ticks/ directory or one .ticks file",
    )
    p.add_argument(
        "--mcap", required=True, metavar="FILE", help="the MCAP file to write (atomically)"
    )
    p.add_argument(
        "--beams", type=int, default=360, help="LaserScan beams over 360 degrees (default 360)"
    )
    p.add_argument(
        "--scenario",
        metavar="YAML",
        help="a summary.json with start_poses, for /tf_static (default: RUN/summary.json)",
    )
    args = p.parse_args(argv)
    run = Path(args.run)
    if not run.exists():
        print(f"platoon-export: {run}: no such file or directory", file=sys.stderr)
        return EXIT_BAD_CONFIG
    if not segments_of(run):
        print(f"platoon-export: {run}: no tick log (*.ticks) there", file=sys.stderr)
        return EXIT_BAD_CONFIG
    if args.beams < 1:
        print(f"platoon-export: --beams {args.beams}: must be >= 1", file=sys.stderr)
        return EXIT_BAD_CONFIG
    target = Path(args.mcap)
    if not target.parent.is_dir():
        print(f"platoon-export: --mcap {target}: no directory {target.parent}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    try:
        counts = export_mcap(run, target, args.beams, args.scenario)
    except ValueError as exc:
        print(f"platoon-export: {exc}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    print(f"{target}: " + ", ".join(f"{k} {n}" for k, n in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
