"""Coloured-ball detection and ranging: where is the predecessor's ball?

Pipeline (docs/camera.md, design/protocols.md "USB webcam"): Gaussian blur, HSV
``inRange`` over one or more ranges (red wraps round hue 0, so it needs two; OpenCV
hue is 0-179), morphological open (drop specks) then close (fill highlights), outer
contours, largest first. Each candidate blob is checked for size, roundness and
contact with the image border, and the first that passes is ranged.

Ranging. The brief formula ``Z = f_x R / r_px`` is exact only for a ball on the
optical axis and treats ``Z`` as a depth: off-axis, a sphere images as an ellipse
stretched radially by ~1/cos(theta) (theta: angle of the ball from the axis), which
at the C270's +-24 deg half field of view would shorten ranges by up to 10 %.
So the blob outline is undistorted with ``cv2.undistortPoints`` into normalised
image coordinates and the silhouette cone is solved exactly: a sphere of radius R
whose centre lies at angle theta from the axis at distance D subtends a cone of
half-angle alpha = asin(R / D), whose section with the plane z = 1 is an ellipse
with (derivation in ``_solve_cone``)

    area      = pi cos(alpha) sin(alpha)^2 / (cos(alpha)^2 - sin(theta)^2)^(3/2)
    centre    = sin(theta) cos(theta) / (cos(alpha)^2 - sin(theta)^2)   (radially)
    axes a/b  = cos(alpha) / sqrt(cos(alpha)^2 - sin(theta)^2)

The area and centroid of the undistorted outline give alpha and theta, hence the
ball centre ``D (sin(theta) e, cos(theta))`` in the camera frame. On the axis this
reduces to ``Z = R / sin(alpha)`` with ``tan(alpha) = r_px / f``, i.e. the brief's
formula up to the factor cos(alpha) (0.5 % at 0.5 m for a 5 cm ball). The
measured axis ratio is compared with the ratio predicted for that theta, so
perspective stretch is never mistaken for a bad (occluded, merged) blob.

Frames. The camera optical frame is X right, Y down, Z forward; results are given
in the camera's body frame, x forward (= Z), y left (= -X), z up (= -Y), with the
bearing ``atan2(y, x)`` positive to the left, like the robot's frame. The camera is
assumed level (optical axis horizontal); ``range_m`` is the planar distance.

This module is pure (no threads, no device); ``drivers.camera.driver`` feeds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drivers.base import DriverConfigError
from drivers.extras import lazy

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy("cv2")  # OpenCV is the `opencv` extra; first use without it: one line

REJECT_TOO_SMALL = "too_small"
REJECT_TOO_ELONGATED = "too_elongated"
REJECT_LOW_FILL = "low_fill"
REJECT_TOUCHES_BORDER = "touches_border"
REJECT_BAD_GEOMETRY = "bad_geometry"

GREEN_HSV = [35, 80, 40, 85, 255, 255]
"""A saturated green ball under indoor light (hue 60 is pure green in OpenCV)."""
RED_HSV = [[0, 100, 50, 10, 255, 255], [170, 100, 50, 179, 255, 255]]
"""Red straddles hue 0/180, so it needs two ranges."""

_UNDISTORT_CRITERIA = (3, 30, 1e-4)  # cv2.TERM_CRITERIA_COUNT | EPS (1 | 2), 30 iterations


@dataclass
class BallDetectorConfig:
    """Colour and shape limits for the ball. Defaults: a 10 cm green ball.

    ``hsv_ranges``: list of ``[h_lo, s_lo, v_lo, h_hi, s_hi, v_hi]``, hue 0-179,
    inclusive bounds; a pixel matching any range is ball-coloured.
    ``max_elongation``: largest allowed ratio of (measured axis ratio) to (axis
    ratio perspective predicts at that bearing); a half-occluded ball scores 1.9.
    ``min_fill_ratio``: smallest allowed blob area / enclosing-circle area, after
    dividing out the predicted perspective stretch (a half disc scores 0.5).
    ``edge_bias_px``: how far outside the true edge the colour mask ends (pixels
    partly covered by the ball still pass the saturation threshold); subtracted
    from the blob radius. Synthetic images show ~0.3 px; measure yours with a ball
    at a known distance (docs/camera.md).
    ``max_candidates``: how many blobs to try, largest first. 1 by default: when
    every robot carries the same colour, the next blob after a rejected (occluded)
    predecessor ball is usually the robot two ahead, and tracking it would double
    the range without any sign of trouble. Raise it only with one ball per colour.
    """

    hsv_ranges: list[list[int]] = field(default_factory=lambda: [list(GREEN_HSV)])
    ball_radius_m: float = 0.05
    min_radius_px: float = 4.0
    max_elongation: float = 1.2
    min_fill_ratio: float = 0.75
    border_margin_px: int = 2
    edge_bias_px: float = 0.0
    max_candidates: int = 1
    blur_kernel_px: int = 5
    morph_kernel_px: int = 5

    def validate(self) -> None:
        self._check_hsv_ranges()
        self._check_shape_filters()

    def _check_hsv_ranges(self) -> None:
        if not isinstance(self.hsv_ranges, list) or not self.hsv_ranges:
            raise DriverConfigError(
                "hsv_ranges", "need at least one [h_lo,s_lo,v_lo,h_hi,s_hi,v_hi]"
            )
        for i, rng in enumerate(self.hsv_ranges):
            if not isinstance(rng, list | tuple) or len(rng) != 6:
                raise DriverConfigError(f"hsv_ranges[{i}]", f"need 6 numbers, got {rng!r}")
            h_lo, s_lo, v_lo, h_hi, s_hi, v_hi = rng
            if not (0 <= h_lo <= h_hi <= 179):
                raise DriverConfigError(f"hsv_ranges[{i}]", "hue must satisfy 0 <= lo <= hi <= 179")
            if not (0 <= s_lo <= s_hi <= 255 and 0 <= v_lo <= v_hi <= 255):
                raise DriverConfigError(
                    f"hsv_ranges[{i}]", "S and V must satisfy 0 <= lo <= hi <= 255"
                )

    def _check_shape_filters(self) -> None:
        """Ball size, blob shape limits and the image filters' kernels."""
        if not (self.ball_radius_m > 0 and math.isfinite(self.ball_radius_m)):
            raise DriverConfigError("ball_radius_m", "must be a positive number of metres")
        if not self.min_radius_px >= 1.0:
            raise DriverConfigError("min_radius_px", "must be >= 1")
        if not self.max_elongation >= 1.0:
            raise DriverConfigError("max_elongation", "must be >= 1")
        if not (0.0 <= self.min_fill_ratio < 1.0):
            raise DriverConfigError("min_fill_ratio", "must be in [0, 1)")
        if not (-2.0 <= self.edge_bias_px <= 2.0):
            raise DriverConfigError("edge_bias_px", "must be within [-2, 2] pixels")
        if not (1 <= self.max_candidates <= 20):
            raise DriverConfigError("max_candidates", "must be in [1, 20]")
        if self.border_margin_px < 0:
            raise DriverConfigError("border_margin_px", "must be >= 0")
        for name in ("blur_kernel_px", "morph_kernel_px"):
            k = getattr(self, name)
            if k < 0 or (k > 1 and k % 2 == 0):
                raise DriverConfigError(name, "must be 0/1 (off) or an odd number of pixels")


