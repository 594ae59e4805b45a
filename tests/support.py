"""Small helpers shared by the tests that talk over loopback."""

from __future__ import annotations

import time
from collections.abc import Callable

from sim_bridge.backends.multiproc import free_port

__all__ = ["free_port", "wait_until"]


def wait_until(pred: Callable[[], object], timeout: float = 5.0) -> float:
    """Poll ``pred`` until truthy; return the seconds it took, fail on timeout."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(0.002)
    return time.monotonic() - t0
