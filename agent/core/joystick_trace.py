"""The file format of a recorded joystick trace (a tele-operated leader, replayed).

A CSV with the header ``t,u,w`` and one row per joystick sample: time (s,
strictly increasing, the first >= 0), the linear command u (m/s) and the
angular command w (rad/s) the operator gave from that time until the next
row (a zero-order hold, as a joystick driver publishes). ``#`` starts a
comment line. It lives in ``agent.core`` because the config loader checks the
file when it validates ``leader.trace``; the replay itself is
:mod:`agent.control.trace_leader`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

MAX_ROWS = 1_000_000
"""A trace of more samples than this (9 h at 30 Hz) is a wrong file, not a recording."""


def read_trace(path: str | Path) -> np.ndarray:
    """The trace as an (N, 3) float array of (t, u, w); ValueError with a one-line
    reason (which row, what is wrong) for a missing or malformed file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"cannot read the trace: {exc.strerror or exc}") from None
    rows: list[tuple[float, float, float]] = []
    header_seen = False
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if not header_seen:
            if [c.strip() for c in line.split(",")] != ["t", "u", "w"]:
                raise ValueError(f"line {n}: the header must be 't,u,w', not {line!r}")
            header_seen = True
            continue
        rows.append(_row(n, line, rows[-1][0] if rows else None))
        if len(rows) > MAX_ROWS:
            raise ValueError(f"more than {MAX_ROWS} rows")
    if len(rows) < 2:
        raise ValueError("a trace needs the header and at least 2 rows (the last one ends it)")
    return np.asarray(rows, dtype=float)


def _row(n: int, line: str, t_prev: float | None) -> tuple[float, float, float]:
    """One data row, checked: three finite numbers, t after the previous row's."""
    cells = line.split(",")
    if len(cells) != 3:
        raise ValueError(f"line {n}: a row is 't,u,w' (3 numbers), got {line!r}")
    try:
        t, u, w = (float(c) for c in cells)
    except ValueError:
        raise ValueError(f"line {n}: not three numbers: {line!r}") from None
    if not all(math.isfinite(v) for v in (t, u, w)):
        raise ValueError(f"line {n}: every value must be finite, got {line!r}")
    if t_prev is not None and t <= t_prev:
        raise ValueError(f"line {n}: t = {t:g} is not after the previous row's")
    if t_prev is None and t < 0:
        raise ValueError(f"line {n}: the first t must be >= 0, got {t:g}")
    return t, u, w
