"""End to end: one ``platoon-agent`` process on the AmigoBot config, against fake devices.

Everything the agent touches speaks the real protocol: the motor board is the fake
ARCOS robot in its own process on a pseudo-terminal (it logs every frame it
receives), the LiDAR is the fake RPLIDAR on another pty (in this process; its
module has no process mode), and the camera replays a folder of PNGs ray-cast by
``drivers.camera.render`` through the config's own C270 calibration. The agent is
the *last* follower (``robot.follower: null``, so q_in = 1) of ``amigo1``; its
link is a lone peer on a loopback port with multicast off.

What must come out of the wheels is computed, not guessed: at start-up the
distance envelope is [-(d_des - d_col), d_con - d_des] and its centre lies
(d_con + d_col)/2 - d_des beyond d_des (control-law.md, "Start-up"), so a ball
closer than ~6.2 m would make the follower *back away* first. The ball is put
at 8 m, beyond that centre, and :func:`agent.control.apc.apc_step` on the same config
says which signs (and roughly which size) VEL and RVEL must have.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
import zenoh

from agent.control.apc import ApcInput, ApcParams, ApcState, apc_step
from agent.core.config import robot_config_from_dict
from agent.core.keys import FleetKeys
from agent.link.link import LinkConfig, make_zenoh_config
from agent.link.wire import StatusMsg, decode_q, decode_status
from drivers.camera.detector import CameraCalibration
from drivers.camera.driver import resolve_calibration_path
from drivers.camera.render import GREEN_BGR, render_ball_view
from tests.fakes.fake_rplidar import FakeRplidar, RectRoom
from tests.support import free_port

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "amigobot.yaml"

BALL_D = 8.0  # m: beyond the start-up envelope centre (6.2 m with the lab values)
BALL_BEARING = 0.10  # rad, to the left: the follower must turn left (RVEL > 0)
EXIT_SLACK = 0.6  # s: a frame, a detection, a tick, a driver send slot, a loaded machine
ROOM = RectRoom(-3.0, -4.0, 14.0, 4.0)  # walls >= 3 m from the LOS: no obstacle terms

# ------------------------------------------------------------------ helpers


def lab_config_dict() -> dict:
    data = yaml.safe_load(CONFIG.read_text())
    # The premise of these tests is the paper's start (initial values below eq. 29:
    # the follower moves from the first tick); the default centred start waits ~1 s.
    data.setdefault("controller", {})["start_envelope"] = "printed"
    return data


def render_frames(folder: Path, ball: bool, n: int = 4) -> None:
    """``n`` noisy 720p views through the config's calibration, with or without the ball."""
    cam = lab_config_dict()["drivers"]["camera"]
    calib = CameraCalibration.load(resolve_calibration_path(cam["calibration_file"]))
    radius = cam["detector"]["ball_radius_m"]
    folder.mkdir(exist_ok=True)
    rng = np.random.default_rng(7 if ball else 8)
    x, y = BALL_D * math.cos(BALL_BEARING), BALL_D * math.sin(BALL_BEARING)
    balls = [(x, y, 0.0, radius, GREEN_BGR)] if ball else []
    for i in range(n):
        img = render_ball_view(calib, balls, 3.0, rng, clutter=4)
        assert cv2.imwrite(str(folder / f"{'ball' if ball else 'none'}_{i:03d}.png"), img)


def expected_first_command(cfg_dict: dict) -> tuple[float, float]:
    """(u, w) of the controller's first tick for the ball's true position."""
    cfg = robot_config_from_dict(cfg_dict)
    p = ApcParams.from_config(cfg.controller, cfg.geometry.radius)
    inf = np.array([math.inf])
    out = apc_step(
        p,
        ApcState.initial(p, 1),
        ApcInput(np.array([BALL_D]), np.array([BALL_BEARING]), inf, inf, inf, inf, np.array([1.0])),
        1.0 / cfg.loop.rate_hz,
    )
    return float(out.u[0]), float(out.w[0])


