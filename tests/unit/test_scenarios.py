"""Every shipped scenario, on the in-process backend, asserted from its summary;
and the behaviours the paper reports: the start-up wait and the q cascade."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.core.schema import ConfigError
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.faults.spec import FaultSpec
from sim_bridge.paths import SCENARIOS
from sim_bridge.scenario import load_scenario

SHIPPED = sorted(SCENARIOS.glob("*.yaml"))


def test_the_shipped_set_is_complete() -> None:
    names = {p.stem for p in SHIPPED}
    assert {"straight", "study_a", "corridor", "slalom", "doorway", "ten_robots"} <= names
    assert len(load_scenario(SCENARIOS / "study_a.yaml").ids) == 5
    assert len(load_scenario(SCENARIOS / "ten_robots.yaml").ids) == 10


@pytest.mark.slow
@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenario_passes_with_zero_violations(path: Path) -> None:
    ls = load_scenario(path)
    s = BatchSim(ls).run()
    fleet = s["fleet"]
    assert fleet["collisions"] == 0
    assert fleet["constraint_violations"] == 0
    assert fleet["visibility_breaks"] == 0
    assert fleet["reached_goal"] and not fleet["stall"]
    assert fleet["passed"]
    for f in s["followers"]:
        c = ls.configs[1].controller
        assert c.d_col < f["min_d"] and f["max_d"] < c.d_con
        assert f["max_beta_ratio"] < 1.0
        assert f["min_obstacle_clearance"] > 0 and f["min_los_clearance"] > 0


@pytest.mark.slow
def test_printed_reading_deadlocks_in_the_corridor_and_the_stall_is_reported() -> None:
    ls = load_scenario(SCENARIOS / "corridor.yaml", ["controller.q_reading=printed"])
    s = BatchSim(ls).run()
    fleet = s["fleet"]
    assert fleet["stall"] and not fleet["reached_goal"]
    assert fleet["constraint_violations"] == 0  # stuck, but safe
    assert fleet["sim_time"] < ls.scenario.duration  # reported, not waited out
    assert any(e["kind"] == "stall" for e in s["events"])


def _straight(duration: float, faults: list[FaultSpec] | None = None) -> BatchSim:
    ls = load_scenario(SCENARIOS / "straight.yaml")
    ls.scenario.duration = duration
    ls.scenario.faults = faults or []
    return BatchSim(ls, trace_every=1)


def test_startup_wait_leader_holds_until_the_envelopes_shrink() -> None:
    sim = _straight(20.0)
    sim.run()
    tr = sim.trace.arrays()
    t, lu = tr["t"], tr["leader_u"]
    assert np.all(lu[t < 2.0] == 0.0)  # q from f1 is 0 at start (the paper's ~12 s wait)
    assert np.all(tr["q_out"][0] == 0.0)  # every follower asks its predecessor to wait
    started = t[np.argmax(lu > 0.05)]
    assert 2.0 < started < 15.0
    # the last follower backs off first (the initial envelope's centre lies beyond d_des)
    assert tr["u"][:50, -1].min() < 0


def test_q_cascade_reaches_the_leader_and_the_platoon_resumes() -> None:
    sim = _straight(120.0, [FaultSpec("motor_stuck", "f4", 25.0, 45.0)])
    s = sim.run()
    tr = sim.trace.arrays()
    t = tr["t"]
    moving_before = tr["leader_u"][(t > 20) & (t < 25)]
    assert moving_before.mean() > 0.2
    halted = (t > 35) & (t < 45)
    # f4 stuck -> f3 told to stop -> ... -> the leader halts.
    assert np.all(tr["q_out"][halted, -1] < 0.05)
    assert tr["leader_u"][halted].max() < 0.02
    for j in range(4):
        assert tr["q_out"][halted, j].min() < 0.05, f"cascade did not pass follower {j + 1}"
    # and it clears: the leader moves again and the run passes
    assert tr["leader_u"][(t > 50)].max() > 0.2
    assert s["fleet"]["passed"] and s["fleet"]["constraint_violations"] == 0


def test_camera_blind_follower_stops_and_halts_everyone_ahead() -> None:
    sim = _straight(60.0, [FaultSpec("camera_blind", "f2", 25.0, 30.0)])
    s = sim.run()
    tr = sim.trace.arrays()
    t = tr["t"]
    blind = (t >= 25.05) & (t < 30)
    assert np.all(tr["u"][blind, 1] == 0.0)  # f2 stops translating
    assert np.all(tr["q_out"][blind, 1] == 0.0)  # and sends q = 0
    # the halt flag is forwarded: f1 sends q = 0 too and everyone ahead stands
    # within a few ticks, not after its envelope widened (eq. 23; 2-5 s before)
    assert np.all(tr["q_out"][(t >= 25.1) & (t < 30), 0] == 0.0)
    (rep,) = s["faults"]
    assert rep["all_still_after"] is not None and rep["all_still_after"] <= 0.1, rep
    assert any(e["kind"] == "lost_predecessor" and e["robot"] == "f2" for e in s["events"])
    assert s["fleet"]["constraint_violations"] == 0


def test_same_seed_same_run() -> None:
    a, b = _straight(10.0), _straight(10.0)
    a.run()
    b.run()
    assert np.array_equal(a.poses, b.poses)


def test_robot_contacts_sweep_matches_all_pairs() -> None:
    from sim_bridge.world.monitor import robot_contacts

    rng = np.random.default_rng(3)
    for m in (2, 5, 40, 300):
        p = rng.uniform(0, 6, (m, 2))
        r = rng.uniform(0.1, 0.3, m)
        d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        brute = np.any(d < r[:, None] + r[None, :], axis=1)
        assert np.array_equal(robot_contacts(p, r), brute)


def test_laps_repeat_the_waypoints_and_are_validated(tmp_path: Path) -> None:
    ls = load_scenario(SCENARIOS / "soak_loop.yaml")
    one_lap = ls.scenario.leader.waypoints
    assert ls.scenario.leader.laps == 2
    assert ls.configs[0].leader.waypoints == one_lap * 2
    bad = tmp_path / "bad.yaml"
    text = (SCENARIOS / "soak_loop.yaml").read_text().replace("laps: 2", "laps: 0")
    bad.write_text(text.replace("../study_a.yaml", str(SCENARIOS.parent / "study_a.yaml")))
    with pytest.raises(ConfigError, match="laps"):
        load_scenario(bad)
