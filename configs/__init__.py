"""The shipped configuration as package data: robot parameter sets, scenarios,
camera calibrations and the secure-fleet examples.

``configs/`` stays at the top of the source tree; a wheel installs it as this
package beside ``agent``, ``drivers`` and ``sim_bridge`` (``pyproject.toml``,
``[tool.setuptools.package-data]``), so ``platoon-sim`` finds its scenarios from
any working directory. A name without a ``/`` or a ``.yaml`` suffix (``study_a``,
``amigobot``) means the shipped file of that name.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["ROOT", "SCENARIOS", "list_robots", "list_scenarios", "resolve"]


def _root() -> Path:
    root = files(__name__)
    # an installed wheel or a source tree: a directory on disk (not a zip)
    if not isinstance(root, Path):
        root = Path(str(root))
    return root


ROOT = _root()
SCENARIOS = ROOT / "scenarios"


def list_scenarios() -> list[str]:
    """The shipped scenario names (``configs/scenarios/*.yaml``), sorted."""
    return sorted(p.stem for p in SCENARIOS.glob("*.yaml"))


def list_robots() -> list[str]:
    """The shipped robot config names (``configs/*.yaml``), sorted."""
    return sorted(p.stem for p in ROOT.glob("*.yaml"))


def resolve(value: str | Path, kind: str) -> Path:
    """``value`` as a path when it names an existing file or looks like a path;
    else the shipped ``kind`` ("scenario" or "robot") of that name.

    A name that is neither is returned as given, so the reader reports
    "cannot read" naming what the user typed.
    """
    p = Path(value)
    if p.exists() or p.suffix in (".yaml", ".yml") or len(p.parts) != 1:
        return p
    shipped = (SCENARIOS if kind == "scenario" else ROOT) / f"{p.name}.yaml"
    return shipped if shipped.is_file() else p
