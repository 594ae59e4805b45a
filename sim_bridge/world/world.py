"""The static world of the simulation: walls, discs and polygons, and the geometric queries on it.

The paper (Sec. 3) models a planar workspace ``W`` with static obstacles ``O_j``; the free
space is ``W_f = W minus the union of O_j``. This module answers the three questions the
simulator and the monitor ask about ``W_f``, for ``M`` query points at once (leading robot
axis, numpy broadcasting, no Python loop over beams or segments):

* :meth:`World.clearance` -- signed distance of a point to the nearest obstacle surface
  (negative inside an obstacle). A disc robot of radius ``r`` collides iff ``clearance < r``,
  which is the paper's ``d_W > r_i`` of (4).
* :meth:`World.segment_clearance` -- distance of a segment to the obstacles, 0 when it crosses
  one. The line of sight ``L_i`` of Sec. 3, condition 2, is clear iff this is ``> 0``.
* :meth:`World.raycast` -- first hit along rays, for the synthetic LiDAR; other robots are
  passed as extra discs because they move and the world does not.

Representation: every obstacle outline is a set of segments ``(S, 2, 2)`` (walls become thin
rectangles of their thickness, polygons their edges), discs are ``(D, 3)`` rows
``[cx, cy, radius]``, and closed outlines (wall rectangles, polygons) are kept for the
inside test (crossing-number parity). ``bounds`` describe the arena: everything *outside*
the box is solid, i.e. four boundary walls of unbounded thickness whose inner faces are
exactly the box edges (a robot that leaves the arena is inside an obstacle, never "free").

Large queries are processed in chunks of robots so memory stays bounded (about
``_CHUNK_ELEMS`` float64 per temporary) and the cost grows linearly with ``M``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sim_bridge.world import fastpath
from sim_bridge.world.fastgeom import FastGeometry

_CHUNK_ELEMS = 1 << 20
"""Upper bound on elements of one (robots x beams x shapes) temporary; ~8 MB of float64."""


def _check_vec2(value: object, name: str) -> None:
    """Raise ``ValueError("name: ...")`` unless ``value`` is a finite 2-vector."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a list of 2 numbers [x, y]") from None
    if arr.shape != (2,):
        raise ValueError(f"{name}: must be a list of 2 numbers [x, y], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite")


def _check_positive(value: object, name: str) -> None:
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise ValueError(f"{name}: must be a number")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")


def _prefixed(exc: ValueError, prefix: str) -> ValueError:
    """Re-root a child's ``"field: reason"`` message under ``prefix`` (``walls[2].start: ...``)."""
    return ValueError(f"{prefix}.{exc}")


@dataclass
class WallConfig:
    """A straight wall from ``start`` to ``end``: a rectangle ``thickness`` wide, centred on it.

    The rectangle ends exactly at ``start`` and ``end`` (no end caps), so two walls meant to
    meet at a corner should overlap by half a thickness.
    """

    start: list[float]
    end: list[float]
    thickness: float = 0.1

    def validate(self) -> None:
        _check_vec2(self.start, "start")
        _check_vec2(self.end, "end")
        _check_positive(self.thickness, "thickness")
        if np.allclose(np.asarray(self.start, float), np.asarray(self.end, float), atol=1e-12):
            raise ValueError("end: must differ from start (a wall needs a length)")


@dataclass
class DiscConfig:
    """A round obstacle (pillar, tree, barrel)."""

    center: list[float]
    radius: float

    def validate(self) -> None:
        _check_vec2(self.center, "center")
        _check_positive(self.radius, "radius")


@dataclass
class PolygonConfig:
    """A simple (non-self-intersecting) polygon; the vertex order may be either way round."""

    points: list[list[float]]

    def validate(self) -> None:
        if not isinstance(self.points, list | tuple) or len(self.points) < 3:
            raise ValueError("points: a polygon needs at least 3 points")
        for i, p in enumerate(self.points):
            _check_vec2(p, f"points[{i}]")
        pts = np.asarray(self.points, dtype=float)
        if abs(_shoelace_area(pts)) <= 1e-12:
            raise ValueError("points: polygon has zero area (collinear or repeated points)")


