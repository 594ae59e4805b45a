"""``platoon-calibrate``: chessboard calibration of the webcam, written as the YAML the agent reads.

Ranging is ``distance = R / sin(alpha)`` with alpha from the ball's size in
pixels, so a focal length wrong by 5 % puts every range 5 % off: calibrate each
camera, at the resolution it will run at (a C270's 1280x720 is a crop of the
sensor, 640x480 a binning, so their intrinsics differ by more than a scale).

Usage (inner corners: a board of 10 x 7 squares has 9 x 6 inner corners)::

    platoon-calibrate --images 'calib/*.png' --rows 6 --cols 9 --square-m 0.025 \\
        --out configs/camera/c270_1280x720.yaml
    platoon-calibrate --camera /dev/video0 --width 1280 --height 720 --frames 25 \\
        --rows 6 --cols 9 --square-m 0.025 --out calib.yaml

It prints the RMS reprojection error (good: < 0.5 px; > 1 px means blurred or
mis-detected views) and exits non-zero with a one-line reason on failure.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NoReturn

import numpy as np

from drivers.camera.detector import CameraCalibration
from drivers.extras import MissingExtra, lazy, require

if TYPE_CHECKING:
    import cv2
else:
    # the `opencv` extra; lazy so that the module (and `--help`) loads without it and
    # main() can say which extra is missing in one line instead of an import traceback
    cv2 = lazy("cv2")

MIN_VIEWS = 5


def _subpix_criteria() -> tuple[int, int, float]:
    return (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


@dataclass(frozen=True)
class CalibrationResult:
    calibration: CameraCalibration
    rms_px: float
    views_used: int
    views_total: int


def board_points(rows: int, cols: int, square_m: float) -> np.ndarray:
    """Inner-corner positions on the board plane, in the order OpenCV detects them."""
    pts = np.zeros((rows * cols, 3), np.float32)
    pts[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return pts


def find_corners(gray: np.ndarray, rows: int, cols: int) -> np.ndarray | None:
    """Sub-pixel inner corners of a (cols x rows) board, or ``None`` if not all are found."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags=flags)
    if not found:
        return None
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), _subpix_criteria())
    return np.asarray(corners, np.float32).reshape(-1, 1, 2)  # OpenCV 4 and 5 shapes differ


def _gray(img: np.ndarray) -> np.ndarray:
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def calibrate_images(
    images: Iterable[np.ndarray], rows: int, cols: int, square_m: float
) -> CalibrationResult:
    """Calibrate from views of the board (BGR or grey, all the same size).

    Raises ``ValueError`` when fewer than ``MIN_VIEWS`` views show the whole board.
    """
    obj = board_points(rows, cols, square_m)
    obj_pts, img_pts = [], []
    size: tuple[int, int] | None = None
    total = 0
    for img in images:
        total += 1
        gray = _gray(img)
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif (gray.shape[1], gray.shape[0]) != size:
            raise ValueError(f"images: sizes differ ({size} vs {gray.shape[::-1]})")
        corners = find_corners(gray, rows, cols)
        if corners is not None:
            obj_pts.append(obj)
            img_pts.append(corners)
    if size is None:
        raise ValueError("images: none given")
    if len(obj_pts) < MIN_VIEWS:
        raise ValueError(
            f"images: the {cols}x{rows} board was found in {len(obj_pts)} of {total} views; "
            f"need {MIN_VIEWS}"
        )
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    calib = CameraCalibration(K, dist.reshape(-1), size[0], size[1])
    return CalibrationResult(calib, float(rms), len(obj_pts), total)


def _camera_views(args: argparse.Namespace, out=print) -> list[np.ndarray]:
    """Grab views from a live camera: one every ``--interval`` s in which the board shows."""
    from drivers.camera.driver import open_v4l2  # needs OpenCV, as main() has checked

    cap = open_v4l2(args.camera, args.width, args.height, args.fps, args.fourcc)
    if not cap.isOpened():
        raise ValueError(f"camera: cannot open {args.camera}")
    views: list[np.ndarray] = []
    try:
        deadline = time.monotonic() + args.timeout
        last = 0.0
        while len(views) < args.frames and time.monotonic() < deadline:
            ok, frame = cap.read()
            if not ok:
                raise ValueError(f"camera: read failed on {args.camera}")
            if time.monotonic() - last < args.interval:
                continue
            if find_corners(_gray(frame), args.rows, args.cols) is not None:
                views.append(frame)
                last = time.monotonic()
                out(f"view {len(views)}/{args.frames}: move the board to a new pose/tilt")
                if args.save_dir:
                    cv2.imwrite(f"{args.save_dir}/calib_{len(views):03d}.png", frame)
    finally:
        cap.release()
    return views


