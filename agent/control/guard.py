"""The safety guard: the only path from a controller to the wheels.

Rules (docs/safety.md): a non-finite value becomes zero; the command is
radially projected into the input set of eq. (2) (the diamond, which keeps
the curvature); any stale input, an e-stop, or an exit means zero. The guard
is pure arithmetic plus a latch, so it can be tested exhaustively.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agent.control import batch
from agent.control import batch_jit as kj


def clamp_command(
    u: np.ndarray | float,
    w: np.ndarray | float,
    u_max: np.ndarray | float,
    w_max: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised: NaN/inf -> 0, then scale into |u|/u_max + |w|/w_max <= 1.
    (M,) arrays go through one numba loop once the batch path has loaded it
    (agent.control.batch_jit.clamp_rows, the same bits)."""
    if (
        isinstance(u, np.ndarray)
        and isinstance(w, np.ndarray)
        and u.ndim == 1
        and u.shape == w.shape
        and u.dtype == np.float64
        and w.dtype == np.float64
        and batch.jit_loaded()
    ):
        m = u.shape[0]
        out = np.empty((2, m))
        kj.clamp_rows(u, w, batch.rows(u_max, m), batch.rows(w_max, m), out)
        return out[0], out[1]
    u = np.asarray(u, dtype=float)
    w = np.asarray(w, dtype=float)
    bad = ~(np.isfinite(u) & np.isfinite(w))
    u = np.where(bad, 0.0, u)
    w = np.where(bad, 0.0, w)
    s = np.abs(u) / u_max + np.abs(w) / w_max
    scale = np.where(s > 1.0, 1.0 / np.maximum(s, 1.0), 1.0)
    return u * scale, w * scale


@dataclass
class Guard:
    """Stateful guard for one robot: latches e-stop and counts why it zeroed."""

    u_max: float
    w_max: float
    estop: bool = False
    zeroed: dict[str, int] = field(default_factory=dict)

    def _count(self, reason: str) -> None:
        self.zeroed[reason] = self.zeroed.get(reason, 0) + 1

    def filter(self, u: float, w: float, stale: tuple[str, ...] = ()) -> tuple[float, float]:
        """Return the command allowed to reach the motors.

        ``stale`` names the inputs that are out of date this tick; any one of
        them means zero (twist_mux's rule: stale means stop).
        """
        if self.estop:
            self._count("estop")
            return 0.0, 0.0
        if stale:
            for name in stale:
                self._count(f"stale:{name}")
            return 0.0, 0.0
        if not (math.isfinite(u) and math.isfinite(w)):
            self._count("non_finite")
            return 0.0, 0.0
        s = abs(u) / self.u_max + abs(w) / self.w_max
        if s > 1.0:
            self._count("clamped")
            scale = 1.0 / s  # the same arithmetic as clamp_command, bit for bit
            u, w = u * scale, w * scale
        return float(u), float(w)
