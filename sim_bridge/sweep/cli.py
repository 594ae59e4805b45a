"""``platoon-sweep``: many in-process runs over parameters, seeds and courses, one table.

Each run is ``platoon-sim --backend inprocess`` with the run's ``--set`` values
(the same loader, sim_bridge.scenario.load_run), judged by the same Monitor.
``D/results.csv`` gets one row per run after every batch; running the same command
again skips every run already in it (a run id hashes scenario, values and seed), so
an interrupted sweep resumes. Exit 0 when every run of the sweep has a row (whether
the runs passed is data, in the table), 130 interrupted, 2 a bad flag or sweep file
(one line naming it).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from agent.core.cliargs import OneLineParser, add_config_args
from agent.core.files import write_atomic, write_json
from agent.core.schema import ConfigError

EPILOG = """\
Axes (each run is one point of their product, times every scenario and seed):
  --grid PATH=v1,v2,...          listed values (YAML: 0.5, true, printed)
  --grid PATH=start:stop:count   count evenly spaced values, both ends included
  --random PATH=lo:hi --draws N  N uniform draws of every --random path together
  --variant NAME:PATH=V;PATH=V   named sets of overrides swept as one axis
  --fault-axis NAME:SPEC;SPEC    named sets of faults swept as one axis (a column
                                 'faults'); 'none:' is the entry without a fault
  --seeds 0-9 | 1,4,7            the scenario seed (sensor noise) of each run
Scenarios: --scenario NAME|FILE (repeatable; default short) and generated courses
  --course discs,density=0.1,count=20,robots=3   (length, width, free, r_min, r_max,
           spacing, duration, first)  a disc field with a guaranteed free route
  --course corridor,width=1.6,turns=2,count=10   (segment, robots, duration, first)

Examples:
  platoon-sweep --scenario short --grid controller.k_d=0.5,1,2 --seeds 0-9 --out D
  platoon-sweep --grid controller.rho_inf_d=0.05:0.2:4 --set duration=30 --out D
  platoon-sweep --random controller.k_d=0.5:2 --draws 50 --out D
  platoon-sweep --course discs,density=0.1,count=20 --variant default: \\
      --variant 'literal:controller.q_reading=printed;controller.obstacle_sign=printed;\\
controller.start_envelope=printed' --out D
  platoon-sweep --scenario short --fault-axis none: \
      --fault-axis 'stuck:kind=motor_stuck,robot=f1,start=5,end=15' \
      --fault-axis 'cut:kind=q_cut,robot=f2,start=5' --seeds 0-4 --out D
  platoon-sweep --file sweep.yaml --out D --engine dask --address tcp://10.0.0.5:8786
  (the same command again resumes; --dry-run lists the runs)

