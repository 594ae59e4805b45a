"""What the two LiDAR drivers (RPLIDAR, LDRobot) share: their config checks (port,
baud, mount pose, range, gap) and the conversion of a rotation to body-frame points."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from drivers.base import DriverConfigError, Rays


def check_port(cfg: Any) -> None:
    if not cfg.port:
        raise DriverConfigError("port", "must not be empty")


def check_baud(cfg: Any) -> None:
    if cfg.baud < 0:
        raise DriverConfigError("baud", f"{cfg.baud} must be positive (or 0: the model's)")


def check_mount_and_range(cfg: Any) -> None:
    """``mount_x/y/yaw`` finite; ``0 <= min_range < max_range``, both finite."""
    for name in ("mount_x", "mount_y", "mount_yaw"):
        if not math.isfinite(getattr(cfg, name)):
            raise DriverConfigError(name, "must be finite")
    if not (math.isfinite(cfg.min_range) and cfg.min_range >= 0.0):
        raise DriverConfigError("min_range", f"{cfg.min_range} must be finite and >= 0")
    if not (math.isfinite(cfg.max_range) and cfg.max_range > cfg.min_range):
        raise DriverConfigError("max_range", f"{cfg.max_range} must be finite and > min_range")


def body_points(nodes: Sequence[Any], cfg: Any, min_quality: int, clockwise: bool) -> np.ndarray:
    """One rotation -> (N, 2) body-frame points at ``cfg``'s mount; no-returns, nodes
    outside [min_range, max_range] and below ``min_quality`` dropped. ``clockwise``:
    the device's angles grow clockwise (the body frame's grow counter-clockwise)."""
    if not nodes:
        return np.zeros((0, 2))
    arr = np.array([(n.angle_deg, n.distance_mm, n.quality) for n in nodes], dtype=np.float64)
    rng = arr[:, 1] / 1000.0
    keep = (
        (arr[:, 1] > 0.0)
        & (rng >= cfg.min_range)
        & (rng <= cfg.max_range)
        & (arr[:, 2] >= min_quality)
    )
    sign = -1.0 if clockwise else 1.0
    phi = cfg.mount_yaw + sign * np.radians(arr[keep, 0])
    r = rng[keep]
    pts = np.empty((r.size, 2))
    pts[:, 0] = cfg.mount_x + r * np.cos(phi)
    pts[:, 1] = cfg.mount_y + r * np.sin(phi)
    return pts


def sensor_rays(nodes: Sequence[Any], cfg: Any, min_quality: int, clockwise: bool) -> Rays:
    """One rotation as :class:`~drivers.base.Rays`: every node in device order,
    counter-clockwise sensor-frame angles, ``inf`` for the nodes :func:`body_points`
    drops (no echo, outside the range, below ``min_quality``)."""
    mount = (float(cfg.mount_x), float(cfg.mount_y), float(cfg.mount_yaw))
    if not nodes:
        empty = np.zeros(0, dtype=np.float32)
        return Rays(empty, empty.copy(), mount)
    arr = np.array([(n.angle_deg, n.distance_mm, n.quality) for n in nodes], dtype=np.float64)
    rng = arr[:, 1] / 1000.0
    keep = (
        (arr[:, 1] > 0.0)
        & (rng >= cfg.min_range)
        & (rng <= cfg.max_range)
        & (arr[:, 2] >= min_quality)
    )
    sign = -1.0 if clockwise else 1.0
    angles = (sign * np.radians(arr[:, 0])).astype(np.float32)
    ranges = np.where(keep, rng, np.inf).astype(np.float32)
    return Rays(angles, ranges, mount)


def check_max_gap(cfg: Any) -> None:
    if not (math.isfinite(cfg.max_gap_deg) and 0.0 < cfg.max_gap_deg <= 360.0):
        raise DriverConfigError("max_gap_deg", f"{cfg.max_gap_deg} must be in (0, 360]")
