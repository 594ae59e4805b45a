"""World geometry: config validation, clearance, line-of-sight clearance and ray casting.

Expected values are computed by hand or by independent brute force (matplotlib's
point-in-polygon, dense sampling, a per-ray loop), never by the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from matplotlib.path import Path

from sim_bridge.world.world import (
    DiscConfig,
    PolygonConfig,
    WallConfig,
    World,
    WorldConfig,
)

# A 10 x 10 arena with a vertical wall (x in [4.9, 5.1], y in [1, 9]), a disc at (2, 8) r 0.5
# and a triangle (7,7)-(9,7)-(8,9).
ARENA = WorldConfig(
    bounds=[0.0, 0.0, 10.0, 10.0],
    walls=[WallConfig(start=[5.0, 1.0], end=[5.0, 9.0], thickness=0.2)],
    discs=[DiscConfig(center=[2.0, 8.0], radius=0.5)],
    polygons=[PolygonConfig(points=[[7.0, 7.0], [9.0, 7.0], [8.0, 9.0]])],
)


@pytest.fixture(scope="module")
def arena() -> World:
    return World.from_config(ARENA)


def pts(*xy: tuple[float, float]) -> np.ndarray:
    return np.array(xy, dtype=float)


# ----------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        (DiscConfig(center=[0.0, 0.0], radius=0.0), "radius:"),
        (DiscConfig(center=[0.0, 0.0], radius=-1.0), "radius:"),
        (DiscConfig(center=[0.0, 0.0, 1.0], radius=1.0), "center:"),
        (DiscConfig(center=[0.0, float("nan")], radius=1.0), "center:"),
        (PolygonConfig(points=[[0.0, 0.0], [1.0, 0.0]]), "points:"),
        (PolygonConfig(points=[[0.0, 0.0], [1.0, 0.0], [2.0]]), r"points\[2\]:"),
        (PolygonConfig(points=[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]), "points: .*zero area"),
        (WallConfig(start=[0.0, 0.0], end=[0.0, 0.0]), "end:"),
        (WallConfig(start=[0.0], end=[1.0, 0.0]), "start:"),
        (WallConfig(start=[0.0, 0.0], end=[1.0, 0.0], thickness=0.0), "thickness:"),
        (WorldConfig(bounds=[0.0, 0.0, 1.0]), "bounds:"),
        (WorldConfig(bounds=[0.0, 0.0, -1.0, 1.0]), "bounds:"),
        (
            WorldConfig(discs=[DiscConfig([0.0, 0.0], 1.0), DiscConfig([1.0, 1.0], -2.0)]),
            r"^discs\[1\]\.radius:",
        ),
        (WorldConfig(walls=[WallConfig([0.0, 0.0], [0.0, 0.0])]), r"^walls\[0\]\.end:"),
    ],
)
def test_validate_rejects_bad_shapes(cfg: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        cfg.validate()  # type: ignore[attr-defined]


def test_valid_config_passes_and_world_is_built(arena: World) -> None:
    ARENA.validate()
    # 4 wall-rectangle edges + 3 triangle edges + 4 arena edges
    assert arena.segments.shape == (11, 2, 2)
    np.testing.assert_array_equal(arena.discs, [[2.0, 8.0, 0.5]])
    assert len(arena.polygons) == 2
    assert arena.bounding_box() == (0.0, 0.0, 10.0, 10.0)


def test_from_config_validates() -> None:
    with pytest.raises(ValueError, match=r"discs\[0\]\.radius"):
        World.from_config(WorldConfig(discs=[DiscConfig([0.0, 0.0], 0.0)]))


def test_geometry_is_plain_lists(arena: World) -> None:
    g = arena.as_geometry()
    segments, discs, polygons = g  # unpacks as a plain triple
    assert isinstance(segments, list) and isinstance(segments[0][0][0], float)
    assert discs == [[2.0, 8.0, 0.5]]
    wall = sorted(map(tuple, polygons[0]))
    assert wall == [(4.9, 1.0), (4.9, 9.0), (5.1, 1.0), (5.1, 9.0)]
    assert sorted(map(tuple, polygons[1])) == [(7.0, 7.0), (8.0, 9.0), (9.0, 7.0)]


def test_bounding_box_without_bounds() -> None:
    w = World.from_config(
        WorldConfig(
            walls=[WallConfig([0.0, 0.0], [4.0, 0.0], 0.2)],
            discs=[DiscConfig([6.0, 1.0], 1.0)],
        )
    )
    assert w.bounding_box() == pytest.approx((0.0, -0.1, 7.0, 2.0))
    assert World.from_config(WorldConfig()).bounding_box() is None


# ----------------------------------------------------------------------------- clearance


def test_clearance_hand_computed(arena: World) -> None:
    c = arena.clearance(
        pts(
            (3.0, 5.0),  # 1.9 to the wall face x = 4.9 (arena edge is 3 away)
            (5.0, 0.5),  # below the wall end: 0.5 to its short face y = 1
            (4.5, 0.2),  # 0.2 to the arena floor y = 0
            (5.4, 9.4),  # beyond the wall's corner (5.1, 9): hypot(0.3, 0.4)
            (2.0, 6.5),  # 1.0 below the disc surface
            (8.0, 6.0),  # 1.0 below the triangle's base
            (1.0, 1.5),  # 1.0 to the left arena edge
        )
    )
    np.testing.assert_allclose(c, [1.9, 0.5, 0.2, 0.5, 1.0, 1.0, 1.0], atol=1e-12)


def test_clearance_negative_inside(arena: World) -> None:
    c = arena.clearance(
        pts(
            (5.0, 5.0),  # wall centre line: 0.1 deep
            (5.05, 2.0),  # 0.05 from the face x = 5.1
            (2.0, 8.2),  # in the disc: 0.3 deep
            (8.0, 7.2),  # in the triangle: 0.2 above its base
            (-0.5, 5.0),  # outside the arena: 0.5 beyond its edge
            (10.0, 12.0),  # outside the arena, above: 2 beyond
        )
    )
    np.testing.assert_allclose(c, [-0.1, -0.05, -0.3, -0.2, -0.5, -2.0], atol=1e-12)


def test_clearance_on_surface_is_zero_and_empty_world_is_inf(arena: World) -> None:
    np.testing.assert_allclose(arena.clearance(pts((4.9, 5.0), (2.5, 8.0))), 0.0, atol=1e-12)
    assert np.all(np.isinf(World.from_config(WorldConfig()).clearance(pts((0.0, 0.0)))))


def test_clearance_of_a_rotated_wall() -> None:
    w = World.from_config(WorldConfig(walls=[WallConfig([0.0, 0.0], [3.0, 3.0], thickness=0.4)]))
    # Perpendicular distance from (0, 2) to the line y = x is sqrt(2); the face is 0.2 closer.
    assert w.clearance(pts((0.0, 2.0)))[0] == pytest.approx(math.sqrt(2) - 0.2, abs=1e-12)
    assert w.clearance(pts((1.0, 1.0)))[0] == pytest.approx(-0.2, abs=1e-12)


polygon_strategy = st.lists(
    st.tuples(st.floats(0.3, 3.0), st.floats(0.0, 1.0)), min_size=3, max_size=9
).map(
    # Star-shaped around the origin (sorted angles), so the polygon is simple.
    lambda rs: [
        [
            r * math.cos(2 * math.pi * (i + 0.8 * f) / len(rs)),
            r * math.sin(2 * math.pi * (i + 0.8 * f) / len(rs)),
        ]
        for i, (r, f) in enumerate(rs)
    ]
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(poly=polygon_strategy, seed=st.integers(0, 2**32 - 1))
def test_polygon_clearance_sign_and_magnitude(poly: list[list[float]], seed: int) -> None:
    """Sign from matplotlib's point-in-polygon; |clearance| from densely sampled edges."""
    w = World.from_config(WorldConfig(polygons=[PolygonConfig(points=poly)]))
    q = np.random.default_rng(seed).uniform(-3.5, 3.5, (100, 2))
    c = w.clearance(q)
    inside = Path(np.array(poly)).contains_points(q)
    # Boundary samples at most ~6 mm apart give the distance to within 3 mm.
    P = np.array(poly)
    t = np.linspace(0, 1, 1001)[:, None, None]
    samples = (P[None] + t * (np.roll(P, -1, axis=0)[None] - P[None])).reshape(-1, 2)
    dense = np.sqrt(((q[:, None, :] - samples[None]) ** 2).sum(-1)).min(axis=1)
    far = dense > 5e-3  # sign is ill-defined on the outline itself
    np.testing.assert_array_equal(c[far] < 0, inside[far])
    np.testing.assert_allclose(np.abs(c), dense, atol=3e-3)
    assert np.all(np.abs(c) <= dense + 1e-12)


