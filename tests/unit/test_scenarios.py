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
RUN_SHORTENED = {"study_b", "experiment"}
"""A full run of these (rendered camera, about a minute of CPU each) is too much for
CI: tests/unit/test_studies.py runs them shortened, docs/results.md in full."""
FULL_RUNS = [p for p in SHIPPED if p.stem not in RUN_SHORTENED]


def test_the_shipped_set_is_complete() -> None:
    names = {p.stem for p in SHIPPED}
    assert {"straight", "study_a", "corridor", "slalom", "doorway", "ten_robots"} <= names
    assert len(load_scenario(SCENARIOS / "study_a.yaml").ids) == 5
    assert len(load_scenario(SCENARIOS / "ten_robots.yaml").ids) == 10


@pytest.mark.slow
@pytest.mark.parametrize("path", FULL_RUNS, ids=[p.stem for p in FULL_RUNS])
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


def _straight(
    duration: float, faults: list[FaultSpec] | None = None, overrides: tuple[str, ...] = ()
) -> BatchSim:
    ls = load_scenario(SCENARIOS / "straight.yaml", overrides)
    ls.scenario.duration = duration
    ls.scenario.faults = faults or []
    return BatchSim(ls, trace_every=1)


def test_startup_wait_leader_holds_until_the_envelopes_shrink() -> None:
    # the paper's start (initial values printed below eq. 29); the default centred
    # start is test_startup_time_does_not_grow_with_the_platoon
    sim = _straight(20.0, overrides=("controller.start_envelope=printed",))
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


@pytest.mark.parametrize("name", ["straight_15", "straight_30"])
def test_startup_time_does_not_grow_with_the_platoon(name: str) -> None:
    """Issue 9 item 12: with the printed start the tail released one robot at a
    time (~3.1 s each: the leader of 15 first moved after 43 s). With the centred
    start envelope the leader moves within 5 s for any length, nobody backs off,
    and every start condition of eq. (6) and every constraint still holds."""
    ls = load_scenario(SCENARIOS / f"{name}.yaml")
    ls.scenario.duration = 5.0
    sim = BatchSim(ls, trace_every=1)
    s = sim.run()
    tr = sim.trace.arrays()
    assert tr["leader_u"].max() > 0.05, "the leader has not moved within 5 s"
    assert tr["u"].min() > -1e-6  # no follower backs off
    assert s["fleet"]["constraint_violations"] == 0 and s["fleet"]["collisions"] == 0


def test_stall_is_judged_on_the_whole_platoon() -> None:
    """Issue 9 item 12: a leader that waits while its platoon forms up is not a
    stall (the fixed 30 s window on the leader ended every run of > 10 robots);
    a platoon in which nobody moves is."""
    from sim_bridge.world.monitor import Monitor
    from sim_bridge.world.world import World, WorldConfig

    world = World.from_config(WorldConfig())
    m = Monitor(
        world,
        ["l", "a", "b"],
        np.full(3, 0.2),
        np.full(2, 0.5),
        np.full(2, 4.0),
        np.full(2, 0.48),
        stall_seconds=30.0,
        stall_distance=0.05,
    )
    poses = np.array([[0.0, 0, 0], [-1.0, 0, 0], [-2.0, 0, 0]])
    t = 0.0
    for _ in range(400):  # 40 s: the leader waits, the tail closes in 1 mm a step
        poses[2, 0] += 0.001
        t += 0.1
        m.update(t, poses, None, False)
    assert not m.stalled
    for _ in range(320):  # then nobody moves for 32 s
        t += 0.1
        m.update(t, poses, None, False)
    assert m.stalled and m.stall_time is not None and m.stall_time > 60.0  # last move ~36 s


def test_leader_clearance_is_reported_and_a_leader_collision_breaks_the_run() -> None:
    """Issue 9 item 13: the leader's least clearance is in summary.json, and a
    leader touching an obstacle is a broken hard constraint."""
    from sim_bridge.world.monitor import Monitor
    from sim_bridge.world.world import DiscConfig, World, WorldConfig

    world = World.from_config(WorldConfig(discs=[DiscConfig(center=[1.0, 0.5], radius=0.3)]))
    m = Monitor(
        world, ["l", "a"], np.full(2, 0.2), np.full(1, 0.5), np.full(1, 4.0), np.full(1, 0.48)
    )
    m.update(0.1, np.array([[0.0, 0, 0], [-1.0, 0, 0]]), None, False)
    fl = m.summary(0.0)["fleet"]
    assert fl["leader_min_clearance"] == pytest.approx(np.hypot(1.0, 0.5) - 0.5, abs=1e-4)
    assert fl["hard_constraints_ok"]
    m.update(0.2, np.array([[0.75, 0.2, 0], [-0.25, 0.2, 0]]), None, False)  # leader in the disc
    fl = m.summary(0.0)["fleet"]
    assert fl["leader_min_clearance"] < 0 and fl["leader_collided"]
    assert not fl["hard_constraints_ok"] and not fl["passed"]


def test_a_follower_does_not_feed_its_predecessors_obstacle_terms() -> None:
    """Issue 9 item 14: on an obstacle-free course, robots 0.7 m apart (each
    follower's disc 0.3 m inside its predecessor's r + delta): the LiDAR sees the
    follower, but f_l = f_r = 0 for every robot, because each masks the sector
    behind it where its follower is; with the mask off they are not."""
    for mask, zero in (("sector", True), ("none", False)):
        ls = load_scenario(SCENARIOS / "straight.yaml", [f"controller.follower_mask={mask}"])
        for i, r in enumerate(ls.scenario.robots):
            r.pose = [-0.7 * i, 0.0, 0.0]
        ls.scenario.duration = 0.2
        sim = BatchSim(ls, trace_every=1)
        sim.run()
        tr = sim.trace.arrays()
        f = np.maximum(tr["f_l"], tr["f_r"])
        assert (f.max() == 0.0) == zero, mask
        if not zero:
            assert f[:, :-1].min() > 0 and f[:, -1].max() == 0  # the last has no follower
