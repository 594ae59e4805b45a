"""What a sweep runs: axes of values over config paths, seeds, scenarios, faults.

Parsed from the command line (``--grid``, ``--random``, ``--seeds``, ``--scenario``,
``--course``, ``--set``, ``--fault``, ``--variant``, ``--fault-axis``) or a YAML sweep
file with the same keys
(docs/studies.md). Every problem is a :class:`ConfigError` naming the flag or key,
which ``platoon-sweep`` prints as one line and exits 2.

A sweep expands to a list of :class:`RunSpec`, one per run, in a fixed order
(scenario, then grid point, then random draw, then seed). Each carries a stable
``run_id`` (a hash of the scenario's identity, every value and the seed), the key
``results.csv`` is resumed by. An axis a sweep does not use adds nothing to the hash,
so a sweep written before an axis existed keeps its run ids (and its resume).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.core.config import parse_override
from agent.core.schema import ConfigError

VARIANT = "variant"
"""The column of a ``--variant`` axis: named sets of overrides swept together."""
FAULTS = "faults"
"""The column of a ``--fault-axis`` axis: named sets of fault specs (``none``: no fault)."""
NAMED_AXES = (VARIANT, FAULTS)
"""Axes whose value in a row is an entry's name, not a config value to ``--set``."""
MAX_RUNS = 1_000_000
"""More runs than this is a typo (``--seeds 0-99999999``), not a study."""


@dataclass(frozen=True)
class Axis:
    """One swept config path and its values (a grid axis or a random axis)."""

    path: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class ScenarioRef:
    """A scenario of the sweep: a YAML file, or a generated course (sim_bridge/sweep/courses.py).

    ``ident`` names it in the run id: the file's content hash (an edited file is a
    new scenario) or the course's parameters (the generator is deterministic)."""

    label: str
    path: str = ""
    course: tuple[tuple[str, Any], ...] = ()
    ident: str = ""
    shown: tuple[str, ...] = ()
    """The course parameters its rows show (kind and those the --course spec set)."""

    @property
    def course_params(self) -> dict[str, Any]:
        return dict(self.course)


@dataclass(frozen=True)
class RunSpec:
    """One run: picklable, self-contained (a dask worker on another machine needs only this
    and, for a file scenario, the same path on a shared file system)."""

    index: int
    run_id: str
    scenario: ScenarioRef
    values: tuple[tuple[str, Any], ...]
    """The swept values (path, value), in axis order: grid axes, then random axes."""
    seed: int | None
    fixed: tuple[str, ...] = ()
    """``--set`` items every run of the sweep shares."""
    faults: tuple[str, ...] = ()
    """The run's fault specs: the sweep's ``--fault`` ones, then its ``--fault-axis`` entry's."""
    variant: tuple[str, ...] = ()
    """The ``--set`` items of the run's ``--variant`` (its name is in ``values``)."""

    def overrides(self) -> list[str]:
        """The run's ``--set`` items: the fixed ones, the variant's, then the swept values."""
        swept = [f"{k}={json.dumps(v)}" for k, v in self.values if k not in NAMED_AXES]
        return [*self.fixed, *self.variant, *swept]


