"""EnsembleSim / run_ensemble (sim_bridge/backends/ensemble.py): B runs stepped
in one set of arrays give, per run, what the run gives alone.

One module-scoped ensemble of five short runs that differ in course, seed,
gains, platoon length, duration and faults, against the same five runs
stepped alone by BatchSim: the summaries equal (but for the wall-time share),
the traces equal to 1e-12, and the run that ends first leaves the arrays
while the others go on.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_bridge.backends.ensemble import EnsembleSim, run_ensemble
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.faults.spec import FaultSpec
from sim_bridge.scenario import LoadedScenario, load_run

SC = Path(__file__).resolve().parents[2] / "configs" / "scenarios"

RUNS: list[tuple[str, list[str], list[str], float, int]] = [
    # (scenario, --set overrides, --fault specs, duration, seed)
    ("short.yaml", [], ["kind=lidar_noise,robot=f1,start=0.5,sigma=0.05"], 3.0, 1),
    (
        "short.yaml",
        ["controller.k_d=2.0", "controller.rho_inf_d=0.15"],
        ["kind=camera_blind,robot=f2,start=1.0,end=1.4"],
        3.0,
        2,
    ),
    (
        "corner.yaml",
        ["controller.k_beta=1.5"],
        ["kind=camera_dropout,robot=f2,start=0.5,p=0.3"],
        3.0,
        3,
    ),
    ("ten_robots.yaml", [], ["kind=q_drop,robot=f3,start=0.2,p=0.5"], 2.5, 4),
    ("short.yaml", [], ["kind=motor_stuck,robot=f1,start=0.3,end=0.8"], 1.2, 5),  # ends first
]


def _load(i: int) -> LoadedScenario:
    path, sets, faults, duration, seed = RUNS[i]
    return load_run(SC / path, sets, faults, "inprocess", duration=duration, seed=seed)


def _comparable(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary but for the wall-time fields (an ensemble run's are its share)."""
    s = copy.deepcopy(summary)
    s["fleet"].pop("wall_time")
    s.pop("realtime_factor")
    return s


@pytest.fixture(scope="module")
def alone() -> list[tuple[dict[str, Any], dict[str, np.ndarray]]]:
    out = []
    for i in range(len(RUNS)):
        sim = BatchSim(_load(i))
        out.append((sim.run(), sim.trace.arrays()))
    return out


@pytest.fixture(scope="module")
def together() -> tuple[EnsembleSim, list[dict[str, Any]], list[tuple[int, list[int], int]]]:
    ens = EnsembleSim([_load(i) for i in range(len(RUNS))])
    seen: list[tuple[int, list[int], int]] = []

    def progress(done: int, total: int, t: float) -> None:
        # after a run ended: which runs are still stepped, and how many followers
        seen.append((done, list(ens.active), int(np.size(ens.state.rho_lo_d))))

    return ens, ens.run(progress), seen


def test_each_run_of_an_ensemble_is_the_run_alone(alone: Any, together: Any) -> None:
    ens, summaries, _ = together
    assert len(summaries) == len(RUNS)
    for i, ((summary, trace), got) in enumerate(zip(alone, summaries, strict=True)):
        assert _comparable(got) == _comparable(summary), RUNS[i]
        mine = ens.sims[i].trace.arrays()
        assert mine.keys() == trace.keys()
        for key, want in trace.items():
            np.testing.assert_allclose(
                mine[key], want, rtol=0, atol=1e-12, err_msg=f"run {i} {key}"
            )
    # the mix was a real one: several courses, platoon lengths, faults
    assert {len(s["robots"]) for s in summaries} == {3, 5, 10}
    assert summaries[4]["fleet"]["steps"] == 120
    assert summaries[3]["q_faults"]["f3"]  # the q_drop fault acted in its own run only


def test_a_run_that_ends_is_dropped_and_the_others_go_on(together: Any) -> None:
    ens, summaries, seen = together
    done, active, followers = seen[0]
    assert done == 1 and 4 not in active  # the 1.2 s run ended first...
    assert active == [0, 1, 2, 3]
    assert followers == 2 + 2 + 4 + 9  # ...and its followers left the arrays
    assert all(s["fleet"]["steps"] > 120 for s in summaries[:4])  # the others went on
    assert ens.active == [] and seen[-1][0] == len(RUNS)


