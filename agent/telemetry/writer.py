"""The two pieces of telemetry that protect the control loop from the Rerun SDK.

* :class:`_Writer`: the one thread that calls into the SDK, behind a bounded
  queue; the caller only ever does a ``put_nowait``.
* :class:`_RateGate`: at most ``rate_hz`` rows per (robot, entity family) on
  the caller's own time axis, so recordings stay bounded whatever the loop rate.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

import rerun as rr

from agent.telemetry.config import _URL_RE

QUEUE_ROWS = 4096  # rows waiting for the writer thread; beyond this rows are dropped


def _host_port(url: str) -> tuple[str, int]:
    match = _URL_RE.match(url)
    if match is None:
        raise ValueError(f"url: not a rerun+http://<host>:<port>/proxy url: {url!r}")
    return match.group(1), int(match.group(2))


class _RateGate:
    """Admit at most ``rate_hz`` rows per key on the caller's time axis.

    A schedule of due times rather than "time since last row": with input at
    15 Hz and a 10 Hz limit it still logs 10 Hz on average (a last-row gate
    would settle at 7.5 Hz), and after a gap it restarts from now instead of
    bursting to catch up. Time going backwards (a restarted sim) resets.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self._slack = 1e-6 * self.period + 1e-9  # float noise on t = k * dt
        self._due: dict[tuple[str, str], float] = {}
        self._last: dict[tuple[str, str], float] = {}

    def admit(self, key: tuple[str, str], t: float) -> bool:
        due = self._due.get(key)
        last = self._last.get(key)
        if due is None or (last is not None and t < last):
            self._due[key] = t + self.period
            self._last[key] = t
            return True
        if t + self._slack < due:
            return False
        self._due[key] = due + self.period if t - due < self.period else t + self.period
        self._last[key] = t
        return True


_ABANDONED: list[_Writer] = []  # writers given up on in close(), never finalized


class _Writer:
    """The one thread that calls into the Rerun SDK, behind a bounded queue.

    Why: the SDK applies back-pressure by *blocking the logging call* once its
    internal channels are full, e.g. a grpc sink whose viewer is not running
    ("re_quota_channel: Sender has been blocked ...", measured: the loop
    stalled for good after ~300 MB). The control loop only ever does a
    ``put_nowait``; when the queue is full the row is dropped and counted.
    """

    def __init__(self, rec: rr.RecordingStream, on_error: Callable[[str, BaseException], None]):
        self.rec = rec
        self._on_error = on_error
        self._queue: queue.Queue[Callable[[rr.RecordingStream], None] | None] = queue.Queue(
            maxsize=QUEUE_ROWS
        )
        self._thread = threading.Thread(target=self._run, name="telemetry-writer", daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[rr.RecordingStream], None]) -> bool:
        try:
            self._queue.put_nowait(job)
        except queue.Full:
            return False
        return True

    def _run(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            try:
                job(self.rec)
            except Exception as exc:
                self._on_error("writer", exc)

    def stop(self, timeout_s: float) -> bool:
        """Write what is queued, flush, disconnect, end the thread; at most ~2 * timeout_s.

        The flush and disconnect run on the writer thread too, so a sink that
        hangs (a grpc sink waits ~5 s for a viewer that is not there) holds
        only this daemon thread. False if the thread did not finish in time.
        """

        def finish(rec: rr.RecordingStream) -> None:
            rec.flush(timeout_sec=timeout_s)
            rec.disconnect()

        try:
            self._queue.put(finish, timeout=timeout_s)
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            return False
        self._thread.join(timeout_s)
        return not self._thread.is_alive()
