"""The runtime's I/O side without Zenoh: the follower's q (lockstep wait, age,
link faults as a filter the reader is given) and the two schedulers."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import pytest

from agent.link.wire import QMsg
from agent.runtime.scheduler import LockstepScheduler, PeriodicScheduler
from agent.runtime.sense import Q_SILENT_GRACE_S, FollowerQReader, PerfectLink
from drivers.sim.faults import QFault, QFaultFilter, SimFaultsConfig


@dataclass(frozen=True)
class Rx:
    msg: QMsg
    rx_stamp: float


class FakeLink:
    """Latches q as the link does; ``q_as_of`` looks back through the history."""

    def __init__(self) -> None:
        self.history: list[Rx] = []
        self.alive: bool | None = True
        self.removed = False

    def put(self, stamp: float, q: float, halt: bool = False, rx: float | None = None) -> None:
        msg = QMsg(sender="f2", seq=len(self.history), stamp=stamp, q=q, halt=halt)
        self.history.append(Rx(msg, stamp + 100.0 if rx is None else rx))

    def latest_q(self) -> Rx | None:
        return self.history[-1] if self.history else None

    def q_as_of(self, stamp: float) -> Rx | None:
        old = [r for r in self.history if r.msg.stamp <= stamp + 1e-9]
        return old[-1] if old else None

    def follower_alive(self) -> bool | None:
        return self.alive

    def follower_removed(self) -> bool:
        return self.removed

    def estop_engaged(self) -> bool:
        return False


def _reader(link: FakeLink, faults: object = None, sim: bool = True) -> FollowerQReader:
    return FollowerQReader(
        link,
        faults or PerfectLink(),  # type: ignore[arg-type]
        age_by_sender_stamp=sim,
        lockstep_wait_s=0.2,
        stop=threading.Event(),
    )


def test_q_is_aged_by_sender_stamp_in_sim_and_by_receive_time_on_hardware() -> None:
    link = FakeLink()
    link.put(1.0, 0.7, rx=5.0)
    q = _reader(link, sim=True).read(1.1, None).q
    assert q is not None and q.q == 0.7 and q.age == pytest.approx(0.1)
    q = _reader(link, sim=False).read(5.3, None).q
    assert q is not None and q.age == pytest.approx(0.3)
    assert _reader(FakeLink()).read(1.0, None).q is None


def test_lockstep_takes_exactly_the_previous_steps_q() -> None:
    link = FakeLink()
    for k in range(5):
        link.put(0.05 * k, 0.1 * k)  # the follower is already ahead of us
    r = _reader(link).read(0.15, prev_t=0.10)
    assert r.q is not None and r.q.q == pytest.approx(0.2) and not r.waived


def test_a_silent_follower_costs_one_wait_then_a_grace_per_step() -> None:
    link = FakeLink()
    link.put(0.0, 0.5)
    rd = _reader(link)
    t0 = time.monotonic()
    r = rd.read(0.10, prev_t=0.05)  # q of step 0.05 never comes
    first = time.monotonic() - t0
    assert rd.q_waits_missed == 1 and rd.follower_silent and first >= 0.2
    assert r.q is not None and r.q.q == 0.5  # the last q, ageing
    assert rd.last_wait_s == 0.2
    rd.read(0.15, prev_t=0.10)
    # the second step is given only the grace (its budget, not a stopwatch: a
    # loaded machine may oversleep either)
    assert rd.last_wait_s == Q_SILENT_GRACE_S and rd.q_waits_missed == 2
    assert Q_SILENT_GRACE_S < 0.2
    link.put(0.15, 0.9)
    r = rd.read(0.20, prev_t=0.15)
    assert not rd.follower_silent and r.q is not None and r.q.q == 0.9


def test_removed_follower_waives_q() -> None:
    link = FakeLink()
    link.removed, link.alive = True, False
    r = _reader(link).read(1.0, prev_t=0.95)
    assert r.waived and r.q is None and r.alive is False


def test_link_faults_are_a_filter_the_reader_is_given() -> None:
    cfg = SimFaultsConfig(seed=1, lease=0.5, q=[QFault(kind="q_cut", start=1.0, end=2.0)])
    link = FakeLink()
    rd = _reader(link, QFaultFilter(cfg, "f2"))
    link.put(0.9, 0.4)
    assert rd.read(0.95, None).q.q == 0.4  # type: ignore[union-attr]
    link.put(1.2, 0.8, halt=True)
    r = rd.read(1.25, None)
    assert r.q is not None and r.q.q == 0.4 and r.q.age == pytest.approx(0.35)  # cut: held
    assert r.alive is True
    assert rd.read(1.6, None).alive is False  # the lease ran out in the cut
    assert rd.counters() == {"lost": 1, "delayed": 0, "passed": 1}
    assert _reader(link).counters() is None


class FakeSteps:
    """Sense messages at ``dt`` until ``n``, then silence."""

    def __init__(self, n: int, dt: float = 0.05) -> None:
        self.n, self.dt = n, dt

    @dataclass(frozen=True)
    class Msg:
        step: int
        sim_time: float

    def wait_step(self, after_step: int, timeout: float) -> FakeSteps.Msg | None:
        if after_step + 1 < self.n:
            return self.Msg(after_step + 1, self.dt * (after_step + 1))
        time.sleep(timeout / 10)  # silence (fast in the test)
        return None


def test_lockstep_ticks_once_per_step_with_the_previous_time_and_zeroes_on_silence() -> None:
    stop = threading.Event()
    stops: list[int] = []
    seen: list[float | None] = []
    sched = LockstepScheduler(FakeSteps(4), timeout=0.3, on_silence=lambda: stops.append(1))

    def tick(prev_t: float | None) -> None:
        seen.append(prev_t)

    def stopper() -> None:
        while len(stops) < 2:
            time.sleep(0.005)
        stop.set()

    th = threading.Thread(target=stopper)
    th.start()
    assert sched.run(tick, stop) == 0
    th.join()
    assert seen == [None, 0.0, 0.05, 0.1]
    assert sched.misses == len(stops) >= 2 and sched.lockstep


def test_periodic_keeps_its_rate_and_stops_at_once() -> None:
    stop = threading.Event()
    times: list[float] = []

    def tick(prev_t: float | None) -> None:
        assert prev_t is None
        times.append(time.monotonic())
        if len(times) == 10:
            stop.set()

    sched = PeriodicScheduler(100.0)
    t0 = time.monotonic()
    assert sched.run(tick, stop) == 0
    # never faster than its rate (tick k is due k periods after the start: a lower
    # bound holds under any load), and it returned at the tick that set stop
    assert not sched.lockstep and len(times) == 10
    assert times[-1] - t0 >= 9 * 0.01 - 1e-6
