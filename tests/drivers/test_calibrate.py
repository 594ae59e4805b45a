"""Chessboard calibration on boards rendered through a known (distorted) lens."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.camera.calibrate import board_points, calibrate_images, find_corners, main
from drivers.camera.detector import CameraCalibration
from drivers.camera.render import render_chessboard

ROWS, COLS, SQUARE = 6, 9, 0.03
TRUE = CameraCalibration(
    np.array([[705.0, 0, 324.0], [0, 707.0, 236.0], [0, 0, 1]]),
    np.array([0.08, -0.2, 0.0, 0.0, 0.0]),
    640,
    480,
)


def _views(n: int, seed: int = 0) -> list[np.ndarray]:
    """Board poses spread over tilt and position, 0.45-0.7 m away, as a user would hold it."""
    rng = np.random.default_rng(seed)
    centre = np.array([(COLS - 1) * SQUARE / 2, (ROWS - 1) * SQUARE / 2, 0.0])
    views = []
    for _ in range(n):
        rvec = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)])
        R, _ = cv2.Rodrigues(rvec)
        target = np.array(
            [rng.uniform(-0.07, 0.07), rng.uniform(-0.05, 0.05), rng.uniform(0.45, 0.7)]
        )
        views.append(render_chessboard(TRUE, ROWS, COLS, SQUARE, rvec, target - R @ centre))
    return views


@pytest.fixture(scope="module")
def views() -> list[np.ndarray]:
    return _views(12)


def test_corners_are_found_where_the_lens_puts_them() -> None:
    rvec, tvec = np.array([0.2, -0.1, 0.05]), np.array([-0.12, -0.08, 0.55])
    img = render_chessboard(TRUE, ROWS, COLS, SQUARE, rvec, tvec)
    corners = find_corners(img, ROWS, COLS)
    assert corners is not None and corners.shape == (ROWS * COLS, 1, 2)
    expected, _ = cv2.projectPoints(board_points(ROWS, COLS, SQUARE), rvec, tvec, TRUE.K, TRUE.dist)
    err = np.linalg.norm(corners.reshape(-1, 2) - expected.reshape(-1, 2), axis=1)
    assert err.max() < 0.3  # px


def test_calibration_recovers_the_intrinsics(views) -> None:
    res = calibrate_images(views, ROWS, COLS, SQUARE)
    c = res.calibration
    assert res.views_used == len(views)
    assert res.rms_px < 0.3
    assert c.fx == pytest.approx(TRUE.fx, rel=0.01)
    assert c.fy == pytest.approx(TRUE.fy, rel=0.01)
    assert abs(c.cx - TRUE.cx) < 4 and abs(c.cy - TRUE.cy) < 4
    assert c.dist[0] == pytest.approx(TRUE.dist[0], abs=0.05)
    # What matters for ranging: the undistorted ray of an off-centre pixel.
    pts = np.array([[[60.0, 60.0]], [[600.0, 420.0]]])
    got = cv2.undistortPoints(pts, c.K, c.dist)
    want = cv2.undistortPoints(pts, TRUE.K, TRUE.dist)
    assert np.abs(got - want).max() < 0.004


def test_too_few_views_is_an_error(views) -> None:
    blank = [np.full((480, 640), 128, np.uint8)] * 6
    with pytest.raises(ValueError, match="found in 2 of 8 views"):
        calibrate_images(views[:2] + blank, ROWS, COLS, SQUARE)
    with pytest.raises(ValueError, match="sizes differ"):
        calibrate_images([views[0], np.zeros((240, 320), np.uint8)], ROWS, COLS, SQUARE)


def test_cli_writes_the_yaml_the_agent_reads(views, tmp_path, capsys) -> None:
    folder = tmp_path / "calib"
    folder.mkdir()
    for i, img in enumerate(views):
        cv2.imwrite(str(folder / f"view_{i:02d}.png"), img)
    out = tmp_path / "cam.yaml"
    code = main(
        [
            "--images",
            str(folder / "*.png"),
            "--rows",
            str(ROWS),
            "--cols",
            str(COLS),
            "--square-m",
            str(SQUARE),
            "--out",
            str(out),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "RMS reprojection error" in printed and str(out) in printed
    c = CameraCalibration.load(out)
    assert (c.width, c.height) == (640, 480)
    assert c.fx == pytest.approx(TRUE.fx, rel=0.01)
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert fs.getNode("avg_reprojection_error").real() < 0.3
    assert int(fs.getNode("board_width").real()) == COLS
    fs.release()


def test_cli_failures_are_one_line_and_non_zero(tmp_path, capsys) -> None:
    args = ["--rows", "6", "--cols", "9", "--square-m", "0.03", "--out", str(tmp_path / "x.yaml")]
    assert main(["--images", str(tmp_path / "none" / "*.png"), *args]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("platoon-calibrate: images: nothing matches") and "\n" not in err
    assert main(["--camera", "/dev/video97", *args]) == 1
    assert "cannot open /dev/video97" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()


@pytest.mark.parametrize(
    ("flag", "value"),
    [
        ("--square-m", "nan"),
        ("--square-m", "inf"),
        ("--cols", "100000"),
        ("--timeout", "inf"),
        ("--fps", "0"),
        ("--width", "0"),
        ("--interval", "nan"),
    ],
)
def test_bad_flag_is_one_line_exit_2(tmp_path, capsys, flag: str, value: str) -> None:
    args = {"--rows": "6", "--cols": "9", "--square-m": "0.03"} | {flag: value}
    argv = ["--images", str(tmp_path / "*.png"), "--out", str(tmp_path / "x.yaml")]
    argv += [x for kv in args.items() for x in kv]
    assert main(argv) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"platoon-calibrate: {flag} "), err


@pytest.mark.parametrize("argv", [["--rows", "abc"], ["--images", "x", "--camera", "y"], []])
def test_usage_error_is_one_line_exit_2(capsys, argv: list[str]) -> None:
    with pytest.raises(SystemExit) as ei:
        main(argv)
    assert ei.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("platoon-calibrate: "), err
