"""PNG plots of a recorded run: each follower's distance and bearing errors
against their adaptive bounds (the paper's Fig. 5, red upper, blue lower,
black error), velocities desired vs applied (Fig. 6) and the q signals."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agent.core.files import atomic_output


def plot_trace(
    trace_path: Path,
    out_dir: Path,
    title: str = "",
    ids: list[str] | None = None,
    world: Any = None,
    beta_con: float = 0.48,
    d_con: float = 4.0,
    radius: float = 0.2,
) -> list[Path]:
    """Write ``errors.png``, ``velocities.png``, ``q.png`` and ``paths.png``
    (the last with the world and snapshots of the platoon with each follower's
    camera sector, like the paper's Fig. 4, when ``world`` is given)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = np.load(trace_path)
    t = tr["t"]
    n = tr["e_d"].shape[1]
    ids = ids or [f"f{j + 1}" for j in range(n)]
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out_dir / name
        with atomic_output(path) as f:  # a full disk leaves no truncated PNG
            fig.savefig(f, format="png", dpi=80)
        plt.close(fig)
        written.append(path)

    save(_errors_figure(plt, tr, ids, title), "errors.png")
    save(_velocities_figure(plt, tr, ids, title), "velocities.png")
    save(_q_figure(plt, tr, ids, title), "q.png")
    fig, ax = plt.subplots(figsize=(10, 7))
    poses = tr["poses"]
    if world is not None:
        _draw_world(ax, world, poses, t, beta_con, d_con, radius)
    for i in range(poses.shape[1]):
        ax.plot(poses[:, i, 0], poses[:, i, 1], lw=1, color="red" if i == 0 else None)
    ax.set_aspect("equal")
    ax.set_title(f"{title}: paths and snapshots (leader red, camera sectors black)")
    save(fig, "paths.png")
    return written


def _errors_figure(plt: Any, tr: Any, ids: list[str], title: str) -> Any:
    """Fig. 5: e_d and e_beta of each follower between their bounds."""
    t = tr["t"]
    n = tr["e_d"].shape[1]
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.1 * n + 0.6), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        ax.plot(t, tr["rho_hi_d"][:, j], "r", lw=1, label="upper bound")
        ax.plot(t, tr["rho_lo_d"][:, j], "b", lw=1, label="lower bound")
        ax.plot(t, tr["e_d"][:, j], "k", lw=1, label="e_d")
        ax.set_ylabel(f"{ids[j]}\ne_d [m]")
        ax = axes[j, 1]
        ax.plot(t, tr["rho_hi_b"][:, j], "r", lw=1)
        ax.plot(t, tr["rho_lo_b"][:, j], "b", lw=1)
        ax.plot(t, tr["e_beta"][:, j], "k", lw=1)
        ax.set_ylabel("e_beta [rad]")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(f"{title}: errors and their adaptive performance bounds")
    return fig


def _velocities_figure(plt: Any, tr: Any, ids: list[str], title: str) -> Any:
    """Fig. 6: desired and applied u and w of each follower."""
    t = tr["t"]
    n = tr["e_d"].shape[1]
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.1 * n + 0.6), sharex=True, squeeze=False)
    for j in range(n):
        axes[j, 0].plot(t, np.clip(tr["u_d"][:, j], -1, 1), "b", lw=0.8, label="desired")
        axes[j, 0].plot(t, tr["u"][:, j], "r", lw=1, label="applied")
        axes[j, 0].set_ylabel(f"{ids[j]}\nu [m/s]")
        axes[j, 1].plot(t, np.clip(tr["w_d"][:, j], -2, 2), "b", lw=0.8)
        axes[j, 1].plot(t, tr["w"][:, j], "r", lw=1)
        axes[j, 1].set_ylabel("w [rad/s]")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    fig.suptitle(f"{title}: desired (blue, clipped for display) and applied (red) velocities")
    return fig