@dataclass
class Sweep:
    scenarios: list[ScenarioRef] = field(default_factory=list)
    grid: list[Axis] = field(default_factory=list)
    random: list[tuple[str, float, float]] = field(default_factory=list)
    draws: int = 0
    draw_seed: int = 0
    seeds: list[int | None] = field(default_factory=lambda: [None])
    fixed: list[str] = field(default_factory=list)
    faults: list[str] = field(default_factory=list)
    variants: dict[str, tuple[str, ...]] = field(default_factory=dict)
    fault_axis: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """``--fault-axis`` entries: name -> fault specs (``none``: ``()``)."""

    def swept_paths(self) -> list[str]:
        head = ([VARIANT] if self.variants else []) + ([FAULTS] if self.fault_axis else [])
        return head + [a.path for a in self.grid] + [p for p, _, _ in self.random]

    def random_points(self) -> list[tuple[tuple[str, Any], ...]]:
        """``draws`` points of the random axes, uniform in [lo, hi], from ``draw_seed``."""
        if not self.random:
            return [()]
        rng = np.random.default_rng(self.draw_seed)
        lo = np.array([r[1] for r in self.random])
        hi = np.array([r[2] for r in self.random])
        pts = rng.uniform(lo, hi, size=(self.draws, len(self.random)))
        return [
            tuple((p, round(float(v), 9)) for (p, _, _), v in zip(self.random, row, strict=True))
            for row in pts
        ]

    def count(self) -> int:
        n = len(self.scenarios) * len(self.seeds) * max(self.draws if self.random else 1, 1)
        for a in self.grid:
            n *= len(a.values)
        return n * max(len(self.variants), 1) * max(len(self.fault_axis), 1)

    def runs(self) -> list[RunSpec]:
        """Every run, in a fixed order, each with its stable run id."""
        if self.count() > MAX_RUNS:
            raise ConfigError("sweep", self.count(), f"is more than {MAX_RUNS} runs")
        axes = [[(a.path, v) for v in a.values] for a in self.grid]
        # the named axes lead, variant first; an unused one is absent from ``values``
        # (and so from the run id: ids of sweeps without it do not change)
        if self.fault_axis:
            axes.insert(0, [(FAULTS, name) for name in self.fault_axis])
        if self.variants:
            axes.insert(0, [(VARIANT, name) for name in self.variants])
        grid_points = list(itertools.product(*axes))
        out: list[RunSpec] = []
        for sc in self.scenarios:
            for point in grid_points:
                for draw in self.random_points():
                    for seed in self.seeds:
                        values = tuple(point) + tuple(draw)
                        named = dict(values)
                        var = self.variants.get(str(named.get(VARIANT, "")), ())
                        faults = [
                            *self.faults,
                            *self.fault_axis.get(str(named.get(FAULTS, "")), ()),
                        ]
                        out.append(
                            RunSpec(
                                len(out),
                                run_id(sc, values, seed, [*self.fixed, *var], faults),
                                sc,
                                values,
                                seed,
                                tuple(self.fixed),
                                tuple(faults),
                                var,
                            )
                        )
        return out


