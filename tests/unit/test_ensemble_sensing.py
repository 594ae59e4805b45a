"""sim_bridge/world/batch_sensing.py: the ensemble's batched LiDAR and camera
give each run the bits its own ``WorldStepper.sense`` gives it.

Two levels, each on the compiled kernels (numba), the pure-numpy fast path and
the reference kernels:

* the ray cast alone (hypothesis): random courses (walls, discs, polygons,
  bounds or none, some courses shared), runs of 1-4 robots anywhere (inside
  walls and discs too, robots overlapping), one :class:`RaycastBatch` call
  against each run's own ``World.raycast`` with its robots as discs; compared
  with ``array_equal`` (every bit, ``inf`` where no echo);
* the whole sensing: runs on three courses with LiDAR range noise, ghost
  echoes, camera range/bearing noise and dropout, a ``camera_dropout`` burst and
  LiDAR faults, stepped at random poses through :class:`BatchSensing` and,
  deep-copied, through their own ``sense``: every scan point, detection and
  visibility flag equal, and every generator left in the same state (the same
  draws in the same order).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim_bridge.backends.stepper import Senses, WorldStepper
from sim_bridge.scenario import LoadedScenario, load_run
from sim_bridge.world import fastgeom_jit, fastpath
from sim_bridge.world.batch_sensing import BatchSensing, RaycastBatch
from sim_bridge.world.sensors import LidarConfig
from sim_bridge.world.world import World

SC = Path(__file__).resolve().parents[2] / "configs" / "scenarios"

PATHS: dict[str, Callable[[], AbstractContextManager[None]]] = {
    "numba": nullcontext,
    "numpy": fastpath.numpy_kernels,
    "reference": fastpath.reference,
}
KERNELS = [
    pytest.param(
        k,
        marks=pytest.mark.skipif(
            k == "numba" and not fastgeom_jit.AVAILABLE, reason="numba not installed"
        ),
    )
    for k in PATHS
]


def _world(rng: np.random.Generator) -> World:
    walls = []
    for _ in range(int(rng.integers(0, 3))):
        a = rng.uniform(-3, 3, 2)
        walls.append((a, a + rng.uniform(-2, 2, 2), float(rng.uniform(0.05, 0.3))))
    n = int(rng.integers(0, 4))
    discs = np.column_stack([rng.uniform(-3, 3, (n, 2)), rng.uniform(0.1, 0.6, n)])
    polys = []
    if rng.random() < 0.4:
        c = rng.uniform(-2, 2, 2)
        ang = np.sort(rng.uniform(0, 2 * np.pi, 5))
        polys.append(c + np.column_stack([np.cos(ang), np.sin(ang)]) * rng.uniform(0.3, 1.0))
    bounds = (-4.0, -4.0, 4.0, 4.0) if rng.random() < 0.6 else None
    return World(walls=walls, discs=discs, polygons=polys, bounds=bounds)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), kernel=st.sampled_from([p.values[0] for p in KERNELS]))
def test_one_batched_ray_cast_is_each_runs_own_cast_bit_for_bit(seed: int, kernel: str) -> None:
    if kernel == "numba" and not fastgeom_jit.AVAILABLE:
        return
    rng = np.random.default_rng(seed)
    courses = [_world(rng) for _ in range(int(rng.integers(1, 4)))]
    runs = int(rng.integers(1, 6))
    worlds = [courses[int(rng.integers(0, len(courses)))] for _ in range(runs)]
    radii = [rng.uniform(0.05, 0.4, int(rng.integers(1, 5))) for _ in range(runs)]
    lidar = LidarConfig(beams=int(rng.integers(1, 48)), max_range=float(rng.uniform(0.5, 9)))
    P = np.column_stack(
        [
            rng.uniform(-4.5, 4.5, (sum(len(r) for r in radii), 2)),
            rng.uniform(-np.pi, np.pi, sum(len(r) for r in radii)),
        ]
    )
    with PATHS[kernel]():
        got = RaycastBatch(worlds, radii, lidar).ranges(P)
        at = 0
        body = -np.pi + 2.0 * np.pi * np.arange(lidar.beams) / lidar.beams
        for w, r in zip(worlds, radii, strict=True):
            p = P[at : at + len(r)]
            discs = np.column_stack([p[:, 0], p[:, 1], r])
            angles = p[:, 2:3] + body[None, :]
            want = w.raycast(p[:, :2], angles, lidar.max_range, discs, np.arange(len(r)))
            assert np.array_equal(got[at : at + len(r)], want), (kernel, at)
            at += len(r)


NOISY = [
    "lidar.rate_hz=50",  # a scan every other step at dt = 0.01
    "lidar.range_noise_std=0.02",
    "lidar.spurious_prob=0.01",
    "camera.range_noise_std=0.03",
    "camera.bearing_noise_std=0.02",
    "camera.dropout_prob=0.1",
]
RUNS: list[tuple[str, list[str], list[str], int]] = [
    ("short.yaml", NOISY, ["kind=lidar_spurious,robot=f1,start=0.0,p=0.05"], 1),
    ("short.yaml", NOISY[:3], ["kind=camera_dropout,robot=f2,start=0.0,p=0.4,burst=0.05"], 2),
    ("corner.yaml", ["camera.bearing_noise_std=0.01"], [], 3),
    ("short.yaml", [], ["kind=lidar_noise,robot=f2,start=0.0,sigma=0.05"], 4),
    ("ten_robots.yaml", NOISY[3:], [], 5),
    ("study_a.yaml", ["lidar.beams=180", "lidar.rate_hz=25"], [], 6),
]


def _steppers() -> Iterator[WorldStepper]:
    for path, sets, faults, seed in RUNS:
        yield WorldStepper(load_run(SC / path, sets, faults, "inprocess", duration=1.0, seed=seed))


def _same_senses(a: Senses, b: Senses, what: str) -> None:
    assert (a.step, a.t, a.new_scan) == (b.step, b.t, b.new_scan), what
    assert len(a.scans) == len(b.scans), what
    for i, (x, y) in enumerate(zip(a.scans, b.scans, strict=True)):
        assert np.array_equal(x, y), f"{what}: scan of robot {i}"
    for name in ("scan_poses", "rel", "visible", "los_clearance"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), (what, name)


@pytest.mark.parametrize("kernel", KERNELS)
def test_batched_sensing_is_each_runs_own_sense(kernel: str) -> None:
    noise = np.random.default_rng(11)
    with PATHS[kernel]():
        mine = list(_steppers())
        alone = [copy.deepcopy(s) for s in mine]
        batch = BatchSensing(mine)
        for step in range(7):
            # poses near each run's own, jittered: robots in and out of view
            for a, b in zip(mine, alone, strict=True):
                p = a.start + noise.normal(0, 0.15 * step, a.start.shape)
                a.poses, b.poses = p, p.copy()
            los = [s.world.segment_clearance(s.poses[1:, :2], s.poses[:-1, :2]) for s in mine]
            got = batch.sense(np.concatenate([s.poses for s in mine]), los)
            for k, (b, g) in enumerate(zip(alone, got, strict=True)):
                _same_senses(b.sense(los=los[k].copy()), g, f"{kernel} step {step} run {k}")
            for a, b in zip(mine, alone, strict=True):
                u, w = noise.uniform(0, 0.3, len(a.poses)), noise.uniform(-1, 1, len(a.poses))
                a.moved(a.poses, u, w)
                b.moved(b.poses, u, w)
        for k, (a, b) in enumerate(zip(mine, alone, strict=True)):
            for gen in ("rng", "fault_rng", "burst_rng", "lidar_rng"):
                assert getattr(a, gen).bit_generator.state == getattr(b, gen).bit_generator.state
            assert np.array_equal(a.dropped, b.dropped), k
            assert np.array_equal(a.spurious, b.spurious), k
    # the mix was a real one: some visible, some not, some noisy scans
    assert any(s.visible.any() for s in got) and any((~s.visible).any() for s in got)


def test_an_ensemble_of_fault_free_noisy_runs_is_each_run_alone() -> None:
    """The whole ensemble on runs without faults (the paths that skip the
    per-run fault calls) and with noisy sensors, on two courses: each run's
    summary and trace as alone, bit for bit."""
    from sim_bridge.backends.ensemble import EnsembleSim
    from sim_bridge.backends.inprocess import BatchSim

    specs = [("short.yaml", NOISY, 1), ("short.yaml", [], 2), ("corner.yaml", NOISY[1:4], 3)]

    def load(i: int) -> LoadedScenario:
        path, sets, seed = specs[i]
        return load_run(SC / path, sets, [], "inprocess", duration=1.5, seed=seed)

    ens = EnsembleSim([load(i) for i in range(len(specs))])
    got = ens.run()
    for i in range(len(specs)):
        sim = BatchSim(load(i))
        want = sim.run()
        for s in (want, got[i]):
            s["fleet"].pop("wall_time")
            s.pop("realtime_factor")
        assert got[i] == want, specs[i]
        mine, trace = ens.sims[i].trace.arrays(), sim.trace.arrays()
        assert mine.keys() == trace.keys()
        for key, value in trace.items():
            assert np.array_equal(mine[key], value, equal_nan=True), (i, key)
