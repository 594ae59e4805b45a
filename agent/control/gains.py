"""Gain choice against the loop's dead time (the paper's Remark 4, made a rule).

Remark 4 leaves ``k_d``, ``k_beta`` free: the guarantees of Theorem 1 hold for any
positive gains, because the envelope adapts. On a robot, though, the loop has a
dead time ``T`` (camera exposure to detection, half a frame period of hold, the
motor's lag), and the law's *effective* gain near steady state is much larger
than ``k``: with the envelope at ``[-rho_inf, rho_inf]`` the transformed error of
Step 2, ``eps = ln((e + rho_inf) / (rho_inf - e))``, has slope ``2 / rho_inf`` at
``e = 0``, so eqs. (20, 21) act on the error as ``e' = -(2 k / rho_inf) e(t - T)``.
That integrator behind a delay is stable only while ``(2 k / rho_inf) T < pi / 2``;
near and above it the loop rings, the desired velocities leave the diamond of eq. (22), the
saturation terms ``f_u``, ``f_w`` of eqs. (27-29) widen the envelope until its
slope is small enough to be stable, and q (eqs. 23-25) falls with the width: the
predecessor stops and goes, and being held back by q makes the next one's ``f_u``
grow (``u = q u_s``), so the crawl compounds up the chain (docs/results.md,
"Realistic profile": Study A with k = 1 and 0.1 s of camera latency).

:func:`delay_bounded_gain` caps a gain at half that edge, a phase margin of 45
degrees: ``k <= pi rho_inf / (8 T)``. At the edge itself (``pi rho_inf / (4 T)``)
the realistic Study A still rang: it reached its goal, but f4 came within 0.476 m
of its predecessor, under d_col = 0.5 m (docs/results.md). ``controller.loop_delay``
(s, 0: off) applies the cap to both loops.
"""

from __future__ import annotations

import math

PHASE_MARGIN = math.pi / 4
"""The linearised loop's phase margin the bound keeps (45 degrees)."""


def gain_bound(rho_inf: float, loop_delay: float) -> float:
    """The largest gain whose linearised loop (slope ``2 / rho_inf`` of Step 2's
    transformed error, an integrator behind ``loop_delay`` s, crossover at
    ``2 k / rho_inf``) keeps :data:`PHASE_MARGIN`: ``(2 k / rho_inf) T = pi/2 - PM``,
    i.e. ``pi rho_inf / (8 T)``; ``inf`` when ``loop_delay <= 0``."""
    if loop_delay <= 0:
        return math.inf
    return (math.pi / 2 - PHASE_MARGIN) * rho_inf / (2.0 * loop_delay)


def delay_bounded_gain(k: float, rho_inf: float, loop_delay: float) -> float:
    """``k`` itself, or :func:`gain_bound` where that is smaller (Remark 4: any
    positive gain keeps the guarantees, so lowering it is free)."""
    return min(k, gain_bound(rho_inf, loop_delay))
