"""Perception geometry: from a scan and the camera's estimate to the inputs of
the control law (eq. 3 and the obstacle distances below eq. 29).

* ``d = |p~|``, ``beta = atan2(y~, x~)`` (eq. 3, body frame, so theta is 0).
* The LOS is the segment from the follower's centre to the predecessor's
  estimated centre. Each obstacle point is left of it when the cross product
  ``p~ x o`` is >= 0 (the "signed line distance" of Sec. 3).
* ``d_l, d_r``: least distance from points on each side to the LOS *segment*.
* ``d_Wl, d_Wr``: least distance from the robot to points on each side.
* Points within ``mask_radius`` of the predecessor's estimate are the
  predecessor itself (it shows up in a real scan) and are ignored.
* ``rear_mask`` (half-angle, rad; 0 = off): points within that angle of
  straight behind are ignored. A robot whose follower is present (its q
  arrives) passes it, so that follower, which keeps the robot in its own
  camera at about ``d_des`` behind, does not drive the robot's f_l, f_r: the
  paper defines those terms from the static obstacles (Sec. 3, eqs. 26-29),
  and counting the follower pulls the platoon together (a positive feedback).
  With a half-angle below pi/2 the mask never hides a point the robot is
  closing on while it drives forward: for a point at bearing b the range rate
  is ``-u cos b >= 0`` when ``|b| > pi/2`` and ``u >= 0``.

Vectorised over a leading robot axis: ``points`` has shape (M, K, 2) with NaN
rows for missing returns (scans of different lengths are padded); a single
robot passes (K, 2) and gets scalars back.
"""

from __future__ import annotations

import struct

import numpy as np

from agent.control import batch

Array = np.ndarray


def range_bearing(rel: Array) -> tuple[Array, Array]:
    """Eq. (3) in the body frame: ``d = |p~|``, ``beta = atan2(y~, x~)``."""
    rel = np.asarray(rel, dtype=float)
    return np.hypot(rel[..., 0], rel[..., 1]), np.arctan2(rel[..., 1], rel[..., 0])


def pad_scans(scans: list[Array], k: int | None = None) -> Array:
    """Stack variable-length (K_i, 2) scans into (M, K, 2) padded with NaN."""
    if k is None and scans and _same_shape_floats(scans):
        return np.stack(scans)  # nothing to pad: the same array, a third of the time
    k = max((len(s) for s in scans), default=0) if k is None else k
    out = np.full((len(scans), max(k, 1), 2), np.nan)
    for i, s in enumerate(scans):
        n = min(len(s), k)
        if n:
            out[i, :n] = s[:n]
    return out


GRAZING_SLOPE = 3.0
"""drop_isolated: a neighbour counts within ``max(radius, 3 r dphi)`` (r the range,
dphi the angle to the neighbour): a surface seen at incidence above asin(1/3) = 19
degrees returns on adjacent beams closer than that, so only far, grazing stretches
of a wall drop out, never its point nearest the robot or the line of sight."""


def drop_isolated(points: Array, radius: float | Array) -> Array:
    """``controller.scan_filter: isolated``: NaN in place of every return with no
    neighbour (the previous or next point, in beam order) within ``max(radius,
    GRAZING_SLOPE r dphi)``. A real surface returns on adjacent beams a few
    centimetres apart; a ghost echo (a random range on one beam) has no such
    neighbour. Without the filter one ghost on the line of sight, at a clearance
    ``m`` near 0, makes ``f = S(m; delta) / m`` (eqs. 26-29) huge for a scan: the
    bearing bounds jump and the follower turns sharply away from its predecessor
    (the paper's first loss of sight, Sec. 5.3). Works on (K, 2) or (M, K, 2)
    padded with NaN rows (missing returns), like the functions below."""
    pts = np.asarray(points, dtype=float)
    if pts.shape[-2] < 2:
        return np.full_like(pts, np.nan)
    r0 = np.asarray(radius, dtype=float)
    if pts.ndim == 3:
        r0 = r0.reshape(-1, 1)
    rng = np.hypot(pts[..., 0], pts[..., 1])
    phi = np.arctan2(pts[..., 1], pts[..., 0])
    keep = np.zeros(pts.shape[:-1], dtype=bool)
    for shift in (1, -1):
        nb = np.roll(pts, shift, axis=-2)
        gap = np.hypot(pts[..., 0] - nb[..., 0], pts[..., 1] - nb[..., 1])
        dphi = np.abs(np.angle(np.exp(1j * (phi - np.roll(phi, shift, axis=-1)))))
        keep |= gap < np.maximum(r0, GRAZING_SLOPE * rng * dphi)  # NaN: no neighbour
    return np.where(keep[..., None], pts, np.nan)


