"""Synthetic LiDAR scans and camera detections of the predecessor, for M robots at once.

Frames follow ``drivers/base.py``: body frame x forward, y to the left, angles
counter-clockwise; sensors sit at the robot centre (the paper's camera is "fixed at the
robot's center", Sec. 3).

Camera model (paper Sec. 3): the predecessor ``R_{i-1}`` is visible to ``R_i`` iff
1. it lies in the field of view ``F_i``, a sector of half-angle ``beta_con`` and radius
   ``d_con`` (strict inequalities, as in (5): ``d < d_con``, ``|beta| < beta_con``), and
2. the line of sight ``L_i`` (the segment between the two centres) is not interrupted by an
   obstacle: ``World.segment_clearance > 0``.
The sim adds what a real ball tracker does on top: polar noise on (range, bearing), random
dropouts and, optionally, occlusion by the other robots.

Determinism: every random draw comes from the caller's ``numpy.random.Generator`` with
shapes fixed by the configuration and M (never by what was hit), so a run is reproducible
from (scenario, seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.world import fastgeom_jit, fastpath
from sim_bridge.world.fastpath import rows
from sim_bridge.world.world import World, point_segment_sq


def _check_nonneg(value: object, name: str) -> float:
    """``value`` itself, once it is a finite number >= 0."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise ValueError(f"{name}: must be a number")
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
    return value


def _check_positive(value: object, name: str) -> None:
    _check_nonneg(value, name)
    if value == 0:
        raise ValueError(f"{name}: must be > 0")


def _check_prob(value: object, name: str) -> None:
    if _check_nonneg(value, name) > 1:
        raise ValueError(f"{name}: must be a probability in [0, 1], got {value!r}")


@dataclass
class LidarConfig:
    """A 2D scanning range finder, beams evenly spaced over a full turn starting at -pi."""

    beams: int = 360
    max_range: float = 8.0
    range_noise_std: float = 0.01
    rate_hz: float = 10.0
    spurious_prob: float = 0.0
    """Per beam, chance of a ghost echo (dust, reflections) at a uniform range in [0, max)."""

    def validate(self) -> None:
        if not isinstance(self.beams, int) or isinstance(self.beams, bool) or self.beams < 1:
            raise ValueError(f"beams: must be an integer >= 1, got {self.beams!r}")
        _check_positive(self.max_range, "max_range")
        _check_nonneg(self.range_noise_std, "range_noise_std")
        _check_positive(self.rate_hz, "rate_hz")
        _check_prob(self.spurious_prob, "spurious_prob")


@dataclass
class CameraConfig:
    """Imperfections of the predecessor detector on top of the paper's visibility rules."""

    range_noise_std: float = 0.0
    bearing_noise_std: float = 0.0
    dropout_prob: float = 0.0
    robots_occlude: bool = False
    """If true, other robots' discs block the line of sight too (the paper ignores this)."""

    def validate(self) -> None:
        _check_nonneg(self.range_noise_std, "range_noise_std")
        _check_nonneg(self.bearing_noise_std, "bearing_noise_std")
        _check_prob(self.dropout_prob, "dropout_prob")
        if not isinstance(self.robots_occlude, bool):
            raise ValueError("robots_occlude: must be true or false")


def beam_angles(cfg: LidarConfig) -> np.ndarray:
    """(K,) body-frame beam angles: ``-pi + 2 pi k / K``."""
    return -np.pi + 2.0 * np.pi * np.arange(cfg.beams) / cfg.beams


_BEAMS: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
"""Per beam count: the beam angles and numpy's cos and sin of them, read-only.
Why: a run scans with one LiDAR config thousands of times, and these are the
same values each time (the same calls on the same array: the same bits)."""


