"""``controller.scan_filter: isolated`` (agent/control/perception.drop_isolated):
ghost LiDAR echoes near the line of sight (the paper's experiment, Sec. 5.3: "sudden
and extreme measurements ... caused the follower to turn very rapidly") no longer
reach the obstacle terms f_l, f_r of eqs. (26-29), in a closed-loop run."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.paths import SCENARIOS
from sim_bridge.scenario import load_run

GHOSTS = ["lidar.spurious_prob=0.01"]  # 3.6 ghost echoes per 360-beam scan


def _spikes(sets: list[str]) -> tuple[int, float]:
    """Ticks (10 s of the short course) on which an obstacle term exceeds 1, and the
    largest |e_beta|."""
    ls = load_run(SCENARIOS / "short.yaml", sets, [], "inprocess", duration=10.0)
    sim = BatchSim(ls, trace_every=1)
    s = sim.run()
    assert s["fleet"]["constraint_violations"] == 0 and s["fleet"]["collisions"] == 0
    tr = sim.trace.arrays()
    return int((np.maximum(tr["f_l"], tr["f_r"]) > 1.0).sum()), float(
        np.nanmax(np.abs(tr["e_beta"]))
    )


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[int, float]]:
    return {
        "clean": _spikes([]),
        "ghosts": _spikes(GHOSTS),
        "filtered": _spikes([*GHOSTS, "controller.scan_filter=isolated"]),
    }


def test_ghost_echoes_spike_the_obstacle_terms_and_the_filter_removes_them(runs) -> None:
    assert runs["clean"][0] == 0  # the course's one disc never makes f > 1 here
    assert runs["ghosts"][0] > 100  # ghosts on or near the LOS: f = S(m)/m spikes
    assert runs["filtered"][0] * 10 < runs["ghosts"][0]


def test_with_the_filter_the_bearing_stays_nearer_the_centre(runs) -> None:
    assert runs["filtered"][1] < runs["ghosts"][1]