# ----------------------------------------------------------------------------- LOS


def test_segment_clearance_zero_when_crossing(arena: World) -> None:
    a = pts((3.0, 5.0), (1.0, 8.0), (8.0, 6.5), (3.0, 5.0), (7.5, 7.5), (9.0, 5.0))
    b = pts((7.0, 5.0), (3.0, 8.0), (8.0, 8.0), (5.0, 5.0), (8.5, 7.5), (11.0, 5.0))
    # crosses wall; through disc; into triangle; ends inside wall; wholly inside the
    # triangle; leaves the arena
    np.testing.assert_array_equal(arena.segment_clearance(a, b), np.zeros(6))


def test_segment_clearance_exact_otherwise(arena: World) -> None:
    a = pts((3.0, 4.0), (1.8, 6.2), (5.0, 9.5), (7.0, 6.0), (1.0, 3.0))
    b = pts((3.0, 5.0), (2.2, 6.2), (5.0, 9.9), (9.0, 6.0), (1.0, 3.0))
    got = arena.segment_clearance(a, b)
    expected = [
        1.9,  # parallel to the wall face x = 4.9
        1.3,  # horizontal under the disc: 8 - 6.2 - 0.5
        0.1,  # straight up from the wall's end cap (y = 9) to the arena top (y = 10)
        1.0,  # parallel below the triangle's base
        1.0,  # a degenerate segment is its point: 1 to the left edge
    ]
    np.testing.assert_allclose(got, expected, atol=1e-12)
    assert np.all(np.isinf(World.from_config(WorldConfig()).segment_clearance(a, b)))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_segment_clearance_is_min_clearance_along_the_segment(arena: World, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.5, 10.5, (20, 2))
    b = a + rng.normal(0, 2.0, (20, 2))
    got = arena.segment_clearance(a, b)
    t = np.linspace(0, 1, 2001)[None, :, None]
    along = (a[:, None] + t * (b - a)[:, None]).reshape(-1, 2)
    dense = np.maximum(arena.clearance(along).reshape(20, -1).min(axis=1), 0.0)
    step = np.linalg.norm(b - a, axis=1) / 2000
    assert np.all(got <= dense + 1e-12)
    assert np.all(dense - got <= step + 1e-12)


