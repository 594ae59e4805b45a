"""Seeded random courses for sweeps: disc fields of a given density with a guaranteed
free route for the leader, and corridors of a given width with 90-degree turns.

A course is a scenario mapping (docs/scenarios.md) built from its parameters alone
(kind, density or width, robots, length, index): the same parameters give the same
course on any machine, so a sweep's run id can name a course by its parameters and a
dask worker can rebuild it. ``platoon-sweep`` also writes each one to ``D/courses/``,
so one run can be looked at again with ``platoon-sim --scenario D/courses/NAME.yaml``.

Disc field: the leader's route is a polyline from the start (0, 0) through a waypoint
every ``spacing`` m, each at a random lateral offset, to (length, 0). Discs (radius in
[r_min, r_max]) are drawn uniformly over the field until they cover ``density`` of its
area; a disc closer than ``r + free`` to the route (or to the line of robots at the
start) is not placed. So a corridor of half-width ``free`` around the whole route is
free of obstacles: the leader has a route whatever the density; whether the followers,
which see only their predecessor and the lidar, get through is what a sweep measures.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from agent.core.schema import ConfigError

DISC_DEFAULTS: dict[str, Any] = {
    "density": 0.05,
    "robots": 3,
    "length": 12.0,
    "width": 6.0,
    "spacing": 3.0,
    "free": 0.6,
    "r_min": 0.15,
    "r_max": 0.4,
    "duration": 90.0,
}
"""density: covered fraction of the field's area; free: the route corridor's half-width (m)."""

CORRIDOR_DEFAULTS: dict[str, Any] = {
    "width": 2.4,
    "robots": 3,
    "turns": 2,
    "segment": 6.0,
    "duration": 120.0,
}
"""width: wall to wall (m); turns: 90-degree turns, alternating left/right (a staircase)."""

COURSE_KINDS = {"discs": DISC_DEFAULTS, "corridor": CORRIDOR_DEFAULTS}
SPACING = 1.0
"""Distance between robots at the start (m): inside (d_col, d_con) of the shipped configs."""
WALL = 0.1


def _need(ok: bool, flag: str, key: str, value: Any, why: str) -> None:
    if not ok:
        raise ConfigError(f"{flag} {key}", value, why)


def _check_discs(f: dict[str, Any], flag: str) -> None:
    _need(0 <= f["density"] < 0.6, flag, "density", f["density"], "must be in [0, 0.6)")
    _need(0 < f["r_min"] <= f["r_max"], flag, "r_min", f["r_min"], "needs 0 < r_min <= r_max")
    ok = f["free"] > 0.2 and 2 * f["free"] <= f["width"] - 0.4
    _need(ok, flag, "free", f["free"], "must be > 0.2 and <= (width - 0.4) / 2")
    for k in ("length", "spacing", "duration"):
        _need(f[k] > 0, flag, k, f[k], "must be > 0")


def _check_corridor(f: dict[str, Any], flag: str) -> None:
    _need(0.8 <= f["width"] <= 20, flag, "width", f["width"], "must be in [0.8, 20] m")
    ok = isinstance(f["turns"], int) and 0 <= f["turns"] <= 20
    _need(ok, flag, "turns", f["turns"], "must be an integer in [0, 20]")
    _need(f["segment"] >= 2 * f["width"], flag, "segment", f["segment"], "must be >= 2 * width")
    _need(f["duration"] > 0, flag, "duration", f["duration"], "must be > 0")


def check_course(kind: str, params: dict[str, Any], flag: str = "--course") -> dict[str, Any]:
    """The course's parameters with the defaults filled in; ConfigError naming a bad one."""
    defaults = COURSE_KINDS[kind]
    for k in params:
        _need(k in defaults, flag, k, params[k], f"unknown for {kind} (one of {sorted(defaults)})")
    full = {**defaults, **params}
    for k, v in full.items():
        ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
        _need(ok, flag, k, v, "must be a number")
    ok = isinstance(full["robots"], int) and 2 <= full["robots"] <= 1000
    _need(ok, flag, "robots", full["robots"], "must be an integer in [2, 1000]")
    (_check_discs if kind == "discs" else _check_corridor)(full, flag)
    return full


def _rng(kind: str, index: int, params: dict[str, Any]) -> np.random.Generator:
    """A generator seeded from the course's own parameters (not Python's salted hash)."""
    import hashlib
    import json

    key = json.dumps([kind, index, sorted(params.items())], default=str)
    return np.random.default_rng(int(hashlib.sha256(key.encode()).hexdigest()[:16], 16))


