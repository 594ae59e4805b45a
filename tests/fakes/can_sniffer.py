"""A third node on a virtual CAN bus that records every frame it sees (the ODrive tests)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import can

from drivers.odrive import protocol as proto


class CanSniffer:
    """Records every frame on ``channel``; :meth:`close` stops it."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.msgs: list[can.Message] = []
        self._lock = threading.Lock()
        self._notifier = can.Notifier(self.bus, [self._on], timeout=0.05)

    def _on(self, msg: can.Message) -> None:
        with self._lock:
            self.msgs.append(msg)

    def frames(self, node: int, cmd: int) -> list[can.Message]:
        """The frames seen with this node's ``cmd`` arbitration id."""
        arb = proto.arbitration_id(node, cmd)
        with self._lock:
            return [m for m in self.msgs if m.arbitration_id == arb]

    def snapshot(self) -> list[can.Message]:
        """Every frame seen so far."""
        with self._lock:
            return list(self.msgs)

    def close(self) -> None:
        self._notifier.stop()
        self.bus.shutdown()


def wait_for(pred: Callable[[], Any], timeout: float = 2.0, what: str = "condition") -> Any:
    """Poll ``pred`` every 5 ms; its first truthy value, or fail naming ``what``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")
