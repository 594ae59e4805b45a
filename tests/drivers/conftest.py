"""Fixtures shared by the driver tests: fake devices that are always closed afterwards."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from tests.fakes.fake_odrive import FakeOdrive
from tests.fakes.fast_configs import new_can_channel

OdriveBus = Callable[..., tuple[str, FakeOdrive | None]]


@pytest.fixture
def odrive_bus() -> Iterator[OdriveBus]:
    """A factory: ``odrive_bus(fake=True)`` -> (a fresh virtual CAN channel, a fake
    two-axis ODrive on it with 20 ms heartbeats and a 150 ms watchdog, or None);
    ``firmware="0.6"`` for an ODrive S1 / Pro.
    Every fake made is closed at the end of the test."""
    made: list[FakeOdrive] = []

    def make(fake: bool = True, firmware: str = "0.5") -> tuple[str, FakeOdrive | None]:
        channel = new_can_channel()
        if not fake:
            return channel, None
        f = FakeOdrive(channel, heartbeat_period=0.02, watchdog_timeout=0.15, firmware=firmware)
        made.append(f)
        return channel, f

    yield make
    for f in made:
        f.close()
