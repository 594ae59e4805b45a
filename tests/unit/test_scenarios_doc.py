"""docs/scenarios.md lists every key the scenario loader knows, with its default,
and its example loads (issue 14: a documented scenario format)."""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from pathlib import Path
from typing import Any

import yaml

from sim_bridge.scenario import Scenario, load_scenario

DOC = Path(__file__).resolve().parents[2] / "docs" / "scenarios.md"
OPAQUE = {"BallDetectorConfig"}  # documented as one mapping (docs/camera.md)


def _keys(cls: type, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> default (``REQUIRED`` when it has none) of a dataclass tree."""
    out: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if f.default is not dataclasses.MISSING:
            default: Any = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = "REQUIRED"
        args = typing.get_args(t)
        if dataclasses.is_dataclass(t) and t.__name__ not in OPAQUE:
            out.update(_keys(t, f"{prefix}{f.name}."))
        elif typing.get_origin(t) is list and args and dataclasses.is_dataclass(args[0]):
            out.update(_keys(args[0], f"{prefix}{f.name}[]."))
        else:
            out[f"{prefix}{f.name}"] = default
    return out


def _table() -> dict[str, str]:
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"^\| `([^`]+)` \|[^|]*\| ([^|]*) \|", line)
        if m:
            rows[m.group(1)] = m.group(2).strip()
    return rows


def _shown(default: Any) -> str:
    if default == "REQUIRED":
        return "required"
    if default is None:
        return "none"
    if isinstance(default, bool):
        return f"`{str(default).lower()}`"
    if isinstance(default, float) and math.isinf(default):
        return "`inf`"
    if isinstance(default, str):
        return f"`{default}`" if default else '`""`'
    return f"`{default}`"


def test_every_loader_key_is_documented_with_its_default() -> None:
    keys, table = _keys(Scenario), _table()
    assert set(keys) - set(table) == set(), "keys missing from docs/scenarios.md"
    assert set(table) - set(keys) == set(), "documented keys the loader does not know"
    for key, default in keys.items():
        if dataclasses.is_dataclass(default):
            continue  # an opaque section (rendered_camera.detector)
        assert table[key] == _shown(default), key


def test_the_documented_example_loads(tmp_path: Path) -> None:
    text = DOC.read_text()
    example = text.split("```yaml\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "my_course.yaml"
    path.write_text(example)
    ls = load_scenario(path)
    assert ls.ids == ["leader", "f1"] and yaml.safe_load(example)["name"] == "my_course"


def _schema(module: str) -> dict[str, Any]:
    import json
    import subprocess
    import sys

    repo = DOC.parents[1]
    r = subprocess.run([sys.executable, "-m", module, "--schema"], capture_output=True,
                       text=True, cwd=repo, timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_the_schemas_accept_every_shipped_file_and_reject_a_mutated_one() -> None:
    import copy

    import jsonschema

    import configs

    cases = {
        "sim_bridge.cli": sorted(configs.SCENARIOS.glob("*.yaml")),
        "agent.runtime.cli": sorted(configs.ROOT.glob("*.yaml"))
        + sorted((configs.ROOT / "secure").glob("*.yaml")),
    }
    for module, files in cases.items():
        schema = _schema(module)
        jsonschema.Draft202012Validator.check_schema(schema)
        v = jsonschema.Draft202012Validator(schema)
        assert files
        for f in files:
            data = yaml.safe_load(f.read_text())
            assert not list(v.iter_errors(data)), f
        data = yaml.safe_load(files[0].read_text())
        typo = {**copy.deepcopy(data), "contoller": {}}  # an unknown key
        assert not v.is_valid(typo)
        wrong = copy.deepcopy(data)
        if module == "sim_bridge.cli":
            wrong["dt"] = "fast"
        else:
            wrong["controller"]["k_d"] = [1]
        assert not v.is_valid(wrong)


def test_every_shipped_course_has_its_picture() -> None:
    import configs

    text = DOC.read_text()
    for name in configs.list_scenarios():
        assert f"![{name}](scenarios/{name}.png)" in text, name
        assert (DOC.parent / "scenarios" / f"{name}.png").stat().st_size > 5000, name


def test_plot_course_draws_a_file(tmp_path: Path) -> None:
    import configs
    from sim_bridge.plots import plot_course

    out = plot_course(load_scenario(configs.SCENARIOS / "short.yaml"), tmp_path / "short.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