def point_polyline_distance(pts: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(N,) distance of each point (N, 2) to a polyline (K, 2)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    ap = pts[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    return np.sqrt(((pts[:, None, :] - near) ** 2).sum(-1)).min(axis=1)


def disc_route(p: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """The leader's route (K, 2): the line of robots at the start, then waypoints."""
    n_wp = max(1, math.ceil(p["length"] / p["spacing"]))
    xs = np.linspace(0.0, p["length"], n_wp + 1)[1:]
    half = p["width"] / 2 - p["free"] - 0.2
    ys = rng.uniform(-half, half, size=n_wp) * 0.5
    ys[-1] = 0.0
    tail = -(p["robots"] - 1) * SPACING
    # rounded as the scenario YAML writes it: the route checked is the route driven
    return np.round(np.vstack([[[tail, 0.0], [0.0, 0.0]], np.column_stack([xs, ys])]), 4)


def disc_field(p: dict[str, Any], index: int) -> tuple[list[list[float]], np.ndarray]:
    """(discs [[x, y, r], ...], route) of disc-field course ``index``."""
    rng = _rng("discs", index, p)
    route = disc_route(p, rng)
    x0, x1 = 0.5, p["length"] + 1.0
    y0, y1 = -p["width"] / 2, p["width"] / 2
    target = p["density"] * (x1 - x0) * (y1 - y0)
    covered, discs, tries = 0.0, [], 0
    while covered < target and tries < 200_000:
        tries += 1
        r = float(rng.uniform(p["r_min"], p["r_max"]))
        c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        if point_polyline_distance(c[None], route)[0] < r + p["free"]:
            continue
        discs.append([round(float(c[0]), 4), round(float(c[1]), 4), round(r, 4)])
        covered += math.pi * r * r
    return discs, route


def corridor_route(p: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """A staircase centre line (K, 2) from behind the robots through ``turns`` turns."""
    tail = -(p["robots"] - 1) * SPACING - p["width"]
    pts = [np.array([tail, 0.0]), np.array([0.0, 0.0])]
    heading = np.array([1.0, 0.0])
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    pts.append(pts[-1] + heading * p["segment"])
    for _ in range(int(p["turns"])):
        heading = np.array([-heading[1], heading[0]]) * side
        side = -side
        length = float(rng.uniform(1.0, 1.5)) * p["segment"]
        pts.append(pts[-1] + heading * length)
    return np.round(np.array(pts), 4)


def _offset(line: np.ndarray, d: float) -> np.ndarray:
    """The polyline offset by d to its left (mitred corners)."""
    seg = np.diff(line, axis=0)
    n = np.column_stack([-seg[:, 1], seg[:, 0]]) / np.linalg.norm(seg, axis=1)[:, None]
    out = [line[0] + d * n[0]]
    for k in range(1, len(line) - 1):
        m = n[k - 1] + n[k]
        out.append(line[k] + d * m / (1.0 + float(n[k - 1] @ n[k])))
    out.append(line[-1] + d * n[-1])
    return np.array(out)


def course_scenario(params: dict[str, Any]) -> dict[str, Any]:
    """The scenario mapping of a course (its parameters with ``kind`` and ``index``)."""
    p = dict(params)
    kind, index = p.pop("kind"), int(p.pop("index"))
    p = check_course(kind, p)
    n = int(p["robots"])
    name = f"{kind}-{index}"
    world: dict[str, Any]
    if kind == "discs":
        discs, route = disc_field(p, index)
        tail = float(route[0, 0])
        world = {
            "bounds": [tail - 1.5, -p["width"] / 2, p["length"] + 1.5, p["width"] / 2],
            "discs": [{"center": [x, y], "radius": r} for x, y, r in discs],
        }
        desc = f"disc field, density {p['density']}, {len(discs)} discs, free route +-{p['free']} m"
    else:
        route = corridor_route(p, _rng("corridor", index, p))
        walls: list[dict[str, Any]] = []
        for side in (1.0, -1.0):
            off = np.round(_offset(route, side * (p["width"] / 2 + WALL / 2)), 4)
            for a, b in itertools.pairwise(off.tolist()):
                walls.append({"start": a, "end": b, "thickness": WALL})
        lo, hi = route.min(axis=0) - p["width"] - 1, route.max(axis=0) + p["width"] + 1
        world = {"bounds": [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])], "walls": walls}
        desc = f"corridor {p['width']} m wide, {p['turns']} turns"
    robots = [{"id": "leader", "pose": [0.0, 0.0, 0.0]}]
    robots += [{"id": f"f{i}", "pose": [-i * SPACING, 0.0, 0.0]} for i in range(1, n)]
    return {
        "name": name,
        "description": f"generated: {desc} (sim_bridge/sweep/courses.py)",
        "robot_config": "study_a",
        "duration": float(p["duration"]),
        "dt": 0.01,
        "seed": index,
        "monitor": {"settle_seconds": 3},
        "world": world,
        "robots": robots,
        "leader": {"waypoints": [[round(float(x), 4), round(float(y), 4)] for x, y in route[2:]]},
    }


def route_of(params: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
    """(the route the course guarantees free, the checked parameters): for tests and plots."""
    p = dict(params)
    kind, index = p.pop("kind"), int(p.pop("index"))
    p = check_course(kind, p)
    if kind == "discs":
        return disc_field(p, index)[1], p
    return corridor_route(p, _rng("corridor", index, p)), p
