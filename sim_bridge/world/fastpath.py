"""One switch between the simulator's fast per-step kernels and the reference ones.

Why keep the reference kernels at all: they are the readable statement of each
query (``world.py``, ``Monitor`` as first written), the fast ones must agree with
them bit for bit (``tests/unit/test_fast_world.py``), and ``benchmarks/cases/sim.py``
times both in one process to report the speed-up as a ratio on a loaded machine.
The fast path is the default; nothing but tests and benchmarks should switch it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

_FAST = [True]


def enabled() -> bool:
    """True unless inside :func:`reference`."""
    return _FAST[0]


@contextmanager
def reference() -> Iterator[None]:
    """Run the block on the reference kernels (world queries, monitor, kinematics)."""
    prev = _FAST[0]
    _FAST[0] = False
    try:
        yield
    finally:
        _FAST[0] = prev


_JIT = [True]


_AVAILABLE: list[bool] = []
"""fastgeom_jit.AVAILABLE, read on the first call (the import stays lazy; a step
asks about six times, and a function-level import costs ~0.5 us each time)."""


def jit_enabled() -> bool:
    """True when the numba kernels (the ``fast`` extra) are installed and neither
    :func:`numpy_kernels` nor :func:`reference` is in force."""
    if not _AVAILABLE:
        from sim_bridge.world.fastgeom_jit import AVAILABLE

        _AVAILABLE.append(AVAILABLE)
    return _AVAILABLE[0] and _JIT[0] and _FAST[0]


@contextmanager
def numpy_kernels() -> Iterator[None]:
    """Run the block on the fast path's pure-numpy kernels even with numba installed."""
    prev = _JIT[0]
    _JIT[0] = False
    try:
        yield
    finally:
        _JIT[0] = prev


def rows(value: object, n: int) -> np.ndarray:
    """``value`` as (n,) floats, read-only: the array itself when it already is one
    (``np.broadcast_to`` costs a few microseconds a call, a step makes several)."""
    a = np.asarray(value, dtype=float)
    return a if a.shape == (n,) else np.broadcast_to(a, (n,))
