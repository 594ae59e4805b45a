"""The ``telemetry:`` section of a robot's YAML, without importing Rerun.

Validating a robot's configuration (``platoon-agent --check``, every agent's
start) must not load the Rerun SDK: it costs about 60 MB and a second per
process, and an agent with telemetry off never needs it. The writer is
:mod:`agent.telemetry.rrd` (the bridge's: :mod:`sim_bridge.telemetry`).
"""

from __future__ import annotations

import math
import re
import uuid
from dataclasses import dataclass
from typing import Literal

SIM_TIMELINE = "sim_time"
WALL_TIMELINE = "wall_time"

_URL_RE = re.compile(r"^rerun(?:\+https?)?://([^/:]+):(\d+)/proxy$")
_MEMORY_RE = re.compile(r"^\d+(\.\d+)?\s*(B|[KMGT]i?B|%)$")


@dataclass
class TelemetryConfig:
    """Where telemetry goes and how much of it.

    Telemetry is active only when ``enabled`` and ``sink != "none"``.

    sink "file": this process writes ``path`` (one .rrd per process).
    sink "grpc": stream to the viewer / proxy at ``url``; if ``path`` is also
    set, the same data is written there too (watch live and keep the record).
    sink "serve": host a gRPC server at ``url``'s host and port (use host
    0.0.0.0 on a robot) that viewers connect to when they like; it keeps at
    most ``memory_limit`` and drops the oldest data beyond it, so a robot
    with nobody watching stays bounded (a "grpc" sink with no viewer makes
    the SDK buffer some 300 MB and then block; see :class:`_Writer`).
    ``memory_limit`` is also the viewer's limit when
    :func:`sim_bridge.viewer.spawn_viewer` starts one.
    ``image_rate_hz``: the ball camera's picture (JPEG, at most ``image_max_width``
    pixels wide, quality ``image_quality``) with the detection drawn on it, under
    ``camera/<id>/image``; 0 turns it off (:mod:`agent.telemetry.camera`).
    ``clock``: "sim" stamps ``sim_time`` (seconds, duration); "wall" expects
    ``time.monotonic()`` seconds and stamps ``wall_time`` (timestamp).
    """

    enabled: bool = True
    sink: Literal["none", "file", "grpc", "serve"] = "none"
    path: str = ""
    url: str = "rerun+http://127.0.0.1:9876/proxy"
    application_id: str = "platoon"
    recording_id: str = ""
    rate_hz: float = 10.0
    scan_rate_hz: float = 2.0
    memory_limit: str = "64MB"
    clock: Literal["sim", "wall"] = "sim"
    max_scan_points: int = 360
    image_rate_hz: float = 2.0
    image_max_width: int = 640
    image_quality: int = 75

    def validate(self) -> None:
        """Raise ``ValueError("<field>: <reason>")`` on the first bad field."""
        if self.sink not in ("none", "file", "grpc", "serve"):
            raise ValueError(f"sink: must be one of none, file, grpc, serve, got {self.sink!r}")
        if self.clock not in ("sim", "wall"):
            raise ValueError(f"clock: must be sim or wall, got {self.clock!r}")
        if self.enabled and self.sink == "file" and not self.path:
            raise ValueError("path: required when sink is 'file'")
        if self.sink in ("grpc", "serve") and not _URL_RE.match(self.url):
            raise ValueError(
                "url: must look like rerun+http://<host>:<port>/proxy "
                "(scheme rerun://, rerun+http:// or rerun+https://, path /proxy)"
            )
        if not self.application_id.strip():
            raise ValueError("application_id: must not be empty")
        for name in ("rate_hz", "scan_rate_hz"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        if not _MEMORY_RE.match(self.memory_limit.strip()):
            raise ValueError("memory_limit: must look like 64MB, 2GiB or 50%")
        if self.max_scan_points < 1:
            raise ValueError("max_scan_points: must be >= 1")
        self._validate_images()

    def _validate_images(self) -> None:
        rate = self.image_rate_hz
        if not (isinstance(rate, int | float) and math.isfinite(rate) and rate >= 0):
            raise ValueError(f"image_rate_hz: must be a finite number >= 0 (0: off), got {rate!r}")
        if not (isinstance(self.image_max_width, int) and 16 <= self.image_max_width <= 8192):
            raise ValueError("image_max_width: must be an integer in [16, 8192] pixels")
        if not (isinstance(self.image_quality, int) and 1 <= self.image_quality <= 100):
            raise ValueError("image_quality: must be an integer in [1, 100] (JPEG quality)")


def new_recording_id() -> str:
    """A fresh id for one run; hand the same string to every process of the run."""
    return str(uuid.uuid4())
