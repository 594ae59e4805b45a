"""The latched e-stop reaches robots that start (or connect) after it was engaged,
and an operator can remove a dead follower from the chain. Real Zenoh sessions on
loopback, explicit endpoints, multicast scouting off."""

from __future__ import annotations

import json
import math
import struct
import time

import zenoh

from agent.core.keys import FleetKeys
from agent.link.link import ESTOP_QUERY_TIMEOUT_S, MAX_OPERATORS, Link, LinkConfig
from agent.link.wire import DetachMsg, EstopMsg, QMsg
from tests.support import free_port, wait_until

FLEET = "t"
K = FleetKeys(FLEET)
REPLIES = f"{K.estop()} (replies)"


def listen(port: int) -> LinkConfig:
    return LinkConfig(listen=[f"tcp/127.0.0.1:{port}"])


def connect(port: int) -> LinkConfig:
    """Connects to ``port`` and listens on its own, so gossip can join it to the others."""
    return LinkConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[f"tcp/127.0.0.1:{free_port()}"])


def raw_session(port: int, role: str = "connect") -> zenoh.Session:
    """A plain session (an operator tool, a hostile peer) that connects or listens."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("peer"))
    c.insert_json5(f"{role}/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def closing(*links: Link | None) -> None:
    for link in reversed(links):
        if link is not None:
            link.close()


def test_a_robot_started_after_an_engage_is_engaged_before_its_first_tick():
    port = free_port()
    r1 = Link(listen(port), FLEET, "r1", None)
    r2 = r3 = r4 = None
    try:
        r1.publish_estop(True, "alice")
        wait_until(r1.estop_engaged)  # its own subscriber latched it
        t0 = time.monotonic()
        r2 = Link(connect(port), FLEET, "r2", None)
        started = time.monotonic() - t0
        # No waiting: the answer was merged inside the constructor.
        assert r2.estop_engaged() and r2.estop_holders() == ["alice"]
        c = r2.counters()[REPLIES]
        assert c["accepted"] == 1 and c["malformed"] == 0, c
        print(f"\n[measured] late joiner start-up incl. the e-stop query: {started * 1e3:.0f} ms")
        # a release by the same operator reaches the running robots ...
        r1.publish_estop(False, "alice")
        wait_until(lambda: not r2.estop_engaged() and not r1.estop_engaged())
        # ... and the next robot to start hears it is released (r1 answers; r2 too
        # once gossip has connected r3 to it, and their answers agree)
        r3 = Link(connect(port), FLEET, "r3", None)
        assert not r3.estop_engaged()
        # the answers (alice released) arrived and were ignored: a release comes
        # only from an operator's own publication
        c3 = r3.counters()[REPLIES]
        assert c3["ignored"] >= 1 and c3["accepted"] == c3["malformed"] == 0, c3
        # a second operator's engage is latched by the next robot too, the
        # first operator's release does not clear it
        r2.publish_estop(True, "bob")
        wait_until(lambda: r1.estop_holders() == ["bob"] and r3.estop_holders() == ["bob"])
        r4 = Link(connect(port), FLEET, "r4", None)
        assert r4.estop_holders() == ["bob"]
    finally:
        closing(r1, r2, r3, r4)


def test_answers_only_engage_so_no_robot_can_release_a_newcomer():
    """One robot missed the release (it answers 'engaged seq 5'), another saw it
    ('released seq 6'): the newcomer latches the engage whatever the order (a
    release inside an answer is ignored: only an operator's publication may
    release), and the operator's next release clears it."""
    port = free_port()
    session = raw_session(port, "listen")
    answers = [EstopMsg(True, 5, 1.0, "alice"), EstopMsg(False, 6, 2.0, "alice")]

    def stale_and_fresh(query: zenoh.Query) -> None:
        for msg in answers:
            query.reply(K.estop(), msg.encode())

    r = None
    try:
        q1 = session.declare_queryable(K.estop(), stale_and_fresh)
        pub = session.declare_publisher(K.estop())
        for order in (list(answers), answers[::-1]):
            answers[:] = order
            r = Link(connect(port), FLEET, "r1", None)
            assert r.estop_engaged() and r.estop_holders() == ["alice"], order
            c = r.counters()[REPLIES]
            assert c["received"] == 2 and c["ignored"] == 1 and c["accepted"] == 1, c
            pub.put(EstopMsg(False, 7, 3.0, "alice").encode())
            assert wait_until(lambda r=r: not r.estop_engaged(), 3.0)
            r.close()
        q1.undeclare()
    finally:
        if r is not None:
            r.close()
        session.close()


