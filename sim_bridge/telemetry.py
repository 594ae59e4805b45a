"""The sim bridge's telemetry: the world, the robots, camera sectors, scans, the layout.

Why here and not in :mod:`agent.telemetry`: only the bridge knows the world
(obstacles, every robot's true pose, what each camera sees) and only the
batch backend logs a whole run's columns at once; an agent logs its own time
series and events (:class:`agent.telemetry.rrd.Telemetry`) and never needs
any of this. :class:`WorldTelemetry` is that writer plus the bridge's calls,
on the same recording, rate limits and writer thread.

``python -m sim_bridge.telemetry --measure 60`` logs a synthetic platoon
(the bridge plus one agent per follower) and reports the bytes per hour.
"""

from __future__ import annotations

import math
import sys
import time
import zlib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from agent.telemetry.config import TelemetryConfig, new_recording_id
from agent.telemetry.read import merge_recordings
from agent.telemetry.rrd import FOLLOWER_SERIES, GREEN, Telemetry, guarded
from agent.telemetry.writer import _RateGate

__all__ = [
    "WorldTelemetry",
    "default_blueprint",
    "log_platoon_step",
    "log_world_of",
    "robot_colour",
]

LEADER_COLOUR = (230, 160, 0)
_FOLLOWER_PALETTE = (
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (23, 190, 207),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (100, 100, 220),
)
OBSTACLE_COLOUR = (90, 90, 90)


def robot_colour(robot_id: str, is_leader: bool = False) -> tuple[int, int, int]:
    """Stable across processes (crc32, not ``hash()``), so every writer agrees."""
    if is_leader:
        return LEADER_COLOUR
    return _FOLLOWER_PALETTE[zlib.crc32(robot_id.encode()) % len(_FOLLOWER_PALETTE)]


def _finite_rows(points: Any, width: int) -> np.ndarray:
    """(N, width) float array with the rows holding NaN/inf dropped."""
    arr = np.asarray(points, dtype=np.float64).reshape(-1, width)
    return arr[np.isfinite(arr).all(axis=1)]


def _closed(poly: np.ndarray) -> np.ndarray:
    return np.vstack([poly, poly[:1]]) if len(poly) > 2 else poly


