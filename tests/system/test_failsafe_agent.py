"""Fail-safe rows of docs/safety.md checked on a real ``platoon-agent`` process.

The bench of :mod:`tests.system.test_hardware_e2e`: the AmigoBot config against the fake
ARCOS robot (its own process, pty), the fake RPLIDAR (pty) and a camera replaying
views with the ball at 8 m, so the follower has a valid reason to drive forward.
Each test takes one input away and watches what reaches the wheels (the fake's
log of received frames):

- the LiDAR goes silent: zero (``stale:scan``) within the scan timeout, and it
  drives again once scans return;
- the motor board goes silent (the fake robot process is SIGSTOPped): the guard
  zeroes (``stale:motor``), and after SIGCONT the driver syncs again, sends zero
  first and drives on fresh commands;
- its follower is dead: no translation (q_in = 0) until an operator removes the
  follower (``platoon-teleop --detach``), then it drives as the last robot; when
  the follower returns its q counts again, and when it leaves for good q goes
  stale after ``safety.q_timeout``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import yaml

from agent.core.keys import FleetKeys
from agent.link.link import Link, LinkConfig
from agent.link.wire import Flags, StatusMsg
from tests.system.test_hardware_e2e import (
    REPO,
    AgentWatch,
    Bench,
    motion,
    render_frames,
    wait_until,
)

SLACK = 0.6  # s: a tick, a scan rotation, a driver send slot and a loaded machine


def log_rows(bench: Bench) -> list[dict]:
    """Every row of the fake robot's log: received frames and its own events."""
    rows = []
    for line in bench.log.read_text().splitlines() if bench.log.exists() else []:
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a line being written right now
            break
    return rows


def vel_frames(bench: Bench, since: float) -> list[dict]:
    return [f for f in bench.frames() if f["name"] == "VEL" and f["t"] >= since]


def first_vel(bench: Bench, pred, since: float, timeout: float) -> float:
    found: list[float] = []

    def look() -> bool:
        found[:] = [f["t"] for f in vel_frames(bench, since) if pred(f["arg"])][:1]
        return bool(found)

    assert wait_until(look, timeout), bench.why()
    return found[0]


def first_rvel(bench: Bench, pred, since: float, timeout: float) -> float:
    found: list[float] = []

    def look() -> bool:
        rows = [f for f in bench.frames() if f["name"] == "RVEL" and f["t"] >= since]
        found[:] = [f["t"] for f in rows if pred(f["arg"])][:1]
        return bool(found)

    assert wait_until(look, timeout), bench.why()
    return found[0]


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path)
    try:
        yield b
    finally:
        if b.robot.poll() is None:
            os.kill(b.robot.pid, signal.SIGCONT)  # never leave it stopped
        b.close()


def start(bench: Bench, tmp_path, follower: str | None) -> tuple[dict, str]:
    render_frames(tmp_path / "frames", ball=True, n=2)
    config, cfg = bench.write_config(tmp_path / "frames")
    cfg["robot"]["follower"] = follower
    config.write_text(yaml.safe_dump(cfg, sort_keys=False))
    bench.start_agent(config)
    return cfg, cfg["link"]["listen"][0]