@dataclass
class CameraCalibration:
    """Pinhole intrinsics and OpenCV distortion at one capture resolution.

    ``K`` 3x3, ``dist`` (k1, k2, p1, p2[, k3...]) as a flat float64 array. The file
    format is OpenCV's (``cv2.FileStorage`` YAML with ``camera_matrix``,
    ``distortion_coefficients``, ``image_width``, ``image_height``), as written by
    OpenCV's calibration sample and by ``platoon-calibrate``.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        self.width = int(self.width)
        self.height = int(self.height)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    def validate(self) -> None:
        if not np.all(np.isfinite(self.K)) or not np.all(np.isfinite(self.dist)):
            raise DriverConfigError("camera_matrix", "contains non-finite values")
        if self.fx <= 0 or self.fy <= 0:
            raise DriverConfigError("camera_matrix", "focal lengths must be positive")
        if self.dist.size not in (0, 4, 5, 8, 12, 14):
            raise DriverConfigError("distortion_coefficients", "need 0, 4, 5, 8, 12 or 14 values")
        if self.width <= 0 or self.height <= 0:
            raise DriverConfigError("image_width", "image size must be positive")

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        """Read an OpenCV calibration YAML (also accepts ROS-style ``{rows, cols, data}``)."""
        path = Path(path)
        if not path.is_file():
            raise DriverConfigError("calibration_file", f"{path} does not exist")
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            if not fs.isOpened():
                raise DriverConfigError("calibration_file", f"OpenCV cannot parse {path}")
            K = _read_matrix(fs.getNode("camera_matrix"))
            dist = _read_matrix(fs.getNode("distortion_coefficients"))
            w_node, h_node = fs.getNode("image_width"), fs.getNode("image_height")
            if K is None or w_node.empty() or h_node.empty():
                raise DriverConfigError(
                    "calibration_file", f"{path} lacks camera_matrix/image_width/image_height"
                )
            width, height = int(w_node.real()), int(h_node.real())
            calib = cls(K, np.zeros(0) if dist is None else dist, width, height)
        finally:
            fs.release()
        calib.validate()
        return calib

    def save(self, path: str | Path, comment: str = "", **extra: float | int | str) -> None:
        """Write the same YAML :meth:`load` reads; ``extra`` adds scalar fields (rms, ...)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        try:
            if comment:
                for line in comment.splitlines():
                    fs.writeComment(line)
            fs.write("image_width", self.width)
            fs.write("image_height", self.height)
            fs.write("camera_matrix", self.K)
            fs.write("distortion_coefficients", self.dist.reshape(1, -1))
            for key, value in extra.items():
                fs.write(key, value)
        finally:
            fs.release()

    def scaled(self, width: int, height: int) -> CameraCalibration:
        """The same lens at another resolution of the *same field of view* (binning/scaling).

        Not valid for modes that crop the sensor (a C270's 1280x720 is a crop of
        its 1280x960 sensor): calibrate each mode you use.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        return CameraCalibration(K, self.dist.copy(), width, height)


def _read_matrix(node: cv2.FileNode) -> np.ndarray | None:
    if node.empty():
        return None
    if node.isMap() and node.getNode("dt").empty():  # ROS camera_info style: rows/cols/data
        data = node.getNode("data")
        if data.empty() or not data.isSeq():
            return None
        return np.array([data.at(i).real() for i in range(data.size())], dtype=np.float64)
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())], dtype=np.float64)
    try:
        mat = node.mat()
    except cv2.error:
        return None
    return None if mat is None else np.asarray(mat, dtype=np.float64)


@dataclass(frozen=True)
class BallObservation:
    """One candidate ball. Geometry is meaningful only when ``accepted``.

    ``u_px, v_px``: blob centroid in the raw (distorted) image; ``radius_px``:
    equivalent radius sqrt(area / pi). ``x_m, y_m, z_m``: ball centre in the camera
    body frame (x forward along the optical axis = the depth Z, y left, z up);
    ``range_m`` planar distance hypot(x, y); ``distance_m`` 3-D distance;
    ``bearing_rad`` atan2(y, x), left positive. ``confidence`` in (0, 1] when
    accepted, 0.0 when rejected; ``rejection`` is "" or one of the ``REJECT_*``.
    """

    u_px: float
    v_px: float
    radius_px: float
    x_m: float
    y_m: float
    z_m: float
    range_m: float
    distance_m: float
    bearing_rad: float
    confidence: float
    rejection: str = ""
    elongation: float = float("nan")
    fill_ratio: float = float("nan")

    @property
    def accepted(self) -> bool:
        return not self.rejection

    @property
    def depth_m(self) -> float:
        return self.x_m


def colour_mask(image_bgr: np.ndarray, cfg: BallDetectorConfig) -> np.ndarray:
    """Binary mask (uint8 0/255) of ball-coloured pixels after blur and open/close."""
    img = image_bgr
    if cfg.blur_kernel_px > 1:
        img = cv2.GaussianBlur(img, (cfg.blur_kernel_px, cfg.blur_kernel_px), 0)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    mask = None
    for rng in cfg.hsv_ranges:
        lo = np.array(rng[:3], dtype=np.uint8)
        hi = np.array(rng[3:], dtype=np.uint8)
        m = cv2.inRange(hsv, lo, hi)
        mask = m if mask is None else cv2.bitwise_or(mask, m)
    if mask is None:  # no ranges (validate() refuses that): nothing is the ball's colour
        mask = np.zeros(hsv.shape[:2], dtype=np.uint8)
    if cfg.morph_kernel_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.morph_kernel_px,) * 2)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
    return mask


def detect_ball(
    image_bgr: np.ndarray, cfg: BallDetectorConfig, calib: CameraCalibration
) -> BallObservation | None:
    """Find and range the ball; ``None`` when nothing ball-coloured is in view.

    Up to ``cfg.max_candidates`` blobs are tried, largest first; the first that
    passes every check is returned. If none passes, the largest is returned with
    its ``rejection`` reason, so callers can count and report why.
    """
    if image_bgr is None or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        raise ValueError("image_bgr: need an HxWx3 BGR image")
    h, w = image_bgr.shape[:2]
    if (w, h) != (calib.width, calib.height):
        raise ValueError(
            f"image_bgr: frame is {w}x{h} but the calibration is for {calib.width}x{calib.height}"
        )
    contours = _candidates(image_bgr, cfg)
    if not contours:
        return None
    first: BallObservation | None = None
    for contour in contours:
        obs = _evaluate(contour, (w, h), cfg, calib)
        if obs.accepted:
            return obs
        if first is None:
            first = obs
    return first


COARSE_MIN_WIDTH = 960
"""Frames this wide are searched at half resolution first (a 720p frame costs
about a third), then each candidate is segmented at full resolution inside
its region, so the geometry the range comes from is the full-resolution one."""


def _largest(mask: np.ndarray, n: int) -> list[np.ndarray]:
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return sorted(contours, key=cv2.contourArea, reverse=True)[:n]


def _candidates(image_bgr: np.ndarray, cfg: BallDetectorConfig) -> list[np.ndarray]:
    """Up to ``max_candidates`` ball-coloured blobs, largest first, as
    full-resolution contours in image coordinates."""
    h, w = image_bgr.shape[:2]
    if w < COARSE_MIN_WIDTH:
        return _largest(colour_mask(image_bgr, cfg), cfg.max_candidates)
    small = cv2.resize(image_bgr, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    # a light pass: a 3 px opening keeps blobs down to ~3 px radius at full size
    coarse = replace(
        cfg, blur_kernel_px=min(cfg.blur_kernel_px, 3), morph_kernel_px=min(cfg.morph_kernel_px, 3)
    )
    out = []
    pad = 2 * max(cfg.blur_kernel_px, cfg.morph_kernel_px, 3) + 8
    for c in _largest(colour_mask(small, coarse), cfg.max_candidates):
        x, y, bw, bh = cv2.boundingRect(c)
        x0, y0 = max(0, 2 * x - pad), max(0, 2 * y - pad)
        x1, y1 = min(w, 2 * (x + bw) + pad), min(h, 2 * (y + bh) + pad)
        roi = _largest(colour_mask(image_bgr[y0:y1, x0:x1], cfg), 1)
        if roi:
            out.append(roi[0] + np.array([[[x0, y0]]], dtype=roi[0].dtype))
    return sorted(out, key=cv2.contourArea, reverse=True)


def _filled_area(contour: np.ndarray) -> tuple[float, np.ndarray]:
    """Pixel count of the contour's filled region (holes from highlights filled)."""
    x, y, bw, bh = cv2.boundingRect(contour)
    roi = np.zeros((bh, bw), dtype=np.uint8)
    cv2.drawContours(roi, [contour - np.array([x, y])], -1, 255, thickness=cv2.FILLED)
    return float(cv2.countNonZero(roi)), roi


