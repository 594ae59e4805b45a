"""End to end: a ``platoon-agent`` LEADER process on the fake ARCOS motor board (issue 3, item 4).

The bench of ``tests/system/test_hardware_e2e.py``: the fake AmigoBot runs in its own
process on a pseudo-terminal and logs every frame it receives (real bytes,
decoded by code that shares nothing with the driver); the agent is a real
process on the AmigoBot config turned into the leader ``amigo1``. This test
plays everybody else over a real Zenoh session on loopback (explicit
endpoints, multicast off): the follower ``f1`` (its q), an operator's
tele-operation and e-stop, and an external localisation system (poses).

The follower's q is stamped with ANOTHER robot's clock on purpose. On hardware
every robot stamps with its own ``time.monotonic()``, which counts from its own
boot, so a follower's stamps say nothing on the leader's clock: a follower that
booted an hour later looks an hour stale, one that booted earlier looks fresh
forever. The age of a q must come from when the leader received it.

Expected wheel commands are computed with the project's own arithmetic (VFO,
guard, ``drivers.arcos.driver.motion_frames``) and compared with the bytes the fake
received; timings are measured on CLOCK_MONOTONIC, which the fake's log and
this process share.
"""

from __future__ import annotations

import itertools
import json
import math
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

from agent.control.guard import Guard
from agent.control.leader import LeaderState, vfo_params, vfo_step
from agent.core.config import robot_config_from_dict
from agent.core.keys import FleetKeys
from agent.core.sections import load_driver_config
from agent.link.link import LinkConfig, make_zenoh_config
from agent.link.wire import EstopMsg, PoseMsg, QMsg, TeleopMsg
from drivers.arcos.driver import motion_frames
from tests.system.test_hardware_e2e import REPO, free_port, lab_config_dict, read_frames, wait_until

FLEET = "lab"
LEADER = "amigo1"
FOLLOWER = "f1"
WAYPOINT = (1.0, 0.0)  # 1 m straight ahead of the odometry origin
GOAL_TOL = 0.15
TELEOP = (0.1, 0.2)  # m/s, rad/s: 100 mm/s, 11.46 deg/s before the guard
EXT_POSE = (0.0, 0.0, 0.5)  # heading 0.5 rad left of the waypoint: must turn right
FOLLOWER_BOOTED_LATER = -5000.0  # s: the follower's monotonic clock is 5000 s behind ours
FOLLOWER_BOOTED_EARLIER = 5000.0
STALE_SLACK = 1.0  # s: a timeout plus a tick, a driver send slot and a loaded machine
PERIOD = 0.05  # s: the publishers' rate, 20 Hz

# ------------------------------------------------------------------ configs and expectations


def leader_config(pose_source: str, follower: str | None) -> dict:
    """The lab AmigoBot config as the leader: motor only, loopback link, no telemetry."""
    cfg = lab_config_dict()
    cfg["robot"].update(id=LEADER, role="leader", predecessor=None, follower=follower)
    cfg["leader"] = {
        "pose_source": pose_source,
        "waypoints": [list(WAYPOINT)],
        "goal_tolerance": GOAL_TOL,
    }
    cfg["drivers"] = {"motor": cfg["drivers"]["motor"]}
    cfg["telemetry"] = {}
    return cfg


def expected_bytes(cfg_dict: dict, u: float, w: float) -> bytes:
    """What the fake must receive for a controller command (u, w): the guard's
    projection into the diamond, then the driver's VEL + RVEL frames."""
    cfg = robot_config_from_dict(cfg_dict)
    gu, gw = Guard(cfg.controller.u_max, cfg.controller.w_max).filter(u, w)
    motor = load_driver_config("motor", cfg_dict["drivers"]["motor"], "drivers.motor")
    return motion_frames(motor, gu, gw)


def expected_vfo(cfg_dict: dict, pose: tuple[float, float, float]) -> tuple[float, float]:
    """The leader's steady command for a pose that stays put (the feed-forward term
    depends on the previous u; it converges in a few ticks)."""
    cfg = robot_config_from_dict(cfg_dict)
    p, st = vfo_params(cfg), LeaderState()
    wps = np.array([WAYPOINT])
    for _ in range(100):
        out = vfo_step(p, st, np.array(pose), wps, 1.0)
        st = out.state
    return out.u, out.w


