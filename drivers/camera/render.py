"""Synthetic camera views: coloured balls (and chessboards) seen through a calibrated lens.

Why: the detector is tested, and run inside the simulator, on images whose truth
is known exactly. Rendering is done per pixel by ray casting, so perspective and
lens distortion are exact rather than approximated by drawing circles: each pixel
gets its undistorted ray from ``cv2.undistortPoints`` (cached per calibration),
and a ball covers the pixel where that ray falls inside the ball's tangent cone.
Edges are anti-aliased by a linearised signed distance (coverage = 0.5 + distance
in pixels, clipped), which is what a real lens and sensor blur look like to a
threshold.

Body frame (as everywhere in ``drivers``): x forward, y left, z up, metres, with
the camera at the origin looking along +x, level. Optical frame: X = -y, Y = -z,
Z = x.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from drivers.camera.detector import CameraCalibration
from drivers.extras import lazy

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy("cv2")  # OpenCV is the `opencv` extra; first use without it: one line

Ball = tuple[float, float, float, float, tuple[int, int, int]]
"""(x_fwd, y_left, z_up, radius_m, (b, g, r))"""
Occluder = tuple[int, int, int, int, tuple[int, int, int]]
"""(u0, v0, u1, v1, (b, g, r)): a pixel rectangle drawn in front of everything."""

GREEN_BGR = (40, 190, 30)
RED_BGR = (30, 30, 200)
BLUE_BGR = (200, 90, 20)
ORANGE_BGR = (0, 130, 250)

_LIGHT = np.array([0.35, -0.75, -0.55]) / np.linalg.norm([0.35, -0.75, -0.55])
"""Towards the light, optical frame: up, a little right, behind the camera."""


def _calib_key(calib: CameraCalibration) -> tuple:
    return (tuple(calib.K.ravel()), tuple(calib.dist.ravel()), calib.width, calib.height)


@lru_cache(maxsize=8)
def _ray_map_cached(key: tuple) -> tuple[np.ndarray, np.ndarray]:
    kvals, dvals, w, h = key
    K = np.array(kvals).reshape(3, 3)
    dist = np.array(dvals)
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    if dist.size == 0 or not np.any(dist):
        xn = (uu - K[0, 2]) / K[0, 0]
        yn = (vv - K[1, 2]) / K[1, 1]
    else:
        pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-4)
        n = cv2.undistortPoints(pts, K, dist, criteria=crit).reshape(h, w, 2)
        xn, yn = n[..., 0], n[..., 1]
    xn.setflags(write=False)
    yn.setflags(write=False)
    return xn, yn


def ray_map(calib: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates (x/z, y/z) of every pixel centre, HxW each."""
    return _ray_map_cached(_calib_key(calib))


def project_point(calib: CameraCalibration, x_fwd: float, y_left: float, z_up: float):
    """Pixel (u, v) of a body-frame point, through the lens model (distortion included)."""
    obj = np.array([[[-y_left, -z_up, x_fwd]]], dtype=np.float64)
    img, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), calib.K, calib.dist)
    return float(img[0, 0, 0]), float(img[0, 0, 1])