class _OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line, exit 2 (as agent.core.cliargs.OneLineParser; drivers/
    import nothing of ours)."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _OneLineParser(prog="platoon-calibrate", description=__doc__.split("\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", help="glob or folder of board images (e.g. 'calib/*.png')")
    src.add_argument("--camera", help="V4L2 device, e.g. /dev/video0")
    p.add_argument("--rows", type=int, required=True, help="inner corners per column")
    p.add_argument("--cols", type=int, required=True, help="inner corners per row")
    p.add_argument("--square-m", type=float, required=True, help="square side in metres")
    p.add_argument("--out", required=True, help="calibration YAML to write")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--fourcc", default="MJPG")
    p.add_argument("--frames", type=int, default=25, help="views to collect (camera)")
    p.add_argument("--interval", type=float, default=1.0, help="s between views (camera)")
    p.add_argument("--timeout", type=float, default=180.0, help="give up after s (camera)")
    p.add_argument("--save-dir", default="", help="also save the used views here (camera)")
    return p


# flag -> (lowest, highest, what); nan and inf fail every range
_LIMITS = {
    "rows": (2, 100, "inner corners per column"),
    "cols": (2, 100, "inner corners per row"),
    "square_m": (1e-4, 10.0, "metres"),
    "width": (16, 16384, "pixels"),
    "height": (16, 16384, "pixels"),
    "fps": (0.1, 1000.0, "frames per second"),
    "frames": (1, 10_000, "views"),
    "interval": (0.0, 3600.0, "seconds"),
    "timeout": (0.1, 86_400.0, "seconds"),
}


def _bad_arg(args: argparse.Namespace) -> str:
    """The first flag out of its range, as one line ('' when all are fine)."""
    for name, (lo, hi, what) in _LIMITS.items():
        v = getattr(args, name)
        if not (math.isfinite(v) and lo <= v <= hi):
            return f"--{name.replace('_', '-')} {v}: must be in [{lo:g}, {hi:g}] ({what})"
    return ""


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.rows < 2 or args.cols < 2 or args.square_m <= 0:
        print("platoon-calibrate: need --rows, --cols >= 2 and --square-m > 0", file=sys.stderr)
        return 2
    bad = _bad_arg(args)
    if bad:
        print(f"platoon-calibrate: {bad}", file=sys.stderr)
        return 2
    try:
        require("cv2", "platoon-calibrate")
    except MissingExtra as exc:  # one line naming the `opencv` extra, not a traceback
        print(exc, file=sys.stderr)  # "platoon-calibrate needs cv2, ...: pip install ..."
        return 2
    from drivers.camera.driver import list_images  # needs OpenCV: imported once it is there

    try:
        if args.images:
            paths = list_images(args.images)
            if not paths:
                raise ValueError(f"images: nothing matches {args.images}")
            images = [img for img in (cv2.imread(p) for p in paths) if img is not None]
        else:
            images = _camera_views(args)
        result = calibrate_images(images, args.rows, args.cols, args.square_m)
    except ValueError as exc:
        print(f"platoon-calibrate: {exc}", file=sys.stderr)
        return 1
    c = result.calibration
    c.save(
        args.out,
        comment=f"platoon-calibrate: {args.cols}x{args.rows} inner corners, {args.square_m} m",
        calibration_time=time.strftime("%Y-%m-%d %H:%M:%S"),
        nr_of_frames=result.views_used,
        board_width=args.cols,
        board_height=args.rows,
        square_size=float(args.square_m),
        avg_reprojection_error=result.rms_px,
    )
    print(
        f"views used {result.views_used}/{result.views_total}, RMS reprojection error "
        f"{result.rms_px:.3f} px, fx={c.fx:.1f} fy={c.fy:.1f} cx={c.cx:.1f} cy={c.cy:.1f}, "
        f"dist={np.array2string(c.dist, precision=4)} -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