# ----------------------------------------------------------------------------- raycast


def test_raycast_analytic(arena: World) -> None:
    origins = pts((3.0, 5.0))
    angles = np.array([[0.0, math.pi, -math.pi / 2, math.atan2(3.0, -1.0)]])
    r = arena.raycast(origins, angles, max_range=20.0)
    # east: wall face at 4.9; west: arena edge; south: floor; towards the disc centre
    # (distance sqrt(10)) the surface is 0.5 closer.
    np.testing.assert_allclose(r, [[1.9, 3.0, 5.0, math.sqrt(10) - 0.5]], atol=1e-12)


def test_raycast_disc_off_centre_and_no_hit() -> None:
    w = World.from_config(WorldConfig(discs=[DiscConfig([5.0, 0.0], 1.0)]))
    r = w.raycast(pts((0.0, 0.6)), np.array([[0.0, math.pi / 2, math.pi]]), max_range=10.0)
    # chord at height 0.6: 5 - sqrt(1 - 0.36) = 4.2; other rays see nothing
    assert r[0, 0] == pytest.approx(4.2, abs=1e-12)
    assert np.isinf(r[0, 1]) and np.isinf(r[0, 2])


def test_raycast_max_range_and_empty_world(arena: World) -> None:
    assert np.isinf(arena.raycast(pts((3.0, 5.0)), np.array([[0.0]]), max_range=1.5)[0, 0])
    assert arena.raycast(pts((3.0, 5.0)), np.array([[0.0]]), max_range=1.95)[0, 0] == pytest.approx(
        1.9
    )
    empty = World.from_config(WorldConfig())
    assert np.all(np.isinf(empty.raycast(pts((0.0, 0.0)), np.zeros((1, 5)), 10.0)))