def make_background(
    calib: CameraCalibration,
    rng: np.random.Generator | None = None,
    clutter: int = 0,
    clutter_max_saturation: int = 60,
) -> np.ndarray:
    """A wall-and-floor backdrop with ``clutter`` random desaturated boxes and bars.

    Clutter is kept below ``clutter_max_saturation`` (HSV S) so it never matches a
    saturated ball colour: furniture, doors, cables. Saturated distractors are
    rendered as balls or occluders of another colour instead.
    """
    w, h = calib.width, calib.height
    img = np.empty((h, w, 3), dtype=np.uint8)
    horizon = int(h * 0.55)
    col = np.linspace(0.0, 1.0, h)[:, None]
    wall = np.array([175, 178, 170]) - 25 * col[:horizon]
    floor = np.array([105, 115, 125]) + 20 * col[horizon:]
    img[:horizon] = wall[:, None, :].astype(np.uint8)
    img[horizon:] = floor[:, None, :].astype(np.uint8)
    if clutter and rng is not None:
        for _ in range(clutter):
            hue = int(rng.integers(0, 180))
            sat = int(rng.integers(0, clutter_max_saturation + 1))
            val = int(rng.integers(40, 240))
            bgr = cv2.cvtColor(np.array([[[hue, sat, val]]], dtype=np.uint8), cv2.COLOR_HSV2BGR)[
                0, 0
            ]
            colour = tuple(int(c) for c in bgr)
            x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
            if rng.random() < 0.7:
                x1 = x0 + int(rng.integers(w // 20, w // 3))
                y1 = y0 + int(rng.integers(h // 20, h // 3))
                cv2.rectangle(img, (x0, y0), (x1, y1), colour, thickness=-1)
            else:
                x1, y1 = int(rng.integers(0, w)), int(rng.integers(0, h))
                cv2.line(img, (x0, y0), (x1, y1), colour, int(rng.integers(1, 6)), cv2.LINE_AA)
    return img


def _ball_bbox(calib: CameraCalibration, c_opt: np.ndarray, radius: float):
    """Pixel box bounding the ball's silhouette: project points on the sphere."""
    k = 48
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    d = c_opt / np.linalg.norm(c_opt)
    e1 = np.cross(d, [0.0, 1.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(d, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    ring = c_opt + radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    ring_near = (
        c_opt - radius * 0.5 * d + radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    )
    pts = np.concatenate([ring, ring_near])
    pts = pts[pts[:, 2] > 1e-3]
    if len(pts) == 0:
        return None
    img, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), calib.K, calib.dist)
    img = img.reshape(-1, 2)
    lo = np.floor(img.min(axis=0)) - 3
    hi = np.ceil(img.max(axis=0)) + 3
    span = hi - lo
    lo -= 0.1 * span  # distortion can bend the silhouette past the projected ring
    hi += 0.1 * span
    u0, v0 = int(max(lo[0], 0)), int(max(lo[1], 0))
    u1, v1 = int(min(hi[0], calib.width)), int(min(hi[1], calib.height))
    if u1 <= u0 or v1 <= v0:
        return None
    return u0, v0, u1, v1


def _draw_ball(img: np.ndarray, calib: CameraCalibration, ball: Ball, specular: float) -> None:
    x, y, z, radius, bgr = ball
    c_opt = np.array([-y, -z, x], dtype=np.float64)
    dist = float(np.linalg.norm(c_opt))
    if x <= radius or dist <= radius * 1.0001:
        return  # behind or around the camera: not visible
    box = _ball_bbox(calib, c_opt, radius)
    if box is None:
        return
    u0, v0, u1, v1 = box
    # np.gradient needs two pixels a side: a silhouette clipped to a one-pixel
    # stripe at the image's edge widens inwards (the extra pixel's coverage
    # comes out of the same formula, so nothing is drawn that is not there).
    if u1 - u0 < 2:
        u0 = max(0, min(u0, calib.width - 2))
        u1 = u0 + 2
    if v1 - v0 < 2:
        v0 = max(0, min(v0, calib.height - 2))
        v1 = v0 + 2
    xn_full, yn_full = ray_map(calib)
    xn = xn_full[v0:v1, u0:u1]
    yn = yn_full[v0:v1, u0:u1]
    norm = np.sqrt(xn * xn + yn * yn + 1.0)
    rx, ry, rz = xn / norm, yn / norm, 1.0 / norm
    d = c_opt / dist
    cos_g = np.clip(rx * d[0] + ry * d[1] + rz * d[2], -1.0, 1.0)
    gamma = np.arccos(cos_g)
    alpha = math.asin(radius / dist)
    # Signed distance to the silhouette in pixels via the local angular pitch.
    gy, gx = np.gradient(gamma)
    pitch = np.maximum(np.hypot(gx, gy), 1e-9)
    coverage = np.clip(0.5 + (alpha - gamma) / pitch, 0.0, 1.0)
    if not np.any(coverage > 0):
        return
    # Lambert shading from the surface normal where the ray meets the sphere.
    tc = cos_g * dist
    disc = np.maximum(radius * radius - (dist * dist - tc * tc), 0.0)
    t = tc - np.sqrt(disc)
    nx = (t * rx - c_opt[0]) / radius
    ny = (t * ry - c_opt[1]) / radius
    nz = (t * rz - c_opt[2]) / radius
    lam = np.clip(nx * _LIGHT[0] + ny * _LIGHT[1] + nz * _LIGHT[2], 0.0, 1.0)
    shade = 0.6 + 0.4 * lam
    colour = shade[..., None] * np.asarray(bgr, dtype=np.float64)[None, None, :]
    if specular > 0:
        # Blinn highlight: half-vector between light and view (-ray) directions.
        hx, hy, hz = _LIGHT[0] - rx, _LIGHT[1] - ry, _LIGHT[2] - rz
        hn = np.sqrt(hx * hx + hy * hy + hz * hz)
        spec = np.clip((nx * hx + ny * hy + nz * hz) / hn, 0.0, 1.0) ** 60
        colour = colour + specular * 255.0 * spec[..., None]
    patch = img[v0:v1, u0:u1].astype(np.float64)
    cov = coverage[..., None]
    img[v0:v1, u0:u1] = np.clip(cov * colour + (1.0 - cov) * patch, 0, 255).astype(np.uint8)


def render_ball_view(
    calib: CameraCalibration,
    balls: Sequence[Ball],
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    *,
    background: np.ndarray | None = None,
    clutter: int = 0,
    occluders: Sequence[Occluder] = (),
    specular: float = 0.0,
) -> np.ndarray:
    """Render the camera's view of ``balls`` (body-frame centres) as a BGR uint8 image.

    Balls are drawn far to near (painter's order), then ``occluders``, then
    Gaussian sensor noise of ``noise_std`` grey levels per channel.
    """
    if background is None:
        img = make_background(calib, rng, clutter)
    else:
        if background.shape != (calib.height, calib.width, 3):
            raise ValueError("background: must match the calibration's image size")
        img = background.copy()
    order = sorted(balls, key=lambda b: -(b[0] ** 2 + b[1] ** 2 + b[2] ** 2))
    for ball in order:
        _draw_ball(img, calib, ball, specular)
    for u0, v0, u1, v1, bgr in occluders:
        cv2.rectangle(img, (int(u0), int(v0)), (int(u1) - 1, int(v1) - 1), bgr, thickness=-1)
    if noise_std > 0:
        if rng is None:
            rng = np.random.default_rng()
        h, w = img.shape[:2]
        bank = _noise_bank(h, w)
        dy = int(rng.integers(0, bank.shape[0] - h + 1))
        dx = int(rng.integers(0, bank.shape[1] - w + 1))
        noisy = img.astype(np.float32)
        cv2.scaleAdd(bank[dy : dy + h, dx : dx + w], float(noise_std), noisy, dst=noisy)
        img = np.clip(noisy, 0, 255, out=noisy).astype(np.uint8)
    return img


@lru_cache(maxsize=4)
def _noise_bank(h: int, w: int) -> np.ndarray:
    """Unit Gaussian noise somewhat larger than the image; each frame adds a random window.

    Drawing fresh normals for every pixel costs ~15 ms a VGA frame (45 ms at 720p),
    too much for a simulator rendering several followers; a random window of a
    fixed bank is statistically the same per frame and ~5x cheaper.
    """
    gen = np.random.default_rng(0x5EED)
    bank = gen.standard_normal((h + 131, w + 157, 3), dtype=np.float32)
    bank.setflags(write=False)
    return bank


def render_chessboard(
    calib: CameraCalibration,
    rows: int,
    cols: int,
    square_m: float,
    rvec: np.ndarray,
    tvec: np.ndarray,
    supersample: int = 3,
) -> np.ndarray:
    """Grey image of a chessboard with ``rows`` x ``cols`` *inner* corners.

    Board frame as ``cv2.calibrateCamera`` expects: corner (i, j) at
    (j * square, i * square, 0); a one-square white margin surrounds the
    (rows + 1) x (cols + 1) squares. ``rvec, tvec`` map board to optical frame.
    Each pixel's ray is intersected with the board plane; ``supersample``^2
    sub-pixel samples (from the local Jacobian of board coordinates) anti-alias it.
    """
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))
    t = np.asarray(tvec, dtype=np.float64).reshape(3)
    xn, yn = ray_map(calib)
    # Ray s*(xn, yn, 1) hits the plane n.(p - t) = 0, n = third column of R.
    n = R[:, 2]
    denom = n[0] * xn + n[1] * yn + n[2]
    s = (n @ t) / np.where(np.abs(denom) < 1e-12, np.nan, denom)
    px, py, pz = s * xn - t[0], s * yn - t[1], s - t[2]
    bx = R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz  # board coords = R^T (p - t)
    by = R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz
    valid = np.isfinite(s) & (s > 0)
    bx = np.where(valid, bx, -1e3)
    by = np.where(valid, by, -1e3)
    dbx_dv, dbx_du = np.gradient(bx)
    dby_dv, dby_du = np.gradient(by)
    acc = np.zeros(bx.shape, dtype=np.float64)
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    for du in offs:
        for dv in offs:
            sx = (bx + du * dbx_du + dv * dbx_dv) / square_m + 1.0  # +1: margin square
            sy = (by + du * dby_du + dv * dby_dv) / square_m + 1.0
            ix, iy = np.floor(sx), np.floor(sy)
            inside = (ix >= 0) & (ix <= cols) & (iy >= 0) & (iy <= rows)
            margin = (sx >= -1) & (sx < cols + 2) & (sy >= -1) & (sy < rows + 2)
            black = inside & (((ix + iy) % 2) == 0)
            val = np.where(black, 20.0, np.where(margin, 235.0, 128.0))
            acc += val
    img = (acc / supersample**2).astype(np.uint8)
    img[~valid] = 128
    return img
