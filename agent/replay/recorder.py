"""What :class:`agent.runtime.runtime.AgentRuntime` records every tick (its ``recorder:``)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any, Protocol

from agent.core.config import RobotConfig
from agent.runtime.tick import TickInputs, TickRecord


class Recorder(Protocol):
    def record(self, x: TickInputs, r: TickRecord) -> None: ...
    def close(self) -> None: ...
    def counters(self) -> dict[str, Any]: ...


class NullRecorder:
    def record(self, x: TickInputs, r: TickRecord) -> None:
        pass

    def close(self) -> None:
        pass

    def counters(self) -> dict[str, Any]:
        return {}


def recorded_config(cfg: RobotConfig) -> dict[str, Any]:
    """The config as the log's header keeps it: all of it (``link.security``
    names certificate and password *files*, never a secret itself)."""
    return dataclasses.asdict(cfg)


class LogRecorder:
    """A :class:`~agent.replay.ticklog.TickLog` of this robot's ticks."""

    def __init__(self, cfg: RobotConfig) -> None:
        from agent.core.sections import build_section
        from agent.replay.ticklog import TickLog, default_dir

        rc = build_section(cfg, "recorder")
        self.log = TickLog(
            Path(rc.dir) if rc.dir else default_dir(),
            cfg.robot.id,
            recorded_config(cfg),
            max_bytes=rc.max_mb * 1e6,
            segments=rc.segments,
            queue_size=rc.queue,
            diag_every=rc.diag_every,
        )

    def record(self, x: TickInputs, r: TickRecord) -> None:
        self.log.record(x, r)

    def close(self) -> None:
        self.log.close()

    def counters(self) -> dict[str, Any]:
        s = self.log.stats
        return {
            "ticks": s.ticks,
            "written": s.written,
            "dropped": s.dropped,
            "errors": s.errors,
            "bytes": s.bytes,
            "segments": s.segments,
            "deleted": s.deleted,
            **({"first_error": s.first_error} if s.first_error else {}),
        }


def open_recorder(cfg: RobotConfig) -> Recorder:
    """The robot's recorder: on unless ``recorder.enabled`` is false."""
    from agent.core.sections import build_section

    if not build_section(cfg, "recorder").enabled:
        return NullRecorder()
    try:
        return LogRecorder(cfg)
    except OSError as exc:  # the robot still drives; --check reports this as an error
        where = exc.filename or "recorder.dir"
        print(
            f"platoon-agent: {cfg.robot.id}: recorder off: {where}: {exc.strerror}",
            file=sys.stderr,
        )
        return NullRecorder()