def test_raycast_extra_discs_and_exclude_own(arena: World) -> None:
    robots = np.array([[3.0, 5.0, 0.2], [4.0, 5.0, 0.2]])
    origins = robots[:, :2]
    angles = np.array([[0.0, math.pi], [0.0, math.pi]])
    r = arena.raycast(origins, angles, 20.0, extra_discs=robots, exclude=np.array([0, 1]))
    # robot 0 looks east at robot 1's disc (0.8), west at the edge (3.0); robot 1 looks east
    # at the wall (0.9) and west at robot 0 (0.8). Neither sees its own 0.2 disc.
    np.testing.assert_allclose(r, [[0.8, 3.0], [0.9, 0.8]], atol=1e-12)
    # Without exclusion a robot sees the inside of its own housing at its radius.
    r_own = arena.raycast(origins[:1], angles[:1], 20.0, extra_discs=robots, exclude=None)
    np.testing.assert_allclose(r_own, [[0.2, 0.2]], atol=1e-12)
    # exclude = -1 means "exclude nothing"
    r_none = arena.raycast(origins[:1], angles[:1], 20.0, robots, np.array([-1]))
    np.testing.assert_allclose(r_none, r_own)


def test_raycast_through_a_corner_and_from_inside_a_wall() -> None:
    w = World.from_config(WorldConfig(walls=[WallConfig([2.0, 0.0], [2.0, 2.0], thickness=0.2)]))
    # Through the rectangle's corner (1.9, 2.0), seen diagonally from (0, 3.9): a ray through
    # a vertex shared by two visible edges must not slip between them.
    origin = pts((0.0, 3.9))
    corner = np.array([1.9, 2.0])
    a = math.atan2(*(corner - origin[0])[::-1])
    r = w.raycast(origin, np.array([[a]]), 10.0)[0, 0]
    assert r == pytest.approx(float(np.linalg.norm(corner - origin[0])), abs=1e-9)
    # Sweep finely across the corner: no ray in the fan may miss the wall.
    fan = a + np.linspace(-1e-3, 1e-3, 20001)
    assert np.all(np.isfinite(w.raycast(origin, fan[None, :], 10.0)))
    # A robot that ended up inside the wall still gets ranges (to the faces it is behind).
    r_in = w.raycast(pts((2.0, 1.0)), np.array([[0.0, math.pi, math.pi / 2]]), 10.0)
    np.testing.assert_allclose(r_in, [[0.1, 0.1, 1.0]], atol=1e-12)


def brute_force_raycast(
    world: World, origin: np.ndarray, angles: np.ndarray, max_range: float
) -> np.ndarray:
    """Independent reference: solve each ray against each segment and disc in a loop."""
    out = np.full(len(angles), np.inf)
    for k, a in enumerate(angles):
        d = np.array([math.cos(a), math.sin(a)])
        best = math.inf
        for p, q in world.segments:
            e = q - p
            m = np.array([[d[0], -e[0]], [d[1], -e[1]]])
            if abs(np.linalg.det(m)) < 1e-15:
                continue
            t, s = np.linalg.solve(m, p - origin)
            if t >= 0 and 0 <= s <= 1:
                best = min(best, t)
        for cx, cy, rad in world.discs:
            w = np.array([cx, cy]) - origin
            proj = w @ d
            disc = proj**2 - (w @ w - rad**2)
            if disc >= 0 and proj - math.sqrt(disc) >= 0:
                best = min(best, proj - math.sqrt(disc))
        out[k] = best if best <= max_range else math.inf
    return out