def _same_shape_floats(scans: list[Array]) -> bool:
    """All scans (K, 2) float64 arrays of one length K > 0."""
    first = scans[0]
    if not isinstance(first, np.ndarray) or first.ndim != 2 or not len(first):
        return False
    shape = first.shape
    return shape[1] == 2 and all(
        isinstance(s, np.ndarray) and s.shape == shape and s.dtype == np.float64 for s in scans
    )


def obstacle_distances(
    points: Array, pred: Array, mask_radius: float | Array, rear_mask: float | Array = 0.0
) -> tuple[Array, Array, Array, Array]:
    """``(d_l, d_r, d_wl, d_wr)``; ``inf`` where a side has no obstacle point.
    ``rear_mask``: half-angle of the follower's sector behind (0: none).
    (M, K, 2) points go to :func:`agent.control.batch.obstacle_distances_batch`
    (the same bits, faster) when it takes them."""
    if batch.obstacle_fits(points, pred):
        return batch.obstacle_distances_batch(points, pred, mask_radius, rear_mask)
    pts = np.asarray(points, dtype=float)
    single = pts.ndim == 2
    if single:
        pts = pts[None]
    pr = np.asarray(pred, dtype=float).reshape(-1, 2)
    px, py = pr[:, 0:1], pr[:, 1:2]
    ox, oy = pts[..., 0], pts[..., 1]
    ok = np.isfinite(ox) & np.isfinite(oy)
    # Mask the predecessor's own returns.
    mr = np.asarray(mask_radius, dtype=float).reshape(-1, 1)
    ok &= np.hypot(ox - px, oy - py) > mr
    rm = np.asarray(rear_mask, dtype=float).reshape(-1, 1)
    if np.any(rm > 0):
        # |bearing| >= pi - rear_mask <=> the point lies in the sector behind
        ok &= ~((rm > 0) & (np.abs(np.arctan2(oy, ox)) >= np.pi - rm))
    cross = px * oy - py * ox
    left = ok & (cross >= 0)
    right = ok & (cross < 0)
    pp = np.maximum(px * px + py * py, 1e-12)
    t = np.clip((ox * px + oy * py) / pp, 0.0, 1.0)
    seg = np.hypot(ox - t * px, oy - t * py)
    rng = np.hypot(ox, oy)
    inf = np.inf

    def least(vals: Array, mask: Array) -> Array:
        return (
            np.min(np.where(mask, vals, inf), axis=-1)
            if vals.shape[-1]
            else np.full(vals.shape[0], inf)
        )

    out = (least(seg, left), least(seg, right), least(rng, left), least(rng, right))
    if single:
        return tuple(float(v[0]) for v in out)  # type: ignore[return-value]
    return out


def compensate_motion(points: Array, pose_at_scan: Array, pose_now: Array) -> Array:
    """Re-express scan points taken at ``pose_at_scan`` in the frame of
    ``pose_now`` (both from odometry, (x, y, theta)). A LiDAR runs at 5-10 Hz
    while the loop runs at 50-100 Hz: without this a 0.1 s old scan is off by
    5 cm at 0.5 m/s. Works on (K, 2) or (M, K, 2) with poses (3,) or (M, 3);
    (M, K, 2) goes to :func:`agent.control.batch.compensate_motion_batch` (the
    same bits, faster) when it takes them."""
    if batch.compensate_fits(points, pose_at_scan, pose_now):
        return batch.compensate_motion_batch(points, pose_at_scan, pose_now)
    if batch.compensate_fits_one(points, pose_at_scan, pose_now):
        return batch.compensate_motion_batch(points[None], pose_at_scan[None], pose_now[None])[0]
    pts = np.asarray(points, dtype=float)
    a = np.asarray(pose_at_scan, dtype=float)
    b = np.asarray(pose_now, dtype=float)
    if pts.ndim == 2:
        pts, a, b = pts[None], a[None], b[None]
        squeeze = True
    else:
        squeeze = False
    ca, sa = np.cos(a[:, 2:3]), np.sin(a[:, 2:3])
    wx = a[:, 0:1] + ca * pts[..., 0] - sa * pts[..., 1]
    wy = a[:, 1:2] + sa * pts[..., 0] + ca * pts[..., 1]
    cb, sb = np.cos(b[:, 2:3]), np.sin(b[:, 2:3])
    dx, dy = wx - b[:, 0:1], wy - b[:, 1:2]
    out = np.stack([cb * dx + sb * dy, -sb * dx + cb * dy], axis=-1)
    return out[0] if squeeze else out


