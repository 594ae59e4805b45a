"""One batch of a sweep's runs: load each spec as ``platoon-sim --set`` would, simulate,
and turn each summary into a result row.

``run_batch(specs) -> rows`` is what every engine's worker calls (a multiprocessing
worker, a dask worker). The simulation itself is one call
(``list[LoadedScenario] -> list[summary]``), chosen by ``--simulate``: ``ensemble``
(the default: sim_bridge.backends.ensemble.run_ensemble steps the whole batch in one
set of arrays) or ``each`` (each scenario through its own
:class:`sim_bridge.backends.inprocess.BatchSim` in turn). Both give the same rows
(tests/system/test_sweep_engines.py); another stepper is one more entry in
:data:`SIMULATORS`. A simulator may take ``on_run(n)``, called with the number of the
batch's runs finished so far each time one more finishes, which the sweep's progress
line counts (the ensemble reports it from ``run_ensemble``'s progress callback).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from agent.core.files import write_atomic
from sim_bridge.scenario import LoadedScenario, load_run
from sim_bridge.sweep.results import Row, row_from_summary
from sim_bridge.sweep.spec import RunSpec

RunDone = Callable[[int], None]
"""``on_run(n)``: ``n`` of the batch's runs have finished (rises by one or more)."""


class Simulate(Protocol):
    def __call__(
        self, scenarios: list[LoadedScenario], on_run: RunDone | None = None
    ) -> list[dict[str, Any]]: ...


def simulate_each(
    scenarios: list[LoadedScenario], on_run: RunDone | None = None
) -> list[dict[str, Any]]:
    """Each scenario through its own BatchSim, one after the other (no recording)."""
    from sim_bridge.backends.inprocess import BatchSim

    out = []
    for ls in scenarios:
        out.append(BatchSim(ls).run())
        if on_run is not None:
            on_run(len(out))
    return out


def simulate_ensemble(
    scenarios: list[LoadedScenario], on_run: RunDone | None = None
) -> list[dict[str, Any]]:
    """The batch stepped as one ensemble (sim_bridge/backends/ensemble.py: one set of
    arrays, grouped by the law's string choices; each run's summary as it alone gives).
    ``on_run`` is told when the count of finished runs rises (run_ensemble also calls
    its callback every 5 s of sim time; those repeats are not passed on)."""
    from sim_bridge.backends.ensemble import run_ensemble

    if on_run is None:
        return run_ensemble(scenarios)
    last = 0

    def progress(done: int, _total: int, _t: float) -> None:
        nonlocal last
        if done > last:
            last = done
            on_run(done)

    return run_ensemble(scenarios, progress)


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


def run_batch(
    specs: list[RunSpec], simulate: str | Simulate | None = None, on_run: RunDone | None = None
) -> list[Row]:
    """Rows of ``specs`` (in their order): every worker of every engine calls this.
    ``simulate``: a name of :data:`SIMULATORS` (picklable, for workers) or a function;
    ``on_run(n)``: n of these runs have finished (for a progress line)."""
    sim = SIMULATORS[simulate or SIMULATE] if not callable(simulate) else simulate
    with tempfile.TemporaryDirectory(prefix="platoon-sweep-") as tmp:
        scenarios = [load_spec(s, Path(tmp)) for s in specs]
        summaries = sim(scenarios) if on_run is None else sim(scenarios, on_run)
    return [
        row_from_summary(spec, ls, summary)
        for spec, ls, summary in zip(specs, scenarios, summaries, strict=True)
    ]
