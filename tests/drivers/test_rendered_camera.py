"""The simulator's rendered camera runs the real ball detector in the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.paths import CONFIGS, SCENARIOS
from sim_bridge.scenario import load_scenario
from sim_bridge.world.rendered_camera import RenderedCamera, RenderedCameraConfig


def camera() -> RenderedCamera:
    return RenderedCamera(RenderedCameraConfig(enabled=True), CONFIGS / "scenarios", 3, 0.01)


def test_detector_ranges_the_rendered_ball() -> None:
    cam = camera()
    rng = np.random.default_rng(0)
    truth = np.array([[1.0, 0.1], [2.0, -0.3], [3.0, 0.0]])
    rel, vis = cam.detect(0, truth, np.ones(3, bool), rng)
    assert vis.all() and cam.frames == 3
    for (x, y), (tx, ty) in zip(rel, truth, strict=True):
        assert math.hypot(x, y) == pytest.approx(math.hypot(tx, ty), rel=0.04)
        assert math.atan2(y, x) == pytest.approx(math.atan2(ty, tx), abs=0.01)


def test_image_edge_not_beta_con_limits_what_is_seen() -> None:
    cam = camera()  # C270 at 640x480: half FOV ~0.42 rad, less than Study A's 0.48
    b = 0.45
    rel, vis = cam.detect(
        0,
        np.array([[2 * math.cos(b), 2 * math.sin(b)]] * 3),
        np.ones(3, bool),
        np.random.default_rng(1),
    )
    assert not vis.any() and np.isnan(rel).all()


def test_occluded_or_out_of_range_is_not_rendered() -> None:
    cam = camera()
    _, vis = cam.detect(
        0, np.array([[1.0, 0.0]] * 3), np.array([True, False, False]), np.random.default_rng(2)
    )
    assert vis.tolist() == [True, False, False] and cam.frames == 1


def test_frames_are_held_between_camera_ticks() -> None:
    cam = camera()  # 30 fps at 100 Hz: a new frame every 3 steps
    rng = np.random.default_rng(3)
    a, _ = cam.detect(0, np.array([[1.0, 0.0]] * 3), np.ones(3, bool), rng)
    b, _ = cam.detect(1, np.array([[1.5, 0.0]] * 3), np.ones(3, bool), rng)
    assert np.array_equal(a, b) and cam.frames == 3


@pytest.mark.slow
def test_platoon_follows_with_the_real_detector_in_the_loop() -> None:
    ls = load_scenario(SCENARIOS / "rendered_camera.yaml")
    ls.scenario.duration = 12.0
    sim = BatchSim(ls)
    s = sim.run()
    assert s["fleet"]["constraint_violations"] == 0 and s["fleet"]["collisions"] == 0
    assert sim.world.render is not None and sim.world.render.frames > 500
    # the followers moved on what the detector saw
    assert sim.poses[2, 0] > -1.5


def test_a_ball_cut_to_one_pixel_column_at_the_edge_renders() -> None:
    """A ball leaving the image at its edge clips its box to a one-pixel stripe
    there; np.gradient refused that and the simulator died mid-run (Study B,
    realistic profile). The sweep crosses the edge in fine steps at several
    ranges, so it passes through such stripes (found at 0.466 rad, 1.5 m)."""
    from drivers.camera.detector import CameraCalibration
    from drivers.camera.render import render_ball_view

    cal = CameraCalibration.load(CONFIGS / "camera" / "c270_640x480.yaml")
    for b in np.linspace(0.40, 0.75, 400):
        for dist in (0.8, 1.5, 3.0):
            ball = (dist * math.cos(b), dist * math.sin(b), 0.0, 0.05, (0, 0, 255))
            img = render_ball_view(cal, [ball])
            assert img.shape == (cal.height, cal.width, 3)
