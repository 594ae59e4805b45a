"""``Latch[T]``: keep the newest value, replaced only by a newer one.

Why one class: every receiver in the system latches the same way. A value
arrives with an *order stamp* (a sequence number, a sim step, the sender's
time); it is kept if it is newer than the one held, and dropped (counted
out of order) if not, so a late or duplicated message never overwrites a
fresher one. Two escapes keep a restarted sender from being locked out
forever: the held value is replaced anyway once it was received more than
``reset_after`` seconds ago (on the latch's clock), and :meth:`Latch.reset`
makes the next offer win whatever its stamp (the sender is known to have
restarted, e.g. its liveliness token went away).

The receive time is kept with the value (:class:`Stamped`), so a reader can
judge age by the receiver's clock (:meth:`Latch.fresh`), which is what a
watchdog needs when the sender's clock stops (a dead sim bridge).

Thread-safe: every operation is atomic under the latch's own lock, which is
never held while calling out (except ``merge``, which must be quick and pure).
A caller that must update several latches together holds its own lock around
them; the latch's lock nests inside it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Stamped(Generic[T]):
    """A latched value, the order stamp it came with, and when it was latched."""

    value: T
    stamp: float
    """The order: sequence number, step, or the sender's time."""
    rx: float
    """When it was latched, on the latch's clock."""


class Latch(Generic[T]):
    """The newest value by order stamp. See the module docstring."""

    def __init__(
        self,
        *,
        reset_after: float = math.inf,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not reset_after > 0:
            raise ValueError("reset_after: must be > 0")
        self.reset_after = reset_after
        self._clock = clock
        self._lock = threading.Lock()
        self._held: Stamped[T] | None = None
        self._reset = False

    def offer(
        self,
        value: T,
        stamp: float,
        *,
        now: float | None = None,
        merge: Callable[[T, T], T | None] | None = None,
    ) -> bool:
        """Latch ``value`` if it is newer than the held one; True if it was latched.

        Newer means: nothing is held, ``stamp`` is greater than the held
        stamp, :meth:`reset` was called since, or the held value was latched
        more than ``reset_after`` ago. Otherwise, if ``merge`` is given, it is
        called with (held value, offered value) and a non-None result replaces
        the held value *keeping its stamp and receive time* (e.g. "an old
        message may still lower the speed limit, never raise it"); the offer
        still counts as not latched.
        """
        t = self._clock() if now is None else now
        with self._lock:
            held = self._held
            if held is None or stamp > held.stamp or self._reset or t - held.rx > self.reset_after:
                self._held = Stamped(value, stamp, t)
                self._reset = False
                return True
            if merge is not None:
                merged = merge(held.value, value)
                if merged is not None:
                    self._held = Stamped(merged, held.stamp, held.rx)
            return False

    def put(self, value: T, stamp: float, *, now: float | None = None) -> None:
        """Latch ``value`` unconditionally (the caller knows it is newer)."""
        t = self._clock() if now is None else now
        with self._lock:
            self._held = Stamped(value, stamp, t)
            self._reset = False

    def reset(self) -> None:
        """The next :meth:`offer` wins whatever its stamp (the sender restarted)."""
        with self._lock:
            self._reset = True

    def clear(self) -> None:
        """Forget the held value."""
        with self._lock:
            self._held = None
            self._reset = False

    def get(self) -> Stamped[T] | None:
        """The held value with its stamps, or None."""
        with self._lock:
            return self._held

    def value(self) -> T | None:
        """The held value, or None."""
        with self._lock:
            return None if self._held is None else self._held.value

    def fresh(self, max_age: float, now: float | None = None) -> Stamped[T] | None:
        """The held value if it was latched at most ``max_age`` ago, else None."""
        t = self._clock() if now is None else now
        with self._lock:
            held = self._held
        if held is None or t - held.rx > max_age:
            return None
        return held
