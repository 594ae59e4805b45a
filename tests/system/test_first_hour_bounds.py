"""Every dependency bound in pyproject.toml is the version the lowest-bounds run used
(issue 14): constraints-lowest.txt pins, for each ``>=X``, ``X`` itself or the first
release of that series (``>=0.46`` -> ``0.46.1`` when 0.46.0 was never published).
The run itself (scripts/lowest_bounds.sh, a fresh venv) is too heavy for CI; this
check keeps a raised bound from drifting away from the file the run installs."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TOOL_EXTRAS = {"test", "all"}  # the test tools and the union of the others: not bounds


def _name(text: str) -> str:
    return re.sub(r"[-_.]+", "-", text).lower()


def _release(text: str) -> tuple[int, ...]:
    return tuple(int(p) for p in text.split("."))


def _bounds() -> dict[str, str]:
    """name -> X of every ``name>=X`` among the dependencies and feature extras."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra, items in project["optional-dependencies"].items():
        if extra not in TOOL_EXTRAS:
            reqs += items
    out: dict[str, str] = {}
    for req in reqs:
        m = re.match(r"^([A-Za-z0-9_.-]+)(?:\[[^]]*\])?\s*>=\s*([0-9.]+)", req)
        assert m, f"{req!r}: every dependency needs a >= lower bound"
        name, low = _name(m[1]), m[2]
        assert out.get(name, low) == low, f"{name}: two different bounds"
        out[name] = low
    return out


def _pins() -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in (REPO / "constraints-lowest.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[_name(name)] = version.strip()
    return pins


def test_the_lowest_bounds_file_pins_exactly_pyprojects_bounds() -> None:
    bounds, pins = _bounds(), _pins()
    assert set(pins) == set(bounds)
    for name, low in bounds.items():
        want, got = _release(low), _release(pins[name])
        # X itself, or the first release of the series X names (X.0.0 never published)
        assert got[: len(want)] == want, (name, low, pins[name])