class WorldTelemetry(Telemetry):
    """The bridge's writer: :class:`Telemetry` plus the world, the robots and scans."""

    def __init__(
        self, config: TelemetryConfig | None = None, blueprint: rrb.BlueprintLike | None = None
    ) -> None:
        super().__init__(config, blueprint)
        self._scan_gate = _RateGate(self.config.scan_rate_hz)

    # ---------------------------------------------------------------- world

    @guarded
    def log_world(
        self,
        segments: Any = None,
        discs: Any = None,
        polygons: Sequence[Any] | None = None,
    ) -> bool:
        """Static obstacles: wall segments (S,2,2), discs (D,3) as x, y, r, polygons [(n,2)].

        Logged once, static, under ``world/obstacles/{segments,discs,polygons}``.
        """
        if segments is not None:
            segs: Any = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
            segs = segs[np.isfinite(segs).all(axis=(1, 2))]  # (S, 2, 2): S strips of 2 points
            self._log(
                "world/obstacles/segments",
                rr.LineStrips2D(segs, colors=[OBSTACLE_COLOUR], radii=[0.02]),
                static=True,
            )
        if discs is not None:
            d = _finite_rows(discs, 3)
            self._log(
                "world/obstacles/discs",
                rr.Ellipses2D(
                    centers=d[:, :2],
                    half_sizes=np.repeat(d[:, 2:3], 2, axis=1),
                    colors=[OBSTACLE_COLOUR],
                    line_radii=[0.02],
                ),
                static=True,
            )
        if polygons is not None:
            strips = [_closed(_finite_rows(p, 2)) for p in polygons]
            self._log(
                "world/obstacles/polygons",
                rr.LineStrips2D([s for s in strips if len(s) >= 2], colors=[OBSTACLE_COLOUR]),
                static=True,
            )
        return True

    # --------------------------------------------------------------- robots

    @guarded
    def log_robot_pose(
        self,
        robot_id: str,
        t: float,
        x: float,
        y: float,
        theta: float,
        radius: float,
        is_leader: bool = False,
    ) -> bool:
        """Circle outline and heading arrow under ``world/robots/<id>``."""
        if not all(math.isfinite(v) for v in (x, y, theta, radius)):
            self.stats["non_finite"] += 1
            return False
        if not self._admit(self._gate, robot_id, "pose", t):
            return False
        path = f"world/robots/{self._robot_path(robot_id)}"
        colour = robot_colour(robot_id, is_leader)
        self._style_once(
            path,
            colour,
            rr.Ellipses2D.from_fields(colors=[colour], line_radii=[0.015]),
            # The label sits on the arrow: ellipse labels ignore the map's y-flip in 0.41.
            rr.Arrows2D.from_fields(colors=[colour], radii=[0.015], labels=[str(robot_id)]),
        )
        r = abs(float(radius))
        centre = [[float(x), float(y)]]
        heading = [[1.5 * r * math.cos(theta), 1.5 * r * math.sin(theta)]]
        return self._log(
            path,
            rr.Ellipses2D.from_fields(centers=centre, half_sizes=[[r, r]]),
            rr.Arrows2D.from_fields(origins=centre, vectors=heading),
            t=float(t),
        )

    @guarded
    def log_camera(
        self,
        robot_id: str,
        t: float,
        sector_polygon: Any,
        los_segment: Any | None = None,
    ) -> bool:
        """Camera field of view (closed outline) and line of sight to the predecessor.

        ``world/robots/<id>/fov`` and ``/los``; no LOS clears the old one so a
        lost predecessor is visible as a missing line.
        """
        if not self._admit(self._gate, robot_id, "camera", t):
            return False
        base = f"world/robots/{self._robot_path(robot_id)}"
        colour = robot_colour(robot_id)
        self._style_once(
            f"{base}/fov", colour, rr.LineStrips2D.from_fields(colors=[colour], radii=[0.01])
        )
        self._style_once(
            f"{base}/los", GREEN, rr.LineStrips2D.from_fields(colors=[GREEN], radii=[0.015])
        )
        sector = _finite_rows(sector_polygon, 2)
        if len(sector) >= 2:
            self._log(f"{base}/fov", rr.LineStrips2D.from_fields(strips=[_closed(sector)]), t=t)
        los = None if los_segment is None else _finite_rows(los_segment, 2)
        if los is not None and len(los) == 2:
            return self._log(f"{base}/los", rr.LineStrips2D.from_fields(strips=[los]), t=t)
        return self._log(f"{base}/los", rr.Clear(recursive=False), t=t)

    @guarded
    def log_scan(self, robot_id: str, t: float, points_world: Any) -> bool:
        """Range-sensor points in world coordinates under ``world/robots/<id>/scan``.

        At most ``scan_rate_hz`` and ``max_scan_points`` (evenly decimated):
        scans are the heaviest rows by far.
        """
        if not self._admit(self._scan_gate, robot_id, "scan", t):
            return False
        pts = _finite_rows(points_world, 2)
        limit = self.config.max_scan_points
        if len(pts) > limit:
            pts = pts[np.linspace(0, len(pts) - 1, limit).round().astype(np.intp)]
        path = f"world/robots/{self._robot_path(robot_id)}/scan"
        colour = robot_colour(robot_id)
        self._style_once(path, colour, rr.Points2D.from_fields(colors=[colour], radii=[0.02]))
        return self._log(path, rr.Points2D.from_fields(positions=pts.astype(np.float32)), t=t)

    @guarded
    def log_follower_batch(self, robot_id: str, times: Any, diag: Mapping[str, Any]) -> bool:
        """A whole run of one follower at once (batch backend), via ``send_columns``.

        ``times`` (T,) seconds and ``diag[key]`` (T,) arrays; rows are
        thinned by the same ``rate_hz`` gate as :meth:`log_follower`.
        """
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        keep = np.zeros(len(t), dtype=bool)
        for i, ti in enumerate(t):
            keep[i] = math.isfinite(ti) and self._gate.admit((robot_id, "follower"), float(ti))
        self.stats["rate_limited"] += int((~keep).sum())
        t = t[keep]
        if len(t) == 0:
            return False
        rid = self._robot_path(robot_id)
        for group, key, colour, name in FOLLOWER_SERIES:
            if key not in diag:
                continue
            values = np.asarray(diag[key], dtype=np.float64).reshape(-1)[keep]
            path = f"plots/{rid}/{group}/{key}"
            self._style_series(path, colour, name)
            self._send_series(path, t, values)
        return True


