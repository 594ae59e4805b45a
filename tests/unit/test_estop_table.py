"""The e-stop table's orderings (agent/link/estop.py)."""

from __future__ import annotations

from agent.link.estop import EstopTable
from agent.link.wire import EstopMsg


def test_a_late_answer_does_not_undo_a_release_that_arrived_after_the_query() -> None:
    """Arrival order (a secure fleet): a robot that sees a new fleet member asks
    the register again; if the operator's release arrives before the register's
    answer (engaged, from before the release), the answer must not re-latch the
    engage. Found by a fresh-clone CI run of test_security's late-robot test."""
    t = EstopTable("arrival")
    assert t.publication(EstopMsg(True, 1, 0.0, "op")) == "accepted" and t.engaged()
    asked_at = t.arrivals  # a query goes out (a new robot's token appeared)
    assert t.publication(EstopMsg(False, 2, 0.1, "op")) == "accepted" and not t.engaged()
    assert t.answer(EstopMsg(True, 1, 0.0, "op"), asked_at) == "ignored"
    assert not t.engaged()
    # an answer to a query sent after the release is still heard: a later engage
    # that this robot missed (a healed partition) is latched from it
    asked_again = t.arrivals
    assert t.answer(EstopMsg(True, 3, 0.2, "op"), asked_again) == "accepted" and t.engaged()


def test_an_answer_still_teaches_a_newcomer_every_held_engage() -> None:
    t = EstopTable("arrival")
    assert t.answer(EstopMsg(True, 7, 0.0, "op"), t.arrivals) == "accepted" and t.engaged()
    assert t.holders() == ["op"]
    assert t.publication(EstopMsg(False, 1, 0.1, "op")) == "accepted" and not t.engaged()
