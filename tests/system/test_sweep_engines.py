"""platoon-sweep end to end on the short course (3 robots, 3 s each, 8 runs): a sweep
interrupted by SIGINT and run again gives the table an uninterrupted sweep gives, and
the dask engine on a local two-worker cluster (processes, loopback) gives the same rows
as the local engine. One uninterrupted in-process sweep is the reference for both."""

from __future__ import annotations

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
