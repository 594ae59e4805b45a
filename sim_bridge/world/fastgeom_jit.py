"""numba kernels for the world's per-step queries (the ``fast`` extra).

Why compiled loops: for a platoon of 5 the numpy kernels of ``fastgeom.py`` are
still about 40 array calls of a microsecond each for a handful of elements; a
loop over (query, shape) pairs does the same arithmetic with no temporaries in
a few microseconds.

Identity with the numpy kernels (and so with the reference ones in
``world.py``): each element is the same IEEE expression in the same order
(numba compiles without fast-math, so no reassociation and no fused
multiply-add), ``math.hypot`` and ``math.sqrt`` are the same libm calls numpy
makes, and minima propagate NaN as ``np.minimum``/``ndarray.min`` do.
``tests/unit/test_fast_world.py`` checks all three on random worlds.

Without numba (``pip install 'platoon[fast]'``) :data:`AVAILABLE` is False and
the numpy kernels run instead, with identical results.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

_numba: Any
try:
    import numba as _numba
except ImportError:  # the pure-numpy kernels in fastgeom.py take over
    _numba = None

AVAILABLE = _numba is not None


def _jit(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Compiled (cached on disk, so a later process loads it) when numba is
    installed; the plain function otherwise (never called then: fastpath.jit_enabled())."""
    if _numba is None:
        return fn
    return _numba.njit(cache=True, nogil=True)(fn)


