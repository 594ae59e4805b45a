"""Config checks the two LiDAR drivers (RPLIDAR, LDRobot) share: mount pose and range."""

from __future__ import annotations

import math
from typing import Any

from drivers.base import DriverConfigError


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


def check_max_gap(cfg: Any) -> None:
    if not (math.isfinite(cfg.max_gap_deg) and 0.0 < cfg.max_gap_deg <= 360.0):
        raise DriverConfigError("max_gap_deg", f"{cfg.max_gap_deg} must be in (0, 360]")