Writes D/results.csv (one row per run, atomically after every batch; also
D/results.parquet with pyarrow), D/summary.md (success rate and median goal time
against each swept parameter), D/plots/*.png (the 'plots' extra), D/sweep.json,
D/courses/*.yaml (each generated course, for platoon-sim --scenario).
Exit status: 0 every run has its row, 130 interrupted (resume: run it again),
2 bad flag or sweep file."""


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(
        prog="platoon-sweep",
        description="Run a sweep of in-process simulations (a grid or random draws over "
        "config paths, seeds, scenarios, generated courses, faults) and write one row per "
        "run to D/results.csv, resumable.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=Path, required=True, metavar="D", help="output directory")
    ap.add_argument(
        "--file",
        type=Path,
        default=None,
        help="a YAML sweep file (keys scenarios, courses, grid, random, draws, draw_seed, "
        "seeds, variants, set, faults: docs/studies.md); the flags add to it",
    )
    ap.add_argument(
        "--scenario", action="append", default=[], help="a shipped name or a YAML path (repeatable)"
    )
    ap.add_argument(
        "--course",
        action="append",
        default=[],
        metavar="SPEC",
        help="generated courses KIND,key=value,... (repeatable)",
    )
    ap.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="PATH=VALUES",
        help="a grid axis (repeatable)",
    )
    ap.add_argument(
        "--random",
        action="append",
        default=[],
        metavar="PATH=LO:HI",
        help="a random axis (repeatable)",
    )
    ap.add_argument("--draws", type=int, default=None, help="random draws (with --random)")
    ap.add_argument(
        "--draw-seed", type=int, default=None, help="seed of the random draws (default 0)"
    )
    ap.add_argument(
        "--seeds", default=None, help="scenario seeds: 0-9, 1,4,7 (default: the scenario's)"
    )
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME:SETS",
        help="a named set of overrides (repeatable: one axis)",
    )
    add_config_args(
        ap,
        with_config=False,
        set_help="a PATH=VALUE every run shares (repeatable; e.g. duration=30)",
    )
    ap.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="a fault every run injects (platoon-sim --fault; in-process kinds)",
    )
    ap.add_argument(
        "--fault-axis",
        action="append",
        default=[],
        metavar="NAME:SPECS",
        help="a named set of faults, specs as --fault takes them, ';' between them "
        "(repeatable: one axis, column 'faults'; 'none:' = no fault)",
    )
    ap.add_argument(
        "--engine",
        choices=("local", "dask"),
        default="local",
        help="local: multiprocessing on this machine (default); dask: the cluster at --address",
    )
    ap.add_argument(
        "--address",
        default=None,
        help="--engine dask: the scheduler, e.g. tcp://10.0.0.5:8786; 'local' starts a "
        "LocalCluster of --workers processes on 127.0.0.1 for this sweep",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=None,
        help="--engine local (or dask --address local): processes (default: the CPU "
        "count; 1 = this process)",
    )
    ap.add_argument(
        "--batch", type=int, default=None, help="runs per task (default: from the run count, <= 16)"
    )
    ap.add_argument(
        "--limit",
        type=int,
        default=None,
        help="run at most this many new runs, then stop (resume later)",
    )
    ap.add_argument(
        "--dry-run",
        action="store_true",
        help="list the runs (id, scenario, values, seed, done?) and exit",
    )
    ap.add_argument("--no-plots", action="store_true", help="do not write D/plots/")
    ap.add_argument(
        "--simulate",
        choices=("ensemble", "each"),
        default="ensemble",
        help="ensemble: each batch stepped in one set of arrays (default, faster); each: "
        "every run through its own BatchSim (the same rows)",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    return ap


def _fail(msg: str) -> int:
    print(f"platoon-sweep: {msg}", file=sys.stderr)
    return 2


def _exit_on_signal(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM / SIGHUP: stop as Ctrl-C does (the table is kept)


def load_sweep(args: argparse.Namespace) -> Any:
    from sim_bridge.sweep.spec import build_sweep, sweep_from_file

    f: dict[str, Any] = {}
    if args.file is not None:
        f = sweep_from_file(args.file)
    return build_sweep(
        [*f.get("scenarios", []), *args.scenario],
        [*f.get("courses", []), *args.course],
        [*f.get("grid", []), *args.grid],
        [*f.get("random", []), *args.random],
        args.draws if args.draws is not None else f.get("draws"),
        args.draw_seed if args.draw_seed is not None else f.get("draw_seed"),
        args.seeds if args.seeds is not None else f.get("seeds"),
        [*f.get("set", []), *args.overrides],
        [*f.get("faults", []), *args.fault],
        [*f.get("variants", []), *args.variant],
        [*f.get("fault_axis", []), *args.fault_axis],
    )


def check_specs(specs: list[Any]) -> None:
    """Load (not run) one run of each scenario and each swept value, so a bad value, path
    or fault is one line before anything runs (ConfigError), not a failed worker later."""
    import tempfile

    from sim_bridge.sweep.runs import load_spec

    seen: set[str] = set()
    pick = []
    for s in specs:
        keys = [f"sc:{s.scenario.label.split('#')[0]}", *(f"{k}={v!r}" for k, v in s.values)]
        if any(k not in seen for k in keys):
            seen.update(keys)
            pick.append(s)
    with tempfile.TemporaryDirectory(prefix="platoon-sweep-check-") as tmp:
        for s in pick:
            try:
                load_spec(s, Path(tmp))
            except ConfigError as exc:
                # a generated course's file is a temporary: name the course instead
                file = "" if s.scenario.course else exc.file
                why = f"{exc.reason} (run {s.scenario.label}, {dict(s.values)})"
                raise ConfigError(exc.path, exc.value, why, file) from None


def _options(args: argparse.Namespace) -> str | None:
    if args.engine == "dask":
        from sim_bridge.sweep.engine import dask_available

        if not dask_available():
            return (
                "--engine dask needs dask.distributed, which is not installed: "
                "pip install 'platoon[dask]'"
            )
        if not args.address:
            return "--engine dask needs --address (the scheduler, e.g. tcp://127.0.0.1:8786)"
    elif args.address:
        return "--address is for --engine dask"
    for name in ("workers", "batch", "limit", "draws"):
        v = getattr(args, name)
        if v is not None and v < (0 if name in ("limit", "draws") else 1):
            least = 0 if name in ("limit", "draws") else 1
            return f"--{name} = {v}: must be >= {least}"
    return None


def _fmt_secs(s: float) -> str:
    s = max(0, round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """One line each time a run finishes (the local engine reports runs inside a batch as
    they end; dask only whole batches) and one per batch written to the table: runs
    done, not passed (known once the batch's rows are in), elapsed, ETA from this
    session's rate."""

    def __init__(self, total: int, quiet: bool, batch_of: dict[str, int] | None = None) -> None:
        self.total, self.quiet, self.done, self.failed = total, quiet, 0, 0
        self.batch_of = batch_of or {}
        """run id -> its batch's number, to tell which batch a set of rows closes."""
        self.running: dict[int, int] = {}
        """batch -> runs of it finished but whose rows are not in yet."""
        self.closed: set[int] = set()
        self.t0 = time.monotonic()

    def shown(self) -> int:
        return self.done + sum(self.running.values())

    def run_done(self, batch: int, n: int) -> None:
        """``n`` runs of ``batch`` have finished (a late report of a closed batch is ignored)."""
        if batch in self.closed or n <= self.running.get(batch, 0):
            return
        self.running[batch] = n
        self._line()

    def add(self, rows: list[dict[str, str]]) -> None:
        batch = self.batch_of.get(rows[0]["run_id"]) if rows else None
        if batch is not None:
            self.closed.add(batch)
            self.running.pop(batch, None)
        self.done += len(rows)
        self.failed += sum(r.get("passed") != "true" for r in rows)
        self._line()

    def _line(self) -> None:
        if self.quiet:
            return
        done = self.shown()
        el = time.monotonic() - self.t0
        eta = _fmt_secs(el / done * (self.total - done)) if done else "?"
        pct = 100.0 * done / max(self.total, 1)
        print(
            f"[platoon-sweep] {done}/{self.total} runs ({pct:.0f}%), "
            f"{self.failed} not passed, elapsed {_fmt_secs(el)}, ETA {eta}",
            flush=True,
        )


def main(argv: list[str] | None = None) -> int:
    # Ctrl-C stops the sweep with its table kept, even when started with SIGINT
    # ignored (a background job of a shell, some test runners)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    args = build_parser().parse_args(argv)
    problem = _options(args)
    if problem:
        return _fail(problem)
    try:
        sweep = load_sweep(args)
        specs = sweep.runs()
    except ConfigError as exc:
        return _fail(exc.one_line())
    from sim_bridge.sweep.results import read_rows

    out: Path = args.out
    try:
        old = read_rows(out / "results.csv")
    except (OSError, ValueError) as exc:
        return _fail(f"--out = '{out}': cannot read results.csv: {exc}")
    done_ids = {r.get("run_id") for r in old}
    todo = [s for s in specs if s.run_id not in done_ids]
    if args.dry_run:
        return _dry_run(specs, done_ids, len(specs) - len(todo), out)
    try:
        check_specs(todo)
    except ConfigError as exc:
        return _fail(exc.one_line())
    try:
        out.mkdir(parents=True, exist_ok=True)
        _write_inputs(out, sweep, specs, argv)
    except OSError as exc:
        return _fail(f"--out = '{out}': cannot write: {exc.strerror}")
    return _execute(args, sweep, specs, old, todo)


def _dry_run(specs: list[Any], done_ids: set[Any], already: int, out: Path) -> int:
    """``--dry-run``: one line per run; a closed pipe (``| head``) ends it quietly."""
    try:
        for s in specs:
            mark = "done" if s.run_id in done_ids else "todo"
            print(
                f"{s.run_id}  {mark}  {s.scenario.label}  "
                f"{json.dumps(dict(s.values))}  seed={s.seed}"
            )
        print(f"{len(specs)} runs, {already} already in {out / 'results.csv'}")
        sys.stdout.flush()
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _write_inputs(out: Path, sweep: Any, specs: list[Any], argv: list[str] | None) -> None:
    """D/sweep.json (what was asked) and D/courses/*.yaml (each generated course)."""
    from sim_bridge.sweep.runs import course_yaml

    write_json(
        out / "sweep.json",
        {
            "argv": list(sys.argv[1:] if argv is None else argv),
            "runs": len(specs),
            "swept": sweep.swept_paths(),
            "variants": {k: list(v) for k, v in sweep.variants.items()},
            "seeds": sweep.seeds,
            "set": sweep.fixed,
            "faults": sweep.faults,
        }
        | (
            {"fault_axis": {k: list(v) for k, v in sweep.fault_axis.items()}}
            if sweep.fault_axis
            else {}
        ),
    )
    courses = [s for s in sweep.scenarios if s.course]
    if courses:
        (out / "courses").mkdir(exist_ok=True)
    for c in courses:
        name = (
            c.label.replace("(", "_")
            .replace(")", "")
            .replace(",", "_")
            .replace("=", "")
            .replace("#", "-")
        )
        write_atomic(out / "courses" / f"{name}.yaml", course_yaml(c.course_params))


def _execute(
    args: argparse.Namespace, sweep: Any, specs: list[Any], old: list[Any], todo: list[Any]
) -> int:
    from sim_bridge.sweep.engine import batches, default_batch, run_all
    from sim_bridge.sweep.results import write_results

    out: Path = args.out
    already = len(specs) - len(todo)
    if args.limit is not None:
        todo = todo[: args.limit]
    workers = args.workers or os.cpu_count() or 1
    size = args.batch or default_batch(len(todo), workers)
    work = batches(todo, size)
    order = {s.run_id: s.index for s in specs}
    rows = {r["run_id"]: r for r in old}
    swept = sweep.swept_paths()
    where = (
        f"{args.address}"
        if args.engine == "dask"
        else f"{min(workers, max(len(work), 1))} process(es)"
    )
    if not args.quiet:
        print(
            f"[platoon-sweep] {len(specs)} runs, {already} already in "
            f"{out / 'results.csv'}; running {len(todo)} in {len(work)} batches "
            f"on {args.engine} ({where})",
            flush=True,
        )
    batch_of = {s.run_id: i for i, b in enumerate(work) for s in b}
    progress = Progress(len(todo), args.quiet, batch_of)

    def table() -> list[dict[str, str]]:
        # this sweep's runs in its order, then rows of earlier sweeps into the same D
        mine = sorted(
            (r for r in rows.values() if r["run_id"] in order), key=lambda r: order[r["run_id"]]
        )
        return mine + [r for r in rows.values() if r["run_id"] not in order]

    def on_rows(new: list[dict[str, str]]) -> None:
        for r in new:
            rows[r["run_id"]] = r
        write_results(out, table(), swept)
        progress.add(new)

    main_thread = threading.current_thread() is threading.main_thread()
    sigs = (signal.SIGTERM, signal.SIGHUP) if main_thread else ()
    prev = {s: signal.signal(s, _exit_on_signal) for s in sigs}
    try:
        run_all(work, args.engine, workers, args.address, on_rows, args.simulate, progress.run_done)
        if rows:
            write_results(out, table(), swept)
    except KeyboardInterrupt:
        have = sum(1 for r in rows if r in order)
        print(
            f"platoon-sweep: interrupted: {have} of {len(specs)} runs in {out / 'results.csv'}; "
            "the same command resumes",
            file=sys.stderr,
        )
        return 130
    except ConfigError as exc:
        return _fail(exc.one_line())
    finally:
        for s, h in prev.items():
            signal.signal(s, h)
    _finish(args, sweep, table(), specs)
    return 0


def _finish(
    args: argparse.Namespace, sweep: Any, table: list[dict[str, str]], specs: list[Any]
) -> None:
    from sim_bridge.sweep.plots import summary_markdown

    out: Path = args.out
    mine = [r for r in table if r["run_id"] in {s.run_id for s in specs}]
    write_atomic(out / "summary.md", summary_markdown(mine, sweep.swept_paths()))
    if not args.no_plots and mine:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("plots: not written: they need matplotlib: pip install 'platoon[plots]'")
        else:
            from sim_bridge.sweep.plots import plot_sweep

            paths = plot_sweep(mine, sweep.swept_paths(), out)
            if paths and not args.quiet:
                print(f"plots: {', '.join(str(p) for p in paths)}")
    if args.quiet:
        return
    passed = sum(r["passed"] == "true" for r in mine)
    print(f"{len(mine)} of {len(specs)} runs in {out / 'results.csv'}: {passed} passed")


if __name__ == "__main__":
    sys.exit(main())
