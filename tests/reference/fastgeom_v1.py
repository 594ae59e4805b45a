# Verbatim copies of FastGeometry.clearance and FastGeometry.segment_clearance from
# sim_bridge/world/fastgeom.py at commit 9138402 (before their kernels were fused into
# fastgeom_jit.clearance_full / segment_clearance_full), as plain functions taking
# the FastGeometry as ``self``: benchmarks/cases/sim.py sets them back on the class
# for the reference step of sim.study_a.cpu_step_fast. Only this comment, the
# imports and the indentation differ.
"""FastGeometry's two queries of commit 9138402."""

from __future__ import annotations

from typing import Any

import numpy as np

from sim_bridge.world import fastgeom_jit, fastpath
from sim_bridge.world.fastgeom import _max, _min


def clearance(self: Any, pts: np.ndarray) -> np.ndarray:
    """World._clearance_chunk for (M, 2) points."""
    px, py = pts[:, 0], pts[:, 1]
    if fastpath.jit_enabled():
        inside = self._inside_jit(px, py)
        out = np.empty(len(pts))
        fastgeom_jit.clearance(
            px, py, self.sx, self.sy, self.ex, self.ey, self.ee_safe,
            self.cx, self.cy, self.cr, inside, out,
        )  # fmt: skip
        return out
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


def segment_clearance(self: Any, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """World._segment_clearance_chunk for (M, 2) segment ends a, b."""
    m = len(a)
    if fastpath.jit_enabled():
        ins = self._inside_jit(
            np.concatenate([a[:, 0], b[:, 0]]), np.concatenate([a[:, 1], b[:, 1]])
        )
        out = np.empty(m)
        fastgeom_jit.segment_clearance(
            a, b, self.sx, self.sy, self.ex, self.ey, self.ee_safe, self.qx, self.qy,
            self.cx, self.cy, self.cr, ins[:m] | ins[m:], out,
        )  # fmt: skip
        return out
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
