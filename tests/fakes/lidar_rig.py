"""What the LiDAR driver tests share: closing fakes and sensors, waiting for scans."""

from __future__ import annotations

import time
from typing import Any, Protocol, TypeVar


class _Closable(Protocol):
    def close(self) -> None: ...


C = TypeVar("C", bound=_Closable)


class LidarRig:
    """The fake devices and the sensors a test made; :meth:`close` closes every
    sensor first (they read the fakes), then every fake."""

    def __init__(self) -> None:
        self.fakes: list[Any] = []
        self.sensors: list[Any] = []

    def fake(self, f: C) -> C:
        self.fakes.append(f)
        return f

    def sensor(self, s: C) -> C:
        self.sensors.append(s)
        return s

    def close(self) -> None:
        for s in self.sensors:
            s.close()
        for f in self.fakes:
            f.close()


def wait_scans(sensor: Any, n: int, timeout: float = 3.0) -> Any:
    """The sensor's latest scan once it completed ``n`` rotations; fail after ``timeout``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if sensor.scans_completed >= n:
            return sensor.latest()
        time.sleep(0.01)
    raise AssertionError(f"only {sensor.scans_completed} scans in {timeout} s")


def feed_in_pieces(parser: Any, data: bytes, cuts: list[int]) -> list[Any]:
    """What ``parser.feed`` returns over ``data`` cut at ``cuts`` (those within it, sorted)."""
    got: list[Any] = []
    prev = 0
    for c in [*sorted(c for c in cuts if c <= len(data)), len(data)]:
        got += parser.feed(data[prev:c])
        prev = c
    return got