def _q_figure(plt: Any, tr: Any, ids: list[str], title: str) -> Any:
    """The slow-down signal each follower sent."""
    t = tr["t"]
    n = tr["e_d"].shape[1]
    fig, ax = plt.subplots(figsize=(9, 3))
    for j in range(n):
        ax.plot(t, tr["q_out"][:, j], lw=1, label=f"q from {ids[j]}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("q")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=7, ncol=min(n, 5))
    ax.set_title(f"{title}: slow-down signals (eq. 23)")
    return fig


def _draw_world(
    ax: Any,
    world: Any,
    poses: np.ndarray,
    t: np.ndarray,
    beta_con: float,
    d_con: float,
    radius: float,
) -> None:
    """Fig. 4: obstacles, and six snapshots of the platoon with the followers' camera sectors."""
    from matplotlib.patches import Circle, Polygon

    from sim_bridge.world.sensors import camera_sector_polygon

    g = world.as_geometry()
    for poly in g.polygons:
        ax.add_patch(Polygon(np.asarray(poly), closed=True, color="0.35"))
    for cx, cy, r in g.discs:
        ax.add_patch(Circle((cx, cy), r, color="0.35"))
    snaps = np.linspace(0, len(t) - 1, 6).astype(int)
    for k in snaps:
        for i in range(poses.shape[1]):
            x, y, _ = poses[k, i]
            ax.add_patch(Circle((x, y), radius, fill=False, lw=0.8, color="red" if i == 0 else "c"))
            if i > 0:
                sec = camera_sector_polygon(poses[k, i], beta_con, d_con)
                ax.add_patch(Polygon(sec, closed=True, fill=False, lw=0.4, color="k", alpha=0.4))
        ax.annotate(f"{t[k]:.0f} s", poses[k, 0, :2], fontsize=7, color="red")
    bb = world.bounding_box()
    if bb is not None:
        ax.set_xlim(bb[0], bb[2])
        ax.set_ylim(bb[1], bb[3])


def _chunk_values(rb: Any) -> tuple[list[float], list[Any]] | None:
    """(times, values) of one chunk: scalars, or (x, y, theta) from a robot's pose rows."""
    cols = rb.schema.names
    if "sim_time" not in cols:
        return None
    ts = [d.total_seconds() for d in rb.column(cols.index("sim_time")).to_pylist()]
    if "Scalars:scalars" in cols:
        rows = rb.column(cols.index("Scalars:scalars")).to_pylist()
        return ts, [v[0] if v else np.nan for v in rows]
    if "Ellipses2D:centers" in cols and "Arrows2D:vectors" in cols:
        centres = rb.column(cols.index("Ellipses2D:centers")).to_pylist()
        vectors = rb.column(cols.index("Arrows2D:vectors")).to_pylist()
        return ts, [
            (c[0][0], c[0][1], float(np.arctan2(v[0][1], v[0][0])))
            if c and v
            else (np.nan, np.nan, np.nan)
            for c, v in zip(centres, vectors, strict=True)
        ]
    return None


def _read_series(rrd_paths: list[Path]) -> dict[str, tuple[list[float], list[Any]]]:
    """Entity path -> (times, values) of every follower series and robot pose."""
    from agent.telemetry.read import _stores

    series: dict[str, tuple[list[float], list[Any]]] = {}
    for path in rrd_paths:
        for reader, entry in _stores(path):
            for chunk in reader.stream(store=entry).to_chunks():
                name = chunk.entity_path.lstrip("/")
                if chunk.is_static or not name.startswith(("plots/", "world/robots/")):
                    continue
                got = _chunk_values(chunk.to_record_batch())
                if got is not None:
                    times, values = series.setdefault(name, ([], []))
                    times.extend(got[0])
                    values.extend(got[1])
    return series


def trace_from_recordings(rrd_paths: list[Path], ls: Any, out_path: Path) -> Path:
    """The multi-process run's trace for :func:`plot_trace`, read back from its
    recordings: each agent's follower series (``plots/<id>/<group>/<key>``) and the
    bridge's poses (``world/robots/<id>``: centre and heading arrow), resampled on
    the first follower's series times (10 Hz by default). Written atomically as
    ``out_path`` (the same arrays as the in-process ``trace.npz``)."""
    from agent.telemetry.rrd import FOLLOWER_SERIES

    series = _read_series(rrd_paths)
    ids = ls.ids
    first = series.get(f"plots/{ids[1]}/distance/e_d")
    if first is None:
        raise ValueError("no follower series in the recordings (was the run recorded?)")
    grid = np.unique(np.asarray(first[0]))

    def resample(name: str, width: int = 0) -> np.ndarray:
        if name not in series:
            return np.full((len(grid), width) if width else len(grid), np.nan)
        t = np.asarray(series[name][0])
        v = np.asarray(series[name][1], dtype=float)
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        if width:
            return np.column_stack([np.interp(grid, t, v[:, i]) for i in range(width)])
        return np.interp(grid, t, v)

    arrays: dict[str, Any] = {"t": grid}
    for group, key, _, _ in FOLLOWER_SERIES:
        arrays[key] = np.column_stack([resample(f"plots/{r}/{group}/{key}") for r in ids[1:]])
    arrays["poses"] = np.stack([resample(f"world/robots/{r}", 3) for r in ids], axis=1)
    arrays["leader_u"] = np.full(len(grid), np.nan)
    arrays["leader_q"] = np.full(len(grid), np.nan)
    with atomic_output(out_path) as f:
        np.savez_compressed(f, **arrays)
    return out_path


def trace_path(trace: np.ndarray, start: np.ndarray, substeps: int = 10) -> np.ndarray:
    """(N, 3) poses of a unicycle driving a joystick trace (rows t, u, w, each held
    to the next row) exactly from ``start`` (x, y, theta): the path a trace-replay
    leader drives whatever q does (agent/control/trace_leader.py)."""
    x, y, th = (float(v) for v in start)
    out = [(x, y, th)]
    for (t0, u, w), t1 in zip(trace[:-1], trace[1:, 0], strict=True):
        h = (t1 - t0) / substeps
        for _ in range(substeps):
            x, y = x + u * np.cos(th) * h, y + u * np.sin(th) * h
            th += w * h
        out.append((x, y, th))
    return np.asarray(out)


def plot_course(ls: Any, path: Path) -> Path:
    """A picture of a scenario as its file describes it (docs/scenarios.md): walls as
    their rectangles, discs, polygons, the bounds, each robot's start pose with its
    radius and heading, the leader's waypoints in order. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    sc = ls.scenario
    fig, ax = plt.subplots(figsize=(8, 5))
    g = ls.world.as_geometry()
    for poly in g.polygons:
        ax.add_patch(Polygon(np.asarray(poly), closed=True, color="0.35"))
    for cx, cy, r in g.discs:
        ax.add_patch(Circle((cx, cy), r, color="0.35"))
    for (x0, y0), (x1, y1) in np.asarray(g.segments).reshape(-1, 2, 2):
        ax.plot([x0, x1], [y0, y1], color="0.35", lw=1)
    b = ls.world.bounds
    if b is not None:
        ax.add_patch(Rectangle((b[0], b[1]), b[2] - b[0], b[3] - b[1], fill=False, lw=1.5))
    for i, (x, y, th) in enumerate(ls.start_poses()):
        colour = "red" if i == 0 else "tab:blue"
        r = ls.configs[i].geometry.radius
        ax.add_patch(Circle((x, y), r, fill=False, color=colour, lw=1))
        ax.arrow(x, y, 1.5 * r * np.cos(th), 1.5 * r * np.sin(th), color=colour, width=0.01)
    wp = np.asarray(ls.configs[0].leader.waypoints[: len(sc.leader.waypoints)], dtype=float)
    if ls.configs[0].leader.trace is not None:  # the recorded path the replay drives
        from agent.core.joystick_trace import read_trace

        path_xy = trace_path(read_trace(ls.configs[0].leader.trace), ls.start_poses()[0])
        ax.plot(path_xy[:, 0], path_xy[:, 1], "r--", lw=0.8)
        ax.plot(*path_xy[-1, :2], "rx")
    if len(wp):
        start = ls.start_poses()[0, :2]
        route = np.vstack([start, wp])
        ax.plot(route[:, 0], route[:, 1], "r--", lw=0.8)
        ax.plot(wp[:, 0], wp[:, 1], "rx")
        for k, (x, y) in enumerate(wp):
            ax.annotate(str(k), (x, y), fontsize=7, color="red", xytext=(3, 3),
                        textcoords="offset points")  # fmt: skip
    bb = ls.world.bounding_box()
    if bb is not None:
        pad = 0.5
        ax.set_xlim(bb[0] - pad, bb[2] + pad)
        ax.set_ylim(bb[1] - pad, bb[3] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    what = "its recorded path" if ls.configs[0].leader.trace else "waypoints in order"
    ax.set_title(f"{sc.name}: {len(ls.ids)} robots (leader red), {what}")
    fig.tight_layout()
    with atomic_output(path) as f:
        fig.savefig(f, format="png", dpi=80)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_bridge.plots --courses docs/scenarios``: a picture of every
    shipped scenario (the ones docs/scenarios.md shows)."""
    import argparse

    import configs
    from sim_bridge.scenario import load_scenario

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--courses", type=Path, required=True, help="output folder")
    args = ap.parse_args(argv)
    args.courses.mkdir(parents=True, exist_ok=True)
    for name in configs.list_scenarios():
        print(
            plot_course(
                load_scenario(configs.SCENARIOS / f"{name}.yaml"), args.courses / f"{name}.png"
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
