"""Fault injection over Zenoh: camera dropout (both backends, applied by the world
stepper), an agent frozen (SIGSTOP/SIGCONT), killed (SIGKILL) or restarted by
the bridge at a sim time, the link faults on q (filtered where the predecessor
receives it) and the LiDAR faults, each checked against the in-process run of
the same faults, and ``platoon-sim --fault`` parsing.

Multi-process runs use the short course, ``--step-timeout 1.0`` (long enough
that a loaded machine causes no spurious miss, short enough that the first
miss of a frozen agent costs only a second) and ``--no-record``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.faults.spec import FaultSpec, parse_fault_spec
from sim_bridge.scenario import load_scenario
from tests import sim_procs
from tests.sim_procs import REPO, SHORT, alive
from tests.unit.test_faults import hard_ok

pytestmark = pytest.mark.slow

FREEZE = (10.0, 13.0)
"""f2 is frozen while the platoon cruises (the leader reaches its goal at ~21 s)."""


def platoon_sim(out: Path, *extra: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return sim_procs.platoon_sim(
        out, "--no-record", "--quiet", *extra, step_timeout="1.0", timeout=timeout
    )


# ---------------------------------------------------------------- camera dropout


def test_camera_dropout_in_process_stops_the_follower_and_sends_q_zero() -> None:
    ls = load_scenario(SHORT)
    ls.scenario.faults = [FaultSpec("camera_dropout", "f2", 8.0, 11.0, p=1.0)]
    sim = BatchSim(ls, trace_every=1)
    s = sim.run()
    tr = sim.trace.arrays()
    t = tr["t"]
    blind = (t >= 8.0) & (t < 11.0)
    assert tr["u"][(t > 6) & (t < 8), 1].max() > 0.05  # it was moving before
    assert np.all(tr["u"][blind, 1] == 0.0)  # f2 stops translating
    assert np.all(tr["q_out"][blind, 1] == 0.0)  # and asks f1 to wait
    assert np.all(tr["u"][blind & (t > 8.02), 0] == 0.0)  # f1 (q_in = 0) stops at once
    assert s["detections_dropped"] == {"f1": 0, "f2": 300}
    assert any(e["kind"] == "lost_predecessor" and e["robot"] == "f2" for e in s["events"])
    rep = s["faults"][0]
    assert rep["still_after"]["f2"] == 0.0 and rep["still_after"]["f1"] <= 0.02
    assert rep["still_after"]["leader"] is not None  # the cascade halts the leader too
    assert hard_ok(s["fleet"]) and s["fleet"]["passed"]


def test_partial_dropout_is_seeded_and_breaks_nothing() -> None:
    def run() -> dict:
        ls = load_scenario(SHORT)
        ls.scenario.faults = [FaultSpec("camera_dropout", "f1", 8.0, 14.0, p=0.3)]
        return BatchSim(ls).run()

    a, b = run(), run()
    n = a["detections_dropped"]["f1"]
    assert 0.2 * 600 < n < 0.4 * 600  # ~p of the 600 steps' detections
    assert a["detections_dropped"] == b["detections_dropped"]
    assert a["followers"] == b["followers"]
    assert hard_ok(a["fleet"]) and a["fleet"]["passed"]


def test_partial_dropout_is_the_same_over_zenoh_as_in_process(tmp_path) -> None:
    """The dropout is drawn by the world stepper, which both backends share:
    the same detections are dropped and the runs agree (1 cm, as for no fault)."""
    spec = "kind=camera_dropout,robot=f1,start=8,end=14,p=0.3"
    res = platoon_sim(tmp_path / "d", "--fault", spec)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    ls = load_scenario(SHORT)
    ls.scenario.faults = [parse_fault_spec(spec)]
    sim = BatchSim(ls)
    si = sim.run()
    assert s["detections_dropped"] == si["detections_dropped"]
    assert s["detections_dropped"]["f1"] > 0
    assert sum(s["lockstep_misses"].values()) == 0
    assert np.abs(np.array(s["final_poses"])[:, :2] - sim.poses[:, :2]).max() < 0.01
    for a, b in zip(s["followers"], si["followers"], strict=True):
        assert abs(a["min_d"] - b["min_d"]) < 0.01 and abs(a["max_d"] - b["max_d"]) < 0.01
    assert hard_ok(s["fleet"]) and s["fleet"]["passed"]


# ---------------------------------------------------------------- frozen agent


@pytest.fixture(scope="module")
def frozen(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("fz") / "run"
    spec = f"kind=agent_freeze,robot=f2,start={FREEZE[0]},end={FREEZE[1]}"
    return out, platoon_sim(out, "--fault", spec)


def test_frozen_last_follower_halts_the_platoon_safely_and_it_resumes(frozen) -> None:
    out, res = frozen
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert hard_ok(s["fleet"]) and s["fleet"]["reached_goal"] and s["fleet"]["passed"]
    assert s["process_failures"] == []
    (rep,) = s["faults"]
    assert [(x["signal"], x["sim_time"], x["delivered"]) for x in rep["signals"]] == [
        ("SIGSTOP", FREEZE[0], True),
        ("SIGCONT", FREEZE[1], True),
    ]
    # the bridge counted f2's silence (one miss per frozen step, zero wheels), nobody else's
    steps = round((FREEZE[1] - FREEZE[0]) / 0.01)
    m = s["lockstep_misses"]
    assert steps <= m["f2"] <= steps + 5, m
    assert m["leader"] == 0 and m["f1"] == 0, m
    assert rep["still_after"]["f2"] == 0.0
    # f1 loses f2's q: it keeps the last one for safety.q_timeout (0.5 s), then q_in = 0
    assert rep["still_after"]["f1"] is not None and rep["still_after"]["f1"] <= 0.5 + 0.05
    # and everyone moves again once f2 is continued
    for rid in ("leader", "f1", "f2"):
        assert rep["moving_again_after"][rid] is not None, rid
        assert rep["moving_again_after"][rid] < 3.0, rid
    assert s["agents"]["f1"]["q_waits_missed"] > 0


# ---------------------------------------------------------------- killed agent


def test_agent_kill_halts_everyone_ahead_and_the_run_goes_on(tmp_path) -> None:
    """A killed follower never sends q again: its predecessor's q goes stale and
    it forwards q = 0, so the leader stands within q_timeout plus a tick per
    robot and waits (the rule: until the follower returns or an operator
    removes it); the run goes on without the dead agent and leaves no process."""
    out = tmp_path / "kill"
    res = platoon_sim(out, "--fault", "kind=agent_kill,robot=f1,start=10", "--duration", "16")
    assert res.returncode == 1, res.stdout[-2000:] + res.stderr[-2000:]  # no goal
    s = json.loads((out / "summary.json").read_text())
    assert s["killed_by_fault"] == ["f1"] and s["process_failures"] == []
    assert "agent f1 killed by a fault" in res.stdout
    assert s["fleet"]["sim_time"] >= 15.9  # ran to the end without f1
    assert hard_ok(s["fleet"]) and not s["fleet"]["reached_goal"]
    (rep,) = s["faults"]
    assert rep["must_stop"] == ["leader", "f1"]
    assert rep["all_still_after"] is not None and rep["all_still_after"] <= 0.5 + 0.05
    assert rep["still_after"]["f2"] is not None  # behind the dead one: its predecessor stands
    for name, pid in json.loads((out / "pids.json").read_text()).items():
        assert not alive(pid), f"{name} outlived the run"


# ---------------------------------------------------------------- link faults, restart


def same_as_in_process(out: Path, specs: list[str]) -> dict:
    """The multi-process summary, checked against the in-process run of the same
    faults: the same q messages lost and delayed (one fate per message, from
    the seed), the same world faults, and the same trajectories (1 cm)."""
    s = json.loads((out / "summary.json").read_text())
    ls = load_scenario(SHORT)
    ls.scenario.faults = [parse_fault_spec(x) for x in specs]
    sim = BatchSim(ls)
    si = sim.run()
    for key in ("detections_dropped", "spurious_returns"):
        assert s[key] == si[key], key
    # "passed" may differ by the very first q (sent before the predecessor's
    # subscription was matched at start-up): compare what the faults did
    fates = {r: (c["lost"], c["delayed"]) for r, c in si["q_faults"].items()}
    assert {r: (c["lost"], c["delayed"]) for r, c in s["q_faults"].items()} == fates
    assert np.abs(np.array(s["final_poses"])[:, :2] - sim.poses[:, :2]).max() < 0.01
    for a, b in zip(s["faults"], si["faults"], strict=True):
        assert a["must_stop"] == b["must_stop"] and a["resumed"] == b["resumed"]
    assert sum(s["lockstep_misses"].values()) == 0
    return s


def test_q_cut_over_zenoh_stops_the_predecessor_and_matches_in_process(tmp_path) -> None:
    """f2's q never reaches f1 during the cut (filtered where f1 receives it):
    f1 uses its last q for safety.q_timeout, then q_in = 0 and it stands; the
    leader halts as f1's envelope lowers its q; all move on after the cut."""
    spec = f"kind=q_cut,robot=f2,start={FREEZE[0]},end={FREEZE[1]}"
    res = platoon_sim(tmp_path / "c", "--fault", spec)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    s = same_as_in_process(tmp_path / "c", [spec])
    assert s["q_faults"]["f2"]["lost"] == round((FREEZE[1] - FREEZE[0]) / 0.01)
    (rep,) = s["faults"]
    assert rep["must_stop"] == ["leader", "f1"]
    assert rep["still_after"]["f1"] <= 0.5 + 0.05
    assert rep["all_still_after"] is not None and rep["resumed"] is True
    # the lease-delayed liveliness loss a real cut would show (1 s lease)
    events = s["agents"]["f1"]["events"]
    assert f"{FREEZE[0] + 1.0:.2f} follower liveliness lost" in events
    assert f"{FREEZE[1]:.2f} follower liveliness back" in events
    assert hard_ok(s["fleet"]) and s["fleet"]["passed"]


