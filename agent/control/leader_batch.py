"""The leader's VFO step (:func:`agent.control.leader.vfo_step`) for B leaders at once.

Why: an ensemble of B short runs (sim_bridge/backends/ensemble.py) called
``vfo_step`` once per run and step, a few dozen numpy calls on scalars each,
about a fifth of its time. Here the same expressions run on (B,) arrays, one
numpy call each, so B leaders cost about what one did.

Bit for bit the robot's per-call path: every operation below is the scalar
path's own IEEE operation, in its order, element-wise (the transcendentals
``arctan2``/``cos``/``sin``/``hypot`` are the same numpy calls on arrays that
``vfo_step`` makes on floats; a Python ``max(0.0, v)``/``min(u, c)`` becomes
the ``np.where`` that picks the same operand, NaN included). What is rare and
branchy stays the scalar code: a leader within tolerance of its waypoint goes
through ``vfo_step``'s own waypoint switch (:func:`~agent.control.leader.waypoint_progress`
or the line-checked one), a leader with a non-finite pose or no waypoints, or
done, gets ``vfo_step``'s zero. ``tests/unit/test_ensemble_leader.py`` holds the
two equal over random poses, states, scans and parameters.

The robot itself keeps calling ``vfo_step``; nothing here runs on board.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agent.control import batch
from agent.control import batch_jit as kj
from agent.control.apc import wrap_angle
from agent.control.leader import (
    LeaderOutput,
    LeaderState,
    VfoParams,
    _switch_checked,
    vfo_step,
    waypoint_progress,
)

_FIELDS = tuple(VfoParams.__dataclass_fields__)


@dataclass(frozen=True)
class VfoBatch:
    """B leaders' parameters as (B,) arrays and their waypoints NaN-padded to (B, W, 2)."""

    params: list[VfoParams]
    waypoints: list[np.ndarray]
    arrays: dict[str, np.ndarray]
    wps: np.ndarray
    n_wps: np.ndarray


def vfo_batch(params: Sequence[VfoParams], waypoints: Sequence[np.ndarray]) -> VfoBatch:
    """Stack B leaders' :class:`VfoParams` and (W_b, 2) waypoint lists."""
    wl = [np.asarray(w, dtype=float).reshape(-1, 2) for w in waypoints]
    n = np.array([len(w) for w in wl], dtype=int)
    wps = np.full((len(wl), max(int(n.max(initial=0)), 1), 2), np.nan)
    for b, w in enumerate(wl):
        wps[b, : len(w)] = w
    arrays = {f: np.array([float(getattr(p, f)) for p in params]) for f in _FIELDS}
    return VfoBatch(list(params), wl, arrays, wps, n)