def test_malformed_answers_are_counted_and_a_good_one_still_latches():
    port = free_port()
    session = raw_session(port, "listen")
    good = EstopMsg(True, 3, 1.0, "alice").encode()
    nan_stamp = bytearray(good)
    nan_stamp[10:18] = struct.pack("<d", math.nan)  # u8 ver, bool, u64 seq, then the f64 stamp
    bad = [b"", b"\x01", good[:-2], good + b"\x00", bytes(nan_stamp), b"\x01" * 1_000_000]

    def hostile(query: zenoh.Query) -> None:
        for payload in bad:
            query.reply(K.estop(), payload)
        query.reply_err(b"no")
        query.reply(K.estop(), good)

    r = None
    try:
        qb = session.declare_queryable(K.estop(), hostile)
        r = Link(connect(port), FLEET, "r1", None)
        c = r.counters()[REPLIES]
        assert c == {
            "received": len(bad) + 2,
            "accepted": 1,
            "malformed": len(bad) + 1,
            "out_of_order": 0,
            "ignored": 0,
            "errors": 0,
        }, c
        assert r.estop_engaged() and r.estop_holders() == ["alice"]
        qb.undeclare()
    finally:
        if r is not None:
            r.close()
        session.close()


def test_engage_missed_while_not_connected_is_latched_once_connected():
    """r2 starts alone (its connect endpoint is not up), r1 engages alone; when
    they connect, r2 sees r1's token appear and asks again."""
    p1, p2 = free_port(), free_port()
    r2 = Link(LinkConfig(listen=[f"tcp/127.0.0.1:{p2}"]), FLEET, "r2", None)
    r1 = None
    try:
        assert not r2.estop_engaged()
        r1 = Link(
            LinkConfig(listen=[f"tcp/127.0.0.1:{p1}"], connect=[f"tcp/127.0.0.1:{p2}"]),
            FLEET,
            "r1",
            None,
        )
        r1.publish_estop(True, "alice")
        # r1 may already be connected (its connect is tried at open): either its
        # publication or r2's re-query brings the engage; the test below isolates
        # the re-query path.
        wait_until(r2.estop_engaged, timeout=10)
    finally:
        closing(r2, r1)


def test_requery_on_a_new_fleet_token_alone():
    """The re-query path on its own: the engage is published while r2 is NOT
    subscribed (raw session latches nothing), only r1's answer can bring it."""
    port = free_port()
    r1 = Link(listen(port), FLEET, "r1", None)
    r2 = None
    try:
        r1.publish_estop(True, "alice")  # nobody else hears this publication
        wait_until(r1.estop_engaged)
        r2 = Link(connect(port), FLEET, "r2", None)
        assert r2.estop_engaged()  # the start-up query
        # now forget it and make r1's token "appear" again: a new robot token makes
        # r2 ask again; r3 shares nothing but its token
        with r2._lock:
            r2._estop.clear()
        assert not r2.estop_engaged()
        r3 = Link(connect(port), FLEET, "r3", None)
        try:
            wait_until(r2.estop_engaged, timeout=5)
        finally:
            r3.close()
    finally:
        closing(r1, r2)


def test_start_up_query_is_bounded_when_nobody_answers_in_time():
    port = free_port()
    session = raw_session(port, "listen")

    def never(query: zenoh.Query) -> None:  # holds the query: no final reply
        time.sleep(2 * ESTOP_QUERY_TIMEOUT_S)

    r = None
    try:
        q = session.declare_queryable(K.estop(), never)
        t0 = time.monotonic()
        r = Link(connect(port), FLEET, "r1", None)
        took = time.monotonic() - t0
        assert took < ESTOP_QUERY_TIMEOUT_S + 1.5, took
        assert not r.estop_engaged()
        q.undeclare()
    finally:
        if r is not None:
            r.close()
        session.close()