@dataclass
class WorldConfig:
    """Scenario section describing the static world.

    ``bounds = [xmin, ymin, xmax, ymax]`` closes the arena: outside the box is solid.
    """

    bounds: list[float] | None = None
    walls: list[WallConfig] = field(default_factory=list)
    discs: list[DiscConfig] = field(default_factory=list)
    polygons: list[PolygonConfig] = field(default_factory=list)

    def validate(self) -> None:
        if self.bounds is not None:
            b = np.asarray(self.bounds, dtype=float) if len(self.bounds) == 4 else None
            if b is None or b.shape != (4,):
                raise ValueError("bounds: must be [xmin, ymin, xmax, ymax]")
            if not np.all(np.isfinite(b)):
                raise ValueError("bounds: must be finite")
            if not (b[0] < b[2] and b[1] < b[3]):
                raise ValueError("bounds: need xmin < xmax and ymin < ymax")
        for name in ("walls", "discs", "polygons"):
            for i, item in enumerate(getattr(self, name)):
                try:
                    item.validate()
                except ValueError as exc:
                    raise _prefixed(exc, f"{name}[{i}]") from None


def _shoelace_area(pts: np.ndarray) -> float:
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def wall_rectangle(start: np.ndarray, end: np.ndarray, thickness: float) -> np.ndarray:
    """The (4, 2) corners of a wall: the segment start-end widened by ``thickness/2`` each side."""
    start = np.asarray(start, dtype=float)
    end = np.asarray(end, dtype=float)
    t = (end - start) / np.linalg.norm(end - start)
    n = np.array([-t[1], t[0]]) * (0.5 * thickness)
    return np.array([start + n, end + n, end - n, start - n])


class Geometry(NamedTuple):
    """Plain-list geometry for telemetry drawing (JSON/YAML friendly)."""

    segments: list[list[list[float]]]
    """Every obstacle outline edge ``[[x0, y0], [x1, y1]]``, arena edges included."""
    discs: list[list[float]]
    """``[cx, cy, radius]`` per disc."""
    polygons: list[list[list[float]]]
    """Closed outlines (wall rectangles first, then polygons), vertex lists."""


