"""Driver configs with short periods and timeouts, for tests against the fake devices.

One copy each, shared by the driver tests (tests/drivers/) so a flood test and
a behaviour test run the same driver settings: the real defaults are tuned for
robots (seconds), these for a test file that must finish in seconds.
"""

from __future__ import annotations

import uuid
from typing import Any

from drivers.arcos.driver import ArcosConfig
from drivers.odrive.driver import OdriveConfig
from drivers.rplidar.driver import RplidarConfig
from tests.fakes.fake_rplidar import FakeRplidar

ODRIVE_WHEEL_RADIUS = 0.1
"""m; the fast ODrive config's wheel radius (tests compute expected speeds with it)."""
ODRIVE_HALF_WHEELBASE = 0.2
"""m; the fast ODrive config's half wheelbase."""


def arcos_fast_cfg(port: str, **kw: Any) -> ArcosConfig:
    """ARCOS on ``port`` with short sync, silence and back-off times."""
    base: dict[str, Any] = dict(
        port=port,
        sync_timeout=0.3,
        sync_attempts=2,
        silence_timeout=0.4,
        reconnect_backoff_min=0.05,
        reconnect_backoff_max=0.2,
        resend_period=0.2,
        watchdog_s=2.0,
        close_timeout=1.0,
    )
    base.update(kw)
    return ArcosConfig(**base)


def rplidar_fast_cfg(fake: FakeRplidar, **kw: Any) -> RplidarConfig:
    """RPLIDAR on the fake's pty, no motor spin-up wait, a short stall timeout."""
    base: dict[str, Any] = dict(
        port=fake.port, motor_spinup_s=0.0, stop_settle_s=0.02, stall_timeout_s=0.5
    )
    base.update(kw)
    return RplidarConfig(**base)


def new_can_channel() -> str:
    """A python-can virtual channel no other test shares."""
    return f"odrive-{uuid.uuid4().hex[:8]}"


def odrive_fast_cfg(channel: str, **kw: Any) -> OdriveConfig:
    """ODrive on a virtual CAN ``channel``: 20 ms command period, quick recovery."""
    base: dict[str, Any] = dict(
        interface="virtual",
        channel=channel,
        wheel_radius=ODRIVE_WHEEL_RADIUS,
        half_wheelbase=ODRIVE_HALF_WHEELBASE,
        left_sign=1,
        right_sign=-1,
        heartbeat_timeout=0.12,
        command_period=0.02,
        command_timeout=5.0,
        recovery_period=0.05,
        startup_timeout=1.0,
        version_timeout=0.05,
    )
    base.update(kw)
    return OdriveConfig(**base)
