"""The fleet e-stop's latched state: who holds it, and which messages may change it.

Two authority models (docs/safety.md, "Who may stop and release the fleet"):

- ``"seq"`` (the non-secure peer mesh, the simulator): anyone who reaches the link
  may engage or release; a release clears only the engage of the operator it
  names, and only if its ``seq`` is newer than that engage's. Every robot
  answers e-stop queries with its table, so a late joiner learns an engage from
  any robot. This mode is open by construction (docs/safety.md, threat model).
- ``"arrival"`` (a secure fleet through ``platoon-router``): only operator
  sessions may put on the e-stop key and only the router's register answers
  queries (both enforced by the router's access control, so authority comes from
  the session's authenticated identity). Ordering is the order in which the
  messages arrive (one router: the same order at every robot), never a ``seq``
  chosen by a sender: an operator laptop whose clock is an hour fast cannot
  out-number the next release, and an engage learned from an answer, whatever
  seq it carries, is cleared by the next release that arrives.

Engages are always accepted (the safe direction). Answers to a query are merged
as ENGAGES only (a release comes only from a publication), in both modes.
The table holds at most :data:`MAX_OPERATORS` names, so a flood of made-up names
costs bounded memory. Not thread-safe: the caller holds its own lock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from agent.link.wire import EstopMsg

Ordering = Literal["seq", "arrival"]

MAX_OPERATORS = 64
"""E-stop table size (operators an e-stop was heard from): a flood of engages from
made-up operator names must not grow memory without bound (see ``_latch``)."""


@dataclass
class OperatorEstop:
    engaged: bool
    engage_seq: int
    stamp: float
    arrival: int = 0
    """The table's publication count when this state was set by a publication
    (0: learned from an answer): see :meth:`EstopTable.answer`'s ``asked_at``."""


class EstopTable:
    """Per-operator e-stop state under one of the two orderings (module doc)."""

    def __init__(self, ordering: Ordering = "seq") -> None:
        if ordering not in ("seq", "arrival"):
            raise ValueError("ordering: seq or arrival")
        self.ordering: Ordering = ordering
        self.ops: dict[str, OperatorEstop] = {}
        self.arrivals = 0
        """Publications heard so far: a query records it when it is sent."""

    def publication(self, msg: EstopMsg) -> str:
        """An e-stop put on the key: the outcome to tally."""
        self.arrivals += 1
        held = self.ops.get(msg.operator)
        if msg.engaged:
            return self._latch(msg, self.arrivals)
        if held is None or not held.engaged:
            # releasing nothing: harmless, but it is news an older answer must not undo
            if held is not None:
                self.ops[msg.operator] = OperatorEstop(
                    False, held.engage_seq, held.stamp, self.arrivals
                )
            return "accepted"
        if self.ordering == "seq" and msg.seq <= held.engage_seq:
            return "out_of_order"
        self.ops[msg.operator] = OperatorEstop(False, msg.seq, msg.stamp, self.arrivals)
        return "accepted"

    def answer(self, msg: EstopMsg, asked_at: int | None = None) -> str:
        """One message of an answer to our query: engages only.

        ``asked_at``: :attr:`arrivals` when the query was sent. In arrival order
        an answer is the answerer's state from before that moment at best, so a
        publication of the same operator that arrived here since is newer: the
        answer must not undo it (found by CI: an answer to a query sent when a
        robot joined arrived after the operator's release and re-latched the
        engage it had cleared)."""
        if not msg.engaged:
            return "ignored"
        held = self.ops.get(msg.operator)
        if self.ordering == "arrival":
            if held is not None and asked_at is not None and held.arrival > asked_at:
                return "ignored"  # the operator has spoken since we asked
            if held is not None and held.engaged:
                return "accepted"  # already held: nothing to learn
            return self._latch(msg)
        if held is None or msg.seq > held.engage_seq:
            return self._latch(msg)
        return "accepted" if msg.seq == held.engage_seq and held.engaged else "out_of_order"

    def _latch(self, msg: EstopMsg, arrival: int = 0) -> str:
        """Store ``msg`` as its operator's state. A new operator takes the place of a
        released one; when every entry is engaged the robot is stopped anyway, and
        the newcomer is dropped (counted out_of_order)."""
        if msg.operator not in self.ops and len(self.ops) >= MAX_OPERATORS:
            released = next((n for n, op in self.ops.items() if not op.engaged), None)
            if released is None:
                return "out_of_order"
            del self.ops[released]
        self.ops[msg.operator] = OperatorEstop(msg.engaged, msg.seq, msg.stamp, arrival)
        return "accepted"

    def answers(self, engaged_only: bool = False) -> list[EstopMsg]:
        """What to reply to a query: one message per operator."""
        return [
            EstopMsg(op.engaged, op.engage_seq, op.stamp, name)
            for name, op in self.ops.items()
            if op.engaged or not engaged_only
        ]

    def engaged(self) -> bool:
        return any(op.engaged for op in self.ops.values())

    def holders(self) -> list[str]:
        return sorted(name for name, op in self.ops.items() if op.engaged)

    def clear(self) -> None:
        self.ops.clear()