def read_frames(log: Path) -> list[dict]:
    if not log.exists():
        return []
    rows = []
    for line in log.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a line being written right now
            break
    return [r for r in rows if "cmd" in r]


def wait_until(pred, timeout: float, step: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()


class AgentWatch:
    """The agent's own q and status, seen over its link. It publishes one q per
    tick, so the highest q seq seen is a lower bound of the ticks it has run (a
    dropped copy can only make the bound lower, never make it lie); ``statuses``
    are its ``<robot>/status`` messages (2 Hz, stamped with its monotonic clock)."""

    def __init__(self, endpoint: str, fleet: str, robot: str) -> None:
        self.max_seq = 0
        self.q_stamps: dict[int, float] = {}
        """seq -> stamp (the tick's time, the agent's monotonic clock) of each q seen."""
        self.statuses: list[StatusMsg] = []
        keys = FleetKeys(fleet)
        self.session = zenoh.open(make_zenoh_config(LinkConfig(connect=[endpoint])))
        self.subs = [
            self.session.declare_subscriber(keys.q(robot), self._on_q),
            self.session.declare_subscriber(keys.status(robot), self._on_status),
        ]

    def _on_q(self, sample: zenoh.Sample) -> None:
        msg = decode_q(sample.payload.to_bytes())
        if msg is not None:
            self.max_seq = max(self.max_seq, msg.seq)
            self.q_stamps[msg.seq] = msg.stamp

    def ticks_between(self, t0: float, t1: float) -> int:
        """How many ticks the agent ran with its clock in [t0, t1] (one q each, seq
        consecutive: a dropped q in between is still counted)."""
        seqs = [n for n, t in list(self.q_stamps.items()) if t0 <= t <= t1]
        return max(seqs) - min(seqs) + 1 if seqs else 0

    def _on_status(self, sample: zenoh.Sample) -> None:
        msg = decode_status(sample.payload.to_bytes())
        if msg is not None:
            self.statuses.append(msg)

    def first_status(self, flag: int, since: float) -> StatusMsg | None:
        """The first status stamped at or after ``since`` with ``flag`` set."""
        return next((m for m in list(self.statuses) if m.stamp >= since and m.flags & flag), None)

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


class Bench:
    """The fake robot process, the fake lidar, and the agent process of one run."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.link = tmp / "ttyAMIGO"
        self.log = tmp / "arcos_frames.jsonl"
        self.stats = tmp / "stats.json"
        self.agent_err = tmp / "agent.stderr"
        self.robot = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tests.fakes.fake_arcos",
                "--link",
                str(self.link),
                "--log",
                str(self.log),
                "--robot",
                "amigo",
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            text=True,
        )
        ready = self.robot.stdout.readline().strip()
        assert ready == f"READY {self.link}", ready
        self.lidar = FakeRplidar(ROOM, (0.0, 0.0, 0.0))
        self.agent: subprocess.Popen | None = None

    def write_config(self, frames: Path) -> tuple[Path, dict]:
        cfg = lab_config_dict()
        assert cfg["robot"]["follower"] is None  # the last robot: q_in = 1
        assert cfg["robot"]["predecessor"] == "amigo1"
        d = cfg["drivers"]
        d["motor"]["port"] = str(self.link)
        d["lidar"]["port"] = self.lidar.port
        d["camera"]["source"] = str(frames)
        d["camera"]["replay_loop"] = True
        cfg["link"] = {
            "mode": "peer",
            "listen": [f"tcp/127.0.0.1:{free_port()}"],
            "connect": [],
            "multicast_scouting": False,
        }
        path = self.tmp / "robot.yaml"
        path.write_text(yaml.safe_dump(cfg, sort_keys=False))
        return path, cfg

    def start_agent(self, config: Path) -> None:
        with self.agent_err.open("w") as err:
            # cwd = tmp: the calibration path is repo-relative (the driver resolves
            # it), the telemetry path lands under tmp.
            self.agent = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "agent.runtime.cli",
                    "--config",
                    str(config),
                    "--stats-out",
                    str(self.stats),
                ],
                cwd=self.tmp,
                stdout=subprocess.DEVNULL,
                stderr=err,
            )

    def frames(self) -> list[dict]:
        return read_frames(self.log)

    def why(self) -> str:
        names = [(f["name"], f["arg"]) for f in self.frames()][-12:]
        rc = None if self.agent is None else self.agent.poll()
        return f"agent rc={rc}, stderr={self.agent_err.read_text()[-1500:]!r}, frames={names}"

    def stop_agent(self) -> int:
        assert self.agent is not None
        self.agent.send_signal(signal.SIGTERM)
        return self.agent.wait(timeout=15)

    def close(self) -> None:
        if self.agent is not None and self.agent.poll() is None:
            self.agent.kill()
            self.agent.wait(timeout=5)
        self.robot.send_signal(signal.SIGTERM)
        try:
            self.robot.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.robot.kill()
        self.lidar.close()


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path)
    try:
        yield b
    finally:
        b.close()


def motion(frames: list[dict], name: str) -> list[int]:
    return [f["arg"] for f in frames if f["name"] == name]


# ------------------------------------------------------------------ tests


def test_expected_command_from_the_lab_parameters():
    """The premise of the e2e run: at 8 m the follower moves forward and turns left
    from the first tick; at 1.8 m (inside the start-up centre) it would back away."""
    cfg = lab_config_dict()
    u, w = expected_first_command(cfg)
    assert u > 0.03 and w > 0.03
    c = robot_config_from_dict(cfg).controller
    centre = c.d_des + 0.5 * ((c.d_con - c.d_des) - (c.d_des - c.d_col))
    assert centre == pytest.approx((c.d_con + c.d_col) / 2)
    assert centre * 1.1 < BALL_D  # a 10 % ranging error still leaves u > 0
    p = ApcParams.from_config(c, 0.18)
    for d in (0.9 * BALL_D, 1.8):
        inf = np.array([math.inf])
        out = apc_step(
            p,
            ApcState.initial(p, 1),
            ApcInput(np.array([d]), np.array([BALL_BEARING]), inf, inf, inf, inf, np.ones(1)),
            1 / 30,
        )
        assert (out.u[0] > 0) == (d > centre)


@pytest.mark.slow
def test_agent_drives_towards_the_ball_and_stops_on_sigterm(bench, tmp_path):
    render_frames(tmp_path / "frames", ball=True)
    config, cfg = bench.write_config(tmp_path / "frames")
    u_exp, w_exp = expected_first_command(cfg)
    assert u_exp > 0 and w_exp > 0
    bench.start_agent(config)

    def moving() -> bool:
        return any(v > 0 for v in motion(bench.frames(), "VEL"))

    assert wait_until(moving, 25.0), bench.why()
    time.sleep(1.0)  # a few more ticks of steady following
    t_term = time.monotonic()
    rc = bench.stop_agent()
    assert rc == 0, bench.why()
    assert wait_until(lambda: "CLOSE" in [f["name"] for f in bench.frames()[-3:]], 5.0)
    frames = bench.frames()
    names = [f["name"] for f in frames]

    # The handshake, then motion: forward (VEL > 0, mm/s) and to the left (RVEL > 0, deg/s).
    assert names[:5] == ["STOP", "SYNC0", "SYNC1", "SYNC2", "OPEN"], names[:8]
    assert ["ENABLE", 1] in [[f["name"], f["arg"]] for f in frames]
    before = [f for f in frames if f["t"] < t_term]
    vel, rvel = motion(before, "VEL"), motion(before, "RVEL")
    moving_vel = [v for v in vel if v > 0]
    assert moving_vel and min(vel) >= 0, vel  # never backs away: the ball is beyond the centre
    # Sizes: the first forward command is at least the controller's first-tick value for
    # the true position (less the camera's few % ranging error at 8 m, ~15 % in eps_d).
    # It can only be larger: ticks whose scan was still stale ran the controller (the
    # envelope contracts towards d_des, so eps_d grows for this fixed error) while the
    # guard held zero. For the same reason it grows from there on, up to u_max.
    assert moving_vel[0] >= 0.8 * u_exp * 1000, (moving_vel[:3], u_exp)
    assert all(b >= a - 5 for a, b in itertools.pairwise(moving_vel)), moving_vel
    assert max(moving_vel) <= cfg["controller"]["u_max"] * 1000
    turning = [r for r in rvel if r != 0]
    assert turning and all(r > 0 for r in turning), rvel
    assert turning[0] >= round(math.degrees(w_exp)) - 1, (turning[:3], w_exp)
    # It was still driving when the signal came.
    last_vel = [f for f in before if f["name"] == "VEL"][-1]
    assert last_vel["arg"] > 0

    # SIGTERM: STOP, then CLOSE, and nothing that moves in between.
    after = [f for f in frames if f["t"] >= t_term]
    after_names = [f["name"] for f in after]
    assert "STOP" in after_names and after_names[-1] == "CLOSE", after_names
    i_stop = after_names.index("STOP")
    assert i_stop < len(after_names) - 1
    assert all(f["arg"] in (0, None) for f in after[i_stop:] if f["name"] in ("VEL", "RVEL"))

    stats = json.loads(bench.stats.read_text())
    assert stats["robot"] == "amigo2" and stats["ticks"] > 30
    # The views do not come closer as the fake robot drives (the loop is open at the
    # camera), so after ~1.5 s the contracting distance envelope passes the fixed
    # 7 m error and that exit is counted; the bearing (0.1 rad) stays inside its
    # envelope for ~8 s.
    assert stats["envelope_exits_beta"] == 0
    seen = [e for e in stats["events"] if "lost predecessor" in e or "seen again" in e]
    assert not seen or "seen again" in seen[-1], seen  # in view at the end
    rrd = tmp_path / cfg["telemetry"]["path"]
    assert rrd.is_file() and rrd.stat().st_size > 0
    # the camera's picture and the detection drawn on it, at telemetry.image_rate_hz
    from agent.telemetry.read import read_entity_paths

    assert {"camera/amigo2/image", "camera/amigo2/image/ball"} <= read_entity_paths(rrd)


@pytest.mark.slow
def test_no_ball_in_view_means_no_translation(bench, tmp_path):
    render_frames(tmp_path / "frames", ball=False)
    config, cfg = bench.write_config(tmp_path / "frames")
    bench.start_agent(config)
    # The loop has run (not "ENABLE + some seconds": start-up after ENABLE takes
    # seconds under load): N ticks seen in the agent's own q before the signal.
    n_ticks = 30
    watch = AgentWatch(cfg["link"]["listen"][0], cfg["robot"]["fleet"], cfg["robot"]["id"])
    try:
        assert wait_until(lambda: watch.max_seq >= n_ticks, 40.0), bench.why()
    finally:
        watch.close()
    rc = bench.stop_agent()
    assert rc == 0, bench.why()
    assert wait_until(lambda: "CLOSE" in [f["name"] for f in bench.frames()[-3:]], 5.0)
    frames = bench.frames()
    vel, rvel = motion(frames, "VEL"), motion(frames, "RVEL")
    assert vel and set(vel) == {0}, vel  # the explicit zero after OPEN, and nothing else
    assert set(rvel) == {0}, rvel
    assert [f["name"] for f in frames][-2:] == ["STOP", "CLOSE"]
    stats = json.loads(bench.stats.read_text())
    # it decided (at least) as many times as the test saw before the signal
    assert stats["ticks"] >= n_ticks, stats["ticks"]
    assert any("lost predecessor" in e for e in stats["events"])
    assert not any("seen again" in e for e in stats["events"])


def switchable_views(tmp: Path, n: int = 3) -> tuple[Path, Path]:
    """A replay folder whose frames all read through one symlink, ``live``, to
    the ball's views; :func:`os.replace` of ``live`` swaps every frame to the
    empty views at once (the driver reads each file as it plays it). Returns
    (the replay folder, the empty views' folder)."""
    render_frames(tmp / "ball", ball=True, n=n)
    render_frames(tmp / "none", ball=False, n=n)
    for b in (True, False):
        d = tmp / ("ball" if b else "none")
        for i, f in enumerate(sorted(d.glob("*.png"))):
            f.rename(d / f"view_{i}.png")
    (tmp / "live").symlink_to(tmp / "ball")
    frames = tmp / "frames"
    frames.mkdir()
    for k in range(30):
        (frames / f"seq_{k:05d}.png").symlink_to(tmp / "live" / f"view_{k % n}.png")
    return frames, tmp / "none"


def swap_views(tmp: Path, to: Path) -> None:
    nxt = tmp / "live.next"
    nxt.symlink_to(to)
    os.replace(nxt, tmp / "live")


@pytest.mark.slow
def test_ball_leaving_the_view_stops_translation(bench, tmp_path):
    """The ball, then none: the follower was driving, and must stop translating
    (and turning) as soon as the detection goes stale, and not resume. The exit
    is the test's own event (every frame swapped to no ball at t_exit), not the
    first zero it sees (a one-tick stale detection also gives a zero)."""
    frames, empty = switchable_views(tmp_path)
    config, cfg = bench.write_config(frames)
    bench.start_agent(config)
    bound = cfg["safety"]["detection_timeout"] + EXIT_SLACK

    moving = lambda: any(v > 0 for v in motion(bench.frames(), "VEL"))  # noqa: E731
    assert wait_until(moving, 30.0), bench.why()
    swap_views(tmp_path, empty)
    t_exit = time.monotonic()
    # the zero must come within the bound and hold for a second after it
    assert wait_until(lambda: time.monotonic() > t_exit + bound + 1.0, 5.0)
    assert bench.stop_agent() == 0, bench.why()
    frames_rx = [f for f in bench.frames() if f["name"] in ("VEL", "RVEL")]
    assert any(f["arg"] > 0 for f in frames_rx if f["name"] == "VEL" and f["t"] < t_exit)
    vel = [f for f in frames_rx if f["name"] == "VEL"]
    last_move = max(i for i, f in enumerate(vel) if f["arg"] > 0)
    stop = next((f for f in vel[last_move:] if f["arg"] == 0), None)
    assert stop is not None, [f["arg"] for f in vel]
    print(f"\n[measured] ball gone -> VEL 0 after {stop['t'] - t_exit:.2f} s")
    assert stop["t"] - t_exit <= bound, (stop["t"] - t_exit, [f["arg"] for f in vel])
    # once lost, no translation and no turning, and no resumption
    after = [f["arg"] for f in frames_rx if f["t"] >= stop["t"]]
    assert set(after) == {0}, after
    stats = json.loads(bench.stats.read_text())
    assert "lost predecessor" in stats["events"][-1], stats["events"]


@pytest.mark.slow
def test_sigterm_during_start_up_still_closes_the_robot(bench, tmp_path):
    render_frames(tmp_path / "frames", ball=True, n=1)
    config, _ = bench.write_config(tmp_path / "frames")
    bench.start_agent(config)
    enabled = lambda: any(f["name"] == "ENABLE" for f in bench.frames())  # noqa: E731
    assert wait_until(enabled, 25.0, step=0.005), bench.why()
    rc = bench.stop_agent()
    wait_until(lambda: "CLOSE" in [f["name"] for f in bench.frames()[-3:]], 1.5)
    assert rc == 0
    assert [f["name"] for f in bench.frames()][-2:] == ["STOP", "CLOSE"]
