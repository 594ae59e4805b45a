"""The simulator's fast per-step kernels give the reference kernels' results bit
for bit (issue 13, part 4): world queries, LiDAR scans, unicycle steps and the
monitor, on random worlds, both with numba (the ``fast`` extra) and with its
pure-numpy fallback. Exact equality throughout: the fast path is a faster
evaluation of the same IEEE expressions, not an approximation."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_bridge.world import fastpath
from sim_bridge.world.fastgeom_jit import AVAILABLE as HAVE_NUMBA
from sim_bridge.world.kinematics import integrate_unicycle
from sim_bridge.world.monitor import Monitor
from sim_bridge.world.sensors import LidarConfig, simulate_scan
from sim_bridge.world.world import World

PATHS: dict[str, Callable[[], contextlib.AbstractContextManager[None]]] = {
    "numpy": fastpath.numpy_kernels,
}
if HAVE_NUMBA:
    PATHS["numba"] = contextlib.nullcontext


@contextlib.contextmanager
def _reference() -> Iterator[None]:
    with fastpath.reference():
        yield


def _on_every_path(fn: Callable[[], Any]) -> tuple[Any, dict[str, Any]]:
    """``fn()`` on the reference kernels and on each fast path."""
    with _reference():
        ref = fn()
    out = {}
    for name, ctx in PATHS.items():
        with ctx():
            out[name] = fn()
    return ref, out


def _polygon(rng: np.random.Generator) -> np.ndarray:
    """A random star-shaped (so simple) polygon of 3-8 vertices."""
    n = int(rng.integers(3, 9))
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(0.2, 1.5, n)
    c = rng.uniform(-4, 4, 2)
    return c + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])


def random_world(seed: int) -> World:
    """Walls, discs, polygons and (mostly) arena bounds, all optional."""
    rng = np.random.default_rng(seed)
    walls = []
    for _ in range(int(rng.integers(0, 4))):
        s = rng.uniform(-5, 5, 2)
        walls.append((s, s + rng.uniform(-3, 3, 2) + 0.1, float(rng.uniform(0.05, 0.3))))
    nd = int(rng.integers(0, 5))
    discs = np.column_stack([rng.uniform(-5, 5, (nd, 2)), rng.uniform(0.1, 1.0, nd)])
    polygons = [_polygon(rng) for _ in range(int(rng.integers(0, 3)))]
    bounds = (-6.0, -6.0, 6.0, 6.0) if rng.random() < 0.8 else None
    return World(walls=walls, discs=discs, polygons=polygons, bounds=bounds)


def _queries(world: World, seed: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Segment ends: random, short, zero-length, and on the world's own vertices."""
    rng = np.random.default_rng(seed + 1)
    a = rng.uniform(-7, 7, (m, 2))
    b = a + rng.normal(0, rng.choice([0.01, 1.0, 5.0]), (m, 2))
    if m > 2:
        b[0] = a[0]  # zero length
        if len(world.segments):
            a[1] = world.segments[rng.integers(len(world.segments)), 0]  # on a vertex
            b[2] = world.segments[rng.integers(len(world.segments)), 1]
    return a, b


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), m=st.sampled_from([1, 3, 5, 40]))
def test_world_queries_are_the_reference_bit_for_bit(seed: int, m: int) -> None:
    world = random_world(seed)
    a, b = _queries(world, seed, m)

    def queries() -> list[np.ndarray]:
        return [world.clearance(a), world.segment_clearance(a, b), world.clearance(b)]

    ref, fast = _on_every_path(queries)
    for name, got in fast.items():
        for r, g in zip(ref, got, strict=True):
            assert np.array_equal(r, g, equal_nan=True), name


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), m=st.sampled_from([1, 5, 12]))
def test_lidar_scans_are_the_reference_bit_for_bit(seed: int, m: int) -> None:
    world = random_world(seed)
    poses = np.column_stack(
        [np.random.default_rng(seed).uniform(-6, 6, (m, 2)), np.linspace(-3, 3, m)]
    )
    cfg = LidarConfig(beams=90, max_range=6.0)

    def scan() -> list[np.ndarray]:
        return simulate_scan(world, poses, np.full(m, 0.2), cfg, np.random.default_rng(seed))

    ref, fast = _on_every_path(scan)
    for name, got in fast.items():
        assert len(got) == len(ref)
        for r, g in zip(ref, got, strict=True):
            assert r.shape == g.shape and np.array_equal(r, g), name


def _hard_origins(world: World, rng: np.random.Generator, m: int) -> np.ndarray:
    """Ray origins where an angular window is least sure: on a segment's end, on
    a disc's rim, at a disc's centre, just off a wall, and anywhere."""
    out = rng.uniform(-7, 7, (m, 2))
    for i in range(m):
        pick = rng.integers(5)
        if pick == 0 and len(world.segments):
            out[i] = world.segments[rng.integers(len(world.segments)), rng.integers(2)]
        elif pick in (1, 2) and len(world.discs):
            c = world.discs[rng.integers(len(world.discs))]
            a = rng.uniform(0, 2 * np.pi)
            r = c[2] * (1.0 if pick == 1 else rng.choice([0.0, 0.5, 1.0 - 1e-12, 1.0 + 1e-12]))
            out[i] = c[:2] + r * np.array([np.cos(a), np.sin(a)])
        elif pick == 3 and len(world.segments):
            s = world.segments[rng.integers(len(world.segments))]
            out[i] = s[0] + rng.uniform(0, 1) * (s[1] - s[0]) + rng.normal(0, 1e-9, 2)
    return out


