"""Perception geometry: d, beta, d_l, d_r, d_Wl, d_Wr from a scan."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.control.perception import compensate_motion, obstacle_distances, pad_scans, range_bearing


def test_range_bearing_eq3() -> None:
    d, b = range_bearing(np.array([1.0, 1.0]))
    assert d == pytest.approx(math.sqrt(2)) and b == pytest.approx(math.pi / 4)


def test_sides_and_distances_hand_worked() -> None:
    pred = np.array([2.0, 0.0])
    pts = np.array([[1.0, 0.5], [1.0, -0.8], [-0.3, 0.4], [2.1, 0.05]])  # last: predecessor
    d_l, d_r, d_wl, d_wr = obstacle_distances(pts, pred, 0.3)
    assert d_l == pytest.approx(0.5)  # to the segment
    assert d_r == pytest.approx(0.8)
    assert d_wl == pytest.approx(0.5)  # |(-0.3, 0.4)| = 0.5 beats |(1, 0.5)| = 1.118
    assert d_wr == pytest.approx(math.hypot(1.0, 0.8))


def test_point_beyond_the_predecessor_measures_to_the_segment_end() -> None:
    d_l, *_ = obstacle_distances(np.array([[3.0, 0.4]]), np.array([2.0, 0.0]), 0.3)
    assert d_l == pytest.approx(math.hypot(1.0, 0.4))


def test_no_points_or_all_masked_is_inf() -> None:
    assert obstacle_distances(np.zeros((0, 2)), np.array([1.0, 0]), 0.3) == (math.inf,) * 4
    out = obstacle_distances(np.array([[1.0, 0.1]]), np.array([1.0, 0]), 0.3)
    assert out == (math.inf,) * 4


@given(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=40),
    st.floats(0.5, 4),
    st.floats(-1.2, 1.2),
)
def test_batch_equals_single_and_segment_never_exceeds_robot_distance(pts, r, b) -> None:
    p = np.array(pts)
    pred = np.array([r * math.cos(b), r * math.sin(b)])
    single = obstacle_distances(p, pred, 0.3)
    batch = obstacle_distances(pad_scans([p, p[:1]], 50), np.stack([pred, pred]), 0.3)
    assert tuple(float(v[0]) for v in batch) == pytest.approx(single)
    d_l, d_r, d_wl, d_wr = single
    assert d_l <= d_wl + 1e-12 and d_r <= d_wr + 1e-12


def test_motion_compensation_round_trip() -> None:
    pts = np.array([[1.0, 0.0], [0.0, 2.0]])
    a = np.array([0.0, 0.0, 0.0])
    b = np.array([1.0, 0.0, math.pi / 2])
    out = compensate_motion(pts, a, b)
    # the world point (1, 0) is at the new origin; (0, 2) is 1 left-behind... check by hand
    assert out[0] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert out[1] == pytest.approx([2.0, 1.0], abs=1e-12)
    assert compensate_motion(out, b, a) == pytest.approx(pts)


def test_follower_mask_hides_the_sector_behind_only() -> None:
    """Issue 9 item 14: the follower behind (0.4 m, in the rear sector) must not
    count as an obstacle; a static point beside or ahead still does."""
    pred = np.array([1.0, 0.0])
    follower = np.array([[-0.4, 0.05], [-0.45, -0.1]])
    beside = np.array([[0.2, 0.6]])
    off = obstacle_distances(np.vstack([follower, beside]), pred, 0.3)
    on = obstacle_distances(np.vstack([follower, beside]), pred, 0.3, 1.0)
    assert off[2] == pytest.approx(math.hypot(0.4, 0.05))  # unmasked: the follower is nearest
    assert on[2] == pytest.approx(math.hypot(0.2, 0.6))  # masked: the static point remains
    assert on[3] == math.inf  # nothing else on the right
    # the batch path masks per robot: (M,) half-angles, 0 = off
    batch = obstacle_distances(
        pad_scans([follower, follower]), np.stack([pred, pred]), 0.3, np.array([1.0, 0.0])
    )
    assert batch[3][0] == math.inf and batch[3][1] == pytest.approx(math.hypot(0.45, 0.1))


@given(st.floats(-math.pi, math.pi), st.floats(0.05, 3.0), st.floats(0.0, 1.5))
def test_follower_mask_never_hides_a_point_the_robot_drives_towards(b, r, half) -> None:
    """A masked point has |bearing| >= pi - half > pi/2: forward motion moves away from it."""
    pt = np.array([[r * math.cos(b), r * math.sin(b)]])
    pred = np.array([1.0, 0.0])
    seen = obstacle_distances(pt, pred, 0.0)
    masked = obstacle_distances(pt, pred, 0.0, half) != seen
    if masked:
        assert math.cos(b) < 0


def test_isolated_returns_are_ghosts_and_real_surfaces_stay() -> None:
    """controller.scan_filter: isolated (perception.drop_isolated): one ghost echo
    on the line of sight no longer feeds the obstacle terms; a wall and a post, which
    return on neighbouring beams, still do: the filtered distances are those of the
    scan without the ghost, alone or in a padded batch."""
    from agent.control.perception import drop_isolated

    a = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    rng = np.where(a > 0.2, 0.4 / np.maximum(np.sin(a), 1e-9), np.inf)  # wall at y = 0.4
    rng[np.abs(a + 0.6) < 0.06] = 2.0  # a post on the right
    ghost = int(np.argmin(np.abs(a - 0.02)))  # 0.5 m out, on the LOS
    clean = rng.copy()
    rng[ghost] = 0.5

    def points(r: np.ndarray) -> np.ndarray:
        ok = np.isfinite(r) & (r < 8)
        return np.c_[r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])]

    pts, pred = points(rng), np.array([1.0, 0.0])
    raw = obstacle_distances(pts, pred, 0.3)
    assert min(raw[0], raw[1]) < 0.02  # the ghost, on the LOS segment
    truth = obstacle_distances(points(clean), pred, 0.3)
    filt = obstacle_distances(drop_isolated(pts, 0.15), pred, 0.3)
    assert filt == pytest.approx(truth, abs=1e-12)
    assert truth[0] == pytest.approx(0.4, abs=0.01) and math.isfinite(truth[1])
    batch = drop_isolated(pad_scans([pts, pts[:40]]), np.array([0.15, 0.15]))
    assert np.array_equal(np.isnan(batch[0, : len(pts)]), np.isnan(drop_isolated(pts, 0.15)))
