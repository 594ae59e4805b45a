"""Plots of a sweep's outcome against each swept parameter (needs the ``plots`` extra).

For every parameter that takes more than one value (a ``--grid``/``--random`` path,
a course parameter such as ``course.density``, or ``robots``): the success rate
(share of runs that passed, with its binomial standard error) and the median goal
time of the runs that reached the goal, one line per value of the ``variant``
column (and of the ``faults`` column) when the sweep has one. Written atomically to
``D/plots/<parameter>.png``. ``D/summary.md`` has the same numbers as tables, with
the standard errors: of a success rate p over n runs sqrt(p (1 - p) / n), of the
mean goal time s / sqrt(m) over the m runs that reached the goal.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

from agent.core.files import atomic_output
from sim_bridge.sweep.results import Row
from sim_bridge.sweep.spec import FAULTS, VARIANT


def _num(text: str) -> float | None:
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def parameters(rows: list[Row], swept: list[str]) -> list[str]:
    """The columns to plot against: swept values, course parameters and robots that vary."""
    if not rows:
        return []
    cands = [c for c in rows[0] if c.startswith("course.")] + ["robots"]
    cands += [s for s in swept if s != VARIANT]
    out: list[str] = []
    seen: set[tuple[str, ...]] = set()
    for c in cands:
        col = tuple(r.get(c, "") for r in rows)
        if c not in out and len(set(col)) > 1 and col not in seen:  # robots = course.robots
            out.append(c)
            seen.add(col)
    return out


def group_of(r: Row, param: str = "") -> str:
    """The line a row belongs to: its variant, and its fault-axis entry (unless the
    plot is against the faults column itself); ``all`` when the sweep has neither."""
    parts = [r.get(VARIANT, "")]
    if param != FAULTS and r.get(FAULTS, ""):
        parts.append(f"faults={r[FAULTS]}")
    return " ".join(p for p in parts if p) or "all"


def outcome_by(rows: list[Row], param: str) -> dict[str, list[tuple[str, int, int, float | None]]]:
    """group (:func:`group_of`) -> [(value, runs, passed, median goal time of runs that
    reached it)]."""
    groups: dict[str, dict[str, list[Row]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        groups[group_of(r, param)][r.get(param, "")].append(r)
    out: dict[str, list[tuple[str, int, int, float | None]]] = {}
    for var, by_value in groups.items():
        series = []
        for value, rs in by_value.items():
            times = sorted(t for t in (_num(r["goal_time"]) for r in rs) if t is not None)
            med = times[len(times) // 2] if len(times) % 2 else None
            if times and med is None:
                med = 0.5 * (times[len(times) // 2 - 1] + times[len(times) // 2])
            series.append((value, len(rs), sum(r["passed"] == "true" for r in rs), med))
        nums = [_num(v) for v, *_ in series]
        if all(n is not None for n in nums):
            series.sort(key=lambda s: float(s[0]))
        else:
            series.sort(key=lambda s: s[0])
        out[var] = series
    return out


def plot_sweep(rows: list[Row], swept: list[str], out: Path) -> list[Path]:
    """One PNG per varying parameter in ``out/plots/``; the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    (out / "plots").mkdir(parents=True, exist_ok=True)
    for param in parameters(rows, swept):
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
        numeric = all(_num(r.get(param, "")) is not None for r in rows)
        for var, series in sorted(outcome_by(rows, param).items()):
            xs: list[float | str] = [float(v) if numeric else v for v, *_ in series]
            rate = [p / n for _, n, p, _ in series]
            err = [rate_se(p, n) for _, n, p, _ in series]
            ax1.errorbar(xs, rate, yerr=err, marker="o", capsize=3, label=f"{var}")
            gx = [x for x, s in zip(xs, series, strict=True) if s[3] is not None]
            gy = [s[3] for s in series if s[3] is not None]
            ax2.plot(gx, gy, marker="o", label=f"{var}")
        ax1.set_ylim(-0.05, 1.05)
        ax1.set_xlabel(param)
        ax1.set_ylabel("success rate (passed / runs)")
        ax2.set_xlabel(param)
        ax2.set_ylabel("median goal time [s] (runs that reached it)")
        for ax in (ax1, ax2):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle(f"platoon-sweep: outcome against {param} ({len(rows)} runs)")
        fig.tight_layout()
        path = out / "plots" / f"{param.replace('/', '_')}.png"
        with atomic_output(path) as f:
            fig.savefig(f, format="png", dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def _count(rs: list[Row], col: str) -> int:
    return sum(r.get(col, "") not in ("", "0", "false") for r in rs)


def rate_se(passed: int, n: int) -> float:
    """The binomial standard error of a success rate passed / n."""
    p = passed / n
    return math.sqrt(max(p * (1 - p), 0.0) / n)


def mean_se(values: list[float]) -> tuple[float, float] | None:
    """Mean and its standard error (sample std / sqrt(m); 0 for one value)."""
    if not values:
        return None
    m = sum(values) / len(values)
    if len(values) == 1:
        return m, 0.0
    var = sum((v - m) ** 2 for v in values) / (len(values) - 1)
    return m, math.sqrt(var / len(values))


def not_passed_line(rows: list[Row], group: str) -> str:
    """Why a group's runs did not pass: stalled (the monitor's no-progress verdict), a
    hard constraint broken, or still short of the goal at the time limit (neither);
    a run can be both stalled and in violation."""
    bad = [r for r in rows if r["passed"] != "true"]
    stalled = _count(bad, "stall")
    viol = _count(bad, "violations")
    late = sum(r.get("stall") != "true" and r.get("violations", "0") in ("", "0") for r in bad)
    return (
        f"- {group}: {len(bad)} of {len(rows)} not passed (stalled {stalled}, "
        f"hard-constraint violations {viol}, still moving at the time limit {late})"
    )


def summary_markdown(rows: list[Row], swept: list[str]) -> str:
    """Per varying parameter, a Markdown table: value, variant, runs, passed, success
    rate with its standard error, median goal time, mean goal time with its standard
    error, and how many runs broke a hard constraint or stalled; then why the runs
    not passed did not (``D/summary.md``; no plotting library needed)."""
    lines = [f"# platoon-sweep summary ({len(rows)} runs)", ""]
    params = parameters(rows, swept) or ["scenario"]
    for param in params:
        lines += [
            f"## against {param}",
            "",
            f"| {param} | variant | runs | passed | rate | median goal time [s] "
            "| runs with violations | runs stalled | rate s.e. | mean goal time [s] |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        by = outcome_by(rows, param)
        for var in sorted(by):
            for value, n, p, med in by[var]:
                rs = [r for r in rows if group_of(r, param) == var]
                rs = [r for r in rs if r.get(param, "") == value]
                g = "-" if med is None else f"{med:.2f}"
                times = [t for t in (_num(r["goal_time"]) for r in rs) if t is not None]
                ms = mean_se(times)
                mean = "-" if ms is None else f"{ms[0]:.2f} ± {ms[1]:.2f}"
                lines.append(
                    f"| {value} | {var} | {n} | {p} | {p / n:.2f} | {g} "
                    f"| {_count(rs, 'violations')} | {_count(rs, 'stall')} "
                    f"| {rate_se(p, n):.2f} | {mean} |"
                )
        lines.append("")
    groups: dict[str, list[Row]] = defaultdict(list)
    for r in rows:
        groups[group_of(r)].append(r)
    lines += ["## runs not passed", ""]
    lines += [not_passed_line(rs, g) for g, rs in sorted(groups.items())]
    lines.append("")
    return "\n".join(lines)