@_jit
def _nmin(a: float, b: float) -> float:
    """np.minimum for two floats: NaN if either is."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a < b else b


@_jit
def _nmax(a: float, b: float) -> float:
    if a != a:
        return a
    if b != b:
        return b
    return a if a > b else b


@_jit
def _unit(s: float) -> float:
    """np.clip(s, 0, 1), NaN kept."""
    if s < 0.0:
        return 0.0
    if s > 1.0:
        return 1.0
    return s


@_jit
def _pss(px: float, py: float, ax: float, ay: float, ex: float, ey: float, ee: float) -> float:
    """world.point_segment_sq for one point and one segment; ``ee`` the guarded |e|^2."""
    wx = px - ax
    wy = py - ay
    s = _unit((wx * ex + wy * ey) / ee)
    dx = wx - s * ex
    dy = wy - s * ey
    return dx * dx + dy * dy


@_jit
def inside_solid(
    px: np.ndarray,
    py: np.ndarray,
    has_bounds: bool,
    bounds: np.ndarray,
    pax: np.ndarray,
    pay: np.ndarray,
    pby: np.ndarray,
    pdx: np.ndarray,
    pdy: np.ndarray,
    starts: np.ndarray,
    out: np.ndarray,
) -> None:
    """World._inside_solid into ``out``: outside the bounds, or an odd crossing count."""
    n_out = len(starts)
    n_edges = len(pax)
    for i in range(len(px)):
        x = px[i]
        y = py[i]
        ins = False
        if has_bounds:
            ins = (x < bounds[0]) or (x > bounds[2]) or (y < bounds[1]) or (y > bounds[3])
        o = 0
        while not ins and o < n_out:
            lo = starts[o]
            hi = starts[o + 1] if o + 1 < n_out else n_edges
            count = 0
            for e in range(lo, hi):
                straddle = (pay[e] > y) != (pby[e] > y)  # short-circuits the division
                if straddle and x < pax[e] + (y - pay[e]) * pdx[e] / pdy[e]:
                    count += 1
            ins = (count & 1) == 1
            o += 1
        out[i] = ins


@_jit
def clearance(
    px: np.ndarray,
    py: np.ndarray,
    sx: np.ndarray,
    sy: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    ee: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    cr: np.ndarray,
    inside: np.ndarray,
    out: np.ndarray,
) -> None:
    """World._clearance_chunk into ``out``; ``inside`` holds the solid test, and
    becomes solid-or-in-a-disc."""
    n, nd = len(sx), len(cx)
    for i in range(len(px)):
        x = px[i]
        y = py[i]
        dist = math.inf
        if n:
            best = math.inf
            for s in range(n):
                best = _nmin(best, _pss(x, y, sx[s], sy[s], ex[s], ey[s], ee[s]))
            dist = math.sqrt(best)
        if nd:
            best = math.inf
            for c in range(nd):
                signed = math.hypot(x - cx[c], y - cy[c]) - cr[c]
                best = _nmin(best, abs(signed))
                if signed < 0:
                    inside[i] = True
            dist = _nmin(dist, best)
        out[i] = -dist if inside[i] else dist


@_jit
def segment_clearance(
    a: np.ndarray,
    b: np.ndarray,
    sx: np.ndarray,
    sy: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    ee: np.ndarray,
    qx: np.ndarray,
    qy: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    cr: np.ndarray,
    ends_inside: np.ndarray,
    out: np.ndarray,
) -> None:
    """World._segment_clearance_chunk into ``out``; ``ends_inside`` the solid test of
    either end."""
    n, nd = len(sx), len(cx)
    for i in range(len(a)):
        ax = a[i, 0]
        ay = a[i, 1]
        ux = b[i, 0] - ax
        uy = b[i, 1] - ay
        bx = ax + ux  # the far end as the reference forms it (not b itself)
        by = ay + uy
        uu = ux * ux + uy * uy
        if not uu > 0:
            uu = 1.0
        dist = math.inf
        if n:
            best = math.inf
            for s in range(n):
                o1 = ux * (sy[s] - ay) - uy * (sx[s] - ax)
                o2 = ux * (qy[s] - ay) - uy * (qx[s] - ax)
                o3 = ex[s] * (ay - sy[s]) - ey[s] * (ax - sx[s])
                o4 = ex[s] * (by - sy[s]) - ey[s] * (bx - sx[s])
                if (o1 * o2 < 0) and (o3 * o4 < 0):
                    d2 = 0.0
                else:
                    d2 = _nmin(
                        _nmin(
                            _pss(ax, ay, sx[s], sy[s], ex[s], ey[s], ee[s]),
                            _pss(bx, by, sx[s], sy[s], ex[s], ey[s], ee[s]),
                        ),
                        _nmin(
                            _pss(sx[s], sy[s], ax, ay, ux, uy, uu),
                            _pss(qx[s], qy[s], ax, ay, ux, uy, uu),
                        ),
                    )
                best = _nmin(best, d2)
            dist = math.sqrt(best)
        if nd:
            best = math.inf
            for c in range(nd):
                best = _nmin(best, math.sqrt(_pss(cx[c], cy[c], ax, ay, ux, uy, uu)) - cr[c])
            dist = _nmin(dist, best)
        out[i] = 0.0 if ends_inside[i] else _nmax(dist, 0.0)


@_jit
def clearance_full(
    pts: np.ndarray,
    has_bounds: bool,
    bounds: np.ndarray,
    poly: np.ndarray,
    starts: np.ndarray,
    segs: np.ndarray,
    discs: np.ndarray,
) -> np.ndarray:
    """FastGeometry.clearance's two calls (:func:`inside_solid` then
    :func:`clearance` on ``pts[:, 0]``, ``pts[:, 1]``) in one: the same loops on
    the same values, the world's constants packed per kind (``poly`` rows pax,
    pay, pby, pdx, pdy; ``segs`` sx, sy, ex, ey, ee_safe, qx, qy; ``discs`` cx,
    cy, cr), so a call unboxes 7 arguments instead of 23."""
    m = pts.shape[0]
    px = pts[:, 0]
    py = pts[:, 1]
    inside = np.empty(m, dtype=np.bool_)
    inside_solid(
        px, py, has_bounds, bounds, poly[0], poly[1], poly[2], poly[3], poly[4], starts, inside
    )
    out = np.empty(m)
    clearance(
        px, py, segs[0], segs[1], segs[2], segs[3], segs[4], discs[0], discs[1], discs[2],
        inside, out,
    )  # fmt: skip
    return out


@_jit
def segment_clearance_full(
    a: np.ndarray,
    b: np.ndarray,
    has_bounds: bool,
    bounds: np.ndarray,
    poly: np.ndarray,
    starts: np.ndarray,
    segs: np.ndarray,
    discs: np.ndarray,
) -> np.ndarray:
    """FastGeometry.segment_clearance's work in one call: :func:`inside_solid` on
    the 2 M ends (a's, then b's, as the two concatenates laid them out), either
    end inside, then :func:`segment_clearance`; constants packed as in
    :func:`clearance_full`."""
    m = a.shape[0]
    xs = np.empty(2 * m)
    ys = np.empty(2 * m)
    for i in range(m):
        xs[i] = a[i, 0]
        ys[i] = a[i, 1]
        xs[m + i] = b[i, 0]
        ys[m + i] = b[i, 1]
    ins = np.empty(2 * m, dtype=np.bool_)
    inside_solid(
        xs, ys, has_bounds, bounds, poly[0], poly[1], poly[2], poly[3], poly[4], starts, ins
    )
    ends = np.empty(m, dtype=np.bool_)
    for i in range(m):
        ends[i] = ins[i] or ins[m + i]
    out = np.empty(m)
    segment_clearance(
        a, b, segs[0], segs[1], segs[2], segs[3], segs[4], segs[5], segs[6], discs[0],
        discs[1], discs[2], ends, out,
    )  # fmt: skip
    return out


@_jit
def all_positive(a: np.ndarray, b: np.ndarray) -> bool:
    """``a.min() > 0 and b.min() > 0`` for non-empty float arrays in one call
    (a NaN fails, as its min would)."""
    for i in range(len(a)):
        if not a[i] > 0:
            return False
    for i in range(len(b)):  # noqa: SIM110 - a plain loop for numba (no generators)
        if not b[i] > 0:
            return False
    return True


@_jit
def monitor_accumulate(
    d: np.ndarray,
    beta: np.ndarray,
    d_col: np.ndarray,
    d_con: np.ndarray,
    beta_con: np.ndarray,
    clear: np.ndarray,
    los: np.ndarray,
    hit_obst: np.ndarray,
    hit_robot: np.ndarray,
    min_d: np.ndarray,
    max_d: np.ndarray,
    max_beta_ratio: np.ndarray,
    min_obst: np.ndarray,
    min_los: np.ndarray,
    bad: np.ndarray,
) -> int:
    """The per-follower part of one Monitor step (monitor_fast.update_fast): running
    minima/maxima in place (``np.fmin``/``np.fmax`` semantics: a NaN newcomer is
    ignored), ``bad[j]`` set where a hard constraint broke; returns the number of
    visibility breaks. ``d_col``, ``d_con``, ``beta_con`` are (M-1,) arrays."""
    breaks = 0
    for j in range(len(d)):
        dj = d[j]
        bj = beta[j]
        far = dj >= d_con[j]
        fov = bj >= beta_con[j]
        blocked = los[j] <= 0.0
        if far or fov or blocked:
            breaks += 1
        bad[j] = (dj <= d_col[j]) or far or fov or blocked or hit_obst[j + 1] or hit_robot[j + 1]
        if dj < min_d[j] or min_d[j] != min_d[j]:
            min_d[j] = dj
        if dj > max_d[j] or max_d[j] != max_d[j]:
            max_d[j] = dj
        ratio = bj / beta_con[j]
        if ratio > max_beta_ratio[j] or max_beta_ratio[j] != max_beta_ratio[j]:
            max_beta_ratio[j] = ratio
        c = clear[j + 1]
        if c < min_obst[j] or min_obst[j] != min_obst[j]:
            min_obst[j] = c
        v = los[j]
        if v < min_los[j] or min_los[j] != min_los[j]:
            min_los[j] = v
    return breaks


@_jit
def robot_contacts_pairs(x: np.ndarray, y: np.ndarray, r: np.ndarray, hit: np.ndarray) -> None:
    """monitor.robot_contacts over all pairs, for small platoons: the same test
    ``hypot(dx, dy) < r_i + r_j`` (hypot is even in each argument, the sum exact
    to commute), and the sweep's skipped pairs cannot touch (see there)."""
    m = len(x)
    for i in range(m):
        for j in range(i + 1, m):
            if math.hypot(x[j] - x[i], y[j] - y[i]) < r[j] + r[i]:
                hit[i] = True
                hit[j] = True


