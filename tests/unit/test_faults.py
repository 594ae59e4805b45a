"""Fault kinds of both backends, checked in-process (fast): the link faults on q
(q_drop, q_delay, q_cut: drivers/sim/faults.py on the receiving side), the
LiDAR faults and camera dropouts in bursts (the world stepper), the fault
report, spec validation, and several faults at once.

The multi-process side of the same kinds (and agent_restart) is in
tests/system/test_faults_multiproc.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.core.config import load_robot_config, robot_config_from_dict
from agent.core.schema import ConfigError
from drivers.sim.faults import QFault, QFaultFilter, SimFaultsConfig
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.backends.stepper import WorldStepper
from sim_bridge.faults.spec import BurstDropout, FaultSpec, parse_fault_spec
from sim_bridge.paths import SCENARIOS
from sim_bridge.scenario import add_faults, load_scenario

SHORT = SCENARIOS / "short.yaml"
DT = 0.01
CUT = (10.0, 13.0)
"""While the short course's platoon cruises (the leader's goal is at ~21 s)."""


def run(
    *faults: FaultSpec, trace_every: int = 1, duration: float | None = None
) -> tuple[BatchSim, dict]:
    ls = load_scenario(SHORT)
    ls.scenario.faults = list(faults)
    if duration is not None:
        ls.scenario.duration = duration
    sim = BatchSim(ls, trace_every=trace_every)
    return sim, sim.run()


def hard_ok(fleet: dict) -> bool:
    return (
        fleet["collisions"] == 0
        and fleet["constraint_violations"] == 0
        and fleet["visibility_breaks"] == 0
        and fleet["hard_constraints_ok"]
    )


def window(t: np.ndarray, a: float, b: float) -> np.ndarray:
    return (t >= a - 1e-9) & (t < b - 1e-9)


# ---------------------------------------------------------------- the q filter


def filt(*faults: QFault, seed: int = 3, latency: float = DT) -> QFaultFilter:
    return QFaultFilter(SimFaultsConfig(seed=seed, latency=latency, q=list(faults)), "f2")


def feed(f: QFaultFilter, n: int, q=lambda k: k / 1000.0) -> list[tuple[float, float] | None]:
    """Lockstep: at step k the receiver gets the q sent at step k-1."""
    return [f.receive(None if k == 0 else ((k - 1) * DT, q(k - 1)), k * DT) for k in range(n)]


def test_no_active_fault_passes_every_q_through() -> None:
    f = filt(QFault("q_cut", 5.0, 6.0))
    held = feed(f, 100)
    assert held[0] is None
    assert all(h == ((k - 1) * DT, (k - 1) / 1000.0) for k, h in enumerate(held) if k)
    assert f.counters() == {"lost": 0, "delayed": 0, "passed": 99}


def test_q_drop_fate_is_a_function_of_seed_and_stamp_only() -> None:
    """Seen twice (a retried lockstep wait), a message keeps its fate; another
    seed drops other messages; the share is p."""
    a = filt(QFault("q_drop", 0.0, None, p=0.3))
    b = filt(QFault("q_drop", 0.0, None, p=0.3))
    held_a = feed(a, 5000)
    held_b = []
    for k in range(5000):  # every message offered twice
        msg = None if k == 0 else ((k - 1) * DT, (k - 1) / 1000.0)
        b.receive(msg, k * DT)
        held_b.append(b.receive(msg, k * DT))
    assert held_a == held_b and a.lost == b.lost
    assert 0.27 * 4999 < a.lost < 0.33 * 4999
    c = filt(QFault("q_drop", 0.0, None, p=0.3), seed=4)
    held_c = feed(c, 5000)
    assert held_c != held_a
    # a dropped message leaves the receiver with the previous one
    for k in range(2, 5000):
        h = held_a[k]
        assert h is not None and h[0] <= (k - 1) * DT + 1e-12


def test_q_cut_holds_the_last_q_before_the_cut_and_liveliness_goes_after_the_lease() -> None:
    f = QFaultFilter(
        SimFaultsConfig(seed=0, latency=DT, lease=1.0, q=[QFault("q_cut", 1.0, 3.0)]), "f2"
    )
    held = feed(f, 400)
    for k in range(101, 301):  # messages sent in [1, 3) are lost
        assert held[k] == pytest.approx((0.99, 0.99 / 10))
    assert held[302] == pytest.approx((3.01, 3.01 / 10))
    assert f.lost == 200
    assert f.cut(2.0) and not f.cut(3.0)
    assert f.follower_alive(True, 1.5) is True  # not noticed before the lease expired
    assert f.follower_alive(True, 2.0) is False
    assert f.follower_alive(True, 3.0) is True


def test_q_delay_holds_the_q_sent_delay_earlier_and_fresh_q_overtakes_at_the_end() -> None:
    f = filt(QFault("q_delay", 1.0, 2.0, delay=0.25))
    held = feed(f, 300)
    # inside: the newest message that has arrived (sent <= now - dt - delay, or before the fault)
    for k in range(101, 300):
        t = k * DT
        h = held[k]
        assert h is not None
        stamp = h[0]
        if t < 1.0 + DT + 0.25:
            assert stamp == pytest.approx(0.99)  # the last undelayed one, ageing
        elif t < 2.0 + DT:
            assert stamp == pytest.approx(t - DT - 0.25)
        else:
            assert stamp == pytest.approx(t - DT)  # sent after the fault: on time again
    assert f.delayed == 100


def test_sim_faults_refused_with_hardware_drivers() -> None:
    section = {"seed": 1, "q": [{"kind": "q_cut", "start": 1.0, "end": 2.0}]}
    base = load_robot_config(SCENARIOS.parent / "amigobot.yaml")
    assert base.drivers["motor"]["type"] == "arcos"
    from agent.core.schema import to_dict

    data = to_dict(base)
    data["sim_faults"] = section
    with pytest.raises(ConfigError) as exc:
        robot_config_from_dict(data)
    assert exc.value.path == "sim_faults" and "drivers.motor" in exc.value.reason
    sim = {"type": "sim"}
    data["drivers"] = {"motor": sim, "lidar": sim, "camera": sim}
    assert robot_config_from_dict(data).sim_faults == section
    data["sim_faults"] = {"q": [{"kind": "q_delay", "start": 1.0}]}
    with pytest.raises(ConfigError) as exc:
        robot_config_from_dict(data)
    assert exc.value.path == "sim_faults.q[0].delay"


# ---------------------------------------------------------------- q faults, whole platoon


def test_q_cut_stops_the_predecessor_within_q_timeout_and_the_platoon_resumes() -> None:
    sim, s = run(FaultSpec("q_cut", "f2", *CUT))
    tr = sim.trace.arrays()
    t = tr["t"]
    q_in_f1 = tr["q_in"][:, 0]  # f1's q from f2
    cut = window(t, CUT[0] + 0.5 + DT, CUT[1])  # past safety.q_timeout
    assert q_in_f1[window(t, 8.0, CUT[0])].min() > 0.5  # fresh before
    assert np.all(q_in_f1[cut] == 0.0)
    # until q_timeout the last q through is used
    assert np.all(q_in_f1[window(t, CUT[0] + 0.02, CUT[0] + 0.5)] > 0.0)
    assert np.all(tr["u"][cut, 0] == 0.0)  # f1 stops translating
    assert q_in_f1[window(t, CUT[1] + 0.02, CUT[1] + 0.5)].min() > 0.0  # back
    assert s["q_faults"]["f2"]["lost"] == round((CUT[1] - CUT[0]) / DT)
    rep = s["faults"][0]
    assert rep["must_stop"] == ["leader", "f1"]
    assert rep["still_after"]["f1"] <= 0.5 + 0.02
    # f1's q from f2 is stale, so f1 forwards q = 0 at once: the leader stands
    # within q_timeout plus a tick per robot (through eq. 23 alone it takes seconds,
    # docs/safety.md)
    assert np.all(tr["leader_q"][window(t, CUT[0] + 0.5 + 2 * DT, CUT[1])] == 0.0)
    assert rep["all_still_after"] is not None and rep["all_still_after"] <= 0.5 + 3 * DT
    assert rep["resumed"] is True
    assert all(v is not None and v < 0.1 for v in rep["moving_again_after"].values())
    assert hard_ok(s["fleet"]) and s["fleet"]["passed"]


def test_a_fault_whose_halt_did_not_happen_fails_the_run() -> None:
    """With a q_timeout far longer than the cut, f1 rides on its last q and the
    leader never stands: the report says the robots that had to stop did not
    (``all_still_after`` None), and that fails the run, with the reason."""
    ls = load_scenario(SHORT, ["safety.q_timeout=100"])
    ls.scenario.faults = [FaultSpec("q_cut", "f2", *CUT)]
    s = BatchSim(ls).run()
    rep = s["faults"][0]
    assert rep["must_stop"] == ["leader", "f1"] and rep["all_still_after"] is None
    assert rep["halted"] is False
    assert hard_ok(s["fleet"]) and s["fleet"]["reached_goal"]  # nothing else went wrong
    assert not s["fleet"]["passed"]
    (reason,) = s["fleet"]["fault_failures"]
    assert reason.startswith("q_cut on f2 from 10.0 s: leader, f1 never stood still")


def test_halt_verdict_judges_only_faults_that_required_and_had_time_for_a_halt() -> None:
    from sim_bridge.faults.report import FaultObserver, judge

    ids = ["leader", "f1", "f2"]
    faults = [
        FaultSpec("q_cut", "f2", 1.0, 2.0),  # leader, f1 must stop; the leader does not
        FaultSpec("q_drop", "f1", 1.0, 2.0, p=0.5),  # nobody must stop
        FaultSpec("agent_kill", "f1", 9.0),  # after the run's end: never active
    ]
    obs = FaultObserver(faults, ids, DT)
    for k in range(300):
        t = k * DT
        f1_u = 0.0 if 1.5 <= t < 2.0 else 0.3
        obs.update(t, np.array([0.3, f1_u, 0.3]))
    reports = obs.report(3.0)
    assert [r["halted"] for r in reports] == [False, None, None]
    s = judge({"fleet": {"passed": True}, "faults": reports})
    assert s["fleet"]["passed"] is False
    assert s["fleet"]["fault_failures"] == [
        "q_cut on f2 from 1.0 s: leader never stood still (must stop: leader, f1)"
    ]
    ok = judge({"fleet": {"passed": True}, "faults": reports[1:]})
    assert ok["fleet"]["passed"] is True and ok["fleet"]["fault_failures"] == []


def test_q_delay_hands_the_leader_the_q_f1_sent_delay_earlier() -> None:
    delay = 0.3
    sim, s = run(FaultSpec("q_delay", "f1", 8.0, 14.0, delay=delay))
    tr = sim.trace.arrays()
    t = tr["t"]
    k = np.flatnonzero(window(t, 8.0 + DT + delay + 0.02, 14.0))
    lag = round((DT + delay) / DT)
    np.testing.assert_allclose(tr["leader_q"][k], tr["q_out"][k - lag, 0], atol=1e-12)
    assert s["q_faults"]["f1"]["delayed"] == 600
    assert s["faults"][0]["must_stop"] == []  # 0.31 s old q is still fresh (q_timeout 0.5)
    assert hard_ok(s["fleet"]) and s["fleet"]["passed"]


def test_q_delay_beyond_q_timeout_is_a_stale_q_and_halts_the_predecessor() -> None:
    sim, s = run(FaultSpec("q_delay", "f1", 8.0, 11.0, delay=0.6))
    tr = sim.trace.arrays()
    t = tr["t"]
    assert np.all(tr["leader_q"][window(t, 8.0 + 0.5 + DT, 11.0)] == 0.0)
    rep = s["faults"][0]
    assert rep["must_stop"] == ["leader"] and rep["all_still_after"] <= 0.5 + 0.02
    assert rep["resumed"] is True
    assert hard_ok(s["fleet"]) and s["fleet"]["passed"]


def test_q_drop_is_seeded_and_the_platoon_rides_through() -> None:
    a = run(FaultSpec("q_drop", "f1", 8.0, 14.0, p=0.5), trace_every=10)[1]
    b = run(FaultSpec("q_drop", "f1", 8.0, 14.0, p=0.5), trace_every=10, duration=15.0)[1]
    lost = a["q_faults"]["f1"]["lost"]
    assert 0.4 * 600 < lost < 0.6 * 600
    assert a["q_faults"]["f1"]["lost"] == b["q_faults"]["f1"]["lost"]  # the same messages
    rep = a["faults"][0]
    assert rep["must_stop"] == [] and rep["still_after"]["leader"] is None  # never halted
    assert hard_ok(a["fleet"]) and a["fleet"]["passed"]


# ---------------------------------------------------------------- world faults


def stepper(*faults: FaultSpec) -> WorldStepper:
    ls = load_scenario(SHORT)
    ls.scenario.faults = list(faults)
    return WorldStepper(ls)


def senses(st: WorldStepper, n: int) -> list:
    out = []
    for _ in range(n):
        out.append(st.sense())
        st.advance(np.full(3, 0.2), np.zeros(3))
    return out


def test_lidar_noise_adds_sigma_along_the_beams_of_one_robot_only() -> None:
    sigma = 0.05
    base = senses(stepper(), 60)
    noisy = senses(stepper(FaultSpec("lidar_noise", "f1", 0.2, 0.5, sigma=sigma)), 60)
    diffs = []
    for a, b in zip(base, noisy, strict=True):
        np.testing.assert_array_equal(a.rel, b.rel)  # camera draws untouched
        for i in (0, 2):
            np.testing.assert_array_equal(a.scans[i], b.scans[i])
        if a.new_scan and 0.2 <= a.t < 0.5:
            ra, rb = np.hypot(*a.scans[1].T), np.hypot(*b.scans[1].T)
            assert len(ra) == len(rb)  # short course: nothing near max_range
            diffs.append(rb - ra)
            ang_a = np.arctan2(a.scans[1][:, 1], a.scans[1][:, 0])
            ang_b = np.arctan2(b.scans[1][:, 1], b.scans[1][:, 0])
            np.testing.assert_allclose(ang_a, ang_b, atol=1e-9)  # along the beam
        elif a.new_scan:
            np.testing.assert_array_equal(a.scans[1], b.scans[1])
    d = np.concatenate(diffs)
    assert len(diffs) == 3 and abs(np.std(d) - sigma) < 0.1 * sigma


def test_lidar_spurious_puts_share_p_of_beams_at_short_range() -> None:
    f = FaultSpec("lidar_spurious", "f2", 0.0, 1.0, p=0.1, r_min=0.1, r_max=0.6)
    st = stepper(f)
    base = senses(stepper(), 100)
    got = senses(st, 100)
    beams = st.ls.scenario.lidar.beams
    n_scans = sum(s.new_scan for s in got)
    assert st.spurious[1] == pytest.approx(0.1 * beams * n_scans, rel=0.2)
    assert st.spurious[0] == 0
    for a, b in zip(base, got, strict=True):
        if b.new_scan:
            extra = np.hypot(*b.scans[2].T)
            short = extra[(extra >= 0.1) & (extra <= 0.6)]
            assert len(short) > 0.05 * beams
            np.testing.assert_array_equal(a.scans[1], b.scans[1])


def test_burst_chain_drops_share_p_in_runs_of_mean_length_burst() -> None:
    p, burst = 0.3, 0.2
    chain = BurstDropout(FaultSpec("camera_dropout", "f1", 0.0, 1e9, p=p, burst=burst), 0, DT)
    rng = np.random.default_rng(0)
    on = np.array([chain.step(k * DT, rng) for k in range(100_000)], dtype=int)
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, on, 0])))[::2]  # lengths of the bursts
    assert abs(on.mean() - p) < 0.02
    assert abs(runs.mean() * DT - burst) < 0.1 * burst
    assert len(runs) > 1000


def test_camera_dropout_in_bursts_is_seeded_and_leaves_other_draws_alone() -> None:
    f = FaultSpec("camera_dropout", "f1", 1.0, 4.0, p=0.4, burst=0.1)
    base, a, b = (senses(st, 500) for st in (stepper(), stepper(f), stepper(f)))
    vis = np.array([s.visible[0] for s in a])
    np.testing.assert_array_equal(vis, [s.visible[0] for s in b])
    t = np.array([s.t for s in a])
    assert vis[t < 1.0].all() and vis[t >= 4.0 - 1e-9].all()
    dropped = ~vis[window(t, 1.0, 4.0)]
    assert 0.15 < dropped.mean() < 0.65
    starts = np.sum(np.diff(dropped.astype(int)) == 1)
    assert starts < 0.5 * dropped.sum()  # in runs, not one step at a time
    for x, y in zip(base, a, strict=True):
        np.testing.assert_array_equal(x.rel[1], y.rel[1])  # f2's camera untouched
        np.testing.assert_array_equal(x.scans[1], y.scans[1])


def test_spurious_returns_make_the_platoon_stutter_but_break_no_hard_constraint() -> None:
    """A ghost echo inside the robot's radius plus delta saturates an obstacle
    term at f_max (below eq. 29): the envelope shifts, errors leave it (clamped,
    soft) and q drops for a while. The projection (eq. 30) keeps the bounds
    inside (d_col, d_con) and (-beta_con, beta_con): no hard constraint breaks."""
    _, s = run(FaultSpec("lidar_spurious", "f1", 5.0, 12.0, p=0.02), trace_every=10)
    assert s["spurious_returns"]["f1"] > 0
    assert hard_ok(s["fleet"]) and s["fleet"]["reached_goal"]
    rep = s["faults"][0]
    assert rep["must_stop"] == [] and rep["resumed"] is True


# ---------------------------------------------------------------- several at once


def test_several_faults_at_once_break_no_hard_constraint_and_the_platoon_resumes() -> None:
    faults = [
        FaultSpec("q_drop", "f1", 6.0, 12.0, p=0.3),
        FaultSpec("q_delay", "f2", 7.0, 10.0, delay=0.2),
        FaultSpec("lidar_noise", "f2", 5.0, 15.0, sigma=0.03),
        FaultSpec("camera_dropout", "f1", 9.0, 13.0, p=0.2, burst=0.1),
        FaultSpec("q_cut", "f2", 14.0, 15.0),
    ]
    _, s = run(*faults, trace_every=10)
    assert hard_ok(s["fleet"]) and s["fleet"]["passed"]
    assert [r["kind"] for r in s["faults"]] == [f.kind for f in faults]
    assert all(r["resumed"] is True for r in s["faults"])
    cut = s["faults"][-1]
    assert cut["still_after"]["f1"] <= 0.5 + 0.02
    assert s["q_faults"]["f1"]["lost"] > 0 and s["q_faults"]["f2"]["lost"] == 100
    assert s["detections_dropped"]["f1"] > 0


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "spec, where",
    [
        ("kind=q_delay,robot=f1,start=1,end=2", "fault.delay"),
        ("kind=q_delay,robot=f1,start=1,end=2,delay=x", "fault.delay"),
        ("kind=q_drop,robot=f1,start=1,end=2,p=2", "fault.p"),
        ("kind=q_drop,robot=f1,start=1,end=2,sigma=0.1", "fault.sigma"),
        ("kind=lidar_noise,robot=f1,start=1,end=2", "fault.sigma"),
        ("kind=lidar_spurious,robot=f1,start=1,end=2,r_min=0.5,r_max=0.4", "fault.r_max"),
        ("kind=camera_dropout,robot=f1,start=1,end=2,burst=-1", "fault.burst"),
        ("kind=agent_freeze,robot=f1,start=1,end=2,delay=1", "fault.delay"),
        ("kind=q_cut,robot=f1,start=2,end=1", "fault.end"),
    ],
)
def test_bad_spec_names_the_field(spec: str, where: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_fault_spec(spec)
    assert exc.value.path == where, exc.value


@pytest.mark.parametrize("kind", ["q_cut", "lidar_noise,sigma=0.1"])
def test_leader_has_no_q_and_no_lidar(kind: str) -> None:
    ls = load_scenario(SHORT)
    with pytest.raises(ConfigError) as exc:
        add_faults(ls, [f"kind={kind},robot=leader,start=1,end=2"], "inprocess")
    assert exc.value.path == "fault.robot"


def test_new_kinds_parse_with_their_keys() -> None:
    f = parse_fault_spec("kind=q_delay,robot=f2,start=1,end=3,delay=0.2")
    assert (f.kind, f.delay, f.end) == ("q_delay", 0.2, 3.0)
    f = parse_fault_spec("kind: lidar_spurious, robot: f1, start: 0, p: 0.01, r_max: 0.5")
    assert (f.p, f.r_min, f.r_max, math.isinf(f.end)) == (0.01, 0.15, 0.5, True)
    f = parse_fault_spec("kind=camera_dropout,robot=f1,start=0,end=9,p=0.4,burst=0.5")
    assert f.burst == 0.5
    assert parse_fault_spec("kind=agent_restart,robot=f1,start=3").kind == "agent_restart"