def test_a_halt_that_did_not_happen_fails_the_run_over_zenoh(tmp_path) -> None:
    """The multi-process path applies the in-process verdict (sim_bridge/faults/
    report.py ``judge``): with a q_timeout longer than the cut nobody halts, so
    the run fails (exit 1) and summary.json says why."""
    out = tmp_path / "nohalt"
    spec = f"kind=q_cut,robot=f2,start={FREEZE[0]},end={FREEZE[1]}"
    res = platoon_sim(out, "--fault", spec, "--set", "safety.q_timeout=100")
    assert res.returncode == 1, res.stdout[-2000:] + res.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    (rep,) = s["faults"]
    assert rep["halted"] is False and rep["all_still_after"] is None
    assert s["process_failures"] == [] and hard_ok(s["fleet"]) and s["fleet"]["reached_goal"]
    assert not s["fleet"]["passed"]
    (reason,) = s["fleet"]["fault_failures"]
    assert reason.startswith("q_cut on f2 from 10.0 s: leader, f1 never stood still")
    assert f"FAIL: {reason}" in res.stdout


def test_link_and_world_faults_together_are_the_same_over_zenoh(tmp_path) -> None:
    specs = [
        "kind=q_drop,robot=f1,start=8,end=14,p=0.5",
        "kind=q_delay,robot=f2,start=8,end=12,delay=0.2",
        "kind=lidar_spurious,robot=f1,start=6,end=10,p=0.01",
        "kind=lidar_noise,robot=f2,start=6,end=12,sigma=0.03",
        "kind=camera_dropout,robot=f2,start=13,end=16,p=0.3,burst=0.2",
    ]
    res = platoon_sim(tmp_path / "w", *[a for x in specs for a in ("--fault", x)])
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    s = same_as_in_process(tmp_path / "w", specs)
    assert s["q_faults"]["f1"]["lost"] > 0 and s["q_faults"]["f2"]["delayed"] == 400
    assert s["spurious_returns"]["f1"] > 0 and s["detections_dropped"]["f2"] > 0
    assert all(r["resumed"] is True for r in s["faults"])
    assert hard_ok(s["fleet"]) and s["fleet"]["passed"]


