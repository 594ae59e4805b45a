"""sim_bridge/world/monitor_batch.py through the ensemble: runs whose monitors
count violations, robot contacts and visibility breaks and log events give,
per run, the lone run's summary (events included), on the fast path (the
batched monitor) and on the reference path (each run's own Monitor.update).

Three 1 s runs: one clean, one whose first follower starts inside d_col and
touching the leader, one whose second follower starts looking away (out of
its field of view). test_ensemble.py holds clean mixes; this one the rare
branches that stay per run.
"""

from __future__ import annotations

import contextlib
import copy
from pathlib import Path
from typing import Any

import pytest

from sim_bridge.backends.ensemble import EnsembleSim
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.scenario import LoadedScenario, load_run
from sim_bridge.world import fastpath

SC = Path(__file__).resolve().parents[2] / "configs" / "scenarios"


def _load(i: int) -> LoadedScenario:
    course = "short.yaml" if i % 2 else "corner.yaml"
    ls = load_run(SC / course, [], [], "inprocess", duration=1.0, seed=i)
    if i == 1:
        ls.scenario.robots[1].pose = [-0.35, 0.0, 0.0]  # inside d_col, touching the leader
    if i == 2:
        ls.scenario.robots[2].pose[2] = 1.0  # f2 looks away from f1
    return ls


def _comparable(summary: dict[str, Any]) -> dict[str, Any]:
    s = copy.deepcopy(summary)
    s["fleet"].pop("wall_time")
    s.pop("realtime_factor")
    return s


@pytest.mark.parametrize("path", ["fast", "reference"])
def test_violations_and_events_of_each_run_are_the_run_alone(path: str) -> None:
    with fastpath.reference() if path == "reference" else contextlib.nullcontext():
        alone = [BatchSim(_load(i)).run() for i in range(3)]
        got = EnsembleSim([_load(i) for i in range(3)]).run()
    assert [_comparable(g) for g in got] == [_comparable(a) for a in alone]
    fleet = [g["fleet"] for g in got]
    assert fleet[0]["constraint_violations"] == 0
    assert fleet[1]["constraint_violations"] > 0 and fleet[1]["robot_collisions"] > 0
    assert fleet[2]["visibility_breaks"] > 0
    assert any(e["kind"] == "violation" for e in got[1]["events"])
