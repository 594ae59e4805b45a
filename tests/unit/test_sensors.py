"""Synthetic LiDAR and camera: frames, visibility rules (paper Sec. 3), noise, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_bridge.world.sensors import (
    CameraConfig,
    LidarConfig,
    beam_angles,
    camera_sector_polygon,
    simulate_detection,
    simulate_scan,
)
from sim_bridge.world.world import DiscConfig, PolygonConfig, WallConfig, World, WorldConfig

WORLD = World.from_config(
    WorldConfig(
        bounds=[0.0, 0.0, 10.0, 10.0],
        walls=[WallConfig(start=[5.0, 1.0], end=[5.0, 9.0], thickness=0.2)],
        discs=[DiscConfig(center=[2.0, 8.0], radius=0.5)],
        polygons=[PolygonConfig(points=[[7.0, 7.0], [9.0, 7.0], [8.0, 9.0]])],
    )
)
EXACT_LIDAR = LidarConfig(beams=360, max_range=20.0, range_noise_std=0.0)
EXACT_CAMERA = CameraConfig()


def to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[:2] + points @ np.array([[c, s], [-s, c]])


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# ----------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        (LidarConfig(beams=0), "beams:"),
        (LidarConfig(max_range=0.0), "max_range:"),
        (LidarConfig(range_noise_std=-0.1), "range_noise_std:"),
        (LidarConfig(rate_hz=0.0), "rate_hz:"),
        (LidarConfig(spurious_prob=1.5), "spurious_prob:"),
        (CameraConfig(bearing_noise_std=float("inf")), "bearing_noise_std:"),
        (CameraConfig(dropout_prob=-0.1), "dropout_prob:"),
    ],
)
def test_validate_rejects_bad_values(cfg: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        cfg.validate()  # type: ignore[attr-defined]


def test_defaults_validate() -> None:
    LidarConfig().validate()
    CameraConfig().validate()


# ----------------------------------------------------------------------------- lidar


def test_beam_angles_cover_a_full_turn_from_minus_pi() -> None:
    a = beam_angles(LidarConfig(beams=4))
    np.testing.assert_allclose(a, [-math.pi, -math.pi / 2, 0.0, math.pi / 2])


def test_scan_is_in_the_body_frame() -> None:
    # Facing +y (theta = pi/2) at (3, 5): the arena top (y = 10) is 5 ahead -> body (5, 0);
    # the wall face x = 4.9 is 1.9 to the right -> body (0, -1.9).
    pose = np.array([3.0, 5.0, math.pi / 2])
    pts = simulate_scan(
        WORLD,
        pose[None],
        np.array([0.2]),
        LidarConfig(beams=4, max_range=20.0, range_noise_std=0.0),
        rng(),
    )[0]
    # body angles -pi, -pi/2, 0, pi/2: behind (floor), right (wall), ahead, left (x = 0)
    np.testing.assert_allclose(pts, [[-5.0, 0.0], [0.0, -1.9], [5.0, 0.0], [0.0, 3.0]], atol=1e-12)


@settings(max_examples=20, deadline=None)
@given(x=st.floats(0.5, 4.5), y=st.floats(0.5, 9.5), th=st.floats(-math.pi, math.pi))
def test_scan_points_land_on_surfaces(x: float, y: float, th: float) -> None:
    """Transformed back to the world, every exact scan point lies on an obstacle surface."""
    pose = np.array([x, y, th])
    if WORLD.clearance(pose[None, :2])[0] < 0.3:
        return
    pts = simulate_scan(WORLD, pose[None], np.array([0.2]), EXACT_LIDAR, rng())[0]
    assert pts.shape == (360, 2)  # closed arena: every beam returns
    np.testing.assert_allclose(WORLD.clearance(to_world(pts, pose)), 0.0, atol=1e-9)


def test_other_robots_are_visible_but_not_the_own_disc() -> None:
    poses = np.array([[3.0, 5.0, 0.0], [4.0, 5.0, math.pi]])
    radii = np.array([0.2, 0.3])
    scans = simulate_scan(WORLD, poses, radii, EXACT_LIDAR, rng())
    for i in range(2):
        p = to_world(scans[i], poses[i])
        other = poses[1 - i, :2]
        on_other = np.isclose(np.linalg.norm(p - other, axis=1), radii[1 - i], atol=1e-9)
        on_world = np.isclose(WORLD.clearance(p), 0.0, atol=1e-9)
        assert np.all(on_other | on_world)
        assert on_other.sum() >= 10  # the other robot shadows a fan of beams
        assert np.all(np.linalg.norm(p - poses[i, :2], axis=1) > radii[i] + 0.1)
    # the forward beam of robot 0 hits robot 1 at 1 - 0.3
    fwd = scans[0][np.argmin(np.abs(np.arctan2(scans[0][:, 1], scans[0][:, 0])))]
    np.testing.assert_allclose(fwd, [0.7, 0.0], atol=1e-12)


def test_out_of_range_beams_are_omitted() -> None:
    pts = simulate_scan(
        WORLD,
        np.array([[3.0, 5.0, 0.0]]),
        np.array([0.2]),
        LidarConfig(max_range=1.0, range_noise_std=0.0),
        rng(),
    )[0]
    assert pts.shape == (0, 2)
    pts = simulate_scan(
        WORLD,
        np.array([[3.0, 5.0, 0.0]]),
        np.array([0.2]),
        LidarConfig(max_range=2.5, range_noise_std=0.0),
        rng(),
    )[0]
    assert 0 < len(pts) < 360 and np.all(np.linalg.norm(pts, axis=1) <= 2.5)


def test_range_noise_is_gaussian_with_the_configured_std() -> None:
    pose = np.array([[3.0, 5.0, 0.3]])
    exact = simulate_scan(WORLD, pose, np.array([0.2]), EXACT_LIDAR, rng())[0]
    cfg = LidarConfig(beams=360, max_range=20.0, range_noise_std=0.05)
    errs = []
    for seed in range(20):
        noisy = simulate_scan(WORLD, pose, np.array([0.2]), cfg, rng(seed))[0]
        assert noisy.shape == exact.shape
        # Noise is on the range only: every point stays on its beam.
        np.testing.assert_allclose(
            np.arctan2(noisy[:, 1], noisy[:, 0]), np.arctan2(exact[:, 1], exact[:, 0]), atol=1e-9
        )
        errs.append(np.linalg.norm(noisy, axis=1) - np.linalg.norm(exact, axis=1))
    e = np.concatenate(errs)
    assert abs(e.mean()) < 0.005
    assert e.std() == pytest.approx(0.05, rel=0.05)


def test_spurious_points() -> None:
    pose = np.array([[3.0, 5.0, 0.0]])
    ghosts = LidarConfig(max_range=1.0, range_noise_std=0.0, spurious_prob=1.0)
    pts = simulate_scan(WORLD, pose, np.array([0.2]), ghosts, rng())[0]
    # Nothing real within 1 m, yet every beam reports a ghost echo inside the range.
    assert pts.shape == (360, 2)
    assert np.all(np.linalg.norm(pts, axis=1) < 1.0)
    some = LidarConfig(max_range=20.0, range_noise_std=0.0, spurious_prob=0.1)
    pts = simulate_scan(WORLD, pose, np.array([0.2]), some, rng(3))[0]
    off = np.abs(WORLD.clearance(to_world(pts, pose[0]))) > 1e-6
    assert 15 <= off.sum() <= 60  # about 36 of 360


def test_scan_is_deterministic_given_the_seed() -> None:
    poses = np.array([[3.0, 5.0, 0.0], [4.0, 5.0, 1.0]])
    cfg = LidarConfig(range_noise_std=0.02, spurious_prob=0.05)
    a = simulate_scan(WORLD, poses, np.array([0.2, 0.2]), cfg, rng(42))
    b = simulate_scan(WORLD, poses, np.array([0.2, 0.2]), cfg, rng(42))
    c = simulate_scan(WORLD, poses, np.array([0.2, 0.2]), cfg, rng(43))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, c, strict=True))


# ----------------------------------------------------------------------------- camera


def detect(
    fol: list[list[float]],
    pre: list[list[float]],
    beta: float = 0.8,
    dcon: float = 4.0,
    cfg: CameraConfig = EXACT_CAMERA,
    **kw: object,
) -> tuple[np.ndarray, np.ndarray]:
    return simulate_detection(
        WORLD, np.array(fol, float), np.array(pre, float), beta, dcon, cfg, rng(), **kw
    )  # type: ignore[arg-type]


def test_clear_line_of_sight_gives_the_exact_relative_position() -> None:
    # Follower at (1, 2) facing +y; predecessor at (2, 4): world offset (1, 2) -> body (2, -1).
    rel, vis = detect([[1.0, 2.0, math.pi / 2]], [[2.0, 4.0, 0.0]], beta=0.8, dcon=4.0)
    assert vis.tolist() == [True]
    np.testing.assert_allclose(rel, [[2.0, -1.0]], atol=1e-15)


def test_outside_the_field_of_view_is_not_visible() -> None:
    fol = [[1.0, 2.0, 0.0]] * 3
    pre = [[2.0, 2.0 + math.tan(0.81), 0.0], [2.0, 2.0 - math.tan(0.81), 0.0], [0.0, 2.0, 0.0]]
    rel, vis = detect(fol, pre, beta=0.8)
    assert vis.tolist() == [False, False, False]  # left of the sector, right of it, behind
    assert np.all(np.isnan(rel))
    _, vis = detect(
        fol[:2], [[2.0, 2.0 + math.tan(0.79), 0.0], [2.0, 2.0 - math.tan(0.79), 0.0]], beta=0.8
    )
    assert vis.tolist() == [True, True]


def test_beyond_d_con_is_not_visible() -> None:
    rel, vis = detect(
        [[1.0, 2.0, 0.0], [1.0, 2.0, 0.0]], [[4.01, 2.0, 0.0], [3.99, 2.0, 0.0]], dcon=3.0
    )
    assert vis.tolist() == [False, True]
    np.testing.assert_allclose(rel[1], [2.99, 0.0], atol=1e-12)


def test_occluded_by_obstacles_is_not_visible() -> None:
    fol = [[3.0, 5.0, 0.0], [1.0, 8.0, 0.0], [7.5, 6.0, math.pi / 2]]
    pre = [[6.0, 5.0, 0.0], [3.0, 8.0, 0.0], [7.5, 8.5, 0.0]]
    # behind the wall; the disc in between; the triangle in between
    _, vis = detect(fol, pre, beta=1.0, dcon=5.0)
    assert vis.tolist() == [False, False, False]


def test_parameters_broadcast_per_robot() -> None:
    fol = [[1.0, 2.0, 0.0]] * 2
    pre = [[3.0, 3.0, 0.0]] * 2  # bearing atan(0.5) = 0.4636, distance sqrt(5)
    _, vis = simulate_detection(
        WORLD,
        np.array(fol),
        np.array(pre),
        np.array([0.4, 0.5]),
        np.array([3.0, 3.0]),
        EXACT_CAMERA,
        rng(),
    )
    assert vis.tolist() == [False, True]


def test_other_robots_occlude_only_when_configured() -> None:
    fol = [[1.0, 2.0, 0.0]]
    pre = [[3.0, 2.0, 0.0]]
    robots = np.array([[1.0, 2.0, 0.2], [3.0, 2.0, 0.2], [2.0, 2.1, 0.2]])  # third robot in between
    _, vis = detect(fol, pre, robot_discs=robots, ignore=np.array([[0, 1]]))
    assert vis.tolist() == [True]  # the paper's model: robots do not occlude
    occl = CameraConfig(robots_occlude=True)
    _, vis = detect(fol, pre, cfg=occl, robot_discs=robots, ignore=np.array([[0, 1]]))
    assert vis.tolist() == [False]
    _, vis = detect(fol, pre, cfg=occl, robot_discs=robots[:2], ignore=np.array([[0, 1]]))
    assert vis.tolist() == [True]  # follower and predecessor never hide each other
    with pytest.raises(ValueError, match="robot_discs"):
        detect(fol, pre, cfg=occl)


def test_polar_noise() -> None:
    fol = [[1.0, 2.0, 0.3]] * 500
    pre = [[3.0, 3.0, 0.0]] * 500
    true_rel, _ = detect(fol[:1], pre[:1], beta=1.0)
    d0 = float(np.linalg.norm(true_rel))
    b0 = math.atan2(true_rel[0, 1], true_rel[0, 0])
    rel_b, vis = detect(fol, pre, beta=1.0, cfg=CameraConfig(bearing_noise_std=0.02))
    assert vis.all()
    # Bearing noise only: the range is exact, the bearing spreads with the configured std.
    np.testing.assert_allclose(np.linalg.norm(rel_b, axis=1), d0, atol=1e-12)
    assert np.std(np.arctan2(rel_b[:, 1], rel_b[:, 0]) - b0) == pytest.approx(0.02, rel=0.15)
    rel_r, _ = detect(fol, pre, beta=1.0, cfg=CameraConfig(range_noise_std=0.05))
    # Range noise only: every estimate stays on the true bearing.
    np.testing.assert_allclose(np.arctan2(rel_r[:, 1], rel_r[:, 0]), b0, atol=1e-12)
    assert np.std(np.linalg.norm(rel_r, axis=1)) == pytest.approx(0.05, rel=0.15)


def test_dropouts_and_determinism() -> None:
    fol = np.array([[1.0, 2.0, 0.0]] * 1000)
    pre = np.array([[3.0, 2.0, 0.0]] * 1000)
    cfg = CameraConfig(range_noise_std=0.01, bearing_noise_std=0.01, dropout_prob=0.3)
    r1, v1 = simulate_detection(WORLD, fol, pre, 0.8, 4.0, cfg, rng(5))
    r2, v2 = simulate_detection(WORLD, fol, pre, 0.8, 4.0, cfg, rng(5))
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_array_equal(r1, r2)
    assert 250 <= (~v1).sum() <= 350
    assert np.all(np.isnan(r1[~v1])) and np.all(np.isfinite(r1[v1]))
    _, v3 = simulate_detection(WORLD, fol, pre, 0.8, 4.0, cfg, rng(6))
    assert not np.array_equal(v1, v3)
    _, v_all = simulate_detection(
        WORLD, fol[:5], pre[:5], 0.8, 4.0, CameraConfig(dropout_prob=1.0), rng()
    )
    assert not v_all.any()


def test_camera_sector_polygon() -> None:
    poly = camera_sector_polygon(np.array([1.0, 2.0, math.pi / 2]), 0.5, 3.0, n=8)
    assert poly.shape == (10, 2)
    np.testing.assert_allclose(poly[0], [1.0, 2.0])
    arc = poly[1:] - poly[0]
    np.testing.assert_allclose(np.linalg.norm(arc, axis=1), 3.0)
    ang = np.arctan2(arc[:, 1], arc[:, 0])
    np.testing.assert_allclose(
        ang, np.linspace(math.pi / 2 - 0.5, math.pi / 2 + 0.5, 9), atol=1e-12
    )