def run_id(
    sc: ScenarioRef,
    values: tuple[tuple[str, Any], ...],
    seed: int | None,
    fixed: list[str],
    faults: list[str],
) -> str:
    """12 hex digits of a SHA-256 of what makes the run what it is (stable across
    processes and machines: JSON of plain values, not Python's salted ``hash``)."""
    key = json.dumps(
        [sc.ident, [[k, v] for k, v in values], seed, list(fixed), list(faults)],
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(key.encode()).hexdigest()[:12]


# ---------------------------------------------------------------- parsing


def _path_and_text(item: str, flag: str) -> tuple[str, str]:
    key, eq, raw = item.partition("=")
    key = key.strip()
    if not eq or not key or any(k.strip() == "" for k in key.split(".")):
        raise ConfigError(flag, item, "is not PATH=VALUES (e.g. controller.k_d=0.5,1,2)")
    if raw.strip() == "":
        raise ConfigError(f"{flag} {key}", raw, "no values after '='")
    if key.split(".")[0] in ("robot", "seed"):
        why = (
            "the scenario sets each robot's identity"
            if key.startswith("robot")
            else "use --seeds for the seed"
        )
        raise ConfigError(f"{flag} {key}", raw, f"cannot be swept: {why}")
    return key, raw


def _scalar(text: str, where: str) -> Any:
    """One value as YAML (0.5, true, printed, [1, 2]), as ``--set`` reads it."""
    _, value = parse_override(f"x={text.strip()}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(where, text, "must be finite")
    return value


_NUM = r"\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*"
_RANGE = re.compile(rf"^{_NUM}:{_NUM}:\s*\d+\s*$")


def parse_range(text: str, where: str) -> tuple[float, ...]:
    """``start:stop:count``: ``count`` evenly spaced values, both ends included."""
    a, b, n = text.split(":")
    count = int(n)
    if count < 1:
        raise ConfigError(where, text, "start:stop:count needs count >= 1")
    if count > 10_000:
        raise ConfigError(where, text, "count is more than 10000 values")
    start, stop = float(a), float(b)
    if count == 1:
        return (start,)
    return tuple(round(float(v), 12) for v in np.linspace(start, stop, count))


def parse_grid(item: str, flag: str = "--grid") -> Axis:
    """``PATH=v1,v2,...`` (YAML values) or ``PATH=start:stop:count`` (evenly spaced)."""
    key, raw = _path_and_text(item, flag)
    where = f"{flag} {key}"
    if _RANGE.match(raw):
        return Axis(key, parse_range(raw, where))
    if ":" in raw and re.match(rf"^{_NUM}:", raw):
        raise ConfigError(where, raw, "a range is start:stop:count, e.g. 0.05:0.2:4")
    parts = [p for p in raw.split(",")]
    if any(p.strip() == "" for p in parts):
        raise ConfigError(where, raw, "an empty value in the list (v1,v2,...)")
    values = tuple(_scalar(p, where) for p in parts)
    if len(set(map(json.dumps, values))) != len(values):
        raise ConfigError(where, raw, "a value is listed twice")
    return Axis(key, values)


def parse_random(item: str, flag: str = "--random") -> tuple[str, float, float]:
    """``PATH=lo:hi``: uniform draws in [lo, hi]."""
    key, raw = _path_and_text(item, flag)
    where = f"{flag} {key}"
    m = re.fullmatch(rf"{_NUM}:{_NUM}", raw)
    if not m:
        raise ConfigError(where, raw, "is not lo:hi (two numbers, e.g. 0.5:2)")
    lo, hi = (float(v) for v in raw.split(":"))
    if not lo < hi:
        raise ConfigError(where, raw, "needs lo < hi")
    return key, lo, hi


def _named_parts(item: str, flag: str, form: str) -> tuple[str, tuple[str, ...]]:
    """``NAME:PART;PART`` split into the name and its non-empty parts; a name that
    is missing or not letters, digits, ``_.+-`` is a ConfigError saying ``form``."""
    name, colon, rest = str(item).partition(":")
    name = name.strip()
    if not colon or not re.fullmatch(r"[A-Za-z0-9_.+-]+", name):
        raise ConfigError(flag, item, form)
    return name, tuple(p.strip() for p in rest.split(";") if p.strip())


def parse_variant(item: str, flag: str = "--variant") -> tuple[str, tuple[str, ...]]:
    """``NAME:PATH=V;PATH=V`` (``NAME:`` alone: no overrides, e.g. the default reading)."""
    name, sets = _named_parts(
        item, flag, "is not NAME:PATH=VALUE;PATH=VALUE (NAME: letters, digits, _.+-)"
    )
    for s in sets:
        parse_override(s)
        if "=" not in s:
            raise ConfigError(flag, item, f"{s!r} is not PATH=VALUE")
    return name, sets


def parse_fault_axis(item: str, flag: str = "--fault-axis") -> tuple[str, tuple[str, ...]]:
    """``NAME:SPEC;SPEC`` (each SPEC as ``--fault`` takes it: ``kind=q_drop,robot=f2,
    start=10,p=0.5``); ``none:`` is the entry without a fault. Each spec is parsed
    here (a wrong one is a ConfigError naming the entry); whether its robot exists and
    the in-process backend injects its kind is checked when the sweep loads its runs."""
    from sim_bridge.faults.spec import parse_fault_spec

    name, specs = _named_parts(
        item, flag, "is not NAME:SPEC;SPEC (NAME: letters, digits, _.+-; 'none:' no fault)"
    )
    for spec in specs:
        try:
            parse_fault_spec(spec)
        except ConfigError as exc:
            raise ConfigError(f"{flag} {name}", spec, exc.one_line()) from None
    return name, specs


def parse_seeds(text: str, flag: str = "--seeds") -> list[int | None]:
    """``0-9``, ``1,4,7`` or a mix (``0-4,10``); each in [0, 2**63)."""
    seeds: list[int | None] = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)\s*-\s*(\d+)", part)
        if m:
            a, b = int(m.group(1)), int(m.group(2))
            if b < a:
                raise ConfigError(flag, text, f"range {part}: the end is before the start")
            if b - a >= MAX_RUNS:
                raise ConfigError(flag, text, f"range {part} is more than {MAX_RUNS} seeds")
            seeds.extend(range(a, b + 1))
        elif re.fullmatch(r"\d+", part):
            seeds.append(int(part))
        else:
            raise ConfigError(flag, text, "is not a list of seeds or ranges, e.g. 0-9 or 1,4,7")
    for s in seeds:
        if s is not None and s >= 2**63:
            raise ConfigError(flag, text, "a seed must be in [0, 2**63)")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(flag, text, "a seed is listed twice")
    return seeds


def scenario_ref(value: str, flag: str = "--scenario") -> ScenarioRef:
    """A shipped scenario's name or a YAML path, as ``platoon-sim --scenario`` resolves it."""
    import configs

    p = configs.resolve(value, "scenario")
    try:
        data = Path(p).read_bytes()
    except OSError as exc:
        raise ConfigError(flag, value, f"cannot read: {exc.strerror}") from None
    digest = hashlib.sha256(data).hexdigest()[:16]
    label = Path(p).stem if Path(p).parent == configs.SCENARIOS else str(value)
    return ScenarioRef(label=label, path=str(Path(p).resolve()), ident=f"file:{digest}")


def course_refs(text: str, flag: str = "--course") -> list[ScenarioRef]:
    """``KIND,key=value,...`` (sim_bridge/sweep/courses.py): ``count`` courses of one kind,
    numbered from ``first``; e.g. ``discs,density=0.1,count=20,robots=3``."""
    from sim_bridge.sweep.courses import COURSE_KINDS, check_course

    kind, _, rest = str(text).partition(",")
    kind = kind.strip()
    if kind not in COURSE_KINDS:
        raise ConfigError(
            flag, text, f"unknown course kind {kind!r} (one of {sorted(COURSE_KINDS)})"
        )
    params: dict[str, Any] = {}
    for item in [p for p in rest.split(",") if p.strip()]:
        k, eq, v = item.partition("=")
        if not eq or not k.strip():
            raise ConfigError(flag, text, f"{item!r} is not key=value")
        params[k.strip()] = _scalar(v, f"{flag} {k.strip()}")
    count = params.pop("count", 1)
    first = params.pop("first", 0)
    for name, v in (("count", count), ("first", first)):
        if not isinstance(v, int) or isinstance(v, bool) or v < (1 if name == "count" else 0):
            raise ConfigError(
                f"{flag} {name}",
                v,
                "must be an integer >= 1" if name == "count" else "must be an integer >= 0",
            )
    given = dict(params)
    params = check_course(kind, params, flag)
    refs = []
    for i in range(first, first + count):
        full = {"kind": kind, **params, "index": i}
        course = tuple(sorted(full.items()))
        label = kind + "(" + ",".join(f"{k}={v}" for k, v in given.items()) + f")#{i}"
        refs.append(
            ScenarioRef(
                label=label,
                course=course,
                ident="course:" + json.dumps(course),
                shown=("kind", *sorted(given)),
            )
        )
    return refs


SWEEP_KEYS = {
    "scenarios": "a list of shipped names or YAML paths",
    "courses": "a list of course specs (KIND,key=value,...)",
    "grid": "a mapping PATH: [v1, v2, ...] or PATH: 'start:stop:count'",
    "random": "a mapping PATH: 'lo:hi'",
    "draws": "how many random draws",
    "draw_seed": "the seed of the random draws",
    "seeds": "seeds, e.g. '0-9' or [0, 1, 2]",
    "set": "a list of PATH=VALUE every run shares",
    "variants": "a mapping NAME: {PATH: VALUE, ...} (named sets of overrides)",
    "faults": "a list of fault specs every run injects, or a mapping NAME: [SPEC, ...] "
    "(an axis, as --fault-axis; NAME: [] is no fault)",
}


def _file_list(data: dict[str, Any], key: str, path: str | Path) -> list[str]:
    v = data.get(key, [])
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list):
        raise ConfigError(key, v, f"must be {SWEEP_KEYS[key]}", str(path))
    return [str(x) for x in v]