@pytest.mark.slow
def test_silent_lidar_then_silent_motor_board_mean_zero_then_resume(bench, tmp_path, request):
    """(q = 0 on a stale input cannot be seen on this bench: at 8 m the follower's
    own envelope keeps its q_out at 0 during the first seconds anyway.)"""
    cfg, endpoint = start(bench, tmp_path, follower=None)
    first_vel(bench, lambda v: v > 0, 0.0, 30.0)
    watch = AgentWatch(endpoint, cfg["robot"]["fleet"], cfg["robot"]["id"])
    request.addfinalizer(watch.close)
    t_zero, t_stale, t_end = silent_lidar_means_zero(bench, watch, cfg)
    bench.lidar.silent = False
    t_back = first_vel(bench, lambda v: v > 0, time.monotonic(), 10.0)
    print(f"; scans back -> drives again after {t_back - t_zero:.2f} s")

    # Motor board silent (the robot process frozen for 3 s, longer than the
    # driver's 2 s silence_timeout): on SIGCONT the driver has given it up, syncs
    # again, sends zero first and drives only on the following fresh commands.
    t_sigstop = time.monotonic()
    os.kill(bench.robot.pid, signal.SIGSTOP)
    time.sleep(3.0)
    t_cont = time.monotonic()
    os.kill(bench.robot.pid, signal.SIGCONT)
    t_again = first_vel(bench, lambda v: v > 0, t_cont + 0.1, 15.0)
    t_again = max(f["t"] for f in vel_frames(bench, t_cont) if f["t"] <= t_again)
    after = [f for f in bench.frames() if f["t"] >= t_cont]
    names = [f["name"] for f in after]
    # The fake reads what the driver wrote while it was frozen: the setpoints of
    # the first 2 s, then the driver's STOP when it gave the board up; then the
    # new handshake, and zero before any motion.
    assert "STOP" in names and "SYNC0" in names, names
    i_stop, i_sync = names.index("STOP"), names.index("SYNC0")
    assert i_stop < i_sync, names
    i_open = names.index("OPEN", i_sync)
    moving = [f for f in after[i_stop:i_open] if f["name"] in ("VEL", "RVEL") and f["arg"]]
    assert not moving, names[i_stop:i_open]
    first = next(f for f in after[i_open:] if f["name"] == "VEL")
    assert first["arg"] == 0, names[i_open:]
    print(f"[measured] board back -> synced and driving {t_again - t_cont:.2f} s after SIGCONT")
    assert bench.stop_agent() == 0, bench.why()
    stats = json.loads(bench.stats.read_text())
    zeroed = stats["guard_zeroed"]
    print(f"[measured] guard zeroed: {zeroed}")
    # Every tick the agent ran while an input was surely stale was zeroed for it
    # (counted from its own q stamps, not 30 Hz x seconds: load decides the rate):
    # scans over [t_stale, t_end]; the board from the agent's first MOTOR_FAULT
    # status until the new handshake's OPEN reached the board.
    n_scan = watch.ticks_between(t_stale, t_end)
    fault = watch.first_status(Flags.MOTOR_FAULT, t_sigstop)
    assert fault is not None, watch.statuses[-5:]
    t_open = after[i_open]["t"]
    n_motor = watch.ticks_between(fault.stamp, t_open)
    print(f"[measured] ticks while stale: scan {n_scan}, motor {n_motor}")
    assert n_scan > 0 and n_motor > 0, (n_scan, n_motor)
    assert zeroed.get("stale:scan", 0) >= n_scan, (zeroed, n_scan)
    assert zeroed.get("stale:motor", 0) >= n_motor, (zeroed, n_motor)


def silent_lidar_means_zero(
    bench: Bench, watch: AgentWatch, cfg: dict
) -> tuple[float, float, float]:
    """The LiDAR goes silent (sticky: the driver's stall restart does not revive
    it): VEL 0 within scan_timeout (+ the age of the last rotation), held from
    then over [t_stale, t_stale + 0.5], t_stale being when the agent says the
    scan is stale (its status), and before the driver's stall restart. Returns
    (the time of that zero, t_stale, the window's end)."""
    scan_timeout = cfg["safety"]["scan_timeout"]
    stall = cfg["drivers"]["lidar"].get("stall_timeout_s", 2.0)
    t_mute = time.monotonic()
    bench.lidar.silent = True
    found: list[StatusMsg] = []

    def stale() -> bool:
        found[:] = [m for m in [watch.first_status(Flags.SCAN_STALE, t_mute)] if m is not None]
        return bool(found)

    assert wait_until(stale, 10.0), bench.why()
    t_stale = found[0].stamp
    t_end = min(t_stale + 0.5, t_mute + stall)
    assert wait_until(lambda: time.monotonic() > t_end + 0.1, 5.0)
    # A VEL > 0 of a tick before the stale one may still be in the pty at t_stale:
    # allow one driver send slot (0.1 s) for it.
    moving = [f["t"] for f in vel_frames(bench, t_mute) if f["arg"] > 0 and f["t"] < t_stale + 0.1]
    since = max(moving, default=t_mute)
    zeros = [f["t"] for f in vel_frames(bench, since) if f["arg"] == 0]
    assert zeros, bench.why()
    t_zero = zeros[0]
    print(f"\n[measured] LiDAR silent -> VEL 0 after {t_zero - t_mute:.2f} s", end="")
    assert t_zero - t_mute <= scan_timeout + SLACK, t_zero - t_mute
    held = {f["arg"] for f in vel_frames(bench, t_zero) if f["t"] <= t_end}
    assert held == {0}, held
    return t_zero, t_stale, t_end


def teleop(config_path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "agent.link.teleop", "--config", str(config_path), *args],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=REPO,
    )