def test_a_mix_of_law_choices_is_refused_in_one_line() -> None:
    a = load_run(SC / "short.yaml", [], [], "inprocess", duration=0.2)
    b = load_run(SC / "short.yaml", ["controller.q_reading=printed"], [], "inprocess", duration=0.2)
    with pytest.raises(ValueError, match=r"^controller\.q_reading: run 0 has 'guarded'") as err:
        EnsembleSim([a, b])
    assert "\n" not in str(err.value)


def test_a_process_fault_is_refused_by_name() -> None:
    a = load_run(SC / "short.yaml", [], [], "inprocess", duration=0.2)
    a.scenario.faults.append(FaultSpec("agent_kill", "f1", 0.1))
    with pytest.raises(ValueError, match=r"^faults: run 0 \(short\) has agent_kill") as err:
        EnsembleSim([a])
    assert "\n" not in str(err.value)


def test_run_ensemble_groups_a_mix_and_keeps_the_input_order() -> None:
    sets = [[], ["controller.q_reading=printed"], ["controller.k_d=1.5"]]

    def load(s: list[str]) -> LoadedScenario:
        return load_run(SC / "short.yaml", s, [], "inprocess", duration=0.5, seed=9)

    calls: list[tuple[int, int]] = []
    got = run_ensemble([load(s) for s in sets], lambda d, n, t: calls.append((d, n)))
    want = [BatchSim(load(s)).run() for s in sets]
    assert [_comparable(g) for g in got] == [_comparable(w) for w in want]
    assert [g["q_reading"] for g in got] == ["guarded", "printed", "guarded"]
    assert calls[-1] == (3, 3)
    with pytest.raises(ValueError, match="max_batch"):
        run_ensemble([load([])], max_batch=0)


def test_runs_that_end_at_their_goal_or_in_a_stall_end_as_alone() -> None:
    """Runs that end early (the leader at its goal for settle_seconds, or a
    stall) leave the ensemble at the step they end alone, with the summary they
    have alone: the ensemble judges every run's end at once from the monitors'
    batch, which holds their per-step scalars until the run ends."""
    runs = [
        load_run(SC / "short.yaml", [], [], "inprocess", seed=11),
        load_run(SC / "short.yaml", ["controller.k_d=2.0"], [], "inprocess", seed=12),
        load_run(
            SC / "short.yaml",
            ["monitor.stall_seconds=1.5"],
            ["kind=motor_stuck,robot=leader,start=0.5,end=60"],
            "inprocess",
            seed=13,
        ),
    ]
    alone = [BatchSim(copy.deepcopy(ls)).run() for ls in runs]
    got = EnsembleSim(runs).run()
    for a, g in zip(alone, got, strict=True):
        assert _comparable(g) == _comparable(a)
    assert got[0]["fleet"]["reached_goal"] and got[1]["fleet"]["reached_goal"]
    assert got[2]["fleet"]["stall"] and not got[2]["fleet"]["reached_goal"]
    steps = [g["fleet"]["steps"] for g in got]
    assert len(set(steps)) == 3 and max(steps) < 6000  # three different early ends


def test_a_stepper_reads_the_shared_rows_until_it_detaches() -> None:
    """WorldStepper.attach: poses, odometry and k read from the ensemble's
    SharedRows (its rows, the step count plus its offset); setting any of
    them, or detach(), makes them its own again, the values it had read."""
    from sim_bridge.backends.stepper import SharedRows

    st = BatchSim(_load(0)).world
    m = len(st.poses)
    st.k = 7
    rows = SharedRows(np.zeros((m + 2, 3)), np.zeros(m + 2), np.zeros(m + 2), 5)
    st.attach(rows, slice(2, 2 + m))
    assert st.shared is rows and st.k == 7 and st.k_offset == 2
    moved = np.arange(3.0 * (m + 2)).reshape(-1, 3)
    rows.poses, rows.u, rows.w = moved, moved[:, 0], moved[:, 1]
    rows.k += 1
    assert np.array_equal(st.poses, moved[2:]) and st.k == 8
    assert np.array_equal(st.last_u, moved[2:, 0]) and np.array_equal(st.last_w, moved[2:, 1])
    st.last_w = np.ones(m)  # a write detaches: the rest keep the values read
    assert st.shared is None and rows.detached == 1
    rows.poses, rows.k = moved * 0, 100
    assert np.array_equal(st.poses, moved[2:]) and st.k == 8 and (st.last_w == 1).all()