def sent_pairs(frames: list[dict]) -> list[tuple[float, bytes, int, int]]:
    """(t, bytes, VEL, RVEL) for every VEL frame directly followed by an RVEL
    (the driver writes them as one motion command)."""
    out = []
    for a, b in itertools.pairwise(frames):
        if a["name"] == "VEL" and b["name"] == "RVEL":
            raw = bytes.fromhex(a["hex"]) + bytes.fromhex(b["hex"])
            out.append((a["t"], raw, a["arg"], b["arg"]))
    return out


def dead_reckon(frames: list[dict], step: float = 0.005) -> tuple[float, float, float]:
    """Integrate the setpoints the fake received, as the fake does (VEL mm/s,
    RVEL deg/s, STOP/CLOSE zero): where the robot went, from the frame log alone."""
    x = y = th = 0.0
    v = w = 0.0
    t_prev = None
    for f in frames:
        if t_prev is not None and (v or w):
            n = max(1, math.ceil((f["t"] - t_prev) / step))
            dt = (f["t"] - t_prev) / n
            for _ in range(n):
                x += v * math.cos(th) * dt
                y += v * math.sin(th) * dt
                th += w * dt
        t_prev = f["t"]
        if f["name"] == "VEL":
            v = f["arg"] / 1000.0
        elif f["name"] == "RVEL":
            w = math.radians(f["arg"])
        elif f["name"] in ("STOP", "CLOSE", "OPEN"):
            v = w = 0.0
    return x, y, th


# ------------------------------------------------------------------ the bench


class Others:
    """Everybody but the leader, on one Zenoh session: the follower's q, the
    operator's tele-operation and e-stop, the external poses. Each stream is
    published at 20 Hz while set (None: silent). :meth:`set` returns once no
    more messages of the silenced streams will go out, and :attr:`last_put`
    says when the last one did (our monotonic clock)."""

    def __init__(self, session: zenoh.Session, follower_clock_offset: float = 0.0) -> None:
        k = FleetKeys(FLEET)
        self._pubs = {
            "q": session.declare_publisher(k.q(FOLLOWER)),
            "teleop": session.declare_publisher(k.teleop(LEADER)),
            "pose": session.declare_publisher(k.pose_ext(LEADER)),
        }
        self._estop = session.declare_publisher(k.estop())
        self._offset = follower_clock_offset
        self._values: dict[str, object] = {"q": None, "teleop": None, "pose": None}
        self._seq = {"q": 0, "teleop": 0}
        self.last_put: dict[str, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="others", daemon=True)
        self._thread.start()

    def set(self, **values: object) -> None:
        with self._lock:
            self._values.update(values)

    def _run(self) -> None:
        while not self._stop.wait(PERIOD):
            with self._lock:
                for kind, value in self._values.items():
                    if value is not None:
                        self._pubs[kind].put(self._encode(kind, value))
                        self.last_put[kind] = time.monotonic()

    def _encode(self, kind: str, value) -> bytes:
        now = time.monotonic()
        if kind == "pose":
            return PoseMsg(now, *value).encode()
        self._seq[kind] += 1
        if kind == "q":
            return QMsg(FOLLOWER, self._seq["q"], now + self._offset, float(value)).encode()
        return TeleopMsg(self._seq["teleop"], now, *value).encode()

    def estop(self, engaged: bool, seq: int, operator: str = "op") -> float:
        self._estop.put(EstopMsg(engaged, seq, time.monotonic(), operator).encode())
        return time.monotonic()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        for pub in (*self._pubs.values(), self._estop):
            pub.undeclare()