@pytest.mark.slow
def test_dead_follower_holds_translation_until_an_operator_removes_it(bench, tmp_path):
    cfg, endpoint = start(bench, tmp_path, follower="amigo3")
    me = cfg["robot"]["id"]
    # The loop runs (ball in view, scans fresh) once it turns towards the ball
    # (bearing 0.1): only the missing follower holds translation, up to then and
    # for a window after.
    t_turn = first_rvel(bench, lambda r: r > 0, 0.0, 40.0)
    vel = [f["arg"] for f in bench.frames() if f["name"] == "VEL" and f["t"] <= t_turn]
    assert vel and set(vel) == {0}, vel  # q_in = 0: no translation
    time.sleep(2.0)  # the window: the hold must last while it keeps turning
    vel = motion(bench.frames(), "VEL")
    assert vel and set(vel) == {0}, vel
    rvel = motion(bench.frames(), "RVEL")
    print(f"\n[measured] dead follower: VEL {set(vel)}, RVEL values {sorted(set(rvel))[:6]}")
    assert any(r > 0 for r in rvel), rvel  # it still turns towards the ball

    # the operator removes the dead follower: it drives as the last robot
    t_detach = time.monotonic()
    r = teleop(tmp_path / "robot.yaml", "--detach", "amigo3", "--robot", me, "--operator", "op")
    assert r.returncode == 0, (r.stdout, r.stderr)
    t_go = first_vel(bench, lambda v: v > 0, t_detach, 10.0)
    print(f"[measured] detach -> drives after {t_go - t_detach:.2f} s")

    # the follower returns: its liveliness puts it back in the chain, its q counts
    stop = threading.Event()
    q_now = [0.0]
    foll = Link(LinkConfig(connect=[endpoint]), "lab", "amigo3", None)
    try:

        def publish() -> None:
            while not stop.wait(0.05):
                foll.publish_q(q_now[0])

        th = threading.Thread(target=publish, daemon=True)
        th.start()
        t_back = time.monotonic()
        t_held = first_vel(bench, lambda v: v == 0, t_back, 10.0)
        time.sleep(0.5)
        # held: no VEL but 0 since (the driver may send none at all while the
        # setpoint stays 0, so the window may be empty)
        assert {f["arg"] for f in vel_frames(bench, t_held + 0.2)} <= {0}
        q_now[0] = 1.0
        t_go2 = first_vel(bench, lambda v: v > 0, time.monotonic(), 10.0)
        print(
            f"[measured] follower back with q = 0 -> held after {t_held - t_back:.2f} s; "
            f"q = 1 -> drives after {t_go2 - t_held - 0.5:.2f} s"
        )
        # it leaves for good (no operator this time): q stale after q_timeout
        stop.set()
        th.join(timeout=2)
        t_silent = time.monotonic()
        foll.close()
        t_stale = first_vel(bench, lambda v: v == 0, t_silent, 10.0)
        print(f"[measured] follower gone -> VEL 0 after {t_stale - t_silent:.2f} s")
        assert t_stale - t_silent <= cfg["safety"]["q_timeout"] + SLACK, t_stale - t_silent
    finally:
        stop.set()
        foll.close()
    assert bench.stop_agent() == 0, bench.why()
    stats = json.loads(bench.stats.read_text())
    c = stats["link_counters"][FleetKeys("lab").detach(me)]
    assert c["accepted"] == 1 and c["errors"] == 0, c


@pytest.mark.slow
def test_frozen_agent_is_stopped_by_the_robots_watchdog_and_sigint_closes(bench, tmp_path):
    """Process stall row: the agent SIGSTOPped while driving sends nothing; the
    ARCOS robot's own watchdog (2 s, the fake copies it) stops the wheels. Exit
    row: SIGINT takes the same orderly path as SIGTERM (STOP, CLOSE, exit 0)."""
    start(bench, tmp_path, follower=None)
    first_vel(bench, lambda v: v > 0, 0.0, 30.0)
    time.sleep(0.5)
    t_freeze = time.monotonic()
    os.kill(bench.agent.pid, signal.SIGSTOP)
    try:
        watchdog = lambda: [r for r in log_rows(bench) if r.get("event") == "watchdog_stop"]  # noqa: E731
        assert wait_until(watchdog, 5.0), bench.why()
        t_dog = watchdog()[0]["t"]
        last_rx = max(f["t"] for f in bench.frames() if f["t"] < t_dog)
    finally:
        os.kill(bench.agent.pid, signal.SIGCONT)
    print(
        f"\n[measured] agent frozen -> robot watchdog stop after {t_dog - t_freeze:.2f} s "
        f"({t_dog - last_rx:.2f} s after the last frame it received)"
    )
    assert 1.8 <= t_dog - last_rx <= 2.3, t_dog - last_rx
    assert t_dog - t_freeze <= 2.3, t_dog - t_freeze
    first_vel(bench, lambda v: v > 0, time.monotonic(), 10.0)  # it runs on after SIGCONT
    t_int = time.monotonic()
    bench.agent.send_signal(signal.SIGINT)
    assert bench.agent.wait(timeout=15) == 0, bench.why()
    after = [f for f in bench.frames() if f["t"] >= t_int]
    names = [f["name"] for f in after]
    assert "STOP" in names and names[-1] == "CLOSE", names
    t_stop = after[names.index("STOP")]["t"]
    print(f"[measured] SIGINT -> STOP at the robot after {(t_stop - t_int) * 1e3:.0f} ms")
    assert t_stop - t_int <= 0.1 + SLACK, t_stop - t_int
    i = names.index("STOP")
    assert all(f["arg"] in (0, None) for f in after[i:] if f["name"] in ("VEL", "RVEL"))