def _beam_rows(rng: np.random.Generator, m: int) -> np.ndarray:
    """(m, K) world-frame beam angles: a full turn of K beams at any heading (the
    LiDAR's), a partial arc, more than a turn, or uneven (the per-beam search)."""
    k = int(rng.choice([8, 9, 90, 360, 721]))
    kind = rng.integers(4)
    span = {0: 2 * np.pi * (k - 1) / k, 1: rng.uniform(0.1, 6.0), 2: rng.uniform(6.3, 12.0)}
    base = np.linspace(0.0, span.get(int(kind), 1.0), k)
    if kind == 3:
        base = np.sort(rng.uniform(-np.pi, np.pi, k))
    return rng.uniform(-2 * np.pi, 2 * np.pi, (m, 1)) + base[None, :]


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31), m=st.sampled_from([1, 4, 9]))
def test_culled_ray_cast_is_the_reference_bit_for_bit(seed: int, m: int) -> None:
    """The compiled cast visits only the beams in each shape's angular window
    (fastgeom_jit._cast_robot); its ranges must still be the reference's, bit
    for bit, from the origins and beam layouts where a window is least sure,
    with robots (discs) among the shapes and each excluding its own."""
    rng = np.random.default_rng(seed)
    world = random_world(seed)
    org = _hard_origins(world, rng, m)
    ang = _beam_rows(rng, m)
    robots = np.column_stack([org, rng.uniform(0.05, 0.3, m)])
    own = np.arange(m)

    def cast() -> np.ndarray:
        return world.raycast(org, ang, float(rng_range), robots, own)

    rng_range = float(rng.choice([0.5, 3.0, 8.0, 30.0]))
    ref, fast = _on_every_path(cast)
    for name, got in fast.items():
        assert np.array_equal(ref, got, equal_nan=True), name


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba (the fast extra) not installed")
@pytest.mark.parametrize("beams", [16, 90, 360, 1081])
def test_a_lidar_scan_takes_the_culled_cast(beams: int) -> None:
    """Every LiDAR scan's beams (sensors.beam_angles at any heading) are even
    enough for the culled cast, so the test above exercises it; an uneven row
    is not (it takes the per-beam search)."""
    from sim_bridge.world import fastgeom_jit
    from sim_bridge.world.sensors import beam_angles

    body = beam_angles(LidarConfig(beams=beams, max_range=8.0))
    for theta in (-np.pi, -1.0, 0.0, 2.5, np.pi):
        assert fastgeom_jit._even_step(theta + body) > 0
    uneven = body.copy()
    uneven[3] += 1e-6
    assert fastgeom_jit._even_step(uneven) == 0


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_unicycle_step_is_the_reference_bit_for_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = 7
    poses = np.column_stack([rng.normal(0, 3, (m, 2)), rng.uniform(-np.pi, np.pi, m)])
    poses[0, 2] = np.pi  # wraps past pi on a left turn
    u = rng.uniform(-0.5, 0.5, m)
    w = rng.choice([0.0, 1e-9, 1e-3, 2.0, -3.0], m)  # the series branch and the quotient

    ref, fast = _on_every_path(lambda: integrate_unicycle(poses, u, w, 0.01))
    for name, got in fast.items():
        assert np.array_equal(ref, got), name


def _monitor_run(world: World, seed: int) -> str:
    """A monitor fed 60 random steps of a 4-robot platoon; its summary as JSON."""
    rng = np.random.default_rng(seed)
    m = 4
    mon = Monitor(
        world,
        [f"r{i}" for i in range(m)],
        np.full(m, 0.2),
        np.full(m - 1, 0.5),
        np.full(m - 1, 3.0),
        np.full(m - 1, 0.6),
        stall_seconds=2.0,
    )
    poses = np.column_stack([rng.uniform(-5, 5, (m, 2)), rng.uniform(-3, 3, m)])
    for k in range(60):
        poses[:, :2] += rng.normal(0, 0.05, (m, 2))
        poses[:, 2] += rng.normal(0, 0.1, m)
        diag = {
            "exit_d": rng.random(m - 1) < 0.2,
            "exit_b": rng.random(m - 1) < 0.2,
            "q_out": rng.uniform(0, 1, m - 1),
        }
        los = world.segment_clearance(poses[1:, :2], poses[:-1, :2]) if k % 2 else None
        mon.update(0.1 * k, poses, diag if k % 5 else None, k > 50, los=los)
    return json.dumps(mon.summary(0.0), sort_keys=True)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_monitor_summary_is_the_reference_bit_for_bit(seed: int) -> None:
    world = random_world(seed)
    ref, fast = _on_every_path(lambda: _monitor_run(world, seed))
    for name, got in fast.items():
        assert got == ref, name


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba (the fast extra) not installed")
def test_numba_is_used_when_installed() -> None:
    """With the extra installed the compiled kernels run by default."""
    assert fastpath.enabled() and fastpath.jit_enabled()
    with fastpath.numpy_kernels():
        assert not fastpath.jit_enabled()
    with fastpath.reference():
        assert not fastpath.enabled() and not fastpath.jit_enabled()
    assert fastpath.jit_enabled()