@_jit
def _lower(run: np.ndarray, j: int, v: float) -> None:
    """``run[j] = fmin(run[j], v)`` as monitor_accumulate writes it."""
    if v < run[j] or run[j] != run[j]:
        run[j] = v


@_jit
def _raise(run: np.ndarray, j: int, v: float) -> None:
    """``run[j] = fmax(run[j], v)`` as monitor_accumulate writes it."""
    if v > run[j] or run[j] != run[j]:
        run[j] = v


@_jit
def _contacts(poses: np.ndarray, radii: np.ndarray, clear: np.ndarray, hits: np.ndarray) -> int:
    """``hits[0] = clear < 0`` and ``hits[1]`` = robot_contacts_pairs's; returns
    1 if any obstacle hit + 2 if any robot hit."""
    m = poses.shape[0]
    flags = 0
    for i in range(m):
        hits[1, i] = False
        h = clear[i] < 0.0
        hits[0, i] = h
        if h:
            flags |= 1
    for i in range(m):
        for j in range(i + 1, m):
            dist = math.hypot(poses[j, 0] - poses[i, 0], poses[j, 1] - poses[i, 1])
            if dist < radii[j] + radii[i]:
                hits[1, i] = True
                hits[1, j] = True
                flags |= 2
    return flags


@_jit
def monitor_step(
    poses: np.ndarray,
    radii: np.ndarray,
    d: np.ndarray,
    beta: np.ndarray,
    clear: np.ndarray,
    los: np.ndarray,
    limits: np.ndarray,
    min_d: np.ndarray,
    max_d: np.ndarray,
    max_beta_ratio: np.ndarray,
    min_obst: np.ndarray,
    min_los: np.ndarray,
    exits_d: np.ndarray,
    exits_b: np.ndarray,
    exit_d: np.ndarray,
    exit_b: np.ndarray,
    q: np.ndarray,
    q_sum: np.ndarray,
    hits: np.ndarray,
    bad: np.ndarray,
) -> int:
    """One Monitor step's array work in one call (monitor_fast.update_fast, for a
    platoon of at most ``_PAIRS_UP_TO``): what :func:`robot_contacts_pairs`,
    ``clear < 0``, :func:`monitor_accumulate`, the envelope-exit counts
    (``exits += exit.astype(bool)``, ``exit`` bools) and ``q_sum += q`` did, in
    that arithmetic, and the three ``any()`` after them. ``limits`` is (3, M-1):
    d_col, d_con, beta_con; ``hits`` (2, M) is written: obstacle hit, robot hit;
    ``bad`` (M-1,) as monitor_accumulate's. Returns ``breaks * 8 + 4 * any(bad) +
    2 * any(robot hit) + any(obstacle hit)``. The running q minimum stays numpy's
    ``np.fmin`` (its choice between signed zeros is not restated here)."""
    flags = _contacts(poses, radii, clear, hits)
    breaks = 0
    for j in range(len(d)):
        dj = d[j]
        bj = beta[j]
        far = dj >= limits[1, j]
        fov = bj >= limits[2, j]
        blocked = los[j] <= 0.0
        vis_break = far or fov or blocked
        breaks += vis_break
        bad[j] = (dj <= limits[0, j]) or vis_break or hits[0, j + 1] or hits[1, j + 1]
        flags |= 4 * bad[j]
        _lower(min_d, j, dj)
        _raise(max_d, j, dj)
        _raise(max_beta_ratio, j, bj / limits[2, j])
        _lower(min_obst, j, clear[j + 1])
        _lower(min_los, j, los[j])
        exits_d[j] += exit_d[j]
        exits_b[j] += exit_b[j]
        q_sum[j] += q[j]
    return breaks * 8 + flags


