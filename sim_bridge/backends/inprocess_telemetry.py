"""The in-process backend's telemetry: ``recording.rrd`` and ``--viewer``.

One :class:`~sim_bridge.telemetry.WorldTelemetry` writes what the multi-process
run's bridge and agents write between them, on the same entity paths: the
world (``world/obstacles/*``), every robot's pose, camera sector, line of sight
and scan (``world/robots/<id>/*``, through the bridge's own
:func:`~sim_bridge.telemetry.log_platoon_step`) and each follower's errors,
bounds, velocities and q (``plots/<id>/*``, as an agent's ``log_follower``), and
the leader's applied u, w and received q_in (``plots/<leader>/*``, as the leader
agent logs them).
The rate limits are the telemetry defaults, as on the multi-process backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agent.telemetry.config import TelemetryConfig
from agent.telemetry.rrd import FOLLOWER_SERIES
from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.telemetry import (
    WorldTelemetry,
    default_blueprint,
    log_platoon_step,
    log_world_of,
)

__all__ = ["attach"]


def attach(sim: BatchSim, path: Path | None, viewer_url: str | None) -> WorldTelemetry:
    """Open the writer (a file at ``path``, a viewer at ``viewer_url``, or both), log
    the world and hook every step of ``sim`` into it. The caller closes it."""
    ls = sim.ls
    if viewer_url:
        cfg = TelemetryConfig(sink="grpc", url=viewer_url, path=str(path) if path else "")
    else:
        assert path is not None
        cfg = TelemetryConfig(sink="file", path=str(path))
    tel = WorldTelemetry(cfg, blueprint=default_blueprint(ls.ids, ls.ids[1:]))
    log_world_of(tel, ls.world)
    followers = ls.ids[1:]
    radii = sim.world.radii
    keys = [key for _, key, _, _ in FOLLOWER_SERIES]

    def on_step(
        t: float, P: np.ndarray, sen: Any, diag: dict[str, np.ndarray], lead: dict[str, float]
    ) -> None:
        log_platoon_step(tel, ls, radii, t, P, sen)
        tel.log_follower(ls.ids[0], t, lead)  # the leader agent's own u, w, q_in series
        for j, rid in enumerate(followers):
            tel.log_follower(rid, t, {k: diag[k][j] for k in keys if k in diag})

    sim.on_step = on_step
    return tel