def log_world_of(tel: WorldTelemetry, world: Any) -> None:
    """The scenario's static obstacles (both backends: the same entities)."""
    g = world.as_geometry()
    tel.log_world(
        np.asarray(g.segments).reshape(-1, 2, 2), np.asarray(g.discs).reshape(-1, 3), g.polygons
    )


def log_platoon_step(tel: WorldTelemetry, ls: Any, radii: Any, t: float, P: Any, sen: Any) -> None:
    """One step of the world as the bridge sees it: every robot's pose, each
    follower's camera sector and line of sight, the new scans in world frame.

    ``sen`` is the step's :class:`sim_bridge.backends.stepper.Senses`; shared by
    the multi-process bridge and the in-process backend, so both recordings hold
    the same entity paths (rate limits drop most rows; the calls are cheap).
    """
    from sim_bridge.world.sensors import camera_sector_polygon

    for i, rid in enumerate(ls.ids):
        tel.log_robot_pose(
            rid, t, float(P[i, 0]), float(P[i, 1]), float(P[i, 2]), float(radii[i]), i == 0
        )
        if i > 0:
            c = ls.configs[i].controller
            los = P[[i, i - 1], :2] if sen.visible[i - 1] else None
            tel.log_camera(rid, t, camera_sector_polygon(P[i], c.beta_con, c.d_con), los)
        if sen.new_scan and len(sen.scans[i]):
            pts = sen.scans[i]
            cth, sth = np.cos(sen.scan_poses[i, 2]), np.sin(sen.scan_poses[i, 2])
            wx = sen.scan_poses[i, 0] + cth * pts[:, 0] - sth * pts[:, 1]
            wy = sen.scan_poses[i, 1] + sth * pts[:, 0] + cth * pts[:, 1]
            tel.log_scan(rid, t, np.column_stack([wx, wy]))


def _series_view(origin: str, name: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        origin=origin,
        name=name,
        background=rrb.archetypes.PlotBackground(color=[255, 255, 255], show_grid=True),
    )


def default_blueprint(robot_ids: Iterable[str], follower_ids: Iterable[str]) -> rrb.Blueprint:
    """Map and event log on the left, per follower distance and bearing plots on the right.

    The map view's origin is ``/`` (contents ``world/**``) so the y-flip
    logged on ``world`` applies: the map reads x right, y up.
    """
    robots = [str(r) for r in robot_ids]
    followers = [str(f) for f in follower_ids]
    unknown = [f for f in followers if f not in robots]
    if unknown:
        raise ValueError(f"follower_ids: not in robot_ids: {unknown}")
    esc = rr.escape_entity_path_part
    left = rrb.Vertical(
        rrb.Spatial2DView(origin="/", contents=["+ /world/**"], name="map"),
        rrb.TextLogView(origin="/events", name="events"),
        row_shares=[4, 1],
    )
    columns: list[rrb.Container | rrb.View] = []
    for fid in followers:
        base = f"/plots/{esc(fid)}"
        columns.append(
            rrb.Vertical(
                _series_view(f"{base}/distance", f"{fid} distance"),
                _series_view(f"{base}/bearing", f"{fid} bearing"),
                rrb.Tabs(
                    _series_view(f"{base}/velocity", f"{fid} velocity"),
                    _series_view(f"{base}/q", f"{fid} q"),
                ),
                name=fid,
            )
        )
    if not columns:
        return rrb.Blueprint(left, collapse_panels=True)
    grid = rrb.Grid(*columns, grid_columns=min(len(columns), 3))
    return rrb.Blueprint(rrb.Horizontal(left, grid, column_shares=[2, 3]), collapse_panels=True)


