"""The PNG plots of a run (errors against their bounds, velocities, q, paths)."""

from __future__ import annotations

from sim_bridge.backends.inprocess import BatchSim
from sim_bridge.paths import SCENARIOS
from sim_bridge.plots import plot_trace
from sim_bridge.scenario import load_scenario


def test_plots_are_written_as_png(tmp_path) -> None:
    ls = load_scenario(SCENARIOS / "short.yaml")
    ls.scenario.duration = 3.0
    sim = BatchSim(ls)
    sim.run()
    sim.trace.save(tmp_path / "trace.npz")
    files = plot_trace(tmp_path / "trace.npz", tmp_path / "png", "short", ls.ids[1:], ls.world)
    assert [f.name for f in files] == ["errors.png", "velocities.png", "q.png", "paths.png"]
    for f in files:
        data = f.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
