"""Reading ``.rrd`` recordings back: which entities, how many rows; merging a run's files.

Used by the tests (they write real recordings and read them back), by
``platoon-sim``'s self-check of its recording and by the soak benchmark,
which checks that every row an agent says it logged is in its file. Nothing
here runs in an agent's control loop.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["count_rows", "merge_recordings", "read_entity_paths", "rerun_cli"]


def _stores(rrd_path: str | Path) -> list[Any]:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd_path))
    return [(reader, entry) for entry in reader.recordings()]


def _strip(path: str) -> str:
    return path[1:] if path.startswith("/") else path


def read_entity_paths(rrd_path: str | Path) -> set[str]:
    """Every entity path in the recordings of an .rrd, without the leading '/'.

    Uses the footer's manifest when present (fast, no chunk data loaded) and
    falls back to streaming chunks for a file whose writer died before
    writing the footer. Recording properties (``__properties``) are left out.
    """
    paths: set[str] = set()
    for reader, entry in _stores(rrd_path):
        try:
            found = reader.store(store=entry).schema().entity_paths()
        except Exception:
            found = {c.entity_path for c in reader.stream(store=entry).to_chunks()}
        paths.update(_strip(p) for p in found if not _strip(p).startswith("__"))
    return paths


def count_rows(rrd_path: str | Path, entity_path: str) -> int:
    """Rows logged at exactly ``entity_path`` (static styling rows excluded)."""
    want = "/" + _strip(entity_path)
    total = 0
    for reader, entry in _stores(rrd_path):
        for chunk in reader.stream(store=entry).to_chunks():
            if chunk.entity_path == want and not chunk.is_static:
                total += chunk.num_rows
    return total


def rerun_cli() -> list[str]:
    """The Rerun CLI of the installed SDK (``rerun`` on PATH, else ``python -m rerun``)."""
    exe = shutil.which("rerun")
    return [exe] if exe else [sys.executable, "-m", "rerun"]


def merge_recordings(
    inputs: Sequence[str | Path], output: str | Path, timeout_s: float = 300.0
) -> Path:
    """Merge the per-process .rrd files of one run into one compacted file.

    ``rerun rrd optimize a.rrd b.rrd -o run.rrd``: rows of the same recording
    id land in one recording, and small chunks written live are compacted
    (about 2.5x smaller than the sum of the inputs, see docs/telemetry.md).
    Raises ``subprocess.CalledProcessError`` with the CLI's stderr on failure.
    """
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [*rerun_cli(), "rrd", "optimize", *map(str, inputs), "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=timeout_s)
    return out
