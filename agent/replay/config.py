"""The ``recorder:`` section of a robot's YAML (every tick's inputs and record)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RecorderConfig:
    """Where and how much of every tick (TickInputs + TickRecord) to keep.

    On by default so a field incident can be replayed afterwards; bounded:
    ``segments`` files of at most ``max_mb / segments`` each, the oldest
    deleted when a new one starts (a ring of the last ``max_mb``; at 100 Hz a
    follower writes ~50-110 MB/h, docs/replay.md)."""

    enabled: bool = True
    dir: str = ""
    """Directory of the segment files; empty: ``$XDG_STATE_HOME/platoon/ticks``
    (``~/.local/state/platoon/ticks``)."""
    max_mb: float = 256.0
    """Bound on this process's segments together; 0: unbounded (one segment)."""
    segments: int = 8
    queue: int = 20000
    """Ticks the writer thread may lag behind; a full queue drops and counts
    (the loop never waits), the next tick written then carries its state."""

    diag_every: int = 1
    """1: the controller's diagnostics on every tick. N > 1: on keyframes,
    every Nth tick and when their keys change; the other ticks keep a CRC-32
    of them (the replay still checks them bit for bit, but a difference is
    reported as "the diagnostics' digest", not which one, and a what-if plot
    has no recorded e_d, e_beta there). The command and q out stay on every
    tick. 100 cuts ~190 B a tick (docs/replay.md)."""

    def validate(self) -> None:
        if self.max_mb < 0:
            raise ValueError("max_mb must be >= 0")
        if self.segments < 1:
            raise ValueError("segments must be >= 1")
        if self.queue < 1:
            raise ValueError("queue must be >= 1")
        if self.diag_every < 1:
            raise ValueError("diag_every must be >= 1")
