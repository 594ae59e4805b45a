"""Where a sweep's batches run: ``local`` (multiprocessing across this machine's cores,
the default) or ``dask`` (an existing dask.distributed cluster, ``--address``).

Both hand each worker a batch of :class:`RunSpec` and get back
``sim_bridge.sweep.runs.run_batch(batch)``: the same function, the same rows,
whichever engine ran them. Batches come back as they finish (not in order); the
caller writes the table after each one, so an interruption loses at most the
batches still running.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable
from functools import partial
from typing import Any

from sim_bridge.sweep.results import Row
from sim_bridge.sweep.runs import run_batch
from sim_bridge.sweep.spec import RunSpec

ENGINES = ("local", "dask")
OnRows = Callable[[list[Row]], None]


def batches(specs: list[RunSpec], size: int) -> list[list[RunSpec]]:
    return [specs[i : i + size] for i in range(0, len(specs), size)]


def default_batch(n_runs: int, workers: int) -> int:
    """Big enough for an ensemble to pay (its cost per run falls with the batch), small
    enough that every worker has a few batches (checkpoints, balance): at most 16."""
    return max(1, min(16, n_runs // max(3 * workers, 1)))


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group: the parent alone handles it (it writes
    # the table and terminates the pool); a worker killed mid-run loses only its batch
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_local(work: list[list[RunSpec]], workers: int, on_rows: OnRows, simulate: str) -> None:
    """Each batch through run_batch in a pool of ``workers`` processes (1: in this one)."""
    if workers <= 1 or len(work) <= 1:
        for b in work:
            on_rows(run_batch(b, simulate))
        return
    # spawn, not fork: a forked child of a process with threads (a test runner,
    # Zenoh) can inherit a held lock; spawn costs one import per worker
    ctx = multiprocessing.get_context("spawn")
    pool = ctx.Pool(min(workers, len(work)), initializer=_ignore_sigint)
    try:
        for rows in pool.imap_unordered(partial(run_batch, simulate=simulate), work):
            on_rows(rows)
        pool.close()
    finally:
        pool.terminate()
        pool.join()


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
) -> None:
    if engine == "dask":
        assert address is not None
        run_dask(work, address, on_rows, workers, simulate)
    else:
        run_local(work, workers, on_rows, simulate)
