"""The paper's Study B and lab experiment as shipped scenarios (configs/scenarios/
study_b.yaml, experiment.yaml): they load and validate, and a shortened run holds
every hard constraint with the rendered camera and the real ball detector in the
loop. Their full runs and figures are in docs/results.md ("Study B", "The lab
experiment"); a full run costs about a minute of CPU each, too much for CI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agent.core.schema import ConfigError
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.paths import SCENARIOS
from sim_bridge.plots import trace_path
from sim_bridge.scenario import load_run, load_scenario
from tests.sim_procs import REPO

STUDIES = ("study_b", "experiment")


@pytest.fixture(scope="module", params=STUDIES)
def short_run(request: pytest.FixtureRequest) -> tuple[object, dict, BatchSim]:
    """One shortened in-process run per course (8 s: past the start-up, into the
    course), shared by the assertions on it."""
    ls = load_run(SCENARIOS / f"{request.param}.yaml", [], [], "inprocess", duration=8.0)
    sim = BatchSim(ls, trace_every=5)
    return ls, sim.run(), sim


def test_the_studies_load_with_the_papers_robots() -> None:
    b = load_scenario(SCENARIOS / "study_b.yaml")
    assert len(b.ids) == 3 and b.configs[0].leader.cruise_speed == 0.5
    assert b.configs[1].geometry.radius == 0.225 and b.configs[1].controller.beta_con == 0.6929
    assert b.scenario.rendered_camera.enabled
    e = load_scenario(SCENARIOS / "experiment.yaml")
    assert len(e.ids) == 2 and e.scenario.rendered_camera.enabled
    assert e.configs[1].controller.k_d == 0.095  # the lab table's gains
    assert e.configs[0].leader.trace and Path(e.configs[0].leader.trace).is_absolute()
    assert "c270_1280x720" in e.scenario.rendered_camera.calibration


def test_a_wrong_trace_path_is_one_line_naming_the_field(tmp_path: Path) -> None:
    src = (SCENARIOS / "experiment.yaml").read_text()
    f = tmp_path / "exp.yaml"
    src = src.replace("experiment_joystick.csv", "nowhere.csv")
    f.write_text(src.replace("../amigobot.yaml", "amigobot"))
    with pytest.raises(ConfigError) as e:
        load_scenario(f)
    assert "trace" in e.value.path and "cannot read" in e.value.reason


def test_a_shortened_run_holds_every_hard_constraint(short_run) -> None:
    ls, s, _ = short_run
    fleet = s["fleet"]
    assert fleet["collisions"] == 0 and fleet["constraint_violations"] == 0
    assert fleet["visibility_breaks"] == 0 and not fleet["stall"]
    for f in s["followers"]:
        c = ls.configs[1].controller
        assert c.d_col < f["min_d"] and f["max_d"] < c.d_con and f["max_beta_ratio"] < 1.0
        assert f["min_obstacle_clearance"] > 0 and f["min_los_clearance"] > 0


def test_the_detector_sees_the_predecessor_and_the_platoon_moves(short_run) -> None:
    _, _, sim = short_run
    tr = sim.trace.arrays()
    assert tr["valid"][-20:].all()  # seen on every recent tick (the rendered detector)
    moved = np.hypot(*(tr["poses"][-1, :, :2] - tr["poses"][0, :, :2]).T)
    assert (moved > 0.1).all(), moved  # past the start-up wait, every robot on its way


def test_the_experiment_leader_drives_its_recorded_path(short_run) -> None:
    ls, _, sim = short_run
    if ls.scenario.name != "experiment":
        pytest.skip("the trace leader is the experiment's")
    from agent.core.joystick_trace import read_trace

    ideal = trace_path(read_trace(ls.configs[0].leader.trace), ls.start_poses()[0])
    lead = sim.trace.arrays()["poses"][:, 0, :2]
    # every leader position lies on the recorded path (q only slows it down)
    gap = np.min(np.hypot(*(lead[:, None, :] - ideal[None, :, :2]).transpose(2, 0, 1)), axis=1)
    assert gap.max() < 0.02, gap.max()


@pytest.mark.slow
def test_the_experiment_over_zenoh_agrees_with_the_inprocess_run(short_run, tmp_path) -> None:
    """The trace leader on board (agent.runtime.tick) and the bridge's mirrored
    clock: the same run as in-process, to a centimetre (float32 scan packing)."""
    ls, _, sim = short_run
    if ls.scenario.name != "experiment":
        pytest.skip("one multi-process run: the experiment's (the trace leader)")
    out = tmp_path / "mp"
    cmd = [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(SCENARIOS / "experiment.yaml")]
    cmd += ["--out", str(out), "--duration", "8", "--no-record", "--step-timeout", "20"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=240)
    # exit 1: the shortened run ends before the trace does ("reached goal False")
    assert res.returncode in (0, 1) and (out / "summary.json").exists(), res.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["fleet"]["constraint_violations"] == 0 and s["fleet"]["collisions"] == 0
    assert s["process_failures"] == [] and sum(s["lockstep_misses"].values()) == 0
    assert np.abs(np.array(s["final_poses"])[:, :2] - sim.poses[:, :2]).max() < 0.01
