"""Bench check of an LDRobot LD06 / LD19 / STL-27L: packets, rotation rate, points.

The device only streams, so the check is: open the port at the model's baud,
frame packets, and report rotations per second, points per rotation, the
device's own speed report and how many packets failed their CRC. A failure is
one line (port missing, no valid packet: baud or model, no full rotation).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

from drivers.base import DriverInitError, Scan
from drivers.ldlidar.driver import LdlidarConfig, LdlidarSensor

EXIT_OK = 0
EXIT_NO_PORT = 2
EXIT_NO_SCANS = 4
EXIT_DEVICE_ERROR = 5


def probe_lidar(
    cfg: LdlidarConfig,
    seconds: float,
    out: Callable[[str], None] = print,
    scan_hook: Callable[[Scan], None] | None = None,
) -> int:
    if not os.path.exists(cfg.port):
        out(f"FAIL: {cfg.model_info.name} port {cfg.port} does not exist (cable, udev rule?)")
        return EXIT_NO_PORT
    sensor = LdlidarSensor(cfg)
    try:
        try:
            sensor.start()
        except DriverInitError as e:
            out(f"FAIL: {e}")
            return EXIT_DEVICE_ERROR
        m = cfg.model_info
        out(f"{m.name} on {cfg.port} at {cfg.effective_baud} baud: packets arriving")
        stamps: list[float] = []
        counts: list[int] = []
        last = None
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            scan = sensor.latest()
            if scan is not None and scan is not last:
                last = scan
                stamps.append(scan.stamp)
                if scan_hook is not None:  # platoon-probe lidar --viewer
                    scan_hook(scan)
                counts.append(len(scan.points))
            time.sleep(0.005)
        if not stamps:
            out(f"FAIL: no full rotation from {cfg.port} in {seconds:.1f} s ({sensor.error})")
            return EXIT_NO_SCANS
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else float("nan")
        p = sensor.parser
        out(
            f"scans {len(stamps)}  rate {rate:.2f} Hz  device speed "
            f"{sensor.speed_deg_s / 360.0:.2f} rev/s  points per scan mean "
            f"{sum(counts) / len(counts):.0f} min {min(counts)} max {max(counts)}  "
            f"packets {p.packets_ok} crc errors {p.crc_errors} resync bytes {p.bytes_skipped}"
        )
        return EXIT_OK
    finally:
        sensor.close()
