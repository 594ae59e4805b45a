"""Record every tick, replay it bit for bit, export it as MCAP (issue 11).

One multi-process run of the short course (8 s, with a q drop, a camera
dropout and f2's agent SIGKILLed at 6.5 s and started again at 7 s) and one
in-process run are shared by every test here."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agent.replay.replay import main as replay_main
from agent.replay.replay import replay_run
from agent.replay.ticklog import iter_robot_segments, read_segment, segments_of
from tests.sim_procs import REPO, platoon_sim
from tests.support import SIM_PEER_YAML

pytestmark = pytest.mark.slow

DURATION = "8"
FAULTS = (
    "--fault",
    "kind=q_drop,robot=f2,start=1,end=6,p=0.3",
    "--fault",
    "kind=camera_dropout,robot=f1,start=2,end=5,p=0.3",
    "--fault",
    "kind=agent_restart,robot=f2,start=6.5,end=7",
)


@pytest.fixture(scope="module")
def mp_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "mp"
    res = platoon_sim(out, "--duration", DURATION, *FAULTS)
    # 8 s do not reach the goal (exit 1); a process failure or bad flag would show here
    assert res.returncode in (0, 1), res.stdout[-2000:] + res.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["process_failures"] == []
    return out


@pytest.fixture(scope="module")
def ip_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "ip"
    res = platoon_sim(out, "--backend", "inprocess", "--duration", DURATION, "--quiet")
    assert res.returncode in (0, 1), res.stdout[-2000:] + res.stderr[-2000:]
    return out


def _ticks(out: Path) -> dict[str, int]:
    return {rid: sum(len(s.ticks) for s in segs) for rid, segs in iter_robot_segments(out)}


AGENT_YAML = (
    """
