"""One batch of a sweep's runs: load each spec as ``platoon-sim --set`` would, simulate,
and turn each summary into a result row.

``run_batch(specs) -> rows`` is what every engine's worker calls (a multiprocessing
worker, a dask worker). The simulation itself is one call
(``list[LoadedScenario] -> list[summary]``), chosen by ``--simulate``: ``ensemble``
(the default: sim_bridge.backends.ensemble.run_ensemble steps the whole batch in one
set of arrays) or ``each`` (each scenario through its own
:class:`sim_bridge.backends.inprocess.BatchSim` in turn). Both give the same rows
(tests/system/test_sweep_engines.py); another stepper is one more entry in
:data:`SIMULATORS`.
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


def simulate_ensemble(scenarios: list[LoadedScenario]) -> list[dict[str, Any]]:
    """The batch stepped as one ensemble (sim_bridge/backends/ensemble.py: one set of
    arrays, grouped by the law's string choices; each run's summary as it alone gives)."""
    from sim_bridge.backends.ensemble import run_ensemble

    return run_ensemble(scenarios)


SIMULATORS: dict[str, Simulate] = {"ensemble": simulate_ensemble, "each": simulate_each}
SIMULATE = "ensemble"
"""The default of ``--simulate``: which of :data:`SIMULATORS` steps a batch."""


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


def run_batch(specs: list[RunSpec], simulate: str | Simulate | None = None) -> list[Row]:
    """Rows of ``specs`` (in their order): every worker of every engine calls this.
    ``simulate``: a name of :data:`SIMULATORS` (picklable, for workers) or a function."""
    sim = SIMULATORS[simulate or SIMULATE] if not callable(simulate) else simulate
    with tempfile.TemporaryDirectory(prefix="platoon-sweep-") as tmp:
        scenarios = [load_spec(s, Path(tmp)) for s in specs]
        summaries = sim(scenarios)
    return [
        row_from_summary(spec, ls, summary)
        for spec, ls, summary in zip(specs, scenarios, summaries, strict=True)
    ]
