"""BatchSim.step, trimmed (issue 13, part 4), against the step it replaced.

``tests/reference/inprocess_v1.py`` keeps the step as it was, verbatim, in a
``ReferenceBatchSim``; both step the same scenario side by side and must agree
bit for bit at every step: every diag array the controller gives, the poses,
the trace, the monitor's events and the summary (but for the wall time). Runs:
Study A (5 robots, the first 20 s of the headline benchmark's course: the
first leg, its disc and the passage) on the default
kernels and on the pure-numpy ones (numba off), and a short course with the
faults that take the step's rare branches (a blind camera: lost predecessor,
halt; dropped q: stale, no follower mask; spurious LiDAR returns: new scans;
the isolated-return filter on), and a doorway where the leader's scan is at
times longer than every follower's (the leader's row, compensated with the
followers', pads theirs).
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.control import batch
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.scenario import LoadedScenario, load_run
from sim_bridge.world import fastpath
from tests.reference.inprocess_v1 import ReferenceBatchSim

SC = Path(__file__).resolve().parents[2] / "configs" / "scenarios"

FAULTS = [
    "kind=camera_blind,robot=f2,start=0.6,end=0.9",
    "kind=q_drop,robot=f2,start=0.3,p=0.5",
    "kind=lidar_spurious,robot=f1,start=0.2,p=0.02",
    "kind=camera_dropout,robot=f1,start=0.4,p=0.2",
]

CASES: dict[str, tuple[str, list[str], list[str], float, bool]] = {
    # name: (scenario, --set, --fault, duration, numpy kernels)
    "study_a": ("study_a.yaml", [], [], 20.0, False),
    "study_a_numpy": ("study_a.yaml", [], [], 2.0, True),
    "faults": ("short.yaml", ["controller.scan_filter=isolated"], FAULTS, 2.5, False),
    # the leader's scan at times longer than every follower's (its row pads theirs)
    "doorway": ("doorway.yaml", [], [], 8.0, False),
}


def _bits(a: Any) -> tuple[str, tuple[int, ...], bytes]:
    """An array's dtype, shape and bytes: equal only if equal bit for bit."""
    arr = np.ascontiguousarray(np.asarray(a))
    return arr.dtype.str, arr.shape, arr.tobytes()


@contextlib.contextmanager
def _kernels(numpy_only: bool) -> Iterator[None]:
    if not numpy_only:
        yield
        return
    with batch.numpy_kernels(), fastpath.numpy_kernels():
        yield


def _comparable(summary: dict[str, Any]) -> dict[str, Any]:
    s = copy.deepcopy(summary)
    s["fleet"].pop("wall_time")
    s.pop("realtime_factor")
    return s


def _load(name: str) -> LoadedScenario:
    path, sets, faults, duration, _ = CASES[name]
    return load_run(SC / path, sets, faults, "inprocess", duration=duration)


@pytest.fixture(scope="module", params=list(CASES))
def pair(request: Any) -> dict[str, Any]:
    """Both sims stepped to the end of the case, and the first step they differed."""
    name = request.param
    new, ref = BatchSim(_load(name)), ReferenceBatchSim(_load(name))
    steps = round(CASES[name][3] / new.dt)
    first_diff: tuple[int, str] | None = None
    with _kernels(CASES[name][4]):
        for k in range(steps):
            a, b = new.step(), ref.step()
            if first_diff is None:
                if a.keys() != b.keys():
                    first_diff = (k, "diag keys")
                else:
                    bad = [key for key in a if _bits(a[key]) != _bits(b[key])]
                    if _bits(new.poses) != _bits(ref.poses):
                        bad.append("poses")
                    if bad:
                        first_diff = (k, ", ".join(bad))
    return {"name": name, "new": new, "ref": ref, "first_diff": first_diff}


def test_every_step_is_the_reference_step_bit_for_bit(pair: dict[str, Any]) -> None:
    assert pair["first_diff"] is None, f"{pair['name']}: differ at step {pair['first_diff']}"


def test_trace_events_and_summary_are_the_reference_ones(pair: dict[str, Any]) -> None:
    new, ref = pair["new"], pair["ref"]
    ta, tb = new.trace.arrays(), ref.trace.arrays()
    assert ta.keys() == tb.keys()
    for key in ta:
        assert _bits(ta[key]) == _bits(tb[key]), key
    assert new.monitor.events == ref.monitor.events
    assert _comparable(new.summary(1.0)) == _comparable(ref.summary(1.0))