def _polygon_moments(pts: np.ndarray) -> tuple[float, float, float, np.ndarray]:
    """Area, centroid and central second-moment matrix of a closed polygon (Green)."""
    x, y = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-18:
        return 0.0, float("nan"), float("nan"), np.full((2, 2), np.nan)
    cx = ((x + x1) * cross).sum() / (6.0 * area)
    cy = ((y + y1) * cross).sum() / (6.0 * area)
    ixx = ((x * x + x * x1 + x1 * x1) * cross).sum() / (12.0 * area)
    iyy = ((y * y + y * y1 + y1 * y1) * cross).sum() / (12.0 * area)
    ixy = ((x * y1 + 2 * x * y + 2 * x1 * y1 + x1 * y) * cross).sum() / (24.0 * area)
    cov = np.array([[ixx - cx * cx, ixy - cx * cy], [ixy - cx * cy, iyy - cy * cy]])
    return float(abs(area)), float(cx), float(cy), cov


def _solve_cone(area_n: float, rho_n: float) -> tuple[float, float]:
    """Cone half-angle alpha and axis angle theta from the silhouette in the z=1 plane.

    Cone of half-angle alpha about d = (sin t, 0, cos t); a point (x, y, 1) is on it
    when (x sin t + cos t)^2 = (x^2 + y^2 + 1) cos^2 a. With A = cos^2 a - sin^2 t
    this is the ellipse A (x - x0)^2 + cos^2 a y^2 = cos^2 a sin^2 a / A, centred at
    x0 = sin t cos t / A with semi-axes sin a cos a / A (radial) and sin a / sqrt(A),
    so area = pi cos a sin^2 a / A^1.5. Given alpha, x0 fixes t through the
    quadratic x0 sin^2 a tan^2 t + tan t - x0 cos^2 a = 0. ``area_n`` is increasing
    in alpha at fixed x0, so bisection on alpha is safe.
    """

    def theta_of(alpha: float) -> float:
        ca, sa = math.cos(alpha), math.sin(alpha)
        q = 2.0 * rho_n * ca * ca / (1.0 + math.sqrt(1.0 + (2.0 * rho_n * sa * ca) ** 2))
        return math.atan(q)

    def area_of(alpha: float) -> float:
        t = theta_of(alpha)
        ca, sa = math.cos(alpha), math.sin(alpha)
        big_a = ca * ca - math.sin(t) ** 2
        if big_a <= 1e-12:
            return math.inf
        return math.pi * ca * sa * sa / big_a**1.5

    lo, hi = 0.0, math.pi / 2 - 1e-6
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if area_of(mid) < area_n:
            lo = mid
        else:
            hi = mid
    alpha = 0.5 * (lo + hi)
    return alpha, theta_of(alpha)