def _cross2(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def random_world(rng: np.random.Generator) -> World:
    walls = []
    for _ in range(int(rng.integers(1, 8))):
        s = rng.uniform(1, 9, 2)
        a = rng.uniform(0, 2 * math.pi)
        walls.append(
            WallConfig(
                s.tolist(),
                (s + rng.uniform(0.5, 3) * np.array([math.cos(a), math.sin(a)])).tolist(),
                float(rng.uniform(0.05, 0.4)),
            )
        )
    discs = [
        DiscConfig(rng.uniform(1, 9, 2).tolist(), float(rng.uniform(0.1, 0.8)))
        for _ in range(int(rng.integers(0, 5)))
    ]
    c = rng.uniform(2, 8, 2)
    tri = (c + rng.uniform(-1.5, 1.5, (3, 2))).tolist()
    polys = (
        [PolygonConfig(tri)]
        if abs(_cross2(np.subtract(tri[1], tri[0]), np.subtract(tri[2], tri[0]))) > 1e-3
        else []
    )
    return World.from_config(
        WorldConfig(bounds=[0.0, 0.0, 10.0, 10.0], walls=walls, discs=discs, polygons=polys)
    )


def free_origins(world: World, rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.uniform(0.2, 9.8, (10 * n, 2))
    return q[world.clearance(q) > 0.05][:n]


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_raycast_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    world = random_world(rng)
    origins = free_origins(world, rng, 3)
    angles = rng.uniform(-math.pi, math.pi, (len(origins), 90))
    max_range = float(rng.uniform(2.0, 12.0))
    got = world.raycast(origins, angles, max_range)
    for i in range(len(origins)):
        ref = brute_force_raycast(world, origins[i], angles[i], max_range)
        with np.errstate(invalid="ignore"):  # inf - inf where both miss
            same = (np.isinf(ref) & np.isinf(got[i])) | (np.abs(ref - got[i]) < 1e-9)
        # The only tolerated disagreement: a ray grazing a vertex within float32 resolution
        # (the float32 search may pick the shape just behind); measure-zero in practice.
        for k in np.flatnonzero(~same):
            hit = origins[i] + ref[k] * np.array([math.cos(angles[i, k]), math.sin(angles[i, k])])
            near_vertex = np.min(np.linalg.norm(world.segments.reshape(-1, 2) - hit, axis=1))
            assert near_vertex < 1e-4, (k, ref[k], got[i, k])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_raycast_hit_points_lie_on_surfaces(seed: int) -> None:
    rng = np.random.default_rng(seed)
    world = random_world(rng)
    origins = free_origins(world, rng, 6)
    angles = rng.uniform(-math.pi, math.pi, (len(origins), 360))
    r = world.raycast(origins, angles, 8.0)
    hit = np.isfinite(r)
    assert np.all(r[hit] <= 8.0) and np.all(r[hit] >= 0.0)
    o = np.broadcast_to(origins[:, None, :], (*r.shape, 2))[hit]
    p = o + r[hit][:, None] * np.stack([np.cos(angles[hit]), np.sin(angles[hit])], axis=1)
    np.testing.assert_allclose(world.clearance(p), 0.0, atol=1e-9)
    # Nothing between origin and hit: the open segment up to just short of it is clear.
    short = o + (r[hit][:, None] - 1e-6) * (p - o) / r[hit][:, None]
    assert np.all(world.segment_clearance(o, short) > 0)


def test_raycast_chunks_and_dense_crowds_agree() -> None:
    """A thousand robots (many chunks, crowded neighbourhoods) give the same ranges as
    casting each robot alone."""
    rng = np.random.default_rng(7)
    world = random_world(rng)
    origins = free_origins(world, rng, 1000)
    robots = np.column_stack([origins, np.full(len(origins), 0.05)])
    angles = rng.uniform(-math.pi, math.pi, (len(origins), 36))
    r = world.raycast(origins, angles, 8.0, robots, np.arange(len(origins)))
    for i in rng.choice(len(origins), 10, replace=False):
        alone = world.raycast(origins[i : i + 1], angles[i : i + 1], 8.0, robots, np.array([i]))
        np.testing.assert_array_equal(r[i], alone[0])
