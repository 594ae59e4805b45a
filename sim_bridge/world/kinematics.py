"""Exact unicycle integration over a step of constant inputs (paper eq. (1)).

``x' = u cos(th), y' = u sin(th), th' = w``. With ``u, w`` held for ``dt`` the robot drives
an arc (a straight line when ``w = 0``), so the simulator integrates it exactly instead of
with Euler steps, which drift outward on every turn and make results depend on ``dt``.

With ``phi = w dt`` and ``h = phi / 2`` the closed form
``x1 = x + (u/w)(sin(th + phi) - sin th)`` is rewritten via
``sin(a + phi) - sin a = 2 cos(a + h) sin h`` as

    x1 = x + u dt sinc(h) cos(th + h),   y1 = y + u dt sinc(h) sin(th + h),

with ``sinc(h) = sin(h)/h``. This has no ``0/0`` as ``w -> 0`` and no cancellation between
nearly equal sines; below ``|h| < 1e-4`` the series ``1 - h^2/6 + h^4/120`` (error below
``h^6/5040``, i.e. under 1e-27) replaces the quotient.
"""

from __future__ import annotations

import numpy as np

from sim_bridge.world import fastpath

_SERIES_BELOW = 1e-4


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi]; angles already in range are returned bit-for-bit."""
    a = np.asarray(a, dtype=float)
    in_range = (a > -np.pi) & (a <= np.pi)
    if fastpath.enabled() and in_range.all():
        return a.copy()  # the common case: nothing to wrap, the same values as below
    out = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    # np.mod can round a tiny negative up to exactly 2 pi, which would give -pi.
    out = np.where(out <= -np.pi, out + 2.0 * np.pi, out)
    return np.where(in_range, a, out)


def _sinc(h: np.ndarray) -> np.ndarray:
    """sin(h)/h, with the Taylor series near 0."""
    small = np.abs(h) < _SERIES_BELOW
    if fastpath.enabled() and not small.any():
        return np.sin(h) / h  # no element near 0: the quotient below, for every element
    h2 = h * h
    series = 1.0 - h2 / 6.0 + h2 * h2 / 120.0
    safe = np.where(small, 1.0, h)
    return np.where(small, series, np.sin(safe) / safe)


def integrate_unicycle(
    poses: np.ndarray, u: np.ndarray | float, w: np.ndarray | float, dt: float
) -> np.ndarray:
    """Poses (M, 3) ``[x, y, theta]`` after ``dt`` seconds of constant ``(u, w)``.

    ``u`` and ``w`` broadcast against the robot axis (scalars are fine). The result is the
    exact arc; theta is wrapped to (-pi, pi].
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses: expected shape (M, 3), got {poses.shape}")
    x, y, th = poses[:, 0], poses[:, 1], poses[:, 2]
    u = fastpath.rows(u, len(x))
    w = fastpath.rows(w, len(x))
    half = 0.5 * w * dt
    step = u * dt * _sinc(half)  # chord length of the arc
    mid = th + half  # the chord points along the mean heading
    out = np.empty_like(poses)
    out[:, 0] = x + step * np.cos(mid)
    out[:, 1] = y + step * np.sin(mid)
    out[:, 2] = wrap_angle(th + w * dt)
    return out
