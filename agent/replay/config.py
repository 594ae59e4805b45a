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

    def validate(self) -> None:
        if self.max_mb < 0:
            raise ValueError("max_mb must be >= 0")
        if self.segments < 1:
            raise ValueError("segments must be >= 1")
        if self.queue < 1:
            raise ValueError("queue must be >= 1")