def _file_mapping(data: dict[str, Any], key: str, path: str | Path) -> dict[str, Any]:
    m = data.get(key, {}) or {}
    if not isinstance(m, dict):
        raise ConfigError(key, m, f"must be {SWEEP_KEYS[key]}", str(path))
    return m


def _file_variants(data: dict[str, Any], path: str | Path) -> list[str]:
    variants = _file_mapping(data, "variants", path)
    for n, v in variants.items():
        if not isinstance(v, dict | type(None)):
            raise ConfigError(f"variants.{n}", v, "must be a mapping PATH: VALUE", str(path))
    return [
        f"{n}:" + ";".join(f"{k}={json.dumps(x)}" for k, x in (v or {}).items())
        for n, v in variants.items()
    ]


def _file_faults(data: dict[str, Any], path: str | Path) -> tuple[list[str], list[str]]:
    """``faults:`` a list (every run injects them) or a mapping NAME: [SPEC, ...] (a fault
    axis, each entry as ``--fault-axis NAME:SPEC;SPEC``)."""
    v = data.get("faults")
    if not isinstance(v, dict):
        return _file_list(data, "faults", path), []
    axis = []
    for n, specs in v.items():
        if isinstance(specs, str):
            specs = [specs]
        if specs is None:
            specs = []
        if not isinstance(specs, list) or any(";" in str(s) for s in specs):
            raise ConfigError(f"faults.{n}", specs, "must be a list of fault specs", str(path))
        axis.append(f"{n}:" + ";".join(str(s) for s in specs))
    return [], axis