def _beams(cfg: LidarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(body angles, cos, sin) of :func:`beam_angles`, made once per beam count."""
    held = _BEAMS.get(cfg.beams)
    if held is None:
        body = beam_angles(cfg)
        held = (body, np.cos(body), np.sin(body))
        for a in held:
            a.flags.writeable = False
        _BEAMS[cfg.beams] = held
    return held


def _as_poses(poses: np.ndarray, name: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (M, 3), got {poses.shape}")
    return poses


def simulate_scan(
    world: World,
    poses: np.ndarray,
    radii: np.ndarray,
    cfg: LidarConfig,
    rng: np.random.Generator,
) -> list[np.ndarray]:
    """One scan per robot: (K_i, 2) obstacle points in that robot's body frame.

    The other robots are visible as discs of their radii (each robot's own disc is
    excluded). Beams without an echo within ``max_range`` are omitted, as are echoes that
    noise pushes beyond it. Noise is Gaussian on the range (clipped at 0).
    """
    poses = _as_poses(poses, "poses")
    m = len(poses)
    radii = rows(radii, m)
    body, cos, sin = _beams(cfg)
    world_angles = poses[:, 2:3] + body[None, :]  # (M, K)
    discs = np.column_stack([poses[:, 0], poses[:, 1], radii])
    ranges = world.raycast(poses[:, :2], world_angles, cfg.max_range, discs, np.arange(m))
    if cfg.range_noise_std > 0:
        ranges = np.maximum(ranges + rng.normal(0.0, cfg.range_noise_std, ranges.shape), 0.0)
    if cfg.spurious_prob > 0:
        ghost = rng.random(ranges.shape) < cfg.spurious_prob
        ranges = np.where(ghost, rng.uniform(0.0, cfg.max_range, ranges.shape), ranges)
    valid = ranges <= cfg.max_range  # inf (no echo) fails too
    if fastpath.enabled():
        # Every beam's point at once, then one mask per robot (the same products as
        # masking first; missing echoes are zeroed so inf * 0 never warns).
        r = np.where(valid, ranges, 0.0)
        xy = np.empty((*r.shape, 2))  # (M, K, 2), the products written in place
        np.multiply(r, cos, out=xy[..., 0])
        np.multiply(r, sin, out=xy[..., 1])
        return [xy[i, valid[i]] for i in range(m)]
    return [
        np.column_stack([ranges[i, valid[i]] * cos[valid[i]], ranges[i, valid[i]] * sin[valid[i]]])
        for i in range(m)
    ]


def simulate_detection(
    world: World,
    follower_poses: np.ndarray,
    predecessor_poses: np.ndarray,
    beta_con: float | np.ndarray,
    d_con: float | np.ndarray,
    cfg: CameraConfig,
    rng: np.random.Generator,
    robot_discs: np.ndarray | None = None,
    ignore: np.ndarray | None = None,
    los_clearance: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera detections: ``(rel (M, 2), visible (M,))``.

    ``rel[m]`` is the predecessor's position in follower m's body frame, with noise applied
    in polar form (range + N(0, range_noise_std), bearing + N(0, bearing_noise_std)); rows
    that are not visible are NaN so they cannot be used by mistake. Visibility is decided on
    the true geometry (paper Sec. 3, conditions 1 and 2), then random dropouts remove some.

    With ``cfg.robots_occlude``, ``robot_discs`` (E, 3) ``[x, y, r]`` of all robots must be
    given, and ``ignore`` (M, 2) the indices of follower m's and its predecessor's own rows
    (-1 for none); any other disc touching the LOS hides the predecessor.
    """
    fol = _as_poses(follower_poses, "follower_poses")
    pre = _as_poses(predecessor_poses, "predecessor_poses")
    if fol.shape != pre.shape:
        raise ValueError(f"predecessor_poses: shape {pre.shape} != follower_poses {fol.shape}")
    m = len(fol)
    beta = rows(beta_con, m)
    dcon = rows(d_con, m)
    jit = fastpath.jit_enabled()
    if m and not (
        fastgeom_jit.all_positive(beta, dcon) if jit else (beta.min() > 0 and dcon.min() > 0)
    ):  # NaN fails too
        raise ValueError("beta_con, d_con: must be > 0")

    c, s = np.cos(fol[:, 2]), np.sin(fol[:, 2])
    if jit:  # the arithmetic below in one loop, the same bits
        bx, by = np.empty(m), np.empty(m)
        fastgeom_jit.detect_body(fol, pre, c, s, bx, by)
    else:
        dx = pre[:, 0] - fol[:, 0]
        dy = pre[:, 1] - fol[:, 1]
        bx = c * dx + s * dy  # rotate the world-frame offset by -theta
        by = -s * dx + c * dy
    dist = np.hypot(bx, by)
    bearing = np.arctan2(by, bx)  # eq. (3), already wrapped to (-pi, pi]

    if los_clearance is None:  # the caller may have it already (the monitor needs it too)
        los_clearance = world.segment_clearance(fol[:, :2], pre[:, :2])
    los = np.asarray(los_clearance)
    if jit and los.shape == (m,) and los.dtype == np.float64:
        visible = np.empty(m, dtype=bool)
        fastgeom_jit.detect_visible(bearing, dist, beta, dcon, los, visible)
    else:
        visible = (np.abs(bearing) < beta) & (dist < dcon)
        visible &= los > 0
    if cfg.robots_occlude:
        visible &= ~_robots_block(fol[:, :2], pre[:, :2], robot_discs, ignore)

    rng_r = rng.normal(0.0, cfg.range_noise_std, m) if cfg.range_noise_std > 0 else 0.0
    rng_b = rng.normal(0.0, cfg.bearing_noise_std, m) if cfg.bearing_noise_std > 0 else 0.0
    if cfg.dropout_prob > 0:
        visible &= rng.random(m) >= cfg.dropout_prob

    if cfg.range_noise_std > 0 or cfg.bearing_noise_std > 0:
        r_meas = np.maximum(dist + rng_r, 0.0)
        b_meas = bearing + rng_b
        cx, cy = r_meas * np.cos(b_meas), r_meas * np.sin(b_meas)
    else:
        cx, cy = bx, by  # exact, no polar round trip
    rel = np.empty((m, 2))  # np.column_stack's result, without its generic path
    rel[:, 0] = cx
    rel[:, 1] = cy
    if not visible.all():
        rel[~visible] = np.nan
    return rel, visible


def _robots_block(
    a: np.ndarray, b: np.ndarray, robot_discs: np.ndarray | None, ignore: np.ndarray | None
) -> np.ndarray:
    """(M,) True where a robot disc (other than the two ignored ones) touches segment a-b."""
    if robot_discs is None:
        raise ValueError("robot_discs: required when camera.robots_occlude is true")
    discs = np.asarray(robot_discs, dtype=float).reshape(-1, 3)
    m = len(a)
    if len(discs) == 0:
        return np.zeros(m, dtype=bool)
    ign = np.full((m, 2), -1, dtype=np.intp) if ignore is None else np.asarray(ignore, np.intp)
    if ign.shape != (m, 2):
        raise ValueError(f"ignore: expected shape ({m}, 2), got {ign.shape}")
    ax, ay = a[:, 0:1], a[:, 1:2]
    d2 = point_segment_sq(discs[:, 0], discs[:, 1], ax, ay, b[:, 0:1] - ax, b[:, 1:2] - ay)
    touch = d2 <= discs[:, 2] ** 2  # (M, E)
    cols = np.arange(len(discs))
    touch &= (cols != ign[:, 0:1]) & (cols != ign[:, 1:2])
    return np.asarray(touch.any(axis=1))  # numpy's stub says "bool or array"; (M,) here


def camera_sector_polygon(
    pose: np.ndarray, beta_con: float, d_con: float, n: int = 16
) -> np.ndarray:
    """(n + 2, 2) world-frame outline of the field of view: the apex, then n + 1 arc points."""
    x, y, th = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
    arc = th + np.linspace(-beta_con, beta_con, n + 1)
    pts = np.empty((n + 2, 2))
    pts[0] = (x, y)
    pts[1:, 0] = x + d_con * np.cos(arc)
    pts[1:, 1] = y + d_con * np.sin(arc)
    return pts
