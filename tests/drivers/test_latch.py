"""``Latch[T]`` (drivers/latch.py): keep the newest value by order stamp."""

from __future__ import annotations

import threading
from dataclasses import replace

import pytest

from drivers.latch import Latch, Stamped


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_newer_wins_older_and_equal_are_dropped() -> None:
    clock = Clock()
    latch: Latch[str] = Latch(clock=clock)
    assert latch.get() is None and latch.value() is None
    assert latch.offer("a", 1)
    clock.t = 101.0
    assert latch.offer("b", 3)
    assert not latch.offer("late", 2)
    assert not latch.offer("dup", 3)
    assert latch.get() == Stamped("b", 3, 101.0)


def test_a_sender_silent_for_reset_after_may_start_again_from_zero() -> None:
    clock = Clock()
    latch: Latch[str] = Latch(reset_after=2.0, clock=clock)
    latch.offer("old run", 500)
    clock.t += 1.9
    assert not latch.offer("new run", 0)  # still within reset_after: out of order
    clock.t += 0.2
    assert latch.offer("new run", 0)  # the held one is now 2.1 s old
    assert latch.get() == Stamped("new run", 0, clock.t)


def test_reset_lets_exactly_the_next_offer_in() -> None:
    latch: Latch[str] = Latch(clock=Clock())
    latch.offer("a", 10)
    latch.reset()
    assert latch.offer("restarted", 0)
    assert not latch.offer("older still", -1)


def test_merge_amends_the_held_value_but_keeps_its_stamps() -> None:
    """The link's rule for q: an out-of-order q may lower the held one, never raise it."""
    clock = Clock()
    latch: Latch[dict[str, float]] = Latch(clock=clock)
    latch.offer({"q": 0.8}, 5)
    clock.t += 0.5

    def lower(held: dict[str, float], new: dict[str, float]) -> dict[str, float] | None:
        return {"q": new["q"]} if new["q"] < held["q"] else None

    assert not latch.offer({"q": 0.3}, 4, merge=lower)
    assert latch.get() == Stamped({"q": 0.3}, 5, 100.0)
    assert not latch.offer({"q": 0.9}, 4, merge=lower)
    assert latch.value() == {"q": 0.3}


def test_put_is_unconditional_and_clear_forgets() -> None:
    latch: Latch[int] = Latch(clock=Clock())
    latch.offer(1, 10)
    latch.put(2, 0)
    assert latch.get() == Stamped(2, 0, 100.0)
    latch.clear()
    assert latch.get() is None
    assert latch.offer(3, -5)


def test_fresh_judges_age_by_the_receive_clock() -> None:
    clock = Clock()
    latch: Latch[str] = Latch(clock=clock)
    assert latch.fresh(1.0) is None
    latch.offer("x", 0.0)  # the sender's clock may be anything (a stopped sim)
    clock.t += 1.0
    assert latch.fresh(1.0) == Stamped("x", 0.0, 100.0)
    clock.t += 0.01
    assert latch.fresh(1.0) is None
    assert latch.fresh(1.0, now=100.5) is not None  # an explicit now wins


def test_explicit_now_is_the_receive_time() -> None:
    latch: Latch[str] = Latch(reset_after=1.0, clock=Clock())
    latch.offer("a", 5, now=10.0)
    assert latch.get() == Stamped("a", 5, 10.0)
    assert latch.offer("b", 0, now=11.5)  # 1.5 s later by the caller's clock


def test_reset_after_must_be_positive() -> None:
    with pytest.raises(ValueError, match="reset_after"):
        Latch(reset_after=0.0)


def test_concurrent_offers_keep_the_highest_stamp() -> None:
    latch: Latch[int] = Latch()
    go = threading.Barrier(4)

    def offer(start: int) -> None:
        go.wait()
        for k in range(start, 4000, 4):
            latch.offer(k, k)

    threads = [threading.Thread(target=offer, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    held = latch.get()
    assert held is not None and held.value == held.stamp == 3999


def test_stamped_is_immutable() -> None:
    s = Stamped("v", 1, 2.0)
    with pytest.raises(AttributeError):
        s.value = "w"  # type: ignore[misc]
    assert replace(s, value="w").stamp == 1
