"""Small-batch kernels for :class:`sim_bridge.world.world.World`'s per-step queries.

Why a second set: a platoon of 5 robots queries the world with arrays of 4-5 rows,
so each numpy call costs its fixed overhead (about a microsecond), not its
arithmetic. The reference kernels in ``world.py`` recompute per-world constants
on every call (segment edge vectors, squared lengths, polygon edge slopes),
evaluate the same point-to-segment distances four times in four calls, run the
inside test twice and enter an ``np.errstate`` context each time. These kernels
compute every constant once per world (:class:`FastGeometry`), stack the four
point-to-segment distances of the line-of-sight test into two calls and do the
inside test once for both ends of every segment.

Identity: every float here is the same IEEE expression, evaluated in the same
order on the same operands, as in the reference kernels (numpy's element-wise
``+ - * /``, ``sqrt`` and ``min`` are correctly rounded and do not depend on the
array's shape), so the results are bit for bit the reference's;
``tests/unit/test_fast_world.py`` checks that on random worlds. Only guards
change form: a zero divisor is replaced where its quotient is never used,
instead of suppressing the warning.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim_bridge.world import fastgeom_jit, fastpath

if TYPE_CHECKING:
    from sim_bridge.world.world import World

_min = np.minimum
_max = np.maximum


class FastGeometry:
    """Every per-world constant the queries need, computed once from a World."""

    def __init__(self, world: World) -> None:
        pe = world._poly_edges
        self.n_edges = len(pe)
        self.pax, self.pay = pe[:, 0, 0].copy(), pe[:, 0, 1].copy()
        self.pbx, self.pby = pe[:, 1, 0].copy(), pe[:, 1, 1].copy()
        self.pdx = self.pbx - self.pax
        pdy = self.pby - self.pay
        # Where by == ay no point straddles the edge, so the quotient is unused.
        self.pdy = np.where(pdy == 0, 1.0, pdy)
        self.starts = world._poly_starts
        self.bounds = world.bounds
        sa, se = world._sa, world._se
        self.n_seg = len(sa)
        self.sx, self.sy = sa[:, 0].copy(), sa[:, 1].copy()
        self.ex, self.ey = se[:, 0].copy(), se[:, 1].copy()
        ee = self.ex * self.ex + self.ey * self.ey
        self.ee_safe = np.where(ee > 0, ee, 1.0)
        self.qx, self.qy = self.sx + self.ex, self.sy + self.ey
        # Both ends of every segment, then every disc centre: the points whose
        # distance to a query segment the line-of-sight test needs.
        d = world.discs
        self.n_disc = len(d)
        self.cx, self.cy, self.cr = d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy()
        self.pts_x = np.concatenate([self.sx, self.qx, self.cx])
        self.pts_y = np.concatenate([self.sy, self.qy, self.cy])
        self.has_bounds = self.bounds is not None
        self.bounds_arr = np.asarray(self.bounds if self.bounds is not None else [0.0] * 4, float)
        # The same constants packed per kind, for the one-call kernels
        # (fastgeom_jit.clearance_full / segment_clearance_full): fewer arguments.
        self.poly = np.array([self.pax, self.pay, self.pby, self.pdx, self.pdy], dtype=float)
        self.segs = np.array(
            [self.sx, self.sy, self.ex, self.ey, self.ee_safe, self.qx, self.qy], dtype=float
        )
        self.disc_rows = np.array([self.cx, self.cy, self.cr], dtype=float)

    def _inside_jit(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        out = np.empty(len(px), dtype=bool)
        fastgeom_jit.inside_solid(
            px, py, self.has_bounds, self.bounds_arr, self.pax, self.pay, self.pby,
            self.pdx, self.pdy, self.starts, out,
        )  # fmt: skip
        return out

    def inside_solid(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """World._inside_solid, same crossing-number rule."""
        if fastpath.jit_enabled():
            return self._inside_jit(px, py)
        if self.bounds is not None:
            x0, y0, x1, y1 = self.bounds
            inside = (px < x0) | (px > x1) | (py < y0) | (py > y1)
        else:
            inside = np.zeros(px.shape, dtype=bool)
        if self.n_edges:
            y = py[:, None]
            straddle = (self.pay > y) != (self.pby > y)
            x_cross = self.pax + (y - self.pay) * self.pdx / self.pdy
            crossing = straddle & (px[:, None] < x_cross)
            parity = np.add.reduceat(crossing.astype(np.int8), self.starts, axis=1) & 1
            inside |= parity.any(axis=1)
        return inside

    def clearance(self, pts: np.ndarray) -> np.ndarray:
        """World._clearance_chunk for (M, 2) points."""
        if fastpath.jit_enabled():  # inside_solid then clearance, in one call
            return fastgeom_jit.clearance_full(
                pts, self.has_bounds, self.bounds_arr, self.poly, self.starts, self.segs,
                self.disc_rows,
            )  # fmt: skip
        px, py = pts[:, 0], pts[:, 1]
        dist = np.full(len(pts), np.inf)
        if self.n_seg:
            wx = px[:, None] - self.sx
            wy = py[:, None] - self.sy
            s = _min(_max((wx * self.ex + wy * self.ey) / self.ee_safe, 0.0), 1.0)
            dx = wx - s * self.ex
            dy = wy - s * self.ey
            dist = np.sqrt((dx * dx + dy * dy).min(axis=1))
        inside = self.inside_solid(px, py)
        if self.n_disc:
            signed = np.hypot(px[:, None] - self.cx, py[:, None] - self.cy) - self.cr
            dist = _min(dist, np.abs(signed).min(axis=1))
            inside |= (signed < 0).any(axis=1)
        return np.where(inside, -dist, dist)

    def segment_clearance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """World._segment_clearance_chunk for (M, 2) segment ends a, b."""
        m = len(a)
        if fastpath.jit_enabled():  # the ends' solid test, then the distances, in one call
            return fastgeom_jit.segment_clearance_full(
                a, b, self.has_bounds, self.bounds_arr, self.poly, self.starts, self.segs,
                self.disc_rows,
            )  # fmt: skip
        ax, ay = a[:, 0:1], a[:, 1:2]
        ux, uy = b[:, 0:1] - ax, b[:, 1:2] - ay  # query segment a + t u
        n, nd = self.n_seg, self.n_disc
        dist = np.full(m, np.inf)
        if n or nd:
            # Every world point (segment ends p, q; disc centres) against each query
            # segment: point_segment_sq(point, a, u), and w = point - a is also
            # what the orientation tests o1, o2 need.
            wx = self.pts_x - ax  # (m, 2n + nd)
            wy = self.pts_y - ay
            uu = ux * ux + uy * uy
            t = _min(_max((wx * ux + wy * uy) / np.where(uu > 0, uu, 1.0), 0.0), 1.0)
            dx = wx - t * ux
            dy = wy - t * uy
            d2_pts = dx * dx + dy * dy
        if n:
            # Both query ends against every world segment: point_segment_sq(end, p, e).
            ends_x = np.concatenate([ax, ax + ux], axis=1)  # (m, 2): a, then b = a + u
            ends_y = np.concatenate([ay, ay + uy], axis=1)
            vx = ends_x[:, :, None] - self.sx  # (m, 2, n)
            vy = ends_y[:, :, None] - self.sy
            s = _min(_max((vx * self.ex + vy * self.ey) / self.ee_safe, 0.0), 1.0)
            ex_ = vx - s * self.ex
            ey_ = vy - s * self.ey
            d2_ends = ex_ * ex_ + ey_ * ey_
            # Proper crossing: the ends of each segment strictly on opposite sides.
            o12 = ux * wy[:, : 2 * n] - uy * wx[:, : 2 * n]
            o34 = self.ex * vy - self.ey * vx
            cross = (o12[:, :n] * o12[:, n:] < 0) & (o34[:, 0] * o34[:, 1] < 0)
            d2 = _min(
                _min(d2_ends[:, 0], d2_ends[:, 1]),
                _min(d2_pts[:, :n], d2_pts[:, n : 2 * n]),
            )
            d2 = np.where(cross, 0.0, d2)
            dist = np.sqrt(d2.min(axis=1))
        if nd:
            dc = np.sqrt(d2_pts[:, 2 * n :]) - self.cr
            dist = _min(dist, dc.min(axis=1))
        inside = self.inside_solid(
            np.concatenate([a[:, 0], b[:, 0]]), np.concatenate([a[:, 1], b[:, 1]])
        )
        ends_inside = inside[:m] | inside[m:]
        return np.where(ends_inside, 0.0, _max(dist, 0.0))

    def raycast(
        self, org: np.ndarray, ang: np.ndarray, max_range: float, discs: np.ndarray, own: np.ndarray
    ) -> np.ndarray:
        """World.raycast for every robot at once, compiled (numba only: the numpy
        version is the reference's own chunked search)."""
        cos = np.cos(ang)  # the trigonometry stays numpy's, as in the reference
        sin = np.sin(ang)
        inside = self._inside_jit(np.ascontiguousarray(org[:, 0]), np.ascontiguousarray(org[:, 1]))
        out = np.empty(ang.shape)
        d = np.ascontiguousarray(discs, dtype=float).reshape(-1, 3)
        fastgeom_jit.raycast(
            np.ascontiguousarray(org[:, 0]), np.ascontiguousarray(org[:, 1]),
            np.ascontiguousarray(ang, dtype=float), cos, sin,
            max_range, self.sx, self.sy, self.ex, self.ey, self.ee_safe, inside,
            d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy(), own, out,
        )  # fmt: skip
        return out
