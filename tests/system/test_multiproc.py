"""The multi-process platoon: a bridge and one platoon-agent process per robot,
each with its own Zenoh session on loopback, run through ``platoon-sim``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.paths import SCENARIOS
from sim_bridge.scenario import load_scenario
from tests.sim_procs import (
    REPO,
    SHORT,
    alive,
    assert_none_left,
    gone_within,
    platoon_sim,
    read_pids,
    start_sim,
    wait_for,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def run_a(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("mp") / "a"
    return out, platoon_sim(out)


def test_short_scenario_over_zenoh_passes(run_a) -> None:
    out, res = run_a
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["backend"] == "multiprocess"
    fleet = s["fleet"]
    assert fleet["passed"] and fleet["constraint_violations"] == 0 and fleet["collisions"] == 0
    assert s["process_failures"] == []
    assert set(s["agents"]) == {"leader", "f1", "f2"}
    assert all(a["ticks"] > 1000 for a in s["agents"].values())
    assert sum(s["lockstep_misses"].values()) == 0
    assert "[bridge] t =" in res.stdout  # progress lines
    for pid in json.loads((out / "pids.json").read_text()).values():
        assert not alive(pid)


def test_multiprocess_agrees_with_inprocess(run_a) -> None:
    """Same controller, same world code, same seed: the only difference is the
    float32 packing of scan points on the wire, which moves obstacle distances
    by ~1e-7 m. Tolerance: 1 cm on every final position and on min/max d."""
    out, _ = run_a
    s = json.loads((out / "summary.json").read_text())
    ls = load_scenario(SHORT)
    sim = BatchSim(ls)
    si = sim.run()
    assert np.abs(np.array(s["final_poses"])[:, :2] - sim.poses[:, :2]).max() < 0.01
    for a, b in zip(s["followers"], si["followers"], strict=True):
        assert abs(a["min_d"] - b["min_d"]) < 0.01 and abs(a["max_d"] - b["max_d"]) < 0.01
    assert abs(s["fleet"]["goal_time"] - si["fleet"]["goal_time"]) < 0.1


def test_lockstep_is_reproducible_bit_for_bit(run_a, tmp_path) -> None:
    out_a, _ = run_a
    res = platoon_sim(tmp_path / "b", "--no-record")
    assert res.returncode == 0, res.stderr[-2000:]
    a = json.loads((out_a / "summary.json").read_text())
    b = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert sum(a["lockstep_misses"].values()) == 0 and sum(b["lockstep_misses"].values()) == 0
    assert a["final_poses"] == b["final_poses"]  # exact float equality
    assert a["fleet"]["steps"] == b["fleet"]["steps"]


def test_recording_reads_back_with_every_robot(run_a) -> None:
    from agent.telemetry.read import read_entity_paths

    out, _ = run_a
    s = json.loads((out / "summary.json").read_text())
    rrds = [Path(p) for p in s["recordings"]]
    assert {p.stem for p in rrds} == {"bridge", "leader", "f1", "f2"}
    paths: set[str] = set()
    for p in rrds:
        paths |= read_entity_paths(p)
    for rid in ("leader", "f1", "f2"):
        assert any(p.startswith(f"world/robots/{rid}") for p in paths), rid
    for rid in ("f1", "f2"):
        assert any(p.startswith(f"plots/{rid}/distance") for p in paths), rid
        assert any(p.startswith(f"world/robots/{rid}/fov") for p in paths), rid
    assert any(p.startswith("world/obstacles") for p in paths)


def test_killed_agent_is_reported_and_nothing_is_left_behind(tmp_path) -> None:
    out = tmp_path / "k"
    proc = start_sim(out, "--no-record", stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)

    th = threading.Thread(target=read, daemon=True)
    th.start()
    deadline = time.monotonic() + 120
    while not any("[bridge] t =" in ln for ln in lines) and time.monotonic() < deadline:
        time.sleep(0.1)
    pids = json.loads((out / "pids.json").read_text())
    os.kill(pids["f1"], signal.SIGKILL)
    code = proc.wait(timeout=60)
    th.join(5)
    assert code == 1
    s = json.loads((out / "summary.json").read_text())
    assert any(f["process"] == "f1" for f in s["process_failures"])
    assert not s["fleet"]["passed"]
    assert "agent f1 died" in "".join(lines)
    # the report prints the failed run (it once raised KeyError on the table, exit 1 all the same)
    assert proc.stderr is not None
    assert "Traceback" not in proc.stderr.read()
    assert any(ln.startswith("FAIL: process f1 (exit -9)") for ln in lines), lines[-5:]
    assert_none_left(pids)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_run_leaves_no_process(tmp_path, sig) -> None:
    out = tmp_path / "i"
    proc = start_sim(out, "--no-record", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not (out / "pids.json").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(2.0)
    pids = json.loads((out / "pids.json").read_text())
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert_none_left(pids)


ORPHAN_BOUND_S = 5.0
"""Seconds within which every child of platoon-sim ends once platoon-sim is gone
(docs/safety.md, "When platoon-sim dies")."""

AGENTS = ("leader", "f1", "f2")


def _recording_started(out: Path) -> bool:
    """Every agent's recording holds more than its header: they are ticking."""
    try:
        return all((out / "rrd" / f"{rid}.rrd").stat().st_size > 4096 for rid in AGENTS)
    except OSError:
        return False