def test_the_doorway_case_has_the_leaders_scan_longer(pair: dict[str, Any]) -> None:
    if pair["name"] != "doorway":
        pytest.skip("the doorway case only")
    sim = BatchSim(_load("doorway"))
    longer = 0
    for _ in range(round(CASES["doorway"][3] / sim.dt)):
        sim.step()
        scans = sim.world.scans
        assert scans is not None
        longer += len(scans[0]) > max(len(s) for s in scans[1:])
    assert sim._fuse_leader and longer > 0


def test_the_fault_case_takes_the_rare_branches(pair: dict[str, Any]) -> None:
    """The fault case is only a check of the branches if it reaches them."""
    if pair["name"] != "faults":
        pytest.skip("the fault case only")
    kinds = {e["kind"] for e in pair["new"].monitor.events}
    assert "lost_predecessor" in kinds
    assert pair["new"].world.spurious.sum() > 0
    assert any(f.counters().get("lost", 0) for f in pair["new"].q_filters.values())


def test_the_compiled_arc_is_integrate_unicycle_bit_for_bit() -> None:
    """stepper._integrate against kinematics.integrate_unicycle on headings at and
    across +-pi, yaw rates of 0, tiny (the series of sinc) and large, any sign."""
    from sim_bridge.backends.stepper import _integrate
    from sim_bridge.world.kinematics import integrate_unicycle

    rng = np.random.default_rng(13)
    w_pool = np.array([0.0, -0.0, 1e-300, 1e-9, -3e-3, 0.019, 0.02, 0.021, 2.0, -9.0, 50.0])
    th_pool = np.array([np.pi, -np.pi, np.nextafter(np.pi, 0), np.nextafter(-np.pi, 0), 0.0])
    for _ in range(400):
        m = int(rng.integers(1, 8))
        poses = rng.uniform(-20, 20, (m, 3))
        poses[:, 2] = np.where(
            rng.random(m) < 0.5, rng.choice(th_pool, m), rng.uniform(-np.pi, np.pi, m)
        )
        u = rng.uniform(-1.5, 1.5, m)
        w = np.where(rng.random(m) < 0.6, rng.choice(w_pool, m), rng.uniform(-3, 3, m))
        dt = float(rng.choice([0.01, 0.1, 0.05]))
        assert _bits(_integrate(poses, u, w, dt)) == _bits(integrate_unicycle(poses, u, w, dt))


def test_the_camera_is_the_reference_camera_bit_for_bit() -> None:
    """sensors.simulate_detection against its copy (tests/reference/sensors_v1.py):
    random platoons, limits per follower or shared, lines of sight blocked or
    not, with and without the camera's noise and dropouts, on both kernel paths."""
    from sim_bridge.world.sensors import CameraConfig, simulate_detection
    from sim_bridge.world.world import World
    from tests.reference import sensors_v1

    world = World()
    rng = np.random.default_rng(31)
    cams = [CameraConfig(), CameraConfig(0.02, 0.01, 0.1)]
    for trial in range(300):
        m = int(rng.integers(1, 7))
        fol = rng.uniform(-5, 5, (m + 1, 3))
        fol[:, 2] = rng.uniform(-np.pi, np.pi, m + 1)
        beta = rng.uniform(0.2, 1.6, m) if trial % 2 else 0.9
        dcon = rng.uniform(0.5, 6.0, m) if trial % 3 else 4.0
        los = np.where(rng.random(m) < 0.3, 0.0, rng.uniform(0.01, 2.0, m))
        cam = cams[trial % 2]
        seed = int(rng.integers(1 << 30))
        with _kernels(trial % 5 == 0):
            got = simulate_detection(
                world, fol[1:], fol[:-1], beta, dcon, cam, np.random.default_rng(seed),
                los_clearance=los,
            )  # fmt: skip
            want = sensors_v1.simulate_detection(
                world, fol[1:], fol[:-1], beta, dcon, cam, np.random.default_rng(seed),
                los_clearance=los,
            )  # fmt: skip
        assert _bits(got[0]) == _bits(want[0]) and _bits(got[1]) == _bits(want[1])
