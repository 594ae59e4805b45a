"""The figures of docs/results.md "Study B" and "The lab experiment": the paper's
Figs. 7-9 (Study B: trajectories, errors between their adaptive bounds, desired and
applied velocities) and Figs. 11-12 (the experiment: errors, velocities) from our
own in-process runs of the shipped courses, and the same run under two settings
side by side (e.g. the ideal model against ``--set`` overrides of a realistic one).

    python -m sim_bridge.study_figures --scenario study_b --out docs/img/study_b
    python -m sim_bridge.study_figures --scenario experiment --out docs/img/experiment \\
        --compare realistic --set-b PATH=VALUE ...

Each run writes ``trace.npz`` and ``summary.json`` beside its PNGs (atomically), so
the figures can be redrawn without running again (``--replot``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from agent.core.files import atomic_output, write_json


def run_course(scenario: str, out: Path, overrides: list[str], label: str = "") -> dict[str, Any]:
    """Run a shipped scenario (or a file) in-process with ``--set`` style overrides;
    write ``trace.npz``, ``summary.json`` and the PNGs of :func:`plot_trace` to ``out``."""
    from sim_bridge.backends.inprocess import BatchSim
    from sim_bridge.backends.runloop import ProgressReport
    from sim_bridge.scenario import load_scenario

    ls = load_scenario(_scenario_path(scenario), overrides)
    out.mkdir(parents=True, exist_ok=True)
    sim = BatchSim(ls, trace_every=5)
    progress = ProgressReport(f"[{ls.scenario.name}]", False, ls.scenario.duration, False)
    summary = sim.run(progress)
    summary["overrides"] = list(overrides)
    sim.trace.save(out / "trace.npz")
    write_json(out / "summary.json", summary)
    plot(ls, out, label)
    return summary


def plot(ls: Any, out: Path, label: str = "") -> list[Path]:
    """The paper-style figures of the run saved in ``out/trace.npz``."""
    from sim_bridge.plots import plot_trace

    c = ls.configs[1]
    title = ls.scenario.name + (f" ({label})" if label else "")
    return plot_trace(
        out / "trace.npz",
        out,
        title=title,
        ids=ls.ids[1:],
        world=ls.world,
        beta_con=c.controller.beta_con,
        d_con=min(c.controller.d_con, 3.0),  # the camera sectors, drawn 3 m deep
        radius=c.geometry.radius,
    )


def side_by_side(runs: dict[str, Path], ids: list[str], out: Path, title: str, j: int = 0) -> Path:
    """Errors (e_d, e_beta, with their bounds) and applied u, w of follower ``j``
    (0: the first), one column per labelled run (``runs``: label -> trace.npz)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(runs)
    fig, axes = plt.subplots(4, len(labels), figsize=(5.5 * len(labels), 9), sharex="col")
    axes = np.asarray(axes).reshape(4, len(labels))
    for col, label in enumerate(labels):
        tr = np.load(runs[label])
        t = tr["t"]
        for row, (e, lo, hi, unit) in enumerate(
            (("e_d", "rho_lo_d", "rho_hi_d", "m"), ("e_beta", "rho_lo_b", "rho_hi_b", "rad"))
        ):
            ax = axes[row, col]
            ax.plot(t, tr[hi][:, j], "r", lw=1)
            ax.plot(t, tr[lo][:, j], "b", lw=1)
            ax.plot(t, tr[e][:, j], "k", lw=1)
            ax.set_ylabel(f"{e} [{unit}]")
        axes[2, col].plot(t, np.clip(tr["u_d"][:, j], -1, 1), "b", lw=0.7)
        axes[2, col].plot(t, tr["u"][:, j], "r", lw=1)
        axes[2, col].set_ylabel("u [m/s]")
        axes[3, col].plot(t, np.clip(tr["w_d"][:, j], -2, 2), "b", lw=0.7)
        axes[3, col].plot(t, tr["w"][:, j], "r", lw=1)
        axes[3, col].set_ylabel("w [rad/s]")
        axes[3, col].set_xlabel("t [s]")
        axes[0, col].set_title(f"{label}: {ids[j]}")
    fig.suptitle(f"{title}: errors between their bounds (red upper, blue lower), "
                 "desired (blue) and applied (red) inputs")  # fmt: skip
    fig.tight_layout()
    with atomic_output(out) as f:
        fig.savefig(f, format="png", dpi=80)
    plt.close(fig)
    return out


def _scenario_path(name: str) -> Path:
    p = Path(name)
    if p.suffix in (".yaml", ".yml"):
        return p
    from sim_bridge.paths import SCENARIOS

    return SCENARIOS / f"{name}.yaml"


def main(argv: list[str] | None = None) -> int:
    from agent.core.schema import ConfigError
    from sim_bridge.scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", required=True, help="a shipped scenario's name or a YAML file")
    ap.add_argument("--out", type=Path, required=True, help="folder for the PNGs and the runs")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="PATH=VALUE",
                    help="override of the (first) run, as platoon-sim --set")  # fmt: skip
    ap.add_argument("--compare", metavar="LABEL",
                    help="also run with --set-b overrides into OUT/LABEL and draw "
                    "OUT/side_by_side.png (the first run is OUT/ideal)")  # fmt: skip
    ap.add_argument("--set-b", dest="sets_b", action="append", default=[], metavar="PATH=VALUE")
    ap.add_argument("--replot", action="store_true", help="redraw from the saved traces")
    args = ap.parse_args(argv)
    try:
        ls = load_scenario(_scenario_path(args.scenario), args.sets)
        runs = {"ideal" if args.compare else "": args.out / "ideal" if args.compare else args.out}
        if args.compare:
            load_scenario(_scenario_path(args.scenario), args.sets_b)  # fail before running
            runs[args.compare] = args.out / args.compare
        for label, folder in runs.items():
            sets = args.sets_b if label == args.compare and args.compare else args.sets
            if args.replot:
                plot(load_scenario(_scenario_path(args.scenario), sets), folder, label)
                continue
            s = run_course(args.scenario, folder, sets, label)
            fleet = s["fleet"]
            print(f"{label or ls.scenario.name}: passed={fleet['passed']} "
                  f"violations={fleet['constraint_violations']} -> {folder}")  # fmt: skip
        if args.compare:
            traces = {k: v / "trace.npz" for k, v in runs.items()}
            print(side_by_side(traces, ls.ids[1:], args.out / "side_by_side.png", ls.scenario.name))
    except ConfigError as exc:
        print(f"study_figures: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