@_jit
def move_anchors(
    p: np.ndarray, anchor: np.ndarray, anchor_t: np.ndarray, t: float, distance: float
) -> float:
    """Monitor.progress's anchors in place: a robot farther than ``distance`` from
    its anchor moves it to where it is now, at ``t``; returns the latest anchor
    time (``anchor_t.max()``, NaN-propagating as numpy's)."""
    latest = -math.inf
    for i in range(len(p)):
        if math.hypot(p[i, 0] - anchor[i, 0], p[i, 1] - anchor[i, 1]) > distance:
            anchor[i, 0] = p[i, 0]
            anchor[i, 1] = p[i, 1]
            anchor_t[i] = t
        latest = _nmax(latest, anchor_t[i])
    return latest


@_jit
def _seg_candidates(
    x0: float,
    y0: float,
    inside: bool,
    mr2: float,
    sx: np.ndarray,
    sy: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    ee: np.ndarray,
    sax: np.ndarray,
    say: np.ndarray,
    sbx: np.ndarray,
    sby: np.ndarray,
    q32: np.ndarray,
) -> int:
    """The segments within reach and facing the origin, in index order (as
    world._compact packs them): their ends seen from the origin, ordered so that
    a x b > 0, and 1 / (a x b) in float32 (0 when seen edge-on)."""
    ns = 0
    for s in range(len(sx)):
        near = _pss(x0, y0, sx[s], sy[s], ex[s], ey[s], ee[s]) <= mr2
        facing = ex[s] * (y0 - sy[s]) - ey[s] * (x0 - sx[s]) <= 0 or inside
        if near and facing:
            ax = sx[s] - x0
            ay = sy[s] - y0
            bx = ax + ex[s]
            by = ay + ey[s]
            axb = ax * by - ay * bx
            if axb < 0:
                ax, bx = bx, ax
                ay, by = by, ay
            axb = abs(axb)
            sax[ns] = ax
            say[ns] = ay
            sbx[ns] = bx
            sby[ns] = by
            q32[ns] = np.float32(1.0 / axb) if axb > 0 else np.float32(0.0)
            ns += 1
    return ns


@_jit
def _disc_candidates(
    x0: float,
    y0: float,
    max_range: float,
    own: int,
    dcx: np.ndarray,
    dcy: np.ndarray,
    dr: np.ndarray,
    wx: np.ndarray,
    wy: np.ndarray,
    cc: np.ndarray,
    rr: np.ndarray,
) -> int:
    """The discs within reach but the robot's own: centre from the origin,
    |w|^2 - r^2 (negative: the origin is inside) and the radius."""
    nd = 0
    for c in range(len(dcx)):
        reach = math.hypot(dcx[c] - x0, dcy[c] - y0) - dr[c] <= max_range
        if reach and c != own:
            wx[nd] = dcx[c] - x0
            wy[nd] = dcy[c] - y0
            cc[nd] = wx[nd] * wx[nd] + wy[nd] * wy[nd] - dr[c] * dr[c]
            rr[nd] = dr[c]
            nd += 1
    return nd


@_jit
def _seg_hit(
    cb: float, sb: float, ax: float, ay: float, bx: float, by: float, q: np.float32
) -> np.float32:
    """World._ray_segments' float32 cone test of one (beam, segment): 1/t, 0 on
    a cone miss, NaN where it gives NaN."""
    zero = np.float32(0.0)
    dx = np.float32(cb)
    dy = np.float32(sb)
    c1 = np.float32(ax) * dy - np.float32(ay) * dx
    c2 = dx * np.float32(by) - dy * np.float32(bx)
    inv = (c1 + c2) * q
    if c1 == c1 and c2 == c2 and (c1 < zero or c2 < zero):
        inv = zero
    return inv


@_jit
def _seg_range(cb: float, sb: float, ax: float, ay: float, bx: float, by: float) -> float:
    """The float64 range along the beam to the winning segment (``inf`` if it
    is not ahead)."""
    den = cb * (by - ay) - sb * (bx - ax)
    if not den > 0:
        return math.inf
    return (ax * by - ay * bx) / den


@_jit
def _beam_segments(
    cb: float,
    sb: float,
    ns: int,
    sax: np.ndarray,
    say: np.ndarray,
    sbx: np.ndarray,
    sby: np.ndarray,
    q32: np.ndarray,
) -> float:
    """World._ray_segments for one beam: float32 cone test and largest 1/t (the
    first of equal values, as argmax; a NaN is argmax's pick and misses), then
    the winner's range in float64."""
    top = np.float32(0.0)
    j = -1
    for s in range(ns):
        inv = _seg_hit(cb, sb, sax[s], say[s], sbx[s], sby[s], q32[s])
        if inv != inv:
            return math.inf
        if inv > top:
            top = inv
            j = s
    if j < 0:
        return math.inf
    return _seg_range(cb, sb, sax[j], say[j], sbx[j], sby[j])