def _kill_leftovers(pids: dict[str, int], out: Path) -> None:
    """Test hygiene: a process of this run still there after the check is killed."""
    for pid in pids.values():
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if str(out).encode() in cmd:
            os.kill(pid, signal.SIGKILL)


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


@pytest.mark.parametrize("how", ["sigkill_parent", "sighup_group", "sigkill_parent_while_frozen"])
def test_no_child_outlives_platoon_sim(tmp_path, how: str) -> None:
    """platoon-sim SIGKILLed alone (no finally runs), or its process group sent
    SIGHUP (a closed terminal), or SIGKILLed while an agent_freeze fault holds
    f2 stopped (a stopped process acts on no signal until continued): the
    bridge and every agent end within ORPHAN_BOUND_S, by their orderly path
    (each agent's stats are written after its motors were zeroed). --quiet: a
    bridge that prints nothing never learns from a broken pipe that its reader
    is gone."""
    out = tmp_path / how
    frozen = how.endswith("_while_frozen")
    extra = ["--fault", "kind=agent_freeze,robot=f2,start=5,end=40"] if frozen else []
    proc = start_sim(
        out,
        "--quiet",
        *extra,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    pids: dict[str, int] = {}
    try:
        pids = read_pids(out, ("bridge", *AGENTS))
        if frozen:
            assert wait_for(lambda: _state(pids["f2"]) == "T", 180), "f2 was never frozen"
        else:
            assert wait_for(lambda: _recording_started(out), 120), "the run never started"
        assert proc.poll() is None, "the run ended before the signal"
        if how.startswith("sigkill_parent"):
            proc.kill()
        else:
            os.killpg(proc.pid, signal.SIGHUP)
        ended = gone_within(pids, ORPHAN_BOUND_S)
        proc.wait(timeout=60)
    finally:
        _kill_leftovers(pids, out)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print(f"{how}: ended after {ended} s")
    left = {name: pid for name, pid in pids.items() if ended[name] is None}
    assert not left, f"{sorted(left)} outlived platoon-sim by more than {ORPHAN_BOUND_S} s"
    for rid in AGENTS:
        stats = json.loads((out / "stats" / f"{rid}.json").read_text())
        assert stats["robot"] == rid and stats["ticks"] > 0


def test_default_run_is_study_a_passes_and_agrees_with_inprocess(tmp_path) -> None:
    """The main job as a user runs it (no --scenario): the Study A course,
    multi-process; zero violations, and the in-process backend within 1 cm."""
    out = tmp_path / "default"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "sim_bridge.cli",
            "--out",
            str(out),
            "--no-record",
            "--quiet",
            "--step-timeout",
            "20",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=900,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"] == "study_a" and len(s["robots"]) == 5
    assert s["fleet"]["constraint_violations"] == 0 and s["fleet"]["passed"]
    sim = BatchSim(load_scenario(SCENARIOS / "study_a.yaml"))
    si = sim.run()
    assert np.abs(np.array(s["final_poses"])[:, :2] - sim.poses[:, :2]).max() < 0.01
    assert abs(s["fleet"]["goal_time"] - si["fleet"]["goal_time"]) < 0.1
