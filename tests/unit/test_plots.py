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


def test_side_by_side_draws_one_column_per_run(tmp_path) -> None:
    """sim_bridge.study_figures.side_by_side: the figure of docs/results.md that puts
    two settings of one course next to each other (e.g. ideal and realistic)."""
    import numpy as np

    from sim_bridge.study_figures import side_by_side

    t = np.linspace(0, 5, 51)
    one = np.ones((51, 1))
    arrays = {k: one * v for k, v in (("e_d", 0.0), ("rho_lo_d", -0.1), ("rho_hi_d", 0.1),
              ("e_beta", 0.0), ("rho_lo_b", -0.1), ("rho_hi_b", 0.1), ("u_d", 0.2),
              ("u", 0.2), ("w_d", 0.0), ("w", 0.0))}  # fmt: skip
    runs = {}
    for label in ("ideal", "realistic"):
        runs[label] = tmp_path / f"{label}.npz"
        np.savez(runs[label], t=t, **arrays)
    out = side_by_side(runs, ["f1"], tmp_path / "sbs.png", "course")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