def point_segment_sq(
    px: np.ndarray, py: np.ndarray, ax: np.ndarray, ay: np.ndarray, ex: np.ndarray, ey: np.ndarray
) -> np.ndarray:
    """Squared distance from points (p) to segments a + s e, s in [0, 1]; broadcasts.

    A zero-length segment degenerates to its point (the 1/|e|^2 guard).
    """
    wx = px - ax
    wy = py - ay
    ee = ex * ex + ey * ey
    s = np.clip((wx * ex + wy * ey) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    dx = wx - s * ex
    dy = wy - s * ey
    return dx * dx + dy * dy


class World:
    """Static obstacles plus the geometric queries used by the sensors and the monitor."""

    def __init__(
        self,
        walls: list[tuple[np.ndarray, np.ndarray, float]] | None = None,
        discs: np.ndarray | None = None,
        polygons: list[np.ndarray] | None = None,
        bounds: tuple[float, float, float, float] | None = None,
    ) -> None:
        outlines = [wall_rectangle(s, e, th) for s, e, th in walls or []]
        outlines += [np.asarray(p, dtype=float).reshape(-1, 2) for p in polygons or []]
        # Counter-clockwise, so every outline edge has its solid side on the left.
        outlines = [p if _shoelace_area(p) > 0 else p[::-1].copy() for p in outlines]
        self.polygons: list[np.ndarray] = outlines
        self.discs: np.ndarray = (
            np.zeros((0, 3)) if discs is None else np.asarray(discs, dtype=float).reshape(-1, 3)
        )
        self.bounds: tuple[float, float, float, float] | None = (
            None if bounds is None else tuple(float(v) for v in bounds)  # type: ignore[assignment]
        )

        # Closed outlines as consecutive edges, grouped per outline for the parity test.
        edges = [np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in outlines]
        self._poly_edges = np.concatenate(edges) if edges else np.zeros((0, 2, 2))
        counts = [len(p) for p in outlines]
        self._poly_starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)

        segs = [self._poly_edges]
        if self.bounds is not None:
            x0, y0, x1, y1 = self.bounds
            # Clockwise: the solid (outside the arena) is on the left of each edge, too.
            box = np.array([[x0, y0], [x0, y1], [x1, y1], [x1, y0]])
            segs.append(np.stack([box, np.roll(box, -1, axis=0)], axis=1))
        self.segments: np.ndarray = np.concatenate(segs).reshape(-1, 2, 2)
        # Start point and edge vector, the form every kernel uses.
        self._sa = self.segments[:, 0, :].copy()
        self._se = self.segments[:, 1, :] - self.segments[:, 0, :]
        self._fast = FastGeometry(self)
        """The same queries with per-world constants precomputed (fastgeom.py)."""

    @classmethod
    def from_config(cls, cfg: WorldConfig) -> World:
        """Build from a validated :class:`WorldConfig` (validated again here: cheap, and safe)."""
        cfg.validate()
        return cls(
            walls=[
                (np.asarray(w.start, float), np.asarray(w.end, float), float(w.thickness))
                for w in cfg.walls
            ],
            discs=np.array([[*d.center, d.radius] for d in cfg.discs], dtype=float).reshape(-1, 3),
            polygons=[np.asarray(p.points, dtype=float) for p in cfg.polygons],
            bounds=None if cfg.bounds is None else tuple(cfg.bounds),  # type: ignore[arg-type]
        )

    # ------------------------------------------------------------------ inside tests

    def _inside_solid(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """(M,) True where the point lies in a closed outline or outside the arena bounds.

        Crossing number: a horizontal ray to +x crosses an outline an odd number of times
        iff the point is inside (half-open rule on y, so vertices are counted once).
        """
        inside = np.zeros(px.shape, dtype=bool)
        if self.bounds is not None:
            x0, y0, x1, y1 = self.bounds
            inside |= (px < x0) | (px > x1) | (py < y0) | (py > y1)
        if len(self._poly_edges):
            a = self._poly_edges[:, 0, :]
            b = self._poly_edges[:, 1, :]
            ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
            y = py[:, None]
            straddle = (ay > y) != (by > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_cross = ax + (y - ay) * (bx - ax) / (by - ay)
            crossing = straddle & (px[:, None] < x_cross)
            parity = np.add.reduceat(crossing.astype(np.int8), self._poly_starts, axis=1) & 1
            inside |= parity.any(axis=1)
        return inside

    # ------------------------------------------------------------------ queries

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """(M,) distance from each point to the nearest obstacle surface; negative inside.

        Inside an obstacle the value is minus the distance to the nearest surface. With no
        obstacles at all the clearance is ``inf``. A disc robot of radius r at ``p`` touches
        an obstacle iff ``clearance(p) < r``.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        nshape = max(1, len(self.segments) + len(self.discs))
        step = max(1, _CHUNK_ELEMS // nshape)
        chunk = self._fast.clearance if fastpath.enabled() else self._clearance_chunk
        if len(pts) <= step:
            return chunk(pts)
        out = np.empty(len(pts))
        for i in range(0, len(pts), step):
            out[i : i + step] = chunk(pts[i : i + step])
        return out

    def _clearance_chunk(self, pts: np.ndarray) -> np.ndarray:
        px, py = pts[:, 0], pts[:, 1]
        dist = np.full(len(pts), np.inf)
        in_disc = np.zeros(len(pts), dtype=bool)
        if len(self.segments):
            d2 = point_segment_sq(
                px[:, None],
                py[:, None],
                self._sa[:, 0],
                self._sa[:, 1],
                self._se[:, 0],
                self._se[:, 1],
            )
            dist = np.sqrt(d2.min(axis=1))
        if len(self.discs):
            c = self.discs
            signed = np.hypot(px[:, None] - c[:, 0], py[:, None] - c[:, 1]) - c[:, 2]
            dist = np.minimum(dist, np.abs(signed).min(axis=1))
            in_disc = (signed < 0).any(axis=1)
        inside = in_disc | self._inside_solid(px, py)
        return np.where(inside, -dist, dist)

    def segment_clearance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(M,) least distance between segment a-b and any obstacle; 0.0 if it touches one.

        Zero when the segment crosses an outline, passes within a disc, or has an end inside
        a solid region (so a segment wholly inside an obstacle is 0 too). ``inf`` if the
        world is empty. This is the line-of-sight test of Sec. 3, condition 2.
        """
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        nshape = max(1, len(self.segments) + len(self.discs))
        step = max(1, _CHUNK_ELEMS // (4 * nshape))
        chunk = (
            self._fast.segment_clearance if fastpath.enabled() else self._segment_clearance_chunk
        )
        if len(a) <= step:
            return chunk(a, b)
        out = np.empty(len(a))
        for i in range(0, len(a), step):
            out[i : i + step] = chunk(a[i : i + step], b[i : i + step])
        return out

    def _segment_clearance_chunk(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ax, ay = a[:, 0:1], a[:, 1:2]
        ux, uy = b[:, 0:1] - ax, b[:, 1:2] - ay  # query segment a + t u
        dist = np.full(len(a), np.inf)
        if len(self.segments):
            px, py = self._sa[:, 0], self._sa[:, 1]
            ex, ey = self._se[:, 0], self._se[:, 1]
            qx, qy = px + ex, py + ey
            # Proper crossing: the ends of each segment lie strictly on opposite sides of the
            # other. Touching/collinear contacts give a zero end-point distance below.
            o1 = ux * (py - ay) - uy * (px - ax)
            o2 = ux * (qy - ay) - uy * (qx - ax)
            o3 = ex * (ay - py) - ey * (ax - px)
            o4 = ex * (ay + uy - py) - ey * (ax + ux - px)
            cross = (o1 * o2 < 0) & (o3 * o4 < 0)
            d2 = np.minimum(
                np.minimum(
                    point_segment_sq(ax, ay, px, py, ex, ey),
                    point_segment_sq(ax + ux, ay + uy, px, py, ex, ey),
                ),
                np.minimum(
                    point_segment_sq(px, py, ax, ay, ux, uy),
                    point_segment_sq(qx, qy, ax, ay, ux, uy),
                ),
            )
            d2 = np.where(cross, 0.0, d2)
            dist = np.sqrt(d2.min(axis=1))
        if len(self.discs):
            c = self.discs
            dc = np.sqrt(point_segment_sq(c[:, 0], c[:, 1], ax, ay, ux, uy)) - c[:, 2]
            dist = np.minimum(dist, dc.min(axis=1))
        ends_inside = self._inside_solid(a[:, 0], a[:, 1]) | self._inside_solid(b[:, 0], b[:, 1])
        return np.where(ends_inside, 0.0, np.maximum(dist, 0.0))

    def raycast(
        self,
        origins: np.ndarray,
        angles: np.ndarray,
        max_range: float,
        extra_discs: np.ndarray | None = None,
        exclude: np.ndarray | None = None,
    ) -> np.ndarray:
        """(M, K) range to the first surface along each ray, ``inf`` if none within max_range.

        ``angles`` are world-frame ray directions per robot. ``extra_discs`` (E, 3) are moving
        discs (the other robots); ``exclude[m]`` is the index into ``extra_discs`` that robot
        ``m`` must not see (its own body), -1 for none. A ray that starts inside a disc or
        a solid reports where it leaves it (a robot pushed into a wall still gets ranges).

        Cost is kept down three ways, all loop-free: per robot, shapes beyond ``max_range``
        and outline edges facing away from the origin are culled and the survivors padded
        to a common count (:func:`_compact`); the dense (robots x shapes x beams) search runs
        in float32 and only the winner is recomputed in float64; robots are processed in
        chunks so temporaries stay near ``_CHUNK_ELEMS`` elements and time grows linearly
        with M.
        """
        org = np.asarray(origins, dtype=float).reshape(-1, 2)
        ang = np.asarray(angles, dtype=float)
        if ang.ndim == 1:
            ang = np.broadcast_to(ang, (len(org), ang.shape[0]))
        m_count, k_count = ang.shape
        if m_count != len(org):
            raise ValueError(f"angles: expected {len(org)} rows, got {m_count}")
        discs = self.discs
        own = np.full(m_count, -1, dtype=np.intp)
        if extra_discs is not None and len(extra_discs):
            extra = np.asarray(extra_discs, dtype=float).reshape(-1, 3)
            discs = np.concatenate([self.discs, extra])
            if exclude is not None:
                ex = np.asarray(exclude, dtype=np.intp)
                if ex.shape != (m_count,):
                    raise ValueError(f"exclude: expected shape ({m_count},), got {ex.shape}")
                own = np.where(ex >= 0, ex + len(self.discs), -1)
        if fastpath.jit_enabled():
            return self._fast.raycast(org, ang, float(max_range), discs, own)
        out = np.full((m_count, k_count), np.inf)
        # Budget by the static shapes plus a typical neighbourhood; a crowd denser than that is
        # split further in _raycast_chunk once the real candidate counts are known.
        nshape = len(self.segments) + len(self.discs) + 16
        step = max(1, _CHUNK_ELEMS // (k_count * nshape))
        for i in range(0, m_count, step):
            sl = slice(i, i + step)
            out[sl] = self._raycast_chunk(org[sl], ang[sl], float(max_range), discs, own[sl])
        return out

    def _raycast_chunk(
        self, org: np.ndarray, ang: np.ndarray, max_range: float, discs: np.ndarray, own: np.ndarray
    ) -> np.ndarray:
        m, k = ang.shape
        cos = np.cos(ang)  # (m, k), float64
        sin = np.sin(ang)
        ox, oy = org[:, 0:1], org[:, 1:2]  # (m, 1)
        best = np.full(ang.shape, np.inf)

        if len(self.segments):
            sa, se = self._sa, self._se
            near = point_segment_sq(ox, oy, sa[:, 0], sa[:, 1], se[:, 0], se[:, 1])
            near = near <= max_range * max_range  # (m, S)
            # Back-face culling: a ray from free space enters a solid through an edge whose
            # line has the origin on its outer (right) side, so edges facing away cannot be
            # the first hit. Origins inside a solid keep every edge (they see back faces).
            facing = se[:, 0] * (oy - sa[:, 1]) - se[:, 1] * (ox - sa[:, 0]) <= 0
            facing |= self._inside_solid(org[:, 0], org[:, 1])[:, None]
            idx, keep = _compact(near & facing)  # (m, s)
            if m > 1 and m * k * idx.shape[1] > 4 * _CHUNK_ELEMS:
                return self._split_chunk(org, ang, max_range, discs, own)
            if idx.shape[1]:
                best = self._ray_segments(cos, sin, ox, oy, idx, keep)

        if len(discs):
            cx, cy, r = discs[:, 0], discs[:, 1], discs[:, 2]
            reach = np.hypot(cx - ox, cy - oy) - r <= max_range  # (m, D)
            reach &= np.arange(len(discs)) != own[:, None]
            idx, keep = _compact(reach)
            if m > 1 and m * k * idx.shape[1] > 4 * _CHUNK_ELEMS:
                return self._split_chunk(org, ang, max_range, discs, own)
            if idx.shape[1]:
                best = np.minimum(
                    best, _ray_discs(cos, sin, cx[idx] - ox, cy[idx] - oy, r[idx], keep)
                )

        best[best > max_range] = np.inf
        return best

    def _split_chunk(
        self, org: np.ndarray, ang: np.ndarray, max_range: float, discs: np.ndarray, own: np.ndarray
    ) -> np.ndarray:
        """Halve a chunk whose candidate set turned out too large for the memory budget."""
        h = len(org) // 2
        lo = self._raycast_chunk(org[:h], ang[:h], max_range, discs, own[:h])
        hi = self._raycast_chunk(org[h:], ang[h:], max_range, discs, own[h:])
        return np.concatenate([lo, hi])

    def _ray_segments(
        self,
        cos: np.ndarray,
        sin: np.ndarray,
        ox: np.ndarray,
        oy: np.ndarray,
        idx: np.ndarray,
        keep: np.ndarray,
    ) -> np.ndarray:
        """(m, k) first-hit range against the candidate segments ``idx`` of each robot.

        Cone test: seen from the origin, with the segment ends ``a, b`` ordered so that
        ``a x b > 0``, ray ``d`` hits iff ``c1 = a x d >= 0`` and ``c2 = d x b >= 0``. The
        range is ``t = (a x b) / (d x (b - a)) = (a x b) / (c1 + c2)``, so the dense part only
        computes ``1/t = (c1 + c2) q`` with ``q = 1 / (a x b)`` and keeps the largest. That
        avoids divisions and the ``s in [0, 1]`` bookkeeping, and is watertight at shared
        vertices (``a x d`` and ``d x a`` are exact negatives in floating point, so a ray
        through a rectangle corner always hits one of its two edges).

        The dense search runs in float32 (half the memory traffic); the winning segment's
        range is then recomputed in float64, so the result is exact to float64 rounding.
        """
        sa, se = self._sa, self._se
        ax = sa[idx, 0] - ox  # (m, s) segment ends relative to the origin
        ay = sa[idx, 1] - oy
        bx = ax + se[idx, 0]
        by = ay + se[idx, 1]
        axb = ax * by - ay * bx
        swap = axb < 0
        ax, bx = np.where(swap, bx, ax), np.where(swap, ax, bx)
        ay, by = np.where(swap, by, ay), np.where(swap, ay, by)
        axb = np.abs(axb)
        # Padded slots and segments collinear with the origin (seen edge-on) never hit.
        q = np.where(keep & (axb > 0), 1.0 / np.where(axb > 0, axb, 1.0), 0.0)

        f32 = np.float32
        dx = cos.astype(f32)[:, None, :]  # (m, 1, k)
        dy = sin.astype(f32)[:, None, :]
        ax32, ay32 = ax.astype(f32)[:, :, None], ay.astype(f32)[:, :, None]
        bx32, by32 = bx.astype(f32)[:, :, None], by.astype(f32)[:, :, None]
        c1 = ax32 * dy - ay32 * dx  # (m, s, k)
        c2 = dx * by32 - dy * bx32
        inv_t = c1 + c2
        inv_t *= q.astype(f32)[:, :, None]
        np.copyto(inv_t, f32(0.0), where=np.minimum(c1, c2) < 0)
        j = inv_t.argmax(axis=1)  # (m, k) winning candidate per beam
        hit = np.take_along_axis(inv_t, j[:, None, :], axis=1)[:, 0, :] > 0

        # Exact float64 range for the winner: t = (a x b) / (d x (b - a)).
        rows = np.arange(len(idx))[:, None]
        wax, way, wbx, wby = ax[rows, j], ay[rows, j], bx[rows, j], by[rows, j]
        den = cos * (wby - way) - sin * (wbx - wax)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (wax * wby - way * wbx) / den
        return np.where(hit & (den > 0), t, np.inf)

    # ------------------------------------------------------------------ drawing helpers

    def bounding_box(self) -> tuple[float, float, float, float] | None:
        """``(xmin, ymin, xmax, ymax)`` of all geometry (the arena if bounded); None if empty."""
        if self.bounds is not None:
            return self.bounds
        xs: list[np.ndarray] = []
        ys: list[np.ndarray] = []
        if len(self.segments):
            xs.append(self.segments[:, :, 0].ravel())
            ys.append(self.segments[:, :, 1].ravel())
        if len(self.discs):
            c = self.discs
            xs += [c[:, 0] - c[:, 2], c[:, 0] + c[:, 2]]
            ys += [c[:, 1] - c[:, 2], c[:, 1] + c[:, 2]]
        if not xs:
            return None
        x = np.concatenate(xs)
        y = np.concatenate(ys)
        return (float(x.min()), float(y.min()), float(x.max()), float(y.max()))

    def as_geometry(self) -> Geometry:
        """Plain lists of segments, discs and closed outlines, for telemetry drawing."""
        return Geometry(
            segments=self.segments.tolist(),
            discs=self.discs.tolist(),
            polygons=[p.tolist() for p in self.polygons],
        )


def _ray_discs(
    cos: np.ndarray,
    sin: np.ndarray,
    wx: np.ndarray,
    wy: np.ndarray,
    r: np.ndarray,
    keep: np.ndarray,
) -> np.ndarray:
    """(m, k) first-hit range against candidate discs (centres ``w`` relative to the origin).

    Along the ray, ``p = w . d`` is the closest approach and the ray meets the circle at
    ``t = p -/+ sqrt(p^2 - c)`` with ``c = |w|^2 - r^2``. From outside (``c > 0``) a hit needs
    ``p^2 >= c`` and ``p > 0`` and is the near root; from inside (``c < 0``) it is the far
    root. As for segments, the search runs in float32 and the winner is recomputed in
    float64.
    """
    c = np.where(keep, wx * wx + wy * wy - r * r, np.inf)  # (m, d); padded slots never hit
    f32 = np.float32
    dx = cos.astype(f32)[:, None, :]
    dy = sin.astype(f32)[:, None, :]
    p = wx.astype(f32)[:, :, None] * dx + wy.astype(f32)[:, :, None] * dy  # (m, d, k)
    disc = p * p
    disc -= c.astype(f32)[:, :, None]
    inside = c < 0
    h = np.sqrt(np.maximum(disc, f32(0.0)))
    t = p - h
    if inside.any():
        t = np.where(inside[:, :, None], p + h, t)
        ok = (disc >= 0) & ((p > 0) | inside[:, :, None])
    else:
        ok = (disc >= 0) & (p > 0)
    np.copyto(t, f32(np.inf), where=~ok)
    j = t.argmin(axis=1)  # (m, k)
    rows = np.arange(len(wx))[:, None]
    hit = np.isfinite(np.take_along_axis(t, j[:, None, :], axis=1)[:, 0, :])
    # float64 recompute for the winner
    jx, jy, jc, jin = wx[rows, j], wy[rows, j], c[rows, j], inside[rows, j]
    pp = jx * cos + jy * sin
    dd = pp * pp - jc
    hh = np.sqrt(np.maximum(dd, 0.0))
    t64 = np.where(jin, pp + hh, pp - hh)
    return np.where(hit, np.maximum(t64, 0.0), np.inf)


def _compact(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the column indices where ``mask`` holds, left-packed and padded.

    Returns ``(idx, keep)`` of shape (m, n_max): ``idx`` indexes the original columns (padded
    with 0) and ``keep`` marks the real entries. This turns per-robot culling into one dense
    array, so the kernels stay loop-free.
    """
    n_max = int(mask.sum(axis=1).max()) if mask.size else 0
    if n_max == mask.shape[1]:
        return np.broadcast_to(np.arange(n_max), mask.shape), mask
    order = np.argsort(~mask, axis=1, kind="stable")[:, :n_max]
    return order, np.take_along_axis(mask, order, axis=1)