# -- one robot, fast ---------------------------------------------------------------
#
# The robot's tick (agent/runtime/tick.py) and a replay run the two functions
# above for one robot on every tick: ~70 us, mostly numpy's per-call overhead
# on (1, K) arrays and the (K, 2) stack in between. The two below are the same
# element-wise operations in the same order (so the same bits:
# tests/unit/test_perception_fast.py checks it with hypothesis against the
# two above), on 1-D x and y arrays, and, in a replay, with the scan's
# world-frame points kept from one tick to the next while the scan and the
# pose it was taken at do not change (a 10 Hz scan in a 100 Hz loop is
# compensated ten times).

_WORLD: list[tuple[Array, bytes, Array]] = []
"""The last scan's world-frame points: (points, pose at scan as bytes, (2, K)
x and y), kept only when the caller says the points are frozen (a replay's
decoder made them, read-only, and nobody else holds them); ``points`` is
compared by identity (the entry holds it, so its id cannot be reused), the
pose by its bits (-0.0 is not 0.0 here)."""


def _world_xy(points: Array, a: tuple[float, float, float], reuse: bool) -> Array:
    """The first half of :func:`compensate_motion`: the points in the frame the
    pose ``a`` is expressed in, as a (2, K) array of x and y."""
    key = struct.pack("<3d", *a)
    if reuse and _WORLD:
        p0, k0, w = _WORLD[0]
        if p0 is points and k0 == key:
            return w
    th = np.asarray([a[2]])
    ca, sa = np.cos(th), np.sin(th)
    px, py = points[:, 0], points[:, 1]
    w = np.empty((2, len(points)))
    w[0] = a[0] + ca * px - sa * py
    w[1] = a[1] + sa * px + ca * py
    if reuse and not points.flags.writeable:
        _WORLD[:] = [(points, key, w)]
    return w


def compensate_motion_xy(
    points: Array,
    pose_at_scan: tuple[float, float, float],
    pose_now: tuple[float, float, float],
    reuse: bool = False,
) -> Array:
    """:func:`compensate_motion` for one robot (poses as (x, y, theta)), as a
    (2, K) array of x and y: the same products and sums, so the same bits.
    ``reuse``: ``points`` is a frozen, read-only reading (a replay's): its
    world-frame points may be kept for the next call with the same scan and pose."""
    w = _world_xy(points, pose_at_scan, reuse)
    th = np.asarray([pose_now[2]])
    cb, sb = float(np.cos(th)[0]), float(np.sin(th)[0])
    d = w - np.array([[pose_now[0]], [pose_now[1]]])  # dx, dy
    k = np.array([[[cb], [-sb]], [[sb], [cb]]])
    # x = cb dx + sb dy, y = -sb dx + cb dy, as compensate_motion sums them
    return k[0] * d[0] + k[1] * d[1]


def obstacle_distances_xy(
    o: Array, px: float, py: float, mask_radius: float, rear_mask: float = 0.0
) -> tuple[float, float, float, float]:
    """:func:`obstacle_distances` for one robot's points as a (2, K) array of x
    and y and the predecessor at (px, py): the same element-wise operations on
    the two rows, so the same bits."""
    if not o.shape[1]:
        return (np.inf,) * 4
    ox, oy = o[0], o[1]
    ok = np.isfinite(ox) & np.isfinite(oy)
    ok &= np.hypot(ox - px, oy - py) > mask_radius
    if rear_mask > 0:
        # ~(|bearing| >= pi - rear) where the point is finite (else ok is False already)
        ok &= np.abs(np.arctan2(oy, ox)) < np.pi - rear_mask
    cross = px * oy - py * ox
    left = ok & (cross >= 0)
    right = ok & (cross < 0)
    s = px * px + py * py
    pp = s if s >= 1e-12 or s != s else 1e-12  # np.maximum(s, 1e-12)
    t = (ox * px + oy * py) / pp
    # np.clip(t, 0, 1) in place; where t is -0.0 this keeps -0.0 (clip: 0.0),
    # which changes no bit of seg (t px, t py are then zeros, and hypot
    # ignores the sign of a zero)
    np.maximum(t, 0.0, out=t)
    np.minimum(t, 1.0, out=t)
    seg = np.hypot(ox - t * px, oy - t * py)  # distance to the LOS segment
    rng = np.hypot(ox, oy)
    least = np.minimum.reduce
    inf = np.inf
    return (
        float(least(seg, where=left, initial=inf)),
        float(least(seg, where=right, initial=inf)),
        float(least(rng, where=left, initial=inf)),
        float(least(rng, where=right, initial=inf)),
    )
