"""End to end on loopback: a multi-process sim, platoon-ros2 for the fleet, and a plain
zenoh-python session acting as a ROS 2 node (rmw_zenoh keys, attachment required, CDR
decoded by rosbags). One short run shared by every check (module-scoped fixture).

The leader runs tele-operated (``leader.pose_source=teleop``); the "ROS 2 node" publishes
a Twist the rmw_zenoh way on ``/sim/leader/cmd_vel`` for a while, then falls silent.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from agent.link.wire import decode_status
from drivers.ros2 import cdr, rmw
from tests.sim_procs import REPO, sim_cmd
from tests.support import free_port

rosbags = pytest.importorskip("rosbags.typesys")
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)

pytestmark = pytest.mark.slow

FLEET, ROBOTS = "sim", ("leader", "f1", "f2")
TWIST_KEY = rmw.data_key("rmw_zenoh", "/sim/leader/cmd_vel", "geometry_msgs/msg/Twist")
GRAPH_PUBS = {"%sim%f1%scan", "%sim%leader%odom", "%tf", "%sim%f2%diagnostics"}
GRAPH_SUBS = {"%sim%leader%cmd_vel", "%sim%estop"}
"""Entities of platoon_ros2 a ROS 2 tool must see in the graph (mangled topic names)."""


def _graph_entities(tokens: list[str], kind: str) -> set[str]:
    """The topics of platoon_ros2's ``kind`` ("MP" publishers, "MS" subscriptions)."""
    tag = f"/{kind}/%/%/platoon_ros2/"
    return {k.split(tag)[1].split("/")[0] for k in tokens if tag in k}