def _clearance_caps(
    pts: np.ndarray, radius: np.ndarray, k: np.ndarray, margin: np.ndarray
) -> np.ndarray:
    """:func:`agent.control.leader.clearance_cap` of each leader's (K, 2) body-frame
    points (NaN rows: padding, never ahead, as the scalar path drops them)."""
    if batch.jit_loaded():  # clearance_cap's own compiled loop over every leader: the same bits
        caps = np.empty(len(pts))
        kj.clearance_min_rows(pts, radius, k, margin, caps)
        return caps
    rng = np.hypot(pts[..., 0], pts[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_b = pts[..., 0] / np.maximum(rng, 1e-9)
        ahead = cos_b > 1e-6
        m = rng - radius[:, None]
        val = np.where(ahead, k[:, None] * (m - margin[:, None]) / cos_b, np.inf)
    cap = val.min(axis=1, initial=np.inf)
    return np.where(cap > 0.0, cap, 0.0)


@dataclass(frozen=True)
class VfoRows:
    """B leaders' step as (B,) arrays: the commands and the new state, the
    fields each leader's ``LeaderState`` holds (``clock`` is 0: no trace
    replay), and the target (NaN where ``vfo_step`` gives None)."""

    u: np.ndarray
    w: np.ndarray
    waypoint: np.ndarray
    done: np.ndarray
    prev_u: np.ndarray
    target: np.ndarray


def vfo_step_batch(
    vb: VfoBatch,
    states: Sequence[LeaderState],
    poses: np.ndarray,
    q_in: np.ndarray,
    scans: Sequence[np.ndarray | None],
    padded: np.ndarray | None = None,
    has_scan: np.ndarray | None = None,
) -> list[LeaderOutput]:
    """``[vfo_step(vb.params[b], states[b], poses[b], vb.waypoints[b], q_in[b],
    scans[b]) for b in range(B)]``, the same bits. ``poses`` (B, 3), ``q_in``
    (B,); ``padded``, ``has_scan``: as :func:`vfo_step_rows` takes them."""
    wp = np.array([s.waypoint for s in states], dtype=int)
    done = np.array([s.done for s in states], dtype=bool)
    prev_u = np.array([s.prev_u for s in states], dtype=float)
    r = vfo_step_rows(vb, wp, done, prev_u, poses, q_in, scans, padded, has_scan)
    tx, ty = r.target[:, 0].tolist(), r.target[:, 1].tolist()
    return [
        LeaderOutput(u, w, LeaderState(i, d, pu), None if x != x else (x, y))
        for u, w, i, d, pu, x, y in zip(
            r.u.tolist(), r.w.tolist(), r.waypoint.tolist(), r.done.tolist(),
            r.prev_u.tolist(), tx, ty, strict=True,
        )
    ]  # fmt: skip


def vfo_step_rows(
    vb: VfoBatch,
    waypoint: np.ndarray,
    done: np.ndarray,
    prev_u: np.ndarray,
    poses: np.ndarray,
    q_in: np.ndarray,
    scans: Sequence[np.ndarray | None],
    padded: np.ndarray | None = None,
    has_scan: np.ndarray | None = None,
) -> VfoRows:
    """:func:`vfo_step_batch` on the leaders' states as (B,) arrays (``waypoint``,
    ``done``, ``prev_u``), its result as arrays too: an ensemble keeps its
    leaders' states so, and no per-leader object is made but for the few
    leaders that switch waypoint or stop. ``padded`` optionally the ``scans``
    as one (B, K, 2) array, NaN rows past each scan's end and for the leaders
    without one (``scans[b]`` None); ``has_scan`` optionally (B,) ``scans[b] is
    not None``, which a caller that knows it passes so that ``scans`` is read
    only for the leaders that switch."""
    nb = len(waypoint)
    a = vb.arrays
    x, y = poses[:, 0], poses[:, 1]
    wp = np.array(waypoint, dtype=int)
    if has_scan is None:
        has_scan = np.array([s is not None for s in scans], dtype=bool)
    finite = np.isfinite(poses).all(axis=1)
    alone = done | (vb.n_wps == 0) | ~finite
    rows = np.arange(nb)
    wpc = np.minimum(wp, np.maximum(vb.n_wps - 1, 0))
    g = vb.wps[rows, wpc]
    with np.errstate(invalid="ignore"):
        dist0 = np.hypot(g[:, 0] - x, g[:, 1] - y)
    last = wp >= vb.n_wps - 1
    tol = np.where(last, a["goal_tolerance"], a["waypoint_tolerance"])
    # A leader within tolerance of its waypoint may switch (or be done): the
    # scalar rule, per leader; so do the ones vfo_step stops outright.
    switch = alone | ~(dist0 > tol)
    out = VfoRows(
        np.zeros(nb), np.zeros(nb), wp, np.zeros(nb, dtype=bool), np.zeros(nb),
        np.full((nb, 2), np.nan),
    )  # fmt: skip
    stopped = np.zeros(nb, dtype=bool)
    for b in np.flatnonzero(switch).tolist():
        p = vb.params[b]
        if alone[b]:
            st = LeaderState(int(wp[b]), bool(done[b]), float(prev_u[b]))
            o = vfo_step(p, st, poses[b], vb.waypoints[b], float(q_in[b]), scans[b])
            out.u[b], out.w[b], stopped[b] = o.u, o.w, True
            wp[b], out.done[b], out.prev_u[b] = o.state.waypoint, o.state.done, o.state.prev_u
            if o.target is not None:
                out.target[b] = o.target
            continue
        xb, yb, tb = (float(v) for v in poses[b])
        pts = scans[b]
        if pts is None:
            i, fin = waypoint_progress(p, int(wp[b]), xb, yb, vb.waypoints[b])
        else:
            pts = np.asarray(pts, dtype=float).reshape(-1, 2)
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            i, fin = _switch_checked(p, int(wp[b]), xb, yb, tb, vb.waypoints[b], pts)
        wp[b] = i
        if fin:  # vfo_step's LeaderOutput(0.0, 0.0, LeaderState(i, True), None)
            out.done[b] = stopped[b] = True
    go = np.flatnonzero(~stopped)
    if len(go) == 0:
        return out
    every = len(go) == nb  # then go is every row: the arrays as they are, not copies
    u_cmd, w_out, gx, gy = _law(
        vb, go, wp if every else wp[go], poses if every else poses[go],
        q_in if every else q_in[go], prev_u if every else prev_u[go],
        has_scan if every else has_scan[go], scans, padded, every,
    )  # fmt: skip
    out.u[go], out.w[go], out.prev_u[go] = u_cmd, w_out, u_cmd
    out.target[go, 0], out.target[go, 1] = gx, gy
    return out


def _law(
    vb: VfoBatch,
    go: np.ndarray,
    wp: np.ndarray,
    poses: np.ndarray,
    q_in: np.ndarray,
    prev_u: np.ndarray,
    has_scan: np.ndarray,
    scans: Sequence[np.ndarray | None],
    padded: np.ndarray | None,
    every: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The field, orientation and pushing laws of vfo_step for the leaders ``go``
    (``every``: they are all of them, in order)."""
    a = vb.arrays if every else {k: v[go] for k, v in vb.arrays.items()}
    x, y, th = poses[:, 0], poses[:, 1], poses[:, 2]
    qf = np.asarray(q_in, dtype=float)
    q = np.where(np.isfinite(qf), np.where(qf < 0.0, 0.0, np.where(qf > 1.0, 1.0, qf)), 0.0)
    goal = vb.wps[go, wp]
    gx, gy = goal[:, 0], goal[:, 1]
    ex, ey = gx - x, gy - y
    dist = np.hypot(ex, ey)
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(dist * a["k_p"] < a["cruise_speed"], a["k_p"], a["cruise_speed"] / dist)
    hx, hy = gain * ex, gain * ey
    theta_a = np.arctan2(hy, hx)
    cos_th, sin_th = np.cos(th), np.sin(th)
    hdx = -gain * prev_u * cos_th
    hdy = -gain * prev_u * sin_th
    hn2 = np.maximum(hx * hx + hy * hy, 1e-9)
    theta_a_dot = (hx * hdy - hy * hdx) / hn2
    w = a["k_a"] * wrap_angle(theta_a - th) + theta_a_dot
    v = hx * cos_th + hy * sin_th
    u = np.where(v > 0.0, v, 0.0)
    if has_scan.any():
        if padded is not None:
            pts = padded if every else padded[go]
        else:
            sel = [scans[b] for b in go.tolist()]
            k = max([len(s) for s in sel if s is not None] + [1])
            pts = np.full((len(go), k, 2), np.nan)
            for j, s in enumerate(sel):
                if s is not None:
                    pts[j, : len(s)] = np.asarray(s, dtype=float).reshape(-1, 2)
        cap = _clearance_caps(pts, a["radius"], a["k_clear"], a["clearance_margin"])
        u = np.where(has_scan & (cap < u), cap, u)
    s = np.abs(u) / a["u_max"] + np.abs(w) / a["w_max"]
    with np.errstate(divide="ignore"):
        scale = np.where(s > 1.0, 1.0 / s, 1.0)
    return q * (u * scale), w * scale, gx, gy