robot: {id: f1, fleet: rec, role: follower, predecessor: leader, follower: f2}
loop: {rate_hz: 100.0, lockstep: false}
"""
    + SIM_PEER_YAML
)


def test_an_agent_records_by_default_bounded_and_its_log_replays(tmp_path, monkeypatch) -> None:
    """A periodic (hardware-like) AgentRuntime with no recorder section: on, in
    $XDG_STATE_HOME/platoon/ticks, with the default bound; its ticks replay."""
    import threading

    from agent.replay.config import RecorderConfig
    from agent.replay.recorder import LogRecorder
    from agent.runtime.runtime import AgentRuntime
    from tests.support import sim_peer_config

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    cfg = sim_peer_config(AGENT_YAML)
    stop = threading.Event()
    rt = AgentRuntime(cfg, str(tmp_path / "f1.json"), stop)
    try:
        assert isinstance(rt.recorder, LogRecorder)
        assert rt.recorder.log.max_bytes == RecorderConfig().max_mb * 1e6 > 0
        th = threading.Thread(target=rt.run)
        th.start()
        time.sleep(0.5)
        stop.set()
        th.join(5)
    finally:
        rt.close()
    s = json.loads((tmp_path / "f1.json").read_text())
    assert s["recorder"]["written"] == s["ticks"] > 10 and s["recorder"]["dropped"] == 0
    (r,) = replay_run(tmp_path / "platoon" / "ticks")  # the header's config: no run dir
    assert r.identical and r.ticks == s["ticks"], r.line()


def test_multiprocess_run_replays_bit_for_bit_with_faults(mp_run: Path, capsys) -> None:
    steps = round(float(DURATION) / 0.01)
    n = _ticks(mp_run)
    assert n["leader"] == n["f1"] == steps
    # f2: killed at 6.5 s, its second life from 7 s: two sessions, the first cut
    (f2,) = [segs for rid, segs in iter_robot_segments(mp_run) if rid == "f2"]
    assert len(f2) == 2 and not f2[0].clean and f2[1].clean
    assert 640 <= len(f2[0].ticks) <= 651 and 90 <= len(f2[1].ticks) <= 101
    assert f2[0].ticks[0].keyframe and f2[1].ticks[0].keyframe
    stats = {p.stem: json.loads(p.read_text()) for p in (mp_run / "stats").glob("*.json")}
    for rid in ("leader", "f1"):  # every tick went to the log: nothing dropped, no error
        rec = stats[rid]["recorder"]
        assert rec["written"] == rec["ticks"] == steps and rec["dropped"] == rec["errors"] == 0
    # the faults did happen in the recorded inputs: q missing, predecessor lost
    by = {rid: [t for s in segs for t in s.ticks] for rid, segs in iter_robot_segments(mp_run)}
    f1 = by["f1"]

    def unseen(t) -> bool:  # dropped: none latched yet, or the latched one is older
        d = t.inputs.detection
        return d is None or d.stamp < t.inputs.now - 1e-9

    assert sum(unseen(t) for t in f1[200:500]) > 10 and not any(unseen(t) for t in f1[510:])
    assert all(t.record["halt"] for t in f1 if unseen(t))
    # q drops: f1 holds f2's older q (up to 5 steps here, inside the q timeout)
    ages = [t.inputs.q.age for t in f1 if t.inputs.q is not None]
    assert max(ages) > 0.025 and sum(a > 0.015 for a in ages) > 20
    for r in replay_run(mp_run):
        assert r.identical, r.line()
        assert r.ticks == n[r.robot] and r.truncated == (r.robot == "f2")
    assert replay_main([str(mp_run)]) == 0
    assert capsys.readouterr().out.count("identical bit for bit") == 3


def test_inprocess_run_replays_through_decide_bit_for_bit(ip_run: Path) -> None:
    """The batch's vectorised APC and the on-board decide() agree exactly once
    the replay uses the batch's elementary functions (numpy's SIMD log, which
    differs from libm's by an ulp on some arguments): the log's header says so."""
    steps = round(float(DURATION) / 0.01)
    assert _ticks(ip_run) == {"leader": steps, "f1": steps, "f2": steps}
    assert {s.header["elementary"] for _, segs in iter_robot_segments(ip_run) for s in segs} == {
        "numpy"
    }
    for r in replay_run(ip_run):
        assert r.identical and r.max_ulps == 0 and r.differing == 0, r.line()


def test_a_changed_gain_differs_first_where_the_gain_matters(mp_run: Path, tmp_path) -> None:
    """u = q_in * (k_d eps_d / cos beta, saturated): the gain changes the command
    from the first tick at which it is neither zero (q_in = 0, a halt) nor
    saturated (then only the rounding of the diamond's scale changes, by an ulp)."""
    base = {r.robot: r for r in replay_run(mp_run)}
    what_if = {r.robot: r for r in replay_run(mp_run, overrides=["controller.k_d=2"])}
    assert what_if["leader"].identical  # the leader has no k_d
    for rid in ("f1", "f2"):
        r = what_if[rid]
        assert r.first_command is not None and base[rid].identical
        (segs,) = [s for robot, s in iter_robot_segments(mp_run) if robot == rid]
        ticks = [t for s in segs for t in s.ticks]
        first_free = next(
            t.k for t in ticks if t.record["u"] != 0.0 and t.record["diag"]["saturated"] == 0
        )
        assert r.first_material is not None and r.first_material.tick == first_free
        assert r.first_material.field == "u"
        assert r.first_command.tick <= first_free
        assert r.max_du > 0.01
    png = tmp_path / "whatif.png"
    assert replay_main([str(mp_run), "--set", "controller.k_d=2", "--plot", str(png)]) == 0
    assert png.read_bytes().startswith(b"\x89PNG")


def test_a_killed_writer_leaves_a_log_replayable_to_its_last_tick(mp_run: Path, tmp_path) -> None:
    """A process that writes f1's recorded ticks with a real TickLog, SIGKILLed
    mid-run: its log replays bit for bit up to the last whole tick."""
    (src,) = [p for p in segments_of(mp_run) if p.name.startswith("f1.")]
    cfg = mp_run / "configs" / "f1.yaml"
    run = tmp_path / "killed"
    (run / "configs").mkdir(parents=True)
    (run / "configs" / "f1.yaml").write_bytes(cfg.read_bytes())
    code = f"""
import sys, time
from dataclasses import replace
from agent.replay.ticklog import TickLog, read_segment
from agent.runtime.tick import Policy, decide
from agent.core.config import load_robot_config
pol = Policy.from_config(load_robot_config({str(cfg)!r}))
seg = read_segment({str(src)!r})
log = TickLog({str(run / "ticks")!r}, "f1", seg.header["config"])
st = None
while True:  # forever, until killed
    for t in seg.ticks:
        x = t.inputs if t.keyframe else replace(t.inputs, state=st)
        r = decide(pol, x)
        st = r.state
        log.record(x, r)
        if log.stats.written > 300:
            print("ready", flush=True)
        time.sleep(0.0005)
"""
    p = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.kill()
        p.wait(10)
        if p.stdout is not None:
            p.stdout.close()
    (log,) = segments_of(run)
    seg = read_segment(log)
    assert not seg.clean and len(seg.ticks) > 300
    # cut it again mid-frame, as a power cut in the middle of a write would
    raw = log.read_bytes()
    log.write_bytes(raw[: len(raw) - 7])
    seg2 = read_segment(log)
    assert 0 < len(seg.ticks) - len(seg2.ticks) <= 2 and not seg2.clean
    (r,) = replay_run(run)
    assert r.identical and r.truncated and r.ticks == len(seg2.ticks), r.line()


def test_mcap_export_reads_back_with_mcap_and_rosbags(mp_run: Path, tmp_path) -> None:
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    from agent.replay.export import main as export_main
    from agent.replay.export import scan_ranges

    out = tmp_path / "run.mcap"
    assert export_main([str(mp_run), "--mcap", str(out)]) == 0
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ticks = {rid: [t for s in segs for t in s.ticks] for rid, segs in iter_robot_segments(mp_run)}
    counts: dict[str, int] = {}
    msgs: dict[str, list] = {}
    with out.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and channel.message_encoding == "cdr"
            assert schema.encoding == "ros2msg"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic in ("/f1/cmd_vel", "/f1/scan", "/f2/q", "/f1/odom"):
                msgs.setdefault(channel.topic, []).append(
                    ts.deserialize_cdr(message.data, schema.name)
                )
    for rid in ("f1", "f2"):
        for topic in ("cmd_vel", "odom", "q"):
            assert counts[f"/{rid}/{topic}"] == len(ticks[rid])
        assert counts[f"/{rid}/detection"] == sum(
            t.inputs.detection is not None for t in ticks[rid]
        )
        scans = {t.inputs.scan.stamp for t in ticks[rid] if t.inputs.scan is not None}
        assert counts[f"/{rid}/scan"] == len(scans) > 0
    assert counts["/leader/cmd_vel"] == counts["/leader/odom"] == len(ticks["leader"])
    assert counts["/tf"] == sum(len(v) for v in ticks.values()) and counts["/tf_static"] == 1
    # a Twist equal to the recorded command (float64 both: bit for bit)
    for tw, t in zip(msgs["/f1/cmd_vel"], ticks["f1"], strict=True):
        assert tw.linear.x == t.record["u"] and tw.angular.z == t.record["w"]
    assert [m.data for m in msgs["/f2/q"]] == [t.record["q_out"] for t in ticks["f2"]]
    # a LaserScan with the scan's ranges (float32, one beam per degree)
    first = next(t.inputs.scan for t in ticks["f1"] if t.inputs.scan is not None)
    ls = msgs["/f1/scan"][0]
    assert len(ls.ranges) == 360 and math.isclose(
        ls.angle_increment, 2 * math.pi / 360, rel_tol=1e-6
    )
    np.testing.assert_array_equal(ls.ranges, scan_ranges(first.points, 360))
    finite = np.sort(ls.ranges[np.isfinite(ls.ranges)])
    expect = np.sort(np.hypot(first.points[:, 0], first.points[:, 1]).astype(np.float32))
    assert len(finite) > 0 and set(finite) <= set(expect)
    odo = msgs["/f1/odom"][5].pose.pose.position
    rec_odo = ticks["f1"][5].inputs.odometry
    assert rec_odo is not None and odo.x == rec_odo.x


def test_bad_arguments_are_one_line_exit_2(tmp_path, capsys) -> None:
    from agent.replay.export import main as export_main

    assert replay_main([str(tmp_path / "nope")]) == 2
    assert replay_main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no such file" in err[0] and "no tick log" in err[1]
    with pytest.raises(SystemExit) as e:
        export_main([str(tmp_path)])  # --mcap missing
    assert e.value.code == 2
    assert export_main([str(tmp_path), "--mcap", str(tmp_path / "x.mcap")]) == 2


def test_a_bad_override_is_one_line_exit_2(mp_run: Path, capsys) -> None:
    assert replay_main([str(mp_run), "--set", "controller.k_dd=2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "k_dd" in err[0]
    assert replay_main([str(mp_run), "--robot", "f9"]) == 2