class _Graph:
    """The ROS 2 graph as a ROS 2 node builds it (rmw_zenoh's graph cache): a
    liveliness subscriber with history, not one liveliness get (a get on an idle
    CI run once returned only some of the publishers' tokens within its 2 s)."""

    def __init__(self, session: zenoh.Session) -> None:
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self.sub = session.liveliness().declare_subscriber(
            "@ros2_lv/0/**", self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(str(sample.key_expr))
            else:
                self._alive.discard(str(sample.key_expr))

    def tokens(self) -> list[str]:
        with self._lock:
            return sorted(self._alive)

    def settled(self, timeout: float) -> list[str]:
        """The tokens once every entity of GRAPH_PUBS/GRAPH_SUBS is in (they are
        declared at start-up: the wait only bounds their propagation), or at the
        timeout, whatever is there: the test asserts on it."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            lv = self.tokens()
            if _graph_entities(lv, "MP") >= GRAPH_PUBS and _graph_entities(lv, "MS") >= GRAPH_SUBS:
                return lv
            time.sleep(0.05)
        return self.tokens()


DRIVE_U = 0.25


def _wait(pred, timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def _log(files: contextlib.ExitStack, path) -> Any:
    return files.enter_context(open(path, "w"))


def _stop(p: subprocess.Popen) -> int | None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            return p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            return p.wait(5)
    return p.returncode


def _start_sim(out: Path, logs: Path, files: contextlib.ExitStack) -> subprocess.Popen:
    """platoon-sim for 20 s with the leader tele-operated and ROS 2 on rmw_zenoh."""
    return subprocess.Popen(
        sim_cmd(
            out / "sim",
            "--duration",
            "20",
            "--no-record",
            "--quiet",
            "--set",
            "leader.pose_source=teleop",
            "--ros2",
            "rmw_zenoh",
        ),
        stdout=_log(files, logs / "sim.out"),
        stderr=subprocess.STDOUT,
        cwd=REPO,
        start_new_session=True,
    )


def _wait_rmw_endpoint(logs: Path) -> str:
    """platoon-sim's ROS 2 (rmw_zenoh) endpoint, once it has printed it."""
    line = "[platoon-sim] ROS 2 (rmw_zenoh) at "
    _wait(lambda: line in (logs / "sim.out").read_text(), 60, "platoon-sim's ROS 2 line")
    return (logs / "sim.out").read_text().split(line)[1].split()[0]


def _start_bridge(
    cfg: Path, ep: str, logs: Path, files: contextlib.ExitStack
) -> tuple[subprocess.Popen, str]:
    """platoon-ros2 with zenoh-bridge-ros2dds keys for f1, started by hand; it listens
    too: peers behind the bridge's router reach each other directly (gossip), not
    through it. Returns it and its listen endpoint."""
    bridge_ep = f"tcp/127.0.0.1:{free_port()}"
    bridge_cmd = [sys.executable, "-m", "agent.ros2.cli", "--config", str(cfg)]
    bridge_cmd += ["--connect", ep, "--listen", bridge_ep, "--convention", "bridge"]
    bridge_cmd += ["--robot", "f1", "--no-teleop"]
    proc = subprocess.Popen(
        bridge_cmd,
        stdout=_log(files, logs / "bridge.out"),
        stderr=subprocess.STDOUT,
        cwd=REPO,
        start_new_session=True,
    )
    return proc, bridge_ep


def _open_session(endpoints: list[str]) -> zenoh.Session:
    """The "ROS 2 node": a plain peer connected to ``endpoints`` only."""
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("connect/endpoints", json.dumps(endpoints))
    zc.insert_json5("listen/endpoints", "[]")
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(zc)


def _recorder(
    got: dict[str, list], lock: threading.Lock, kind: str
) -> Callable[[zenoh.Sample], None]:
    """A subscriber callback appending (key, payload, attachment, receive time) to ``got[kind]``."""

    def cb(sample: zenoh.Sample) -> None:
        att = sample.attachment
        rec = (
            str(sample.key_expr),
            sample.payload.to_bytes(),
            None if att is None else att.to_bytes(),
            time.monotonic(),
        )
        with lock:
            got[kind].append(rec)

    return cb


def _drive(twist_pub: Any, leader_odom: Callable[[], list[Any]]) -> int:
    """A Twist at 20 Hz (wall), the rmw_zenoh way, until the leader moves (at most
    15 s); returns how many were sent."""
    gid = bytes(range(16))
    seq = 0
    t_drive = time.monotonic()
    while time.monotonic() - t_drive < 15:
        seq += 1
        att = rmw.encode_attachment(seq, time.time_ns(), gid)
        twist_pub.put(cdr.encode_twist(DRIVE_U, 0.0), attachment=att)
        time.sleep(0.05)
        if seq > 20 and leader_odom()[-1].twist.twist.linear.x > 0.1:
            break
    return seq


def _cpu_s(pid: int) -> float | None:
    """The process' CPU time so far (None: it already ended)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except OSError:  # the run already ended
        return None


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("ros2")
    logs = out / "test-logs"
    logs.mkdir()
    procs: list[subprocess.Popen] = []
    got: dict[str, list] = defaultdict(list)
    lock = threading.Lock()
    session = None
    files = contextlib.ExitStack()
    try:
        sim = _start_sim(out, logs, files)
        procs.append(sim)
        cfg = out / "sim" / "configs" / "f1.yaml"
        rmw_ep = _wait_rmw_endpoint(logs)
        ep = yaml.safe_load(cfg.read_text())["link"]["connect"][0]
        bridge, bridge_ep = _start_bridge(cfg, ep, logs, files)
        procs.append(bridge)
        session = _open_session([ep, rmw_ep, bridge_ep])
        graph = _Graph(session)
        subs = [
            graph.sub,
            session.declare_subscriber("0/**", _recorder(got, lock, "rmw")),
            session.declare_subscriber(f"{FLEET}/f1/*", _recorder(got, lock, "bridge")),
            session.declare_subscriber(f"platoon/{FLEET}/*/status", _recorder(got, lock, "status")),
        ]
        twist_pub = session.declare_publisher(TWIST_KEY)

        decoded: list[Any] = []

        def leader_odom() -> list[Any]:
            """The leader's odometry on ROS 2 so far (each sample decoded once)."""
            with lock:
                recs = [r for r in got["rmw"] if r[0].startswith("0/sim/leader/odom/")]
            for r in recs[len(decoded) :]:
                decoded.append(TS.deserialize_cdr(r[1], "nav_msgs/msg/Odometry"))
            return decoded

        _wait(lambda: len(leader_odom()) > 20, 90, "the leader's odometry on ROS 2")
        # the bridge-convention process connects on its own: wait for its traffic too,
        # or a late match leaves its topics empty when the short run ends

        def bridge_heard() -> bool:
            with lock:
                return bool(got.get("bridge"))

        _wait(bridge_heard, 90, "the bridge-convention topics")
        before = max(abs(o.twist.twist.linear.x) for o in leader_odom())
        seq = _drive(twist_pub, leader_odom)
        driven = max(o.twist.twist.linear.x for o in leader_odom())
        n_at_silence = len(leader_odom())
        # silent: wait for 1.5 s of sim time (150 steps of odometry) after the last Twist
        _wait(lambda: len(leader_odom()) > n_at_silence + 150, 60, "1.5 s of sim time")
        after = leader_odom()[-1].twist.twist.linear.x
        with lock:
            n_twists = seq
        lv = graph.settled(10.0)
        for s in subs:
            s.undeclare()
        twist_pub.undeclare()
        pids = json.loads((out / "sim" / "pids.json").read_text())
        cpu_s = _cpu_s(pids["ros2"])
        rc_sim = sim.wait(180)
        summary = json.loads((out / "sim" / "summary.json").read_text())
        codes = {"sim": rc_sim, "rmw": summary["exit_codes"]["ros2"]}
        codes["bridge"] = _stop(procs[1])
        stats = json.loads((out / "sim" / "ros2.json").read_text())
        with lock:
            data = {k: list(v) for k, v in got.items()}
        return {
            "got": data,
            "before": before,
            "driven": driven,
            "after": after,
            "twists": n_twists,
            "liveliness": lv,
            "codes": codes,
            "stats": stats,
            "cpu_s": cpu_s,
            "logs": logs,
        }
    finally:
        if session is not None:
            session.close()
        for p in procs:
            _stop(p)
        files.close()


def _by_topic(recs) -> dict[str, list]:
    out: dict[str, list] = defaultdict(list)
    for key, payload, att, t in recs:
        out[key].append((payload, att, t))
    return out


def _topic(key: str) -> str:
    return "/" + key.split("/", 1)[1].rsplit("/", 2)[0]


def test_every_topic_arrives_with_the_rmw_zenoh_attachment_and_decodes(run) -> None:
    topics = _by_topic(run["got"]["rmw"])
    names = {_topic(k): k for k in topics}
    want = {f"/sim/{r}/{leaf}" for r in ROBOTS for leaf in ("odom", "cmd_vel_out", "q")}
    want |= {f"/sim/{r}/diagnostics" for r in ROBOTS} | {"/tf", "/sim/leader/cmd_vel"}
    want |= {"/sim/f1/scan", "/sim/f2/scan", "/sim/f1/detection", "/sim/f2/detection"}
    assert want <= set(names), sorted(want - set(names))
    for key, samples in topics.items():
        _, ros_type, hash_ = key.rsplit("/", 2)
        pkg, _, name = ros_type.split("::")[0], None, ros_type.split("::")[-1][:-1]
        typename = f"{pkg}/msg/{name}"
        assert hash_ == rmw.TYPE_HASHES[typename] == TS.hash_rihs01(typename)
        seqs = []
        for payload, att, _ in samples:
            a = rmw.decode_attachment(att)
            assert a is not None, key
            seqs.append(a.seq)
            assert abs(a.stamp_ns / 1e9 - time.time()) < 600  # epoch time
            TS.deserialize_cdr(payload, typename)
        if "/cmd_vel/" not in key:
            # each publisher numbers its messages in order: never a repeat or a
            # reorder. Not "no gap": rmw_zenoh publishes KEEP_LAST topics with
            # Zenoh's DROP congestion control (BLOCK only for RELIABLE +
            # KEEP_ALL), so a loaded machine may drop one (a CI run lost 3 of f2's
            # odom), which is what a ROS 2 subscriber would see too.
            assert all(b > a for a, b in itertools.pairwise(seqs)), key
            assert seqs[0] >= 1, key


RUN = 20
"""Consecutive messages two lossy streams must agree on to be the same stream."""


def _longest_common_run(a: list, b: list) -> int:
    """The length of the longest stretch of consecutive items ``a`` and ``b`` share."""
    best, prev = 0, [0] * (len(b) + 1)
    for x in a:
        cur = [0]
        for j, y in enumerate(b):
            cur.append(prev[j] + 1 if x == y else 0)
        best = max(best, *cur)
        prev = cur
    return best


def test_content_matches_what_the_platoon_published(run) -> None:
    topics = {_topic(k): v for k, v in _by_topic(run["got"]["rmw"]).items()}
    dec = TS.deserialize_cdr
    # q and cmd_vel_out: one per status message, same values
    status = [decode_status(p) for _, p, _, _ in run["got"]["status"]]
    f1_status = [s for s in status if s is not None and s.robot == "f1"]
    qs = [dec(p, "std_msgs/msg/Float64").data for p, _, _ in topics["/sim/f1/q"]]
    assert len(qs) >= 5
    # One q per status message, same values, in order: a stretch of the republished
    # q's equals a stretch of the status messages' q_out, message for message. Not
    # the whole run: both the status key and rmw_zenoh's KEEP_LAST topics are DROP,
    # so a loaded machine loses a message now and then on either side (a loaded CI
    # run broke the whole-run comparison), and when each subscriber matched is
    # load's choice too.
    q_outs = [s.q_out for s in f1_status]
    assert _longest_common_run(qs, q_outs) >= min(len(qs) - 2, RUN), (len(qs), len(q_outs))
    tw = [dec(p, "geometry_msgs/msg/Twist") for p, _, _ in topics["/sim/f1/cmd_vel_out"]]
    tws = [(t.linear.x, t.angular.z) for t in tw]
    assert _longest_common_run(tws, [(s.u, s.omega) for s in f1_status]) >= min(len(tw) - 2, RUN)
    det = [dec(p, "geometry_msgs/msg/PointStamped") for p, _, _ in topics["/sim/f1/detection"]]
    assert all(0.3 < d.point.x < 3.0 and d.header.frame_id == "sim/f1/base_link" for d in det)
    assert all(abs(d.header.stamp.sec - time.time()) < 600 for d in det)
    scans = [dec(p, "sensor_msgs/msg/LaserScan") for p, _, _ in topics["/sim/f1/scan"]]
    assert scans and all(len(s.ranges) == 360 for s in scans)
    odom = [dec(p, "nav_msgs/msg/Odometry") for p, _, _ in topics["/sim/f1/odom"]]
    assert len(odom) > 100 and odom[0].child_frame_id == "sim/f1/base_link"
    tf = [dec(p, "tf2_msgs/msg/TFMessage") for p, _, _ in topics["/tf"]]
    assert {t.transforms[0].child_frame_id for t in tf} == {f"sim/{r}/base_link" for r in ROBOTS}
    diag = [
        dec(p, "diagnostic_msgs/msg/DiagnosticArray") for p, _, _ in topics["/sim/f1/diagnostics"]
    ]
    assert diag and diag[-1].status[0].name == "sim/f1"
    assert {kv.key for kv in diag[-1].status[0].values} >= {"mode", "q_in", "q_out", "flags"}


def test_a_ros2_twist_moves_the_teleoperated_leader_and_silence_stops_it(run) -> None:
    assert run["before"] < 1e-6, run["before"]  # a tele-operated leader waits for commands
    assert run["driven"] > 0.1, run["driven"]
    assert abs(run["after"]) < 1e-3, run["after"]
    assert run["stats"]["teleop_forwarded"] >= run["twists"] - 2


def test_topics_appear_in_the_ros2_graph(run) -> None:
    lv = run["liveliness"]
    nodes = [k for k in lv if "/NN/" in k]
    assert any(k.endswith("/NN/%/%/platoon_ros2") for k in nodes)
    assert _graph_entities(lv, "MP") >= GRAPH_PUBS, lv
    assert _graph_entities(lv, "MS") >= GRAPH_SUBS, lv


def test_bridge_convention_is_plain_cdr_on_namespace_topic(run) -> None:
    topics = _by_topic(run["got"]["bridge"])
    assert {"sim/f1/odom", "sim/f1/q", "sim/f1/scan"} <= set(topics)
    for payload, att, _ in topics["sim/f1/odom"]:
        assert att is None
        TS.deserialize_cdr(payload, "nav_msgs/msg/Odometry")


def test_processes_ended_cleanly(run) -> None:
    # the sim itself may fail its goal (a tele-operated leader has none to reach)
    assert run["codes"]["rmw"] == 0 and run["codes"]["bridge"] == 0, run["codes"]
    assert run["stats"]["errors"] == 0
    pub = run["stats"]["published"]
    print(
        f"platoon-ros2 (3 robots): {sum(pub.values())} messages, "
        f"{pub.get('/sim/f1/odom', 0)} odom of f1, CPU so far {run['cpu_s']} s"
    )


def test_platoon_sim_refuses_ros2_where_it_cannot_run(tmp_path) -> None:
    p = subprocess.run(
        sim_cmd(tmp_path, "--backend", "inprocess", "--ros2", "bridge"),
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == ["platoon-sim: --ros2: needs --backend multiprocess"]