def _synthetic_run(
    out_dir: Path, seconds: float, followers: int, loop_hz: float, real_time: bool
) -> dict[str, float]:
    """Log a synthetic platoon (bridge + one agent per follower) and measure the files.

    Each agent calls every method at ``loop_hz`` like a control loop would;
    the rate limits decide what is written. ``real_time`` paces the loop on
    the wall clock so the SDK's time-based batching behaves as in a real run.
    """
    rid = new_recording_id()
    ids = ["leader"] + [f"f{i}" for i in range(1, followers + 1)]
    bridge = WorldTelemetry(
        TelemetryConfig(sink="file", path=str(out_dir / "bridge.rrd"), recording_id=rid),
        blueprint=default_blueprint(ids, ids[1:]),
    )
    agents = [
        WorldTelemetry(
            TelemetryConfig(sink="file", path=str(out_dir / f"{i}.rrd"), recording_id=rid)
        )
        for i in ids[1:]
    ]
    bridge.log_world(
        segments=[[[0, -5], [100, -5]], [[0, 5], [100, 5]]],
        discs=[[20, 1, 0.5], [40, -2, 0.8]],
        polygons=[np.array([[60, 0], [62, 0], [61, 2]])],
    )
    rng = np.random.default_rng(0)
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    dt = 1.0 / loop_hz
    tick_us: list[float] = []
    start = time.monotonic()
    for k in range(int(seconds * loop_hz)):
        t = k * dt
        for j, rid_j in enumerate(ids):
            x, y, th = 0.3 * t - 1.0 * j, 0.2 * math.sin(0.1 * t), 0.02 * math.cos(0.1 * t)
            bridge.log_robot_pose(rid_j, t, x, y, th, 0.2, j == 0)
            if j == 0:
                continue
            agent = agents[j - 1]
            tick_start = time.perf_counter()
            ranges = 3.0 + rng.normal(0.0, 0.05, angles.size)
            agent.log_scan(
                rid_j, t, np.c_[x + ranges * np.cos(angles), y + ranges * np.sin(angles)]
            )
            fan = th + np.linspace(-0.6, 0.6, 12)
            agent.log_camera(
                rid_j,
                t,
                np.vstack([[x, y], np.c_[x + 3 * np.cos(fan), y + 3 * np.sin(fan)]]),
                np.array([[x, y], [x + 1.0, y]]),
            )
            rho = 0.5 * math.exp(-t / 10) + 0.05
            e = rho * 0.5 * math.sin(t)
            agent.log_follower(
                rid_j,
                t,
                {
                    "e_d": e,
                    "e_beta": -e,
                    "rho_lo_d": -rho,
                    "rho_hi_d": rho,
                    "rho_lo_b": -rho,
                    "rho_hi_b": rho,
                    "u_d": 0.3,
                    "u": 0.29,
                    "w_d": 0.0,
                    "w": 0.01,
                    "q_in": 0.1,
                    "q_out": 0.2,
                },
            )
            if k % int(30 * loop_hz) == 0:
                agent.log_event(rid_j, t, "synthetic event", "INFO")
            tick_us.append((time.perf_counter() - tick_start) * 1e6)
        if real_time:
            lag = start + (k + 1) * dt - time.monotonic()
            if lag > 0:
                time.sleep(lag)
    for tel in (bridge, *agents):
        tel.close()
    sizes = {p.name: p.stat().st_size for p in out_dir.glob("*.rrd")}
    total = float(sum(sizes.values()))
    merged = merge_recordings(sorted(out_dir.glob("*.rrd")), out_dir / "merged" / "run.rrd")
    merged_bytes = float(merged.stat().st_size)
    return {
        "agent_tick_us_p50": float(np.percentile(tick_us, 50)),
        "agent_tick_us_p99": float(np.percentile(tick_us, 99)),
        "agent_tick_us_max": float(np.max(tick_us)),
        "dropped": float(sum(tel.stats["dropped"] for tel in (bridge, *agents))),
        "errors": float(sum(tel.stats["errors"] for tel in (bridge, *agents))),
        "merged_bytes_per_hour": merged_bytes * 3600.0 / seconds,
        "seconds": seconds,
        "followers": followers,
        "total_bytes": total,
        "bytes_per_hour": total * 3600.0 / seconds,
        "bytes_per_hour_per_follower": total * 3600.0 / seconds / followers,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim_bridge.telemetry --measure 60``: measure recording size per hour."""
    import argparse
    import json
    import tempfile

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--measure", type=float, default=60.0, help="seconds to log")
    parser.add_argument("--followers", type=int, default=2)
    parser.add_argument("--loop-hz", type=float, default=50.0)
    parser.add_argument("--fast", action="store_true", help="do not pace on the wall clock")
    parser.add_argument("--out", default="", help="keep the .rrd files in this folder")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        result = _synthetic_run(out, args.measure, args.followers, args.loop_hz, not args.fast)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
