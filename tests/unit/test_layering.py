"""The import rules of docs/architecture.md, checked on the source.

Every import of ours (module level or inside a function) must go down the
layers or stay within its own subpackage, so that a driver can be used without
the agent, the controller without Zenoh, and nothing on the robot pulls in
the simulator:

- ``drivers`` imports only ``drivers``;
- ``agent.core`` imports ``agent.core`` and ``drivers``;
- ``agent.control``, ``agent.link`` and ``agent.telemetry`` import themselves,
  ``agent.core`` and ``drivers``;
- ``agent.runtime`` (the process that wires them) imports any of ``agent`` and
  ``drivers``;
- ``sim_bridge`` imports ``sim_bridge``, ``agent`` and ``drivers``;
- none imports ``tests`` or ``benchmarks``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OURS = ("agent", "drivers", "sim_bridge", "tests", "benchmarks")
ALLOWED = {
    "drivers": ("drivers",),
    "agent.core": ("agent.core", "drivers"),
    "agent.control": ("agent.control", "agent.core", "drivers"),
    "agent.link": ("agent.link", "agent.core", "drivers"),
    "agent.telemetry": ("agent.telemetry", "agent.core", "drivers"),
    "agent.runtime": ("agent", "drivers"),
    "agent": ("agent", "drivers"),  # agent/__init__.py
    "sim_bridge": ("sim_bridge", "agent", "drivers"),
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _layer(module: str) -> str:
    """The longest key of ALLOWED that ``module`` is in."""
    best = ""
    for key in ALLOWED:
        if (module == key or module.startswith(key + ".")) and len(key) > len(best):
            best = key
    return best


def _within(target: str, allowed: tuple[str, ...]) -> bool:
    return any(target == a or target.startswith(a + ".") for a in allowed)


def _our_imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [(node.lineno, n) for n in names if n.split(".")[0] in OURS]
    return found


SOURCES = sorted(
    p for pkg in ("agent", "drivers", "sim_bridge") for p in (ROOT / pkg).rglob("*.py")
)


def test_every_source_file_is_in_a_layer() -> None:
    assert SOURCES
    assert all(_layer(_module_name(p)) for p in SOURCES)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_go_down_the_layers(path: Path) -> None:
    layer = _layer(_module_name(path))
    bad = [
        f"line {line}: {target}"
        for line, target in _our_imports(path)
        if not _within(target, ALLOWED[layer])
    ]
    assert not bad, f"{layer} may import only {ALLOWED[layer]}: {bad}"


def test_the_rule_catches_an_upward_import(tmp_path: Path) -> None:
    """The checker itself: a driver importing the agent is found."""
    p = tmp_path / "x.py"
    p.write_text("def f():\n    from agent.core import schema\n")
    assert _our_imports(p) == [(2, "agent.core")]
    assert not _within("agent.core", ALLOWED["drivers"])