def sweep_from_file(path: str | Path) -> dict[str, Any]:
    """A YAML sweep file as the same items the flags give (keys: :data:`SWEEP_KEYS`)."""
    from agent.core.config import _read_yaml

    data = _read_yaml(Path(path))
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError("", data, "a sweep file's top level must be a mapping", str(path))
    for k, v in data.items():
        if k not in SWEEP_KEYS:
            raise ConfigError(str(k), v, f"unknown key (one of {sorted(SWEEP_KEYS)})", str(path))
    items: dict[str, Any] = {k: _file_list(data, k, path) for k in ("scenarios", "courses", "set")}
    items["faults"], items["fault_axis"] = _file_faults(data, path)
    items["grid"] = [
        f"{k}={','.join(json.dumps(x) for x in v) if isinstance(v, list) else v}"
        for k, v in _file_mapping(data, "grid", path).items()
    ]
    items["random"] = [f"{k}={v}" for k, v in _file_mapping(data, "random", path).items()]
    items["variants"] = _file_variants(data, path)
    for key in ("draws", "draw_seed"):
        v = data.get(key)
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 0):
            raise ConfigError(key, v, "must be an integer >= 0", str(path))
        items[key] = v
    seeds = data.get("seeds")
    if isinstance(seeds, list):
        seeds = ",".join(str(s) for s in seeds)
    items["seeds"] = None if seeds is None else str(seeds)
    return items


def _add_scenarios(sw: Sweep, scenarios: list[str], courses: list[str]) -> None:
    for s in scenarios:
        sw.scenarios.append(scenario_ref(s))
    for c in courses:
        sw.scenarios.extend(course_refs(c))
    labels = [s.ident for s in sw.scenarios]
    if len(set(labels)) != len(labels):
        raise ConfigError(
            "--scenario", [s.label for s in sw.scenarios], "a scenario is listed twice"
        )
    if not sw.scenarios:
        sw.scenarios.append(scenario_ref("short"))


def _add_axes(
    sw: Sweep,
    grid: list[str],
    random: list[str],
    variants: list[str],
    fixed: list[str],
    fault_axis: list[str],
) -> None:
    for v in variants:
        name, sets = parse_variant(v)
        if name in sw.variants:
            raise ConfigError("--variant", name, "listed twice")
        sw.variants[name] = sets
    for f in fault_axis:
        name, specs = parse_fault_axis(f)
        if name in sw.fault_axis:
            raise ConfigError("--fault-axis", name, "listed twice")
        sw.fault_axis[name] = specs
    sw.grid.extend(parse_grid(g) for g in grid)
    sw.random.extend(parse_random(r) for r in random)
    paths = sw.swept_paths()
    dup = [p for p in paths if paths.count(p) > 1]
    if dup:
        raise ConfigError("--grid/--random", dup[0], "swept twice")
    for item in fixed:
        parse_override(item)
        if item.partition("=")[0].strip() in paths:
            raise ConfigError("--set", item, "is also swept (--grid/--random)")
    sw.fixed = list(fixed)


def _add_draws(sw: Sweep, draws: int | None, draw_seed: int | None) -> None:
    if sw.random and not draws:
        raise ConfigError("--draws", draws, "--random needs --draws N (N >= 1)")
    if draws and not sw.random:
        raise ConfigError("--draws", draws, "has no --random axis to draw")
    sw.draws = draws or 0
    sw.draw_seed = draw_seed or 0


def build_sweep(
    scenarios: list[str],
    courses: list[str],
    grid: list[str],
    random: list[str],
    draws: int | None,
    draw_seed: int | None,
    seeds: str | None,
    fixed: list[str],
    faults: list[str],
    variants: list[str] | None = None,
    fault_axis: list[str] | None = None,
) -> Sweep:
    """A :class:`Sweep` from the flags' (or a sweep file's) texts; ConfigError on the first
    problem (scenarios, then axes, draws, seeds, faults)."""
    from sim_bridge.faults.spec import parse_fault_spec

    sw = Sweep()
    _add_scenarios(sw, scenarios, courses)
    _add_axes(sw, grid, random, variants or [], fixed, fault_axis or [])
    _add_draws(sw, draws, draw_seed)
    if seeds is not None:
        sw.seeds = list(parse_seeds(seeds))
    for f in faults:
        parse_fault_spec(f)
    sw.faults = list(faults)
    return sw
