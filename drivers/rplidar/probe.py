"""Bench check of an RPLIDAR: identity, health, scan rate and points per scan.

Used on a freshly wired robot before the agent runs: a non-zero return with a
one-line reason says what to fix (port, health, no data).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

from drivers.base import DriverInitError, Scan
from drivers.rplidar.driver import (
    RplidarConfig,
    RplidarHealthError,
    RplidarModelError,
    RplidarSensor,
)
from drivers.rplidar.protocol import RPLIDAR_MODELS

EXIT_OK = 0
EXIT_NO_PORT = 2
EXIT_BAD_HEALTH = 3
EXIT_NO_SCANS = 4
EXIT_DEVICE_ERROR = 5
EXIT_LOST = 6
SCAN_LOST_S = 1.0
"""A turn takes 0.1-0.2 s; a second without a full scan once they came is a lost lidar."""


def probe_lidar(
    cfg: RplidarConfig,
    seconds: float,
    out: Callable[[str], None] = print,
    scan_hook: Callable[[Scan], None] | None = None,
) -> int:
    """Run the lidar for ``seconds`` and report; returns 0 when it scans."""
    if not os.path.exists(cfg.port):
        out(f"FAIL: RPLIDAR port {cfg.port} does not exist (cable, udev rule, config port?)")
        return EXIT_NO_PORT
    sensor = RplidarSensor(cfg)
    try:
        try:
            sensor.start()
        except RplidarHealthError as e:
            out(f"FAIL: {e}")
            return EXIT_BAD_HEALTH
        except RplidarModelError as e:
            out(f"FAIL: {e}")
            return EXIT_DEVICE_ERROR
        except DriverInitError as e:
            out(f"FAIL: {e}")
            return EXIT_DEVICE_ERROR
        info, health = sensor.info, sensor.health
        assert info is not None and health is not None
        m = cfg.model_info
        out(
            f"model 0x{info.model:02X}  firmware {info.firmware}  hardware {info.hardware}  "
            f"serial {info.serial}  (configured {m.name}: {cfg.effective_baud} baud, "
            f"{cfg.effective_format} scan, nominal {m.sample_hz} samples/s)"
        )
        out(f"health {health.status_name} (status {health.status}, code 0x{health.error_code:04X})")
        return _measure(sensor, cfg.port, seconds, out, scan_hook)
    finally:
        sensor.close()


class _Window:
    """What the probe saw: the first and the newest scan with the driver's
    rotation counters as of each, and the point counts of the scans it sampled."""

    def __init__(self) -> None:
        self.first: tuple[Scan, int] | None = None
        self.last: tuple[Scan, int] | None = None
        self.counts: list[int] = []

    def see(self, scan: Scan, completed: int, incomplete: int) -> bool:
        """Record ``scan`` if it is new; True if it was."""
        if self.last is not None and scan is self.last[0]:
            return False
        self.last = (scan, completed + incomplete)
        if self.first is None:
            self.first = self.last
        self.counts.append(len(scan.points))
        return True

    def rate(self) -> float:
        """Rotations per second between the first and the newest scan, from the
        driver's counters (a poll that misses back-to-back scans misses none here)."""
        assert self.first is not None and self.last is not None
        dt = self.last[0].stamp - self.first[0].stamp
        return (self.last[1] - self.first[1]) / dt if dt > 0 else float("nan")


def _measure(
    sensor: RplidarSensor,
    port: str,
    seconds: float,
    out: Callable[[str], None],
    scan_hook: Callable[[Scan], None] | None = None,
) -> int:
    """Watch ``sensor`` for ``seconds``: the scan rate, the points per scan, a lost
    lidar; each new scan also goes to ``scan_hook`` (``platoon-probe lidar --viewer``)."""
    w = _Window()
    _, done0, bad0 = sensor.latest_counted()
    start = time.monotonic()
    end = start + seconds
    last_new = start
    while (now := time.monotonic()) < end:
        scan, done, bad = sensor.latest_counted()
        if scan is not None and w.see(scan, done, bad):
            last_new = now
            if scan_hook is not None:
                scan_hook(scan)
        lost = sensor.error or (
            f"no scan for {now - last_new:.1f} s"
            if w.counts and now - last_new > SCAN_LOST_S
            else ""
        )
        if lost:
            out(
                f"FAIL: lost the RPLIDAR on {port} after {now - start:.1f} s and "
                f"{len(w.counts)} scans: {lost}"
            )
            return EXIT_LOST
        time.sleep(0.005)
    if not w.counts:
        out(f"FAIL: no full scan from {port} in {seconds:.1f} s (motor spinning? baud?)")
        return EXIT_NO_SCANS
    _, done, bad = sensor.latest_counted()
    c = w.counts
    out(
        f"scans {done - done0}  rate {w.rate():.2f} Hz  points per scan "
        f"mean {sum(c) / len(c):.0f} min {min(c)} max {max(c)}  "
        f"resync bytes {sensor.parser.bytes_skipped}  incomplete {bad - bad0}"
    )
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--port", default=RplidarConfig.port)
    p.add_argument("--baud", type=int, default=RplidarConfig.baud)
    p.add_argument("--model", choices=sorted(RPLIDAR_MODELS), default=RplidarConfig.model)
    p.add_argument("--seconds", type=float, default=3.0)
    a = p.parse_args(argv)
    return probe_lidar(RplidarConfig(port=a.port, baud=a.baud, model=a.model), a.seconds)


if __name__ == "__main__":
    raise SystemExit(main())