def test_agent_restart_rejoins_lockstep_and_the_platoon_resumes(tmp_path) -> None:
    """SIGKILL at 10 s; platoon-sim starts the same agent command at 12 s and
    the bridge holds the clock until it answers. The new follower starts with
    a fresh controller (widest envelope) and the camera and LiDAR it needs."""
    out = tmp_path / "r"
    res = platoon_sim(out, "--fault", "kind=agent_restart,robot=f1,start=10,end=12")
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["process_failures"] == [] and s["agent_restarts"] == {"f1": 1}
    (rep,) = s["faults"]
    assert [(x["signal"], x["sim_time"], x["delivered"]) for x in rep["signals"]] == [
        ("SIGKILL", 10.0, True),
        ("respawn", 12.0, True),
    ]
    assert 195 <= s["lockstep_misses"]["f1"] <= 205  # silent while dead, not after
    assert s["lockstep_misses"]["leader"] == 0 and s["lockstep_misses"]["f2"] == 0
    assert any(e["text"] == "restarted agent rejoined" for e in s["events"])
    assert rep["must_stop"] == ["leader", "f1"]
    assert rep["still_after"]["f1"] == 0.0 and rep["still_after"]["leader"] <= 0.5 + 0.05
    assert rep["resumed"] is True
    assert all(v is not None and v < 3.0 for v in rep["moving_again_after"].values())
    assert hard_ok(s["fleet"]) and s["fleet"]["reached_goal"] and s["fleet"]["passed"]
    assert s["exit_codes"]["f1"] == 0  # the new agent ended cleanly
    # the second life has its own stats (and recording path), the first life's stay
    life2 = json.loads((out / "stats" / "f1.restart1.json").read_text())
    assert life2["robot"] == "f1" and life2["ticks"] > 0
    assert (out / "configs" / "f1.restart1.yaml").is_file()
    for name, pid in json.loads((out / "pids.json").read_text()).items():
        assert not alive(pid), f"{name} outlived the run"


