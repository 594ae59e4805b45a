"""Ball detector on images rendered by ray casting at known positions with known intrinsics.

Measured tolerances (asserted below, quoted in docs/camera.md), 10 cm ball:
- 640x480, f = 710 px, distorted test lens, noise 4 grey levels: range error
  <= 3 % up to 3 m, <= 4 % at 4 m (radius 9 px; the colour mask ends ~0.3 px
  outside the true edge, which reads ~3 % short there); bearing <= 3 mrad.
- 1280x720, f = 1420 px (C270 720p): range <= 2.5 % from 0.5 to 4 m.
- partial occlusion from the side (a bar covering a fraction of the diameter):
  accepted up to 10-15 % (range reads up to ~5 % long, bearing ~5 mrad off),
  around 20 % the elongation check (max 1.2) trips; asserted: accepted results
  stay within 9 % / 8 mrad and from 25 % on the ball is always rejected.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from drivers.camera.detector import (
    GREEN_HSV,
    RED_HSV,
    REJECT_TOO_ELONGATED,
    REJECT_TOO_SMALL,
    REJECT_TOUCHES_BORDER,
    BallDetectorConfig,
    CameraCalibration,
    colour_mask,
    detect_ball,
)
from drivers.camera.render import (
    BLUE_BGR,
    GREEN_BGR,
    ORANGE_BGR,
    RED_BGR,
    project_point,
    render_ball_view,
)

R_BALL = 0.05


def _calib(w: int, h: int, f: float, dist=(0.06, -0.15, 0.0005, -0.0003, 0.05)):
    K = np.array([[f, 0, w / 2 - 0.5 + 3], [0, f * 1.002, h / 2 - 0.5 - 2], [0, 0, 1]])
    return CameraCalibration(K, np.array(dist, dtype=float), w, h)


VGA = _calib(640, 480, 710.0)
HD = _calib(1280, 720, 1420.0)
CFG = BallDetectorConfig()


def _truth(x: float, y: float) -> tuple[float, float]:
    return math.hypot(x, y), math.atan2(y, x)


def _detect_at(calib, rng_m, bearing, z=0.0, noise=4.0, seed=0, cfg=CFG, **kw):
    x, y = rng_m * math.cos(bearing), rng_m * math.sin(bearing)
    rng = np.random.default_rng(seed)
    img = render_ball_view(calib, [(x, y, z, R_BALL, GREEN_BGR)], noise, rng, **kw)
    return detect_ball(img, cfg, calib)


def _range_tol_vga(r: float, z: float = 0.0) -> float:
    """docs/camera.md's VGA row: 3 % to 3 m for a ball 4 cm below to 6 cm above the
    camera axis, 4 % at 4 m or further off the axis (found by the property test:
    3.07 % at 2.99 m with the ball 7.6 cm below the axis)."""
    return 0.03 if r <= 3.0 and -0.04 <= z <= 0.06 else 0.04


def _in_frame(rng_m: float, bearing: float) -> bool:
    return not (rng_m < 0.8 and abs(bearing) > 0.3)  # nearer, a wide-bearing ball leaves the frame


VGA_GRID = [
    (r, b, z)
    for r in (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0)
    for b in (-0.33, -0.15, 0.0, 0.15, 0.33)
    for z in (-0.04, 0.06)
    if _in_frame(r, b)
]


@pytest.mark.parametrize("rng_m, bearing, z", VGA_GRID)
def test_range_and_bearing_grid_vga(rng_m: float, bearing: float, z: float) -> None:
    obs = _detect_at(VGA, rng_m, bearing, z=z, seed=int(rng_m * 100 + bearing * 10))
    assert obs is not None and obs.accepted, obs
    assert abs(obs.range_m - rng_m) / rng_m <= _range_tol_vga(rng_m, z)
    assert abs(obs.bearing_rad - bearing) <= 0.003
    assert abs(obs.z_m - z) <= 0.01 + 0.01 * rng_m
    assert 0.0 < obs.confidence <= 1.0


HD_GRID = [
    (r, b) for r in (0.5, 1.0, 2.0, 3.0, 4.0) for b in (-0.3, 0.0, 0.3) if _in_frame(r, b * 1.1)
]


@pytest.mark.parametrize("rng_m, bearing", HD_GRID)
def test_range_and_bearing_grid_hd(rng_m: float, bearing: float) -> None:
    obs = _detect_at(HD, rng_m, bearing, seed=7)
    assert obs is not None and obs.accepted, obs
    assert abs(obs.range_m - rng_m) / rng_m <= 0.025
    assert abs(obs.bearing_rad - bearing) <= 0.002


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(rng_m=2.9921875, bearing=0.0, z=-0.076171875, noise=0.0, seed=0)
@given(
    rng_m=st.floats(0.6, 4.0),
    bearing=st.floats(-0.3, 0.3),
    z=st.floats(-0.08, 0.08),
    noise=st.floats(0.0, 8.0),
    seed=st.integers(0, 2**16),
)
def test_range_and_bearing_random_positions(rng_m, bearing, z, noise, seed) -> None:
    x, y = rng_m * math.cos(bearing), rng_m * math.sin(bearing)
    u, v = project_point(VGA, x, y, z)
    r_px = VGA.fx * R_BALL / rng_m
    assume(r_px + 6 < u < 640 - r_px - 6 and r_px + 6 < v < 480 - r_px - 6)  # wholly in view
    obs = _detect_at(VGA, rng_m, bearing, z=z, noise=noise, seed=seed)
    assert obs is not None and obs.accepted, obs
    assert abs(obs.range_m - rng_m) / rng_m <= _range_tol_vga(rng_m, z)
    assert abs(obs.bearing_rad - bearing) <= 0.003


def test_off_axis_stretch_is_not_mistaken_for_range() -> None:
    """At 0.33 rad a sphere images as an ellipse stretched ~6 % radially."""
    obs = _detect_at(HD, 1.0, 0.33, noise=0.0)
    assert obs.accepted
    assert abs(obs.range_m - 1.0) <= 0.01
    # The on-axis formula Z = f R / r with the blob's equivalent radius reads ~4 % short here.
    naive_range = HD.fx * R_BALL / obs.radius_px / math.cos(0.33)
    assert naive_range < 0.97


def test_lens_distortion_is_undone() -> None:
    """Strong barrel distortion: the right calibration keeps the bearing, a pinhole one not."""
    strong = _calib(640, 480, 710.0, dist=(-0.35, 0.15, 0.0, 0.0, 0.0))
    obs = _detect_at(strong, 1.5, 0.33)
    assert obs.accepted and abs(obs.bearing_rad - 0.33) <= 0.004
    pinhole = CameraCalibration(strong.K, np.zeros(5), 640, 480)
    x, y = 1.5 * math.cos(0.33), 1.5 * math.sin(0.33)
    img = render_ball_view(strong, [(x, y, 0.0, R_BALL, GREEN_BGR)], 0.0)
    wrong = detect_ball(img, CFG, pinhole)
    assert abs(wrong.bearing_rad - 0.33) > 0.008  # 3x the tolerance above


def test_noise_clutter_and_highlight() -> None:
    worst = 0.0
    for i, (rng_m, bearing) in enumerate([(0.8, 0.1), (1.5, -0.2), (2.5, 0.25), (3.5, 0.0)]):
        obs = _detect_at(VGA, rng_m, bearing, noise=12.0, seed=100 + i, clutter=25, specular=0.7)
        assert obs is not None and obs.accepted, obs
        worst = max(worst, abs(obs.range_m - rng_m) / rng_m)
        assert abs(obs.bearing_rad - bearing) <= 0.004
    assert worst <= 0.045


def test_edge_bias_correction_removes_the_far_range_bias() -> None:
    raw = _detect_at(VGA, 4.0, 0.1, seed=3)
    corrected = _detect_at(VGA, 4.0, 0.1, seed=3, cfg=BallDetectorConfig(edge_bias_px=0.3))
    assert raw.range_m < 4.0 * 0.985  # the mask's outward bias reads short...
    assert abs(corrected.range_m - 4.0) <= 4.0 * 0.015  # ...and the knob removes it


@pytest.mark.parametrize("rng_m", [1.0, 2.0, 3.0])
def test_partial_occlusion_is_bounded_or_rejected(rng_m: float) -> None:
    x, y = rng_m, 0.1
    true_r, true_b = _truth(x, y)
    u, _ = project_point(VGA, x, y, 0.0)
    r_px = VGA.fx * R_BALL / true_r
    confidences = []
    for frac in (0.0, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5):
        occ = [(u + r_px - 2 * r_px * frac, 0, 640, 480, (90, 90, 90))] if frac else []
        rng = np.random.default_rng(int(frac * 100))
        img = render_ball_view(VGA, [(x, y, 0.0, R_BALL, GREEN_BGR)], 3.0, rng, occluders=occ)
        obs = detect_ball(img, CFG, VGA)
        assert obs is not None
        if frac >= 0.25:
            assert obs.rejection == REJECT_TOO_ELONGATED, (frac, obs)
            continue
        if frac <= 0.1:
            assert obs.accepted, (frac, obs)
        if obs.accepted:
            assert abs(obs.range_m - true_r) / true_r <= 0.09, (frac, obs)
            assert abs(obs.bearing_rad - true_b) <= 0.008, (frac, obs)
            confidences.append(obs.confidence)
    assert len(confidences) >= 2
    assert confidences[-1] < confidences[0] - 0.1  # occlusion shows in the confidence


def test_other_coloured_balls_do_not_fool_it() -> None:
    x, y = 2.0, -0.3
    balls = [
        (x, y, 0.0, R_BALL, GREEN_BGR),
        (1.2, 0.25, 0.02, 0.08, RED_BGR),  # nearer and bigger
        (1.6, -0.05, -0.03, 0.06, BLUE_BGR),
        (2.5, 0.5, 0.0, 0.05, ORANGE_BGR),
    ]
    img = render_ball_view(VGA, balls, 4.0, np.random.default_rng(5), clutter=10)
    obs = detect_ball(img, CFG, VGA)
    true_r, true_b = _truth(x, y)
    assert obs.accepted
    assert abs(obs.range_m - true_r) / true_r <= 0.03
    assert abs(obs.bearing_rad - true_b) <= 0.003
    red = detect_ball(
        img, BallDetectorConfig(hsv_ranges=[list(r) for r in RED_HSV], ball_radius_m=0.08), VGA
    )
    assert red.accepted
    assert abs(red.range_m - math.hypot(1.2, 0.25)) <= 0.04
    assert abs(red.bearing_rad - math.atan2(0.25, 1.2)) <= 0.003


def test_occluded_predecessor_is_not_swapped_for_the_robot_two_ahead() -> None:
    """Same-coloured balls: the near one 40 % occluded must not hand over to the far one."""
    near, far = (1.0, 0.05), (2.2, 0.3)
    u, _ = project_point(VGA, near[0], near[1], 0.0)
    r_px = VGA.fx * R_BALL / math.hypot(*near)
    occ = [(u + r_px - 0.8 * r_px, 0, 640, 480, (80, 80, 80))]
    balls = [(*near, 0.0, R_BALL, GREEN_BGR), (*far, 0.0, R_BALL, GREEN_BGR)]
    img = render_ball_view(VGA, balls, 3.0, np.random.default_rng(4), occluders=occ)
    obs = detect_ball(img, CFG, VGA)
    assert obs is not None and not obs.accepted  # the predecessor's ball, rejected
    # Opting in to more candidates (one ball per colour) does fall through to the next blob.
    other = detect_ball(img, BallDetectorConfig(max_candidates=3), VGA)
    assert other.accepted and abs(other.range_m - math.hypot(*far)) < 0.07


def test_no_ball_gives_none() -> None:
    rng = np.random.default_rng(9)
    assert detect_ball(render_ball_view(VGA, [], 6.0, rng, clutter=30), CFG, VGA) is None
    other = render_ball_view(VGA, [(1.5, 0.0, 0.0, R_BALL, BLUE_BGR)], 4.0, rng)
    assert detect_ball(other, CFG, VGA) is None


@pytest.mark.parametrize("bearing", [0.42, -0.42])
def test_ball_touching_the_border_is_rejected(bearing: float) -> None:
    obs = _detect_at(VGA, 1.0, bearing)
    assert obs is not None and obs.rejection == REJECT_TOUCHES_BORDER
    assert obs.confidence == 0.0 and not obs.accepted


def test_ball_cut_by_top_edge_is_rejected() -> None:
    obs = _detect_at(VGA, 0.8, 0.0, z=0.25)
    assert obs is not None and obs.rejection == REJECT_TOUCHES_BORDER


def test_too_small_is_rejected() -> None:
    obs = _detect_at(VGA, 11.0, 0.05)  # radius ~3.2 px < 4 px
    assert obs is not None and obs.rejection == REJECT_TOO_SMALL
    near = _detect_at(VGA, 7.0, 0.05)  # ~5 px: accepted, low confidence
    assert near.accepted and near.confidence < 0.5


def test_red_needs_both_hue_ranges() -> None:
    """A hue-0 red ball under noise flickers between hue 0-2 and 177-179."""
    red0 = (40, 40, 210)
    img = render_ball_view(VGA, [(1.5, 0.2, 0.0, R_BALL, red0)], 8.0, np.random.default_rng(2))
    true_r, true_b = _truth(1.5, 0.2)
    both = detect_ball(img, BallDetectorConfig(hsv_ranges=[list(r) for r in RED_HSV]), VGA)
    assert both.accepted
    assert abs(both.range_m - true_r) / true_r <= 0.03
    assert abs(both.bearing_rad - true_b) <= 0.003
    for single in RED_HSV:  # one range alone: a ragged half-mask, rejected or ranged badly
        one = detect_ball(img, BallDetectorConfig(hsv_ranges=[list(single)]), VGA)
        assert one is None or not one.accepted or abs(one.range_m - true_r) / true_r > 0.05


def test_mask_sees_only_the_configured_colour() -> None:
    img = render_ball_view(
        VGA, [(1.0, 0.2, 0.0, R_BALL, GREEN_BGR), (1.0, -0.2, 0.0, R_BALL, RED_BGR)], 0.0
    )
    mask = colour_mask(img, CFG)
    gu, gv = project_point(VGA, 1.0, 0.2, 0.0)
    ru, rv = project_point(VGA, 1.0, -0.2, 0.0)
    assert mask[round(gv), round(gu)] == 255
    assert mask[round(rv), round(ru)] == 0


def test_wrong_image_size_raises() -> None:
    with pytest.raises(ValueError, match="calibration"):
        detect_ball(np.zeros((240, 320, 3), np.uint8), CFG, VGA)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"hsv_ranges": []}, "hsv_ranges"),
        ({"hsv_ranges": [[0, 0, 0, 200, 255, 255]]}, "hsv_ranges"),
        ({"hsv_ranges": [[10, 0, 0, 5, 255, 255]]}, "hsv_ranges"),
        ({"ball_radius_m": 0.0}, "ball_radius_m"),
        ({"min_radius_px": 0.5}, "min_radius_px"),
        ({"max_elongation": 0.9}, "max_elongation"),
        ({"min_fill_ratio": 1.0}, "min_fill_ratio"),
        ({"blur_kernel_px": 4}, "blur_kernel_px"),
        ({"morph_kernel_px": -1}, "morph_kernel_px"),
        ({"max_candidates": 0}, "max_candidates"),
        ({"edge_bias_px": 3.0}, "edge_bias_px"),
    ],
)
def test_config_validation_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=rf"^{field}"):
        BallDetectorConfig(**kwargs).validate()
    BallDetectorConfig().validate()
    BallDetectorConfig(hsv_ranges=[list(GREEN_HSV)]).validate()


def test_calibration_yaml_round_trip(tmp_path) -> None:
    path = tmp_path / "calib.yaml"
    VGA.save(path, comment="test", avg_reprojection_error=0.21)
    back = CameraCalibration.load(path)
    np.testing.assert_array_equal(back.K, VGA.K)
    np.testing.assert_array_equal(back.dist, VGA.dist)
    assert (back.width, back.height) == (640, 480)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)  # the keys OpenCV's sample uses
    assert fs.getNode("camera_matrix").mat().shape == (3, 3)
    assert fs.getNode("distortion_coefficients").mat().size == 5
    assert int(fs.getNode("image_width").real()) == 640
    assert fs.getNode("avg_reprojection_error").real() == pytest.approx(0.21)
    fs.release()


def test_calibration_loads_ros_style_and_shipped_files(tmp_path) -> None:
    ros = tmp_path / "ros.yaml"
    ros.write_text(
        "%YAML:1.0\nimage_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [700, 0, 320, 0, 701, 240, 0, 0, 1]\ndistortion_coefficients:\n  rows: 1\n"
        "  cols: 5\n  data: [0.1, -0.2, 0, 0, 0]\n"
    )
    c = CameraCalibration.load(ros)
    assert c.fy == 701 and c.dist[1] == -0.2
    for name, size in (("c270_640x480", (640, 480)), ("c270_1280x720", (1280, 720))):
        shipped = CameraCalibration.load(f"configs/camera/{name}.yaml")
        assert (shipped.width, shipped.height) == size
        assert abs(shipped.cx - size[0] / 2) < 5 and abs(shipped.cy - size[1] / 2) < 5
    with pytest.raises(ValueError, match="calibration_file"):
        CameraCalibration.load(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\nimage_width: 640\n")
    with pytest.raises(ValueError, match="calibration_file"):
        CameraCalibration.load(bad)
