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
        stamps: list[float] = []
        counts: list[int] = []
        last = None
        start = time.monotonic()
        end = start + seconds
        last_new = start
        while (now := time.monotonic()) < end:
            scan = sensor.latest()
            if scan is not None and scan is not last:
                last, last_new = scan, now
                stamps.append(scan.stamp)
                if scan_hook is not None:  # platoon-probe lidar --viewer
                    scan_hook(scan)
                counts.append(len(scan.points))
            lost = sensor.error or (
                f"no scan for {now - last_new:.1f} s"
                if stamps and now - last_new > SCAN_LOST_S
                else ""
            )
            if lost:
                out(
                    f"FAIL: lost the RPLIDAR on {cfg.port} after {now - start:.1f} s and "
                    f"{len(stamps)} scans: {lost}"
                )
                return EXIT_LOST
            time.sleep(0.005)
        if not stamps:
            out(f"FAIL: no full scan from {cfg.port} in {seconds:.1f} s (motor spinning? baud?)")
            return EXIT_NO_SCANS
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else float("nan")
        out(
            f"scans {len(stamps)}  rate {rate:.2f} Hz  points per scan "
            f"mean {sum(counts) / len(counts):.0f} min {min(counts)} max {max(counts)}  "
            f"resync bytes {sensor.parser.bytes_skipped}"
        )
        return EXIT_OK
    finally:
        sensor.close()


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