class LeaderBench:
    """The fake AmigoBot process, the operator side's Zenoh session and the leader process."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.link = tmp / "ttyAMIGO"
        self.log = tmp / "arcos_frames.jsonl"
        self.stats = tmp / "stats.json"
        self.agent_err = tmp / "agent.stderr"
        self.agent: subprocess.Popen | None = None
        self.others: Others | None = None
        fake = ["tests.fakes.fake_arcos", "--link", str(self.link), "--log", str(self.log)]
        self.robot = subprocess.Popen(
            [sys.executable, "-m", *fake, "--robot", "amigo"],
            cwd=REPO,
            stdout=subprocess.PIPE,
            text=True,
        )
        ready = self.robot.stdout.readline().strip()
        assert ready == f"READY {self.link}", ready
        # Our session listens, the agent connects to it (as a robot connects to its
        # predecessor's address): no reconnect back-off to wait out.
        self.ops_endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = zenoh.open(
            make_zenoh_config(LinkConfig(mode="peer", listen=[self.ops_endpoint]))
        )

    def start(self, cfg: dict, follower_clock_offset: float = 0.0) -> None:
        cfg["drivers"]["motor"]["port"] = str(self.link)
        cfg["link"] = {
            "mode": "peer",
            "listen": [f"tcp/127.0.0.1:{free_port()}"],
            "connect": [self.ops_endpoint],
            "multicast_scouting": False,
            "lease_ms": 1000,
        }
        path = self.tmp / "leader.yaml"
        path.write_text(yaml.safe_dump(cfg, sort_keys=False))
        self.others = Others(self.session, follower_clock_offset)
        with self.agent_err.open("w") as err:
            args = ["agent.runtime.cli", "--config", str(path), "--stats-out", str(self.stats)]
            self.agent = subprocess.Popen(
                [sys.executable, "-m", *args],
                cwd=REPO,
                stdout=subprocess.DEVNULL,
                stderr=err,
            )
        enabled = lambda: any(f["name"] == "ENABLE" for f in self.frames())  # noqa: E731
        assert wait_until(enabled, 30.0), self.why()

    def frames(self, since: float = -math.inf) -> list[dict]:
        return [f for f in read_frames(self.log) if f["t"] >= since]

    def pairs(self, since: float = -math.inf) -> list[tuple[float, bytes, int, int]]:
        return sent_pairs(self.frames(since))

    def first_pair(self, pred, since: float, timeout: float) -> tuple[float, bytes, int, int]:
        """The first motion command received after ``since`` that satisfies ``pred``."""
        found: list = []

        def look() -> bool:
            found[:] = [p for p in self.pairs(since) if pred(p)][:1]
            return bool(found)

        assert wait_until(look, timeout), self.why()
        return found[0]

    def why(self) -> str:
        names = [(f["name"], f["arg"]) for f in self.frames()][-14:]
        rc = None if self.agent is None else self.agent.poll()
        err = self.agent_err.read_text()[-1500:] if self.agent_err.exists() else ""
        return f"agent rc={rc}, stderr={err!r}, frames={names}"

    def stop_agent_and_check_exit(self) -> list[dict]:
        """SIGTERM: exit 0, STOP then CLOSE at the robot, nothing that moves after
        the STOP. Returns the frames received from the signal on."""
        assert self.agent is not None and self.agent.poll() is None, self.why()
        t_term = time.monotonic()
        self.agent.send_signal(signal.SIGTERM)
        assert self.agent.wait(timeout=15) == 0, self.why()
        closed = lambda: any(f["name"] == "CLOSE" for f in self.frames(t_term))  # noqa: E731
        assert wait_until(closed, 5.0), self.why()
        after = self.frames(t_term)
        names = [f["name"] for f in after]
        assert "STOP" in names and names[-2:] == ["STOP", "CLOSE"], names
        i_stop = names.index("STOP")
        moving = [f for f in after[i_stop:] if f["name"] in ("VEL", "RVEL") and f["arg"] != 0]
        assert not moving, names
        assert "Traceback" not in self.agent_err.read_text()
        return after

    def close(self) -> None:
        if self.agent is not None and self.agent.poll() is None:
            self.agent.kill()
            self.agent.wait(timeout=5)
        if self.others is not None:
            self.others.close()
        self.session.close()
        self.robot.send_signal(signal.SIGTERM)
        try:
            self.robot.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.robot.kill()
            self.robot.wait(timeout=5)


@pytest.fixture
def bench(tmp_path):
    b = LeaderBench(tmp_path)
    try:
        yield b
    finally:
        b.close()


def moving(p) -> bool:
    return p[2] > 0


def still(p) -> bool:
    return p[2] == 0 and p[3] == 0


# ------------------------------------------------------------------ tests


def test_premises_of_the_expected_commands():
    """Tele-op (0.1 m/s, 0.2 rad/s) lies just outside the lab diamond (0.25 m/s,
    0.33 rad/s): the guard scales it to VEL 99 mm/s, RVEL 11 deg/s, i.e. ~100 and
    ~11. The external pose, heading 0.5 rad left of the goal, must turn right while
    driving on; from the odometry origin (heading at the goal) it would not turn."""
    cfg = leader_config("teleop", FOLLOWER)
    vel_rvel = expected_bytes(cfg, *TELEOP)
    assert vel_rvel == bytes.fromhex("fa fb 06 0b 3b 63 00 6e 3b fa fb 06 15 3b 0b 00 20 3b")
    assert expected_bytes(cfg, 0.5 * TELEOP[0], TELEOP[1])[5] == 50  # inside: q scales u only
    u, w = expected_vfo(leader_config("external", None), EXT_POSE)
    assert u > 0.05 and w < -0.05
    u0, w0 = expected_vfo(leader_config("odometry", None), (0.0, 0.0, 0.0))
    assert u0 > 0.2 and w0 == 0.0


@pytest.mark.slow
def test_odometry_leader_waits_for_its_follower_and_stops_at_the_waypoint(bench):
    bench.start(leader_config("odometry", FOLLOWER), FOLLOWER_BOOTED_LATER)
    ops = bench.others
    t_enable = next(f["t"] for f in bench.frames() if f["name"] == "ENABLE")

    # No q at all: the waypoint is 1 m ahead, yet the leader does not translate.
    time.sleep(max(0.0, t_enable + 1.5 - time.monotonic()))
    vel = [f["arg"] for f in bench.frames(t_enable) if f["name"] == "VEL"]
    assert vel and set(vel) == {0}, bench.why()

    # q = 1 from a follower whose clock reads 5000 s less than ours: it drives.
    t = time.monotonic()
    ops.set(q=1.0)
    first = bench.first_pair(moving, t, 10.0)
    assert first[3] == 0  # heading straight at the waypoint: no turn
    time.sleep(0.4)

    # q = 0: it stops translating, and stays stopped while q = 0 keeps coming.
    t = time.monotonic()
    ops.set(q=0.0)
    t_zero = bench.first_pair(lambda p: p[2] == 0, t, 5.0)[0]
    assert t_zero - t < 0.5, t_zero - t
    time.sleep(1.0)
    assert all(p[2] == 0 for p in bench.pairs(t_zero)), bench.why()

    # q = 1 again, then the follower falls silent: stale after safety.q_timeout.
    t = time.monotonic()
    ops.set(q=1.0)
    t_move = bench.first_pair(moving, t, 5.0)[0]
    ops.set(q=None)
    t_last = ops.last_put["q"]
    t_zero = bench.first_pair(lambda p: p[2] == 0, t_move, 5.0)[0]
    q_timeout = 0.5
    assert q_timeout - 0.05 <= t_zero - t_last <= q_timeout + STALE_SLACK, t_zero - t_last
    time.sleep(1.0)
    assert all(p[2] == 0 for p in bench.pairs(t_zero)), bench.why()

    # q = 1 for good: on to the waypoint, slowing down, and a stop near it that holds.
    t = time.monotonic()
    ops.set(q=1.0)
    t_move = bench.first_pair(moving, t, 5.0)[0]
    t_goal = bench.first_pair(lambda p: p[2] == 0, t_move, 15.0)[0]
    time.sleep(1.0)
    assert all(p[2] == 0 for p in bench.pairs(t_goal)), bench.why()
    run = [p[2] for p in bench.pairs(t_move) if p[0] < t_goal]
    assert max(run) == 250 and run[-1] < 200, run  # u_max, then k_p * distance near the goal
    x, y, th = dead_reckon(bench.frames())
    assert WAYPOINT[0] - GOAL_TOL - 0.03 <= x <= WAYPOINT[0] - GOAL_TOL + 0.06, x
    assert abs(y) < 0.03 and abs(th) < 0.05, (y, th)
    assert all(p[2] >= 0 for p in bench.pairs()), "never backwards"

    bench.stop_agent_and_check_exit()
    stats = json.loads(bench.stats.read_text())
    assert any(e.endswith("goal reached") for e in stats["events"]), stats["events"]


@pytest.mark.slow
def test_external_pose_leader_drives_on_fresh_poses_and_stops_when_they_go_stale(bench):
    cfg = leader_config("external", None)  # the last robot: q_in = 1
    steady = expected_bytes(cfg, *expected_vfo(cfg, EXT_POSE))
    bench.start(cfg)
    ops = bench.others
    time.sleep(0.5)
    assert all(still(p) for p in bench.pairs()), "no pose yet: no motion"

    t = time.monotonic()
    ops.set(pose=EXT_POSE)
    first = bench.first_pair(moving, t, 10.0)
    assert first[3] < 0, first  # turns right, towards the waypoint: the external heading
    time.sleep(1.2)
    ops.set(pose=None)
    t_last = ops.last_put["pose"]
    driving = [p for p in bench.pairs(first[0]) if p[0] < t_last]
    assert driving[-1][1] == steady, (driving[-1], steady.hex(" "))

    t_zero = bench.first_pair(still, first[0], 5.0)[0]
    pose_timeout = 0.5
    assert pose_timeout - 0.05 <= t_zero - t_last <= pose_timeout + STALE_SLACK, t_zero - t_last
    time.sleep(1.0)
    assert all(still(p) for p in bench.pairs(t_zero)), bench.why()

    # Fresh poses again: it drives again.
    t = time.monotonic()
    ops.set(pose=EXT_POSE)
    again = bench.first_pair(moving, t, 5.0)
    assert again[3] < 0
    bench.stop_agent_and_check_exit()
    stats = json.loads(bench.stats.read_text())
    assert stats["guard_zeroed"].get("stale:pose", 0) > 10, stats["guard_zeroed"]


@pytest.mark.slow
def test_teleop_leader_q_scaling_timeouts_estop_and_sigterm(bench):
    cfg = leader_config("teleop", FOLLOWER)
    full = expected_bytes(cfg, *TELEOP)  # VEL 99, RVEL 11
    half = expected_bytes(cfg, 0.5 * TELEOP[0], TELEOP[1])  # VEL 50, RVEL 11
    spin = expected_bytes(cfg, 0.0, TELEOP[1])  # VEL 0, RVEL 11
    bench.start(cfg, FOLLOWER_BOOTED_EARLIER)
    ops = bench.others

    def exactly(raw: bytes):
        return lambda p: p[1] == raw

    # Tele-op with q = 1, then q = 0.5: u scales, omega does not.
    t = time.monotonic()
    ops.set(q=1.0, teleop=TELEOP)
    p = bench.first_pair(moving, t, 10.0)
    assert p[1] == full and abs(p[2] - 100) <= 1 and p[3] == 11, p
    t = time.monotonic()
    ops.set(q=0.5)
    bench.first_pair(exactly(half), t, 3.0)

    # The follower falls silent (its clock 5000 s ahead of ours: its stamps look
    # fresh forever): after q_timeout it stops translating, and keeps turning.
    ops.set(q=None)
    t_last = ops.last_put["q"]
    t_spin = bench.first_pair(exactly(spin), t_last, 5.0)[0]
    assert 0.5 - 0.05 <= t_spin - t_last <= 0.5 + STALE_SLACK, t_spin - t_last

    # The operator falls silent: zero after leader.teleop_timeout.
    t = time.monotonic()
    ops.set(q=1.0)
    bench.first_pair(exactly(full), t, 3.0)
    ops.set(teleop=None)
    t_last = ops.last_put["teleop"]
    t_zero = bench.first_pair(still, t_last, 5.0)[0]
    assert 0.5 - 0.05 <= t_zero - t_last <= 0.5 + STALE_SLACK, t_zero - t_last
    time.sleep(0.5)
    assert all(still(p) for p in bench.pairs(t_zero)), bench.why()

    # Fleet e-stop while tele-op keeps coming: zero, and it holds.
    t = time.monotonic()
    ops.set(teleop=TELEOP)
    bench.first_pair(exactly(full), t, 3.0)
    t_estop = ops.estop(True, seq=7)
    t_zero = bench.first_pair(still, t_estop, 3.0)[0]
    assert t_zero - t_estop < 0.3, t_zero - t_estop
    time.sleep(1.0)
    ops.estop(False, seq=7)  # not newer than the engage: ignored
    ops.estop(False, seq=3, operator="someone_else")  # not their engage: changes nothing
    time.sleep(1.0)
    assert all(still(p) for p in bench.pairs(t_zero)), bench.why()
    assert ops.last_put["teleop"] > time.monotonic() - 0.2  # it kept coming all along

    # The same operator's newer release: it moves again.
    t_release = ops.estop(False, seq=8)
    bench.first_pair(exactly(full), t_release, 3.0)
    time.sleep(0.3)

    # SIGTERM while driving: STOP, then CLOSE, exit 0.
    bench.stop_agent_and_check_exit()
    stats = json.loads(bench.stats.read_text())
    assert stats["guard_zeroed"].get("estop", 0) > 30, stats["guard_zeroed"]
    estop_counts = stats["link_counters"][f"platoon/{FLEET}/estop"]
    assert estop_counts["accepted"] == 3 and estop_counts["out_of_order"] == 1, estop_counts