# ---------------------------------------------------------------- --fault parsing


@pytest.mark.parametrize(
    "spec, where",
    [
        ("kind=agent_nap,robot=f1,start=1", "fault.kind"),
        ("kind=agent_freeze,robot=f9,start=1,end=2", "fault.robot"),
        ("kind=agent_freeze,robot=f1,start=3,end=2", "fault.end"),
        ("kind=camera_dropout,robot=f1,start=1,end=2,p=1.5", "fault.p"),
        ("kind=agent_kill,robot=f1", "fault.start"),
        ("agent_kill f1 3", "fault"),
        ("kind=q_delay,robot=f1,start=1,end=2", "fault.delay"),
        ("kind=q_cut,robot=leader,start=1,end=2", "fault.robot"),
    ],
)
def test_bad_fault_spec_exits_2_with_one_line(tmp_path, spec: str, where: str) -> None:
    res = subprocess.run(
        sim_procs.sim_cmd(tmp_path / "x", "--fault", spec),
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"platoon-sim: {where}"), res.stderr
    assert not (tmp_path / "x" / "pids.json").exists()  # nothing was started


def test_fault_spec_syntax() -> None:
    a = parse_fault_spec("kind=agent_freeze,robot=f2,start=20,end=25")
    b = parse_fault_spec("kind: agent_freeze, robot: f2, start: 20, end: 25")
    assert a == b == FaultSpec("agent_freeze", "f2", 20.0, 25.0)
    assert parse_fault_spec("kind=agent_kill,robot=f1,start=3").end == float("inf")
    assert parse_fault_spec("kind=camera_dropout,robot=f1,start=0,end=1,p=0.25").p == 0.25


def test_process_fault_rejected_in_process(tmp_path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "sim_bridge.cli",
            "--backend",
            "inprocess",
            "--scenario",
            str(SHORT),
            "--out",
            str(tmp_path / "x"),
            "--fault",
            "kind=agent_kill,robot=f1,start=3",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert res.returncode == 2 and "multi-process" in res.stderr


def test_a_restarted_agent_records_beside_its_first_life(tmp_path) -> None:
    """Same paths would truncate the first life's .rrd (the soak lost every
    earlier life this way): the next life gets rrd/<id>.restart<n>.rrd."""
    import yaml

    from sim_bridge.backends.multiproc import _relife

    cfg = tmp_path / "f1.yaml"
    rrd = tmp_path / "rrd" / "f1.rrd"
    cfg.write_text(
        yaml.safe_dump({"robot": {"id": "f1"}, "telemetry": {"sink": "file", "path": str(rrd)}})
    )
    new = yaml.safe_load(_relife(cfg, "f1.restart2").read_text())
    assert new["telemetry"]["path"] == str(tmp_path / "rrd" / "f1.restart2.rrd")
    assert new["robot"] == {"id": "f1"}
    assert yaml.safe_load(cfg.read_text())["telemetry"]["path"] == str(rrd)  # untouched