def test_estop_table_is_bounded_under_made_up_operators():
    port = free_port()
    r1 = Link(listen(port), FLEET, "r1", None)
    session = raw_session(port)
    try:
        wait_until(lambda: len(list(session.info.peers_zid())) > 0, timeout=10)
        # BLOCK: the counts below need every message of the burst (DROP may thin it)
        pub = session.declare_publisher(K.estop(), congestion_control=zenoh.CongestionControl.BLOCK)
        wait_until(lambda: pub.matching_status.matching)
        n = 3 * MAX_OPERATORS
        for i in range(n):
            pub.put(EstopMsg(True, 1, 0.0, f"op{i}").encode())
        wait_until(lambda: r1.counters()[K.estop()]["received"] == n)
        assert r1.estop_engaged()
        assert len(r1.estop_holders()) == MAX_OPERATORS
        c = r1.counters()[K.estop()]
        assert c["accepted"] == MAX_OPERATORS and c["out_of_order"] == n - MAX_OPERATORS
        # released entries make room for new operators
        for i in range(MAX_OPERATORS):
            pub.put(EstopMsg(False, 2, 0.0, f"op{i}").encode())
        pub.put(EstopMsg(True, 1, 0.0, "carol").encode())
        wait_until(lambda: r1.estop_holders() == ["carol"])
        pub.undeclare()
    finally:
        session.close()
        r1.close()


# ------------------------------------------------------------------ detach


def test_operator_removes_a_dead_follower_and_it_rejoins_when_alive():
    port = free_port()
    r1 = Link(listen(port), FLEET, "r1", "r2")
    op = raw_session(port)
    r2 = None
    key = K.detach("r1")
    try:
        wait_until(lambda: len(list(op.info.peers_zid())) > 0, timeout=10)
        pub = op.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        wait_until(lambda: pub.matching_status.matching)
        assert r1.follower_alive() is None and not r1.follower_removed()
        pub.put(DetachMsg(1, 0.0, "r3", "alice").encode())  # names another robot
        pub.put(b"\x01\x02")
        pub.put(DetachMsg(2, 0.0, "r2", "alice").encode())
        wait_until(r1.follower_removed)
        assert r1.follower_removed_by().msg.operator == "alice"
        assert r1.counters()[key]["malformed"] == 2
        # the follower comes back: it is in the chain again
        r2 = Link(connect(port), FLEET, "r2", None)
        wait_until(lambda: r1.follower_alive() is True)
        assert not r1.follower_removed()
        # a live follower cannot be removed
        pub.put(DetachMsg(3, 0.0, "r2", "alice").encode())
        wait_until(lambda: r1.counters()[key]["out_of_order"] == 1)
        assert not r1.follower_removed()
        # it dies: q = 0 again (not removed) until an operator says so
        r2.close()
        wait_until(lambda: r1.follower_alive() is False)
        assert not r1.follower_removed()
        pub.put(DetachMsg(4, 0.0, "r2", "alice").encode())
        wait_until(r1.follower_removed)
        pub.undeclare()
    finally:
        op.close()
        closing(r1, r2)


# ------------------------------------------------------------------ q seq lockout


def test_a_huge_seq_from_another_writer_cannot_hold_the_robot_at_its_q():
    """Before the fix one put of seq 2**64-1 made every later q of the real
    follower out of order for seq_reset_s, and a repeat each second held the
    robot at the spoofed q forever. Now an out-of-order q can only lower it."""
    port = free_port()
    pred = Link(listen(port), FLEET, "r1", "r2")
    foll = Link(connect(port), FLEET, "r2", None)
    spoof = raw_session(port)
    key = K.q("r2")
    try:
        wait_until(lambda: pred.follower_alive() is True)
        wait_until(foll.q_has_subscriber)
        pub = spoof.declare_publisher(key)
        wait_until(lambda: pub.matching_status.matching)
        foll.publish_q(0.3)
        wait_until(lambda: pred.latest_q() is not None and pred.latest_q().msg.q == 0.3)
        seen = []
        t_end = time.monotonic() + 1.5
        nxt_spoof = 0.0
        while time.monotonic() < t_end:
            if time.monotonic() >= nxt_spoof:
                pub.put(QMsg("r2", 2**64 - 1, 0.0, 1.0).encode())
                nxt_spoof = time.monotonic() + 0.3
                time.sleep(0.005)
            foll.publish_q(0.0)  # the real follower asks to stop
            time.sleep(0.01)
            seen.append(pred.latest_q().msg.q)
        c = pred.counters()[key]
        assert c["out_of_order"] > 50, c
        # the spoofed 1.0 is latched only until the real follower's next q (10 ms)
        assert sum(q > 0 for q in seen) <= 6, seen
        assert seen[-1] == 0.0
        pub.undeclare()
    finally:
        spoof.close()
        closing(pred, foll)
