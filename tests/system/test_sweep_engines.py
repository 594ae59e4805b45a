"""platoon-sweep end to end on the short course (3 robots, 3 s each, 8 runs): a sweep
interrupted by SIGINT and run again gives the table an uninterrupted sweep gives, and
the dask engine on a local two-worker cluster (processes, loopback) gives the same rows
as the local engine. One uninterrupted in-process sweep is the reference for both."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_bridge.sweep import cli
from sim_bridge.sweep.results import read_rows

REPO = Path(__file__).resolve().parents[2]
SWEEP = [
    "--scenario",
    "short",
    "--grid",
    "controller.k_d=0.5,1",
    "--seeds",
    "0-3",
    "--set",
    "duration=3",
    "--batch",
    "1",
    "--no-plots",
]
RUNS = 8

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> str:
    """results.csv of the sweep run once, uninterrupted, in this process (--workers 1)."""
    out = tmp_path_factory.mktemp("sweep-ref")
    assert cli.main([*SWEEP, "--workers", "1", "--quiet", "--out", str(out)]) == 0
    text = (out / "results.csv").read_text()
    rows = read_rows(out / "results.csv")
    assert len(rows) == RUNS and len({r["run_id"] for r in rows}) == RUNS
    assert all(r["passed"] in ("true", "false") and r["steps"] == "300" for r in rows)
    return text


def _rows(out: Path) -> list[dict[str, str]]:
    try:
        return read_rows(out / "results.csv")
    except OSError:
        return []


def test_a_sweep_interrupted_by_sigint_and_resumed_gives_the_same_table(
    reference: str, tmp_path: Path
) -> None:
    out = tmp_path / "D"
    argv = [
        sys.executable,
        "-m",
        "sim_bridge.sweep.cli",
        *SWEEP,
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        while not _rows(out) and proc.poll() is None:  # the first finished batch is on disk
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "resumes" in err
    partial = _rows(out)
    ref = {r["run_id"]: r for r in read_rows_text(reference)}
    assert 0 < len(partial) < RUNS
    assert all(ref[r["run_id"]] == r for r in partial)  # each finished row is already final
    # resumed: only the missing runs run, and the table is the uninterrupted one
    r = subprocess.run([*argv, "--quiet"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (out / "results.csv").read_text() == reference
    again = subprocess.run(
        [*argv], cwd=REPO, capture_output=True, text=True, timeout=300
    )  # nothing left to run
    assert (
        again.returncode == 0
        and f"{RUNS} already in" in again.stdout
        and "running 0" in again.stdout
    )


def read_rows_text(text: str) -> list[dict[str, str]]:
    import csv
    import io

    return [dict(r) for r in csv.DictReader(io.StringIO(text))]


def test_the_dask_engine_on_a_local_cluster_gives_the_local_engines_rows(
    reference: str, tmp_path: Path
) -> None:
    """The real command, ``--engine dask --address local --workers 2``: a LocalCluster of
    two worker processes (nannies, loopback, one thread each) started by the command
    (in a child process: the cluster's processes, and multiprocessing's resource
    tracker, end with it)."""
    pytest.importorskip("dask.distributed")
    out = tmp_path / "D"
    argv = [sys.executable, "-m", "sim_bridge.sweep.cli", *SWEEP, "--engine", "dask"]
    argv += ["--address", "local", "--workers", "2", "--out", str(out)]
    r = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "on dask (local)" in r.stdout
    assert (out / "results.csv").read_text() == reference


def test_each_run_alone_gives_the_ensembles_rows(reference: str, tmp_path: Path) -> None:
    """--simulate each (every run its own BatchSim) and the default ensemble: one table."""
    out = tmp_path / "D"
    argv = [*SWEEP, "--simulate", "each", "--workers", "1", "--quiet", "--out", str(out)]
    assert cli.main(argv) == 0
    assert (out / "results.csv").read_text() == reference


OUTCOME = ("passed", "goal_time", "min_d", "max_beta_ratio", "violations", "leader_q_mean")


def test_a_fault_axis_sweeps_faults_as_one_named_column(reference: str, tmp_path: Path) -> None:
    """``--fault-axis none: --fault-axis stuck:...`` through the ensemble: the ``none``
    entry's run is the reference run (k_d = 0.5, seed 0) and f1's stuck motors make it
    ask the leader to wait more (the q cascade of eq. 23): a lower mean q to the leader."""
    out = tmp_path / "D"
    argv = [
        *SWEEP[: SWEEP.index("--grid")],
        "--grid",
        "controller.k_d=0.5",
        "--seeds",
        "0",
        "--set",
        "duration=3",
        "--fault-axis",
        "none:",
        "--fault-axis",
        "stuck:kind=motor_stuck,robot=f1,start=0",
        "--workers",
        "1",
        "--no-plots",
        "--quiet",
        "--out",
        str(out),
    ]
    assert cli.main(argv) == 0
    rows = {r["faults"]: r for r in read_rows(out / "results.csv")}
    assert sorted(rows) == ["none", "stuck"]
    ref = next(
        r for r in read_rows_text(reference) if r["controller.k_d"] == "0.5" and r["seed"] == "0"
    )
    assert {k: rows["none"][k] for k in OUTCOME} == {k: ref[k] for k in OUTCOME}
    assert float(rows["stuck"]["leader_q_mean"]) < float(rows["none"]["leader_q_mean"])
    assert json.loads((out / "sweep.json").read_text())["fault_axis"] == {
        "none": [],
        "stuck": ["kind=motor_stuck,robot=f1,start=0"],
    }


PER_RUN = """
import json
from sim_bridge.sweep.engine import run_local
from sim_bridge.sweep.spec import build_sweep

specs = build_sweep(["short"], [], [], [], None, None, "0-3", ["duration=1"], []).runs()
events = {0: [], 1: []}
rows = []
run_local([specs[:2], specs[2:]], 2, rows.extend, "each", lambda b, n: events[b].append(n))
ok = sorted(r["run_id"] for r in rows) == sorted(s.run_id for s in specs)
print(json.dumps({"rows": ok, "events": events}))
"""


def test_the_local_engine_reports_each_run_of_a_batch_as_it_finishes() -> None:
    """Two worker processes, two batches of two runs (``each``: one BatchSim per run):
    the parent hears of every run inside its batch, in order, through the workers'
    queue, and gets both batches' rows. (In a child process: the pool's processes, and
    multiprocessing's resource tracker, end with it.)"""
    r = subprocess.run(
        [sys.executable, "-c", PER_RUN], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got == {"rows": True, "events": {"0": [1, 2], "1": [1, 2]}}
