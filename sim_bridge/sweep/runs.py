"""One batch of a sweep's runs: load each spec as ``platoon-sim --set`` would, simulate,
and turn each summary into a result row.

``run_batch(specs) -> rows`` is what every engine's worker calls (a multiprocessing
worker, a dask worker). The simulation itself is one call, :data:`SIMULATE`
(``list[LoadedScenario] -> list[summary]``): today each scenario through
:class:`sim_bridge.backends.inprocess.BatchSim` in turn; an ensemble stepper that
runs many scenarios in one set of arrays drops in by assigning it there (or passing
``simulate=``), nothing else changes.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agent.core.files import write_atomic
from sim_bridge.scenario import LoadedScenario, load_run
from sim_bridge.sweep.results import Row, row_from_summary
from sim_bridge.sweep.spec import RunSpec

Simulate = Callable[[list[LoadedScenario]], list[dict[str, Any]]]


def simulate_each(scenarios: list[LoadedScenario]) -> list[dict[str, Any]]:
    """Each scenario through its own BatchSim, one after the other (no recording)."""
    from sim_bridge.backends.inprocess import BatchSim

    return [BatchSim(ls).run() for ls in scenarios]


SIMULATE: Simulate = simulate_each
"""The batch simulator the sweep uses (e.g. ``sim_bridge.backends.ensemble.run_ensemble``)."""


def course_yaml(params: dict[str, Any]) -> str:
    """A generated course as scenario YAML text (sim_bridge/sweep/courses.py)."""
    import yaml

    from sim_bridge.sweep.courses import course_scenario

    return yaml.safe_dump(course_scenario(params), sort_keys=False, default_flow_style=None)


def load_spec(spec: RunSpec, tmp: Path | None = None) -> LoadedScenario:
    """The run's scenario with its ``--set`` values, faults and seed applied exactly as
    ``platoon-sim --backend inprocess`` applies them (sim_bridge.scenario.load_run).

    A generated course is written to ``tmp`` first (load_run reads a file)."""
    path = spec.scenario.path
    if spec.scenario.course:
        d = Path(tmp or tempfile.mkdtemp(prefix="platoon-sweep-"))
        p = d / f"{spec.run_id}.yaml"
        write_atomic(p, course_yaml(spec.scenario.course_params))
        path = str(p)
    return load_run(path, spec.overrides(), list(spec.faults), "inprocess", seed=spec.seed)


def run_batch(specs: list[RunSpec], simulate: Simulate | None = None) -> list[Row]:
    """Rows of ``specs`` (in their order): every worker of every engine calls this."""
    with tempfile.TemporaryDirectory(prefix="platoon-sweep-") as tmp:
        scenarios = [load_spec(s, Path(tmp)) for s in specs]
        summaries = (simulate or SIMULATE)(scenarios)
    return [
        row_from_summary(spec, ls, summary)
        for spec, ls, summary in zip(specs, scenarios, summaries, strict=True)
    ]