def _centroid(contour: np.ndarray) -> tuple[float, float]:
    """The contour's centroid in pixels (its vertices' mean if it has no area)."""
    m = cv2.moments(contour)
    if m["m00"] > 0:
        return m["m10"] / m["m00"], m["m01"] / m["m00"]
    return float(contour[:, 0, 0].mean()), float(contour[:, 0, 1].mean())


def _evaluate(
    contour: np.ndarray, size: tuple[int, int], cfg: BallDetectorConfig, calib: CameraCalibration
) -> BallObservation:
    w, h = size
    filled, _ = _filled_area(contour)
    r_eq = math.sqrt(filled / math.pi)
    u, v = _centroid(contour)

    def rejected(reason: str, **kw: float) -> BallObservation:
        nan = float("nan")
        fields = dict(x_m=nan, y_m=nan, z_m=nan, range_m=nan, distance_m=nan, bearing_rad=nan)
        fields.update(kw)
        return BallObservation(u, v, r_eq, confidence=0.0, rejection=reason, **fields)

    bx, by, bw, bh = cv2.boundingRect(contour)
    mgn = cfg.border_margin_px
    if bx <= mgn or by <= mgn or bx + bw >= w - mgn or by + bh >= h - mgn:
        return rejected(REJECT_TOUCHES_BORDER)
    if r_eq < cfg.min_radius_px or len(contour) < 5:
        return rejected(REJECT_TOO_SMALL)

    # Boundary pixel centres lie ~half a pixel inside the true edge: scale the
    # outline about its centroid until its area equals the filled pixel count.
    pts = contour[:, 0, :].astype(np.float64)
    poly_area = abs(cv2.contourArea(contour))
    if poly_area < 1.0:
        return rejected(REJECT_TOO_SMALL)
    # ``edge_bias_px`` then moves the edge in by the mask's known outward bias.
    centre = pts.mean(axis=0)
    scale = math.sqrt(filled / poly_area) * max(r_eq - cfg.edge_bias_px, 0.5) / r_eq
    pts = centre + scale * (pts - centre)
    norm = cv2.undistortPoints(
        pts.reshape(-1, 1, 2), calib.K, calib.dist, criteria=_UNDISTORT_CRITERIA
    ).reshape(-1, 2)
    area_n, xc, yc, cov = _polygon_moments(norm)
    if not (area_n > 0 and np.all(np.isfinite(cov))):
        return rejected(REJECT_BAD_GEOMETRY)
    rho = math.hypot(xc, yc)
    alpha, theta = _solve_cone(area_n, rho)
    ca, st = math.cos(alpha), math.sin(theta)
    big_a = ca * ca - st * st
    if not (0.0 < alpha < math.pi / 2 and big_a > 0):
        return rejected(REJECT_BAD_GEOMETRY)

    lam = np.linalg.eigvalsh(cov)  # ascending
    measured_ratio = math.sqrt(max(lam[1], 0.0) / lam[0]) if lam[0] > 0 else math.inf
    predicted_ratio = ca / math.sqrt(big_a)
    elongation = measured_ratio / predicted_ratio
    _, r_enc = cv2.minEnclosingCircle(contour)
    fill = filled / (math.pi * (r_enc + 0.5) ** 2) * predicted_ratio

    dist = cfg.ball_radius_m / math.sin(alpha)
    ex, ey = (xc / rho, yc / rho) if rho > 1e-12 else (0.0, 0.0)
    X = dist * math.sin(theta) * ex
    Y = dist * math.sin(theta) * ey
    Z = dist * math.cos(theta)
    x_fwd, y_left, z_up = Z, -X, -Y
    geom = dict(
        x_m=x_fwd,
        y_m=y_left,
        z_m=z_up,
        range_m=math.hypot(x_fwd, y_left),
        distance_m=dist,
        bearing_rad=math.atan2(y_left, x_fwd),
        elongation=elongation,
        fill_ratio=fill,
    )
    if not all(math.isfinite(val) for val in geom.values()):
        return rejected(REJECT_BAD_GEOMETRY)
    if elongation > cfg.max_elongation:
        return rejected(REJECT_TOO_ELONGATED, **geom)
    if fill < cfg.min_fill_ratio:
        return rejected(REJECT_LOW_FILL, **geom)

    # Confidence: small blobs range coarsely (quantisation ~ 0.3 px / r), and
    # shape defects (occlusion, merging) bias the range; both lower it.
    size_score = min(1.0, r_eq / (3.0 * cfg.min_radius_px))
    shape_score = min(1.0, fill) / max(1.0, elongation)
    confidence = float(min(1.0, max(1e-3, size_score * shape_score)))
    return BallObservation(
        u,
        v,
        r_eq,
        x_m=geom["x_m"],
        y_m=geom["y_m"],
        z_m=geom["z_m"],
        range_m=geom["range_m"],
        distance_m=geom["distance_m"],
        bearing_rad=geom["bearing_rad"],
        confidence=confidence,
        elongation=geom["elongation"],
        fill_ratio=geom["fill_ratio"],
    )