@_jit
def _disc_hit(cb: float, sb: float, wx: float, wy: float, cc: float) -> np.float32:
    """world._ray_discs' float32 root of one (beam, disc): ``inf`` on a miss,
    NaN where it gives NaN."""
    zero = np.float32(0.0)
    dx = np.float32(cb)
    dy = np.float32(sb)
    p = np.float32(wx) * dx + np.float32(wy) * dy
    disc = p * p - np.float32(cc)
    inside = cc < 0
    h = np.sqrt(disc if (disc > zero or disc != disc) else zero)
    t = p + h if inside else p - h
    if not (disc >= zero and (p > zero or inside)):
        t = np.float32(np.inf)
    return t


@_jit
def _disc_range(cb: float, sb: float, wx: float, wy: float, cc: float) -> float:
    """The float64 range along the beam to the winning disc."""
    pp = wx * cb + wy * sb
    dd = pp * pp - cc
    hh = math.sqrt(dd if (dd > 0 or dd != dd) else 0.0)
    return _nmax(pp + hh if cc < 0 else pp - hh, 0.0)


@_jit
def _beam_discs(
    cb: float, sb: float, nd: int, wx: np.ndarray, wy: np.ndarray, cc: np.ndarray
) -> float:
    """world._ray_discs for one beam: float32 search for the nearest root (argmin's
    tie and NaN rule), then the winner's range in float64."""
    low = np.float32(np.inf)
    j = -1
    for c in range(nd):
        t = _disc_hit(cb, sb, wx[c], wy[c], cc[c])
        if t != t:
            return math.inf
        if t < low:
            low = t
            j = c
    if j < 0:
        return math.inf
    return _disc_range(cb, sb, wx[j], wy[j], cc[j])


# -- angular culling of the ray cast ---------------------------------------------
#
# A beam can hit a segment only inside its cone (the angles between its two ends
# seen from the origin), and a disc only within asin(r / |w|) of its centre's
# bearing. When a robot's beams are evenly spaced (every LiDAR scan's are:
# sensors.beam_angles), each shape's cone is a run of beam indices, so the search
# visits those beams only: about K beams per robot in all, where the per-beam
# search visits K x (segments + discs). The ranges are the per-beam search's bit
# for bit: each beam still meets every shape that can hit it, in index order,
# through the same float32 expressions and the same tie, NaN and winner rules; a
# shape a window leaves out would give that beam a cone miss (1/t = 0, or t =
# inf), which changes nothing. Windows are widened by two beams plus 1e-4 rad
# (float32's angular error in these tests is below 1e-6 rad), and a shape whose
# window is unsure (an end at the origin, a near-degenerate cone, a disc holding
# or nearly holding the origin) is met by every beam. A robot whose inputs are
# not finite and bounded, or whose beams are not evenly spaced, takes the
# per-beam search (:func:`_cast_beams`).

_TWO_PI = 2.0 * math.pi
_PAD = 1e-4
_BIG = 1e15  # |coordinate| bound under which float32 neither overflows nor loses the sign


@_jit
def _even_step(ang: np.ndarray) -> float:
    """The spacing of a row of beam angles when they are finite, increasing,
    evenly spaced to 1e-9 rad and at least 8 to the turn, over less than two
    turns; 0 when not (then the row is cast beam by beam)."""
    k = ang.shape[0]
    if k < 8:
        return 0.0
    a0 = ang[0]
    step = (ang[k - 1] - a0) / (k - 1)
    if not (step > 0 and step < _TWO_PI / 8 and step * (k - 1) < 2.0 * _TWO_PI):
        return 0.0
    for b in range(k):
        if not abs(ang[b] - (a0 + b * step)) <= 1e-9:
            return 0.0
    return step


@_jit
def _window(
    a0: float, step: float, k: int, lo: float, span: float, pad: float, out: np.ndarray
) -> int:
    """The beams b (0 <= b < k, at angle a0 + b step) within [lo - pad, lo +
    span + pad] on the circle (span + 2 pad < 2 pi), as index ranges
    [out[2 r], out[2 r + 1]); returns how many (at most 4)."""
    rel = (lo - a0) % _TWO_PI
    n = 0
    for turn in range(-1, 3):
        w0 = rel + turn * _TWO_PI - pad
        w1 = rel + turn * _TWO_PI + span + pad
        b0 = max(0, math.ceil(w0 / step))
        b1 = min(k, math.floor(w1 / step) + 1)
        if b1 > b0:
            out[2 * n] = b0
            out[2 * n + 1] = b1
            n += 1
    return n


@_jit
def _cullable(
    x0: float,
    y0: float,
    cos: np.ndarray,
    sin: np.ndarray,
    ns: int,
    sax: np.ndarray,
    say: np.ndarray,
    sbx: np.ndarray,
    sby: np.ndarray,
    nd: int,
    wx: np.ndarray,
    wy: np.ndarray,
) -> bool:
    """Every input of one robot's search finite and bounded (so no NaN can
    arise and no float32 value overflows)."""
    if not (abs(x0) < _BIG and abs(y0) < _BIG):
        return False
    for b in range(cos.shape[0]):
        if not (abs(cos[b]) <= 1.0 and abs(sin[b]) <= 1.0):
            return False
    for s in range(ns):
        if not (abs(sax[s]) < _BIG and abs(say[s]) < _BIG):
            return False
        if not (abs(sbx[s]) < _BIG and abs(sby[s]) < _BIG):
            return False
    for c in range(nd):  # noqa: SIM110 (numba compiles no generator into all())
        if not (abs(wx[c]) < _BIG and abs(wy[c]) < _BIG):
            return False
    return True


