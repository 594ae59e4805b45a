"""Optional third-party stacks and the ``pip`` extra that installs each.

A robot with no camera or CAN bus installs neither OpenCV nor python-can
(``pip install platoon`` gives the core; ``platoon[opencv]``, ``[can]``,
``[rerun]``, ``[plots]`` or ``[all]`` add the rest). Code that needs one
imports it lazily; when it is missing the user gets one line naming the extra,
not a ``ModuleNotFoundError`` traceback. In ``drivers/`` because drivers import
nothing of ours and need it too.
"""

from __future__ import annotations

import importlib
from typing import Any

EXTRAS = {"cv2": "opencv", "can": "can", "rerun": "rerun", "matplotlib": "plots"}
"""top-level module -> the extra of pyproject.toml that installs it."""


class MissingExtra(ImportError):
    """A feature's optional library is not installed; ``str()`` is one line."""

    def __init__(self, module: str, extra: str, feature: str = "") -> None:
        what = f"{feature} needs" if feature else "needs"
        super().__init__(
            f"{what} {module}, which is not installed: pip install 'platoon[{extra}]'",
            name=module,
        )
        self.extra = extra


def extra_hint(exc: BaseException) -> str | None:
    """One line naming the extra for an ImportError of an optional library, else None
    (an ImportError of anything else is a broken install and keeps its traceback)."""
    if isinstance(exc, MissingExtra):
        return str(exc)
    if isinstance(exc, ImportError):
        top = (exc.name or "").partition(".")[0]
        if top in EXTRAS:
            return str(MissingExtra(top, EXTRAS[top]))
    return None


def require(module: str, feature: str = "") -> Any:
    """Import ``module`` (an optional library) or raise :class:`MissingExtra`."""
    top = module.partition(".")[0]
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is None or exc.name.partition(".")[0] != top:
            raise  # the library is there but broken: keep the real error
        raise MissingExtra(top, EXTRAS[top], feature) from None


class _Absent:
    """Stands in for a missing optional module: any use raises :class:`MissingExtra`."""

    def __init__(self, module: str) -> None:
        self._module = module

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        raise MissingExtra(self._module, EXTRAS[self._module])


def lazy(module: str) -> Any:
    """The module if installed, else a stand-in whose first use raises
    :class:`MissingExtra` (for modules whose config dataclasses must load
    without the library, e.g. the ball detector's settings in a scenario)."""
    try:
        return require(module)
    except MissingExtra:
        return _Absent(module)
