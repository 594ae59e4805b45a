"""Where a sweep's batches run: ``local`` (multiprocessing across this machine's cores,
the default) or ``dask`` (an existing dask.distributed cluster, ``--address``).

Both hand each worker a batch of :class:`RunSpec` and get back
``sim_bridge.sweep.runs.run_batch(batch)``: the same function, the same rows,
whichever engine ran them. Batches come back as they finish (not in order); the
caller writes the table after each one, so an interruption loses at most the
batches still running. The local engine also reports each run as it finishes inside
a batch (``on_run(batch, n)``: a queue from the workers, drained by the parent between
results), so a progress line need not wait for a whole batch; the dask engine reports
batches only.
"""

from __future__ import annotations

import multiprocessing
import queue
import signal
from collections.abc import Callable
from functools import partial
from typing import Any

from sim_bridge.sweep.results import Row
from sim_bridge.sweep.runs import run_batch
from sim_bridge.sweep.spec import RunSpec

ENGINES = ("local", "dask")
OnRows = Callable[[list[Row]], None]
OnRun = Callable[[int, int], None]
"""``on_run(batch, n)``: ``n`` runs of batch number ``batch`` (its index in ``work``) are done."""
_RUNS: Any = None
"""In a local worker: the queue its runs' completions go to (set by _init_worker)."""
POLL = 0.2
"""Seconds between the parent's looks at the completions queue while it waits for a batch."""


def batches(specs: list[RunSpec], size: int) -> list[list[RunSpec]]:
    return [specs[i : i + size] for i in range(0, len(specs), size)]


def default_batch(n_runs: int, workers: int) -> int:
    """Big enough for an ensemble to pay (its cost per run falls with the batch), small
    enough that every worker has a few batches (checkpoints, balance): at most 16."""
    return max(1, min(16, n_runs // max(3 * workers, 1)))


def _init_worker(runs: Any) -> None:
    # Ctrl-C reaches the whole process group: the parent alone handles it (it writes
    # the table and terminates the pool); a worker killed mid-run loses only its batch
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    global _RUNS
    _RUNS = runs


def _worker_batch(item: tuple[int, list[RunSpec]], simulate: str) -> list[Row]:
    """run_batch in a pool worker, each finished run put on the parent's queue."""
    b, specs = item
    runs = _RUNS

    def on_run(n: int) -> None:
        if runs is not None:
            runs.put((b, n))

    return run_batch(specs, simulate, on_run)


def _drain(runs: Any, on_run: OnRun | None) -> None:
    while True:
        try:
            b, n = runs.get_nowait()
        except queue.Empty:
            return
        if on_run is not None:
            on_run(b, n)


def run_local(
    work: list[list[RunSpec]],
    workers: int,
    on_rows: OnRows,
    simulate: str,
    on_run: OnRun | None = None,
) -> None:
    """Each batch through run_batch in a pool of ``workers`` processes (1: in this one)."""
    if workers <= 1 or len(work) <= 1:
        for i, b in enumerate(work):
            report = None if on_run is None else partial(on_run, i)
            on_rows(run_batch(b, simulate, report))
        return
    # spawn, not fork: a forked child of a process with threads (a test runner,
    # Zenoh) can inherit a held lock; spawn costs one import per worker
    ctx = multiprocessing.get_context("spawn")
    runs = ctx.Queue()
    pool = ctx.Pool(min(workers, len(work)), initializer=_init_worker, initargs=(runs,))
    try:
        it = pool.imap_unordered(partial(_worker_batch, simulate=simulate), enumerate(work))
        while True:
            try:
                rows = it.next(timeout=POLL)
            except multiprocessing.TimeoutError:
                _drain(runs, on_run)
                continue
            except StopIteration:
                break
            _drain(runs, on_run)
            on_rows(rows)
        pool.close()
        pool.join()  # the workers' last reports are in the queue once they have exited
        _drain(runs, on_run)
    finally:
        pool.terminate()
        pool.join()
        runs.close()
        runs.join_thread()


def dask_client(address: str) -> Any:
    """A dask.distributed Client of the cluster at ``address`` (MissingDask: one line)."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise MissingDask() from None
    return Client(address, timeout="20s")


class MissingDask(ImportError):
    def __init__(self) -> None:
        super().__init__(
            "--engine dask needs dask.distributed, which is not installed: "
            "pip install 'platoon[dask]'"
        )


def dask_available() -> bool:
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return False
    return True


def local_cluster(workers: int) -> Any:
    """``--address local``: a dask LocalCluster of ``workers`` processes on loopback (one
    thread each: a run is CPU-bound numpy), no dashboard; to try the dask engine, or
    to test it, on one machine."""
    from dask.distributed import LocalCluster

    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=40,  # logging.ERROR: the sweep's own progress lines only
    )


def run_dask(
    work: list[list[RunSpec]], address: str, on_rows: OnRows, workers: int, simulate: str
) -> None:
    """Each batch as one task on the cluster at ``address`` (``local``: a LocalCluster of
    ``workers`` processes started here); rows as tasks finish."""
    from dask.distributed import as_completed

    cluster = local_cluster(workers) if address == "local" else None
    try:
        client = dask_client(cluster.scheduler_address if cluster is not None else address)
        futures: list[Any] = []
        try:
            futures = [client.submit(run_batch, b, simulate, pure=False) for b in work]
            for fut in as_completed(futures):
                on_rows(fut.result())
        finally:
            if futures:
                client.cancel(futures)
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def run_all(
    work: list[list[RunSpec]],
    engine: str,
    workers: int,
    address: str | None,
    on_rows: OnRows,
    simulate: str = "ensemble",
    on_run: OnRun | None = None,
) -> None:
    """Every batch of ``work`` on ``engine``; ``on_rows`` per finished batch, ``on_run``
    per finished run inside a batch (local engine only)."""
    if engine == "dask":
        assert address is not None
        run_dask(work, address, on_rows, workers, simulate)
    else:
        run_local(work, workers, on_rows, simulate, on_run)