@_jit
def _cast_beams(
    cos: np.ndarray,
    sin: np.ndarray,
    max_range: float,
    ns: int,
    sax: np.ndarray,
    say: np.ndarray,
    sbx: np.ndarray,
    sby: np.ndarray,
    q32: np.ndarray,
    nd: int,
    wx: np.ndarray,
    wy: np.ndarray,
    cc: np.ndarray,
    out: np.ndarray,
) -> None:
    """One robot's ranges into ``out`` (K,), beam by beam over every candidate."""
    for b in range(cos.shape[0]):
        best = _beam_segments(cos[b], sin[b], ns, sax, say, sbx, sby, q32)
        if nd:
            best = _nmin(best, _beam_discs(cos[b], sin[b], nd, wx, wy, cc))
        out[b] = math.inf if best > max_range else best


@_jit
def _cull_segments(
    cos: np.ndarray,
    sin: np.ndarray,
    a0: float,
    step: float,
    ns: int,
    sax: np.ndarray,
    say: np.ndarray,
    sbx: np.ndarray,
    sby: np.ndarray,
    q32: np.ndarray,
    top: np.ndarray,
    win: np.ndarray,
    dead: np.ndarray,
    idx: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`_beam_segments` of every beam into ``out``, segment by segment over
    the beams of each one's cone."""
    k = cos.shape[0]
    pad = 2.0 * step + _PAD
    for b in range(k):
        top[b] = np.float32(0.0)
        win[b] = -1
        dead[b] = False
    for s in range(ns):
        ax, ay, bx, by, q = sax[s], say[s], sbx[s], sby[s], q32[s]
        if q == 0:
            continue  # edge-on: (c1 + c2) 0 is 0 for every beam (inputs are finite)
        sure = math.hypot(ax, ay) > 1e-9 and math.hypot(bx, by) > 1e-9 and q < 1e30
        span = math.atan2(ax * by - ay * bx, ax * bx + ay * by)
        if sure and span > 0 and span < math.pi:
            n_idx = _window(a0, step, k, math.atan2(ay, ax), span, pad, idx)
        else:
            n_idx, idx[0], idx[1] = 1, 0, k
        for r in range(n_idx):
            for b in range(idx[2 * r], idx[2 * r + 1]):
                inv = _seg_hit(cos[b], sin[b], ax, ay, bx, by, q)
                if inv != inv:
                    dead[b] = True
                elif inv > top[b]:
                    top[b] = inv
                    win[b] = s
    for b in range(k):
        j = win[b]
        ok = j >= 0 and not dead[b]
        out[b] = _seg_range(cos[b], sin[b], sax[j], say[j], sbx[j], sby[j]) if ok else math.inf


@_jit
def _cull_discs(
    cos: np.ndarray,
    sin: np.ndarray,
    a0: float,
    step: float,
    nd: int,
    wx: np.ndarray,
    wy: np.ndarray,
    cc: np.ndarray,
    rr: np.ndarray,
    top: np.ndarray,
    win: np.ndarray,
    dead: np.ndarray,
    idx: np.ndarray,
    out: np.ndarray,
) -> None:
    """``out`` lowered to :func:`_beam_discs` of every beam (as _nmin), disc by
    disc over the beams within each one's half-angle."""
    k = cos.shape[0]
    pad = 2.0 * step + _PAD
    for b in range(k):
        top[b] = np.float32(np.inf)
        win[b] = -1
        dead[b] = False
    for c in range(nd):
        d = math.hypot(wx[c], wy[c])
        sure = cc[c] > 0 and d > 1e-9 and rr[c] > 0 and rr[c] < 0.9 * d
        half = math.asin(rr[c] / d) if sure else 0.0
        pad_c = pad + 1e-5 * d / rr[c] if sure else 0.0
        if sure and half + pad_c < 0.5 * math.pi:
            lo = math.atan2(wy[c], wx[c]) - half
            n_idx = _window(a0, step, k, lo, 2.0 * half, pad_c, idx)
        else:
            n_idx, idx[0], idx[1] = 1, 0, k
        for r in range(n_idx):
            for b in range(idx[2 * r], idx[2 * r + 1]):
                t = _disc_hit(cos[b], sin[b], wx[c], wy[c], cc[c])
                if t != t:
                    dead[b] = True
                elif t < top[b]:
                    top[b] = t
                    win[b] = c
    for b in range(k):
        j = win[b]
        if j >= 0 and not dead[b]:
            out[b] = _nmin(out[b], _disc_range(cos[b], sin[b], wx[j], wy[j], cc[j]))


@_jit
def _cast_robot(
    x0: float,
    y0: float,
    ang: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    max_range: float,
    ns: int,
    sax: np.ndarray,
    say: np.ndarray,
    sbx: np.ndarray,
    sby: np.ndarray,
    q32: np.ndarray,
    nd: int,
    wx: np.ndarray,
    wy: np.ndarray,
    cc: np.ndarray,
    rr: np.ndarray,
    top: np.ndarray,
    win: np.ndarray,
    dead: np.ndarray,
    idx: np.ndarray,
    out: np.ndarray,
) -> None:
    """One robot's ranges: culled when it may be (see above), else beam by beam."""
    step = _even_step(ang)
    if not (step > 0 and _cullable(x0, y0, cos, sin, ns, sax, say, sbx, sby, nd, wx, wy)):
        _cast_beams(cos, sin, max_range, ns, sax, say, sbx, sby, q32, nd, wx, wy, cc, out)
        return
    a0 = ang[0]
    _cull_segments(cos, sin, a0, step, ns, sax, say, sbx, sby, q32, top, win, dead, idx, out)
    if nd:
        _cull_discs(cos, sin, a0, step, nd, wx, wy, cc, rr, top, win, dead, idx, out)
    for b in range(cos.shape[0]):
        if out[b] > max_range:
            out[b] = math.inf


@_jit
def raycast(
    ox: np.ndarray,
    oy: np.ndarray,
    ang: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    max_range: float,
    sx: np.ndarray,
    sy: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    ee: np.ndarray,
    origin_inside: np.ndarray,
    dcx: np.ndarray,
    dcy: np.ndarray,
    dr: np.ndarray,
    own: np.ndarray,
    out: np.ndarray,
) -> None:
    """World._raycast_chunk for every robot: (m, k) ranges into ``out``, from the
    beams' angles ``ang`` and numpy's ``cos`` and ``sin`` of them.

    The same two stages as the reference: per robot, the candidate segments and
    discs; per beam, the float32 search, then the float64 range of the winner
    (float32 arithmetic stays float32 here, as in numpy), culled by angle
    (_cast_robot).
    """
    m, k = cos.shape
    n_seg, n_disc = len(sx), len(dcx)
    sax, say = np.empty(n_seg), np.empty(n_seg)
    sbx, sby = np.empty(n_seg), np.empty(n_seg)
    q32 = np.empty(n_seg, dtype=np.float32)
    wx, wy, cc, rr = np.empty(n_disc), np.empty(n_disc), np.empty(n_disc), np.empty(n_disc)
    top, win = np.empty(k, dtype=np.float32), np.empty(k, dtype=np.intp)
    dead, idx = np.empty(k, dtype=np.bool_), np.empty(8, dtype=np.intp)
    for i in range(m):
        ns = _seg_candidates(
            ox[i], oy[i], origin_inside[i], max_range * max_range,
            sx, sy, ex, ey, ee, sax, say, sbx, sby, q32,
        )  # fmt: skip
        nd = _disc_candidates(ox[i], oy[i], max_range, own[i], dcx, dcy, dr, wx, wy, cc, rr)
        _cast_robot(
            ox[i], oy[i], ang[i], cos[i], sin[i], max_range, ns, sax, say, sbx, sby, q32,
            nd, wx, wy, cc, rr, top, win, dead, idx, out[i],
        )  # fmt: skip


# -- the unicycle's exact arc (kinematics.integrate_unicycle), in two passes ------
#
# integrate_unicycle is about 25 numpy calls on (M,) arrays; these two loops do
# its products and sums, element by element in its order, and leave its three
# transcendental calls (sin of the half angle, cos and sin of the mid heading)
# to numpy between them, on arrays of the same layout (sim_bridge/backends/
# stepper.py: _integrate), so the same bits.

_SERIES_BELOW = 1e-4  # kinematics._SERIES_BELOW


@_jit
def arc_prepare(
    poses: np.ndarray,
    u: np.ndarray,
    w: np.ndarray,
    dt: float,
    half: np.ndarray,
    safe: np.ndarray,
    mid: np.ndarray,
    small: np.ndarray,
) -> bool:
    """half = 0.5 w dt, the argument of _sinc's sin (1 where |half| is small),
    the mid heading th + half; returns whether every th + w dt is in (-pi, pi]
    (else the caller wraps it with numpy)."""
    ok = True
    for i in range(poses.shape[0]):
        h = 0.5 * w[i] * dt
        half[i] = h
        sm = abs(h) < _SERIES_BELOW
        small[i] = sm
        safe[i] = 1.0 if sm else h
        th = poses[i, 2]
        mid[i] = th + h
        a = th + w[i] * dt
        if not (a > -np.pi and a <= np.pi):
            ok = False
    return ok


@_jit
def arc_finish(
    poses: np.ndarray,
    u: np.ndarray,
    w: np.ndarray,
    dt: float,
    half: np.ndarray,
    sin_safe: np.ndarray,
    small: np.ndarray,
    cos_mid: np.ndarray,
    sin_mid: np.ndarray,
    out: np.ndarray,
) -> None:
    """The chord u dt sinc(half) along the mid heading, from numpy's sin/cos;
    theta = th + w dt (in range: arc_prepare said so, or the caller rewraps)."""
    for i in range(poses.shape[0]):
        h = half[i]
        if small[i]:
            h2 = h * h
            sinc = 1.0 - h2 / 6.0 + h2 * h2 / 120.0
        else:
            sinc = sin_safe[i] / h
        step = u[i] * dt * sinc
        out[i, 0] = poses[i, 0] + step * cos_mid[i]
        out[i, 1] = poses[i, 1] + step * sin_mid[i]
        out[i, 2] = poses[i, 2] + w[i] * dt


# -- the camera's geometry (sensors.simulate_detection), around numpy's trig -----


@_jit
def detect_body(
    fol: np.ndarray, pre: np.ndarray, c: np.ndarray, s: np.ndarray, bx: np.ndarray, by: np.ndarray
) -> None:
    """The predecessor in each follower's body frame: the world offset rotated by
    -theta with numpy's cos/sin of theta (``c``, ``s``), simulate_detection's
    expressions element by element."""
    for i in range(fol.shape[0]):
        dx = pre[i, 0] - fol[i, 0]
        dy = pre[i, 1] - fol[i, 1]
        bx[i] = c[i] * dx + s[i] * dy
        by[i] = -s[i] * dx + c[i] * dy


@_jit
def detect_visible(
    bearing: np.ndarray,
    dist: np.ndarray,
    beta: np.ndarray,
    dcon: np.ndarray,
    los: np.ndarray,
    visible: np.ndarray,
) -> None:
    """|bearing| < beta_con, d < d_con and a clear line of sight (Sec. 3)."""
    for i in range(bearing.shape[0]):
        visible[i] = abs(bearing[i]) < beta[i] and dist[i] < dcon[i] and los[i] > 0


@_jit
def raycast_runs(
    ox: np.ndarray,
    oy: np.ndarray,
    ang: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    max_range: float,
    sx: np.ndarray,
    sy: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    ee: np.ndarray,
    seg_lo: np.ndarray,
    seg_hi: np.ndarray,
    origin_inside: np.ndarray,
    dcx: np.ndarray,
    dcy: np.ndarray,
    dr: np.ndarray,
    disc_lo: np.ndarray,
    disc_hi: np.ndarray,
    own: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`raycast` for the robots of several runs (and courses) in one call
    (sim_bridge/world/batch_sensing.py): robot i sees the segments
    ``seg_lo[i]:seg_hi[i]`` of the concatenated courses' segments and the discs
    ``disc_lo[i]:disc_hi[i]`` (its course's discs, then its own run's robots),
    but ``own[i]`` (an index into that slice). Each robot's slices are exactly
    the arrays ``raycast`` is given for its run alone, walked in the same order
    through the same helpers, so every range is bit for bit that one's.
    """
    m, k = cos.shape
    n_seg = 0
    n_disc = 0
    for i in range(m):
        n_seg = max(n_seg, seg_hi[i] - seg_lo[i])
        n_disc = max(n_disc, disc_hi[i] - disc_lo[i])
    sax, say = np.empty(n_seg), np.empty(n_seg)
    sbx, sby = np.empty(n_seg), np.empty(n_seg)
    q32 = np.empty(n_seg, dtype=np.float32)
    wx, wy, cc, rr = np.empty(n_disc), np.empty(n_disc), np.empty(n_disc), np.empty(n_disc)
    top, win = np.empty(k, dtype=np.float32), np.empty(k, dtype=np.intp)
    dead, idx = np.empty(k, dtype=np.bool_), np.empty(8, dtype=np.intp)
    for i in range(m):
        s0, s1 = seg_lo[i], seg_hi[i]
        d0, d1 = disc_lo[i], disc_hi[i]
        ns = _seg_candidates(
            ox[i], oy[i], origin_inside[i], max_range * max_range,
            sx[s0:s1], sy[s0:s1], ex[s0:s1], ey[s0:s1], ee[s0:s1], sax, say, sbx, sby, q32,
        )  # fmt: skip
        nd = _disc_candidates(
            ox[i], oy[i], max_range, own[i], dcx[d0:d1], dcy[d0:d1], dr[d0:d1], wx, wy, cc, rr
        )
        _cast_robot(
            ox[i], oy[i], ang[i], cos[i], sin[i], max_range, ns, sax, say, sbx, sby, q32,
            nd, wx, wy, cc, rr, top, win, dead, idx, out[i],
        )  # fmt: skip


@_jit
def scan_points(
    ranges: np.ndarray,
    z: np.ndarray,
    std: np.ndarray,
    ghost: np.ndarray,
    echo: np.ndarray,
    max_range: float,
    cos_b: np.ndarray,
    sin_b: np.ndarray,
    kept: np.ndarray,
    ends: np.ndarray,
) -> None:
    """simulate_scan's arithmetic after the ray cast, for the (N, K) ``ranges``
    of many robots (sim_bridge/world/batch_sensing.py) in one pass: each range
    ``max(r + (0.0 + std z), 0)`` where ``std`` > 0 (np.maximum's NaN rule),
    then ``echo`` where ``ghost``, then the points within ``max_range`` as
    ``r cos``, ``r sin`` of their beam, row after row, into ``kept`` (row i's
    at ``ends[i]:ends[i + 1]``): numpy's element-wise operations of
    ``_scan`` on the same operands, in its order, without its ten passes."""
    n, k = ranges.shape
    m = 0
    ends[0] = 0
    for i in range(n):
        s = std[i]
        for b in range(k):
            r = ranges[i, b]
            if s > 0:
                r = _nmax(r + (0.0 + s * z[i, b]), 0.0)
            if ghost[i, b]:
                r = echo[i, b]
            if r <= max_range:
                kept[m, 0] = r * cos_b[b]
                kept[m, 1] = r * sin_b[b]
                m += 1
        ends[i + 1] = m
