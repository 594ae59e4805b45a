"""The Zenoh link between two robots, over real sessions on loopback.

Predecessor "r1" listens on a free port; follower "r2" connects to it;
multicast scouting is off. Every session is closed in a finally / fixture.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from agent.core.keys import FleetKeys
from agent.link.link import Q_RESEND_COPIES, Link, LinkConfig, make_zenoh_config
from agent.link.wire import EstopMsg, Flags, PoseMsg, QMsg, TeleopMsg, decode_status
from tests.support import free_port, wait_until

ROOT = Path(__file__).resolve().parents[2]
FLEET = "t"
LEASE_MS = 1000
BLOCK = zenoh.CongestionControl.BLOCK
"""For raw puts in a burst whose every message a test counts (DROP may thin a burst)."""


class FakeClock:
    """An injected clock (the sim's time in simulation): the tests set it."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def replace_boot(msg: QMsg, link: Link) -> QMsg:
    """``msg`` as if ``link``'s current life had sent it."""
    return dataclasses.replace(msg, boot=link.boot)


@pytest.fixture
def port() -> int:
    return free_port()


def wait_matching(session: zenoh.Session, key: str) -> None:
    """Wait until ``session`` knows a subscriber for ``key`` (raw puts before that are lost)."""
    pub = session.declare_publisher(key)
    try:
        wait_until(lambda: pub.matching_status.matching)
    finally:
        pub.undeclare()


def listen_cfg(port: int) -> LinkConfig:
    return LinkConfig(listen=[f"tcp/127.0.0.1:{port}"], lease_ms=LEASE_MS)


def connect_cfg(port: int) -> LinkConfig:
    return LinkConfig(connect=[f"tcp/127.0.0.1:{port}"], lease_ms=LEASE_MS)


@pytest.fixture
def pair(port):
    """(predecessor r1 with clock, follower r2), connected and seeing each other."""
    clock = FakeClock()
    pred = Link(listen_cfg(port), FLEET, "r1", "r2", clock=clock, teleop=True, pose_ext=True)
    foll = None
    try:
        foll = Link(connect_cfg(port), FLEET, "r2", None)
        wait_until(lambda: pred.follower_alive() is True)
        wait_until(foll.q_has_subscriber)  # else the first puts may go nowhere
        yield pred, foll, clock
    finally:
        if foll is not None:
            foll.close()
        pred.close()


def test_q_delivered_with_receive_time_and_newest_by_seq_kept(pair):
    pred, foll, clock = pair
    assert pred.latest_q() is None
    sent = foll.publish_q(0.25, stamp=3.0)
    assert sent == QMsg("r2", 1, 3.0, 0.25, boot=foll.boot)
    wait_until(lambda: pred.latest_q() is not None)
    got = pred.latest_q()
    assert got.msg == sent and got.rx_stamp == 100.0
    clock.t = 101.0
    foll.publish_q(0.5, stamp=4.0)
    wait_until(lambda: pred.latest_q().msg.seq == 2)
    assert pred.latest_q().msg.q == 0.5 and pred.latest_q().rx_stamp == 101.0
    # an older seq arriving late (raw put of a well-formed message) is dropped
    key = FleetKeys(FLEET).q("r2")
    foll.session.put(
        key, replace_boot(QMsg("r2", 1, 5.0, 0.9), foll).encode(), congestion_control=BLOCK
    )
    foll.session.put(
        key, replace_boot(QMsg("r2", 2, 5.0, 0.9), foll).encode(), congestion_control=BLOCK
    )
    wait_until(lambda: pred.counters()[key]["out_of_order"] == 2)
    assert pred.latest_q().msg.q == 0.5
    foll.session.put(key, replace_boot(QMsg("r2", 10, 6.0, 0.75), foll).encode())
    wait_until(lambda: pred.latest_q().msg.seq == 10)
    c = pred.counters()[key]
    assert c == {
        "received": 5,
        "accepted": 3,
        "malformed": 0,
        "out_of_order": 2,
        "ignored": 0,
        "errors": 0,
    }


def test_seq_regression_of_the_same_life_is_refused_even_after_silence(pair):
    """Before the fix a seq regression was accepted once the latched q was
    seq_reset_s old (a restarted sender counts from 1 again), so a q recorded
    earlier and replayed after 2 s of silence was taken. Now a restart is a new
    life (QMsg.boot) and within one life only a higher seq is newer."""
    pred, foll, clock = pair
    key = FleetKeys(FLEET).q("r2")
    recorded = foll.publish_q(1.0)
    foll.publish_q(0.4)
    wait_until(lambda: pred.latest_q() is not None and pred.latest_q().msg.seq == 2)
    clock.t += pred.cfg.seq_reset_s + 0.01  # the follower was silent for the window
    time.sleep(0.1)  # the re-send of seq 2 (a repeat) has come and gone
    foll.session.put(key, recorded.encode())  # the replay
    wait_until(lambda: pred.counters()[key]["out_of_order"] == 1)
    assert pred.latest_q().msg.q == 0.4 and pred.latest_q().msg.seq == 2


def test_q_recorded_before_a_restart_is_refused_and_the_restarted_sender_accepted(port):
    pred = Link(listen_cfg(port), FLEET, "r1", "r2")
    key = FleetKeys(FLEET).q("r2")
    foll = foll2 = None
    try:
        foll = Link(connect_cfg(port), FLEET, "r2", None)
        wait_until(foll.q_has_subscriber)
        recorded = foll.publish_q(1.0)
        wait_until(lambda: pred.latest_q() is not None and pred.latest_q().msg.q == 1.0)
        foll.close()
        wait_until(lambda: pred.follower_alive() is False)
        foll2 = Link(connect_cfg(port), FLEET, "r2", None)
        assert foll2.boot != recorded.boot
        wait_until(foll2.q_has_subscriber, timeout=10.0)
        foll2.publish_q(0.3)  # seq 1 of the new life: accepted
        wait_until(lambda: pred.latest_q().msg.boot == foll2.boot, timeout=10.0)
        assert pred.latest_q().msg.seq == 1
        before = pred.counters()[key]["out_of_order"]
        foll2.session.put(key, recorded.encode())  # a q of the earlier life, replayed
        wait_until(lambda: pred.counters()[key]["out_of_order"] == before + 1)
        assert pred.latest_q().msg.q == 0.3 and pred.latest_q().msg.boot == foll2.boot
    finally:
        for link in (foll2, foll, pred):
            if link is not None:
                link.close()


MALFORMED = [
    b"",
    b"\x00",
    b"\x03" + QMsg("r2", 99, 0.0, 0.5).encode()[1:],  # unknown version
    b"\x01" + QMsg("r2", 99, 0.0, 0.5).encode()[1:],  # QMsg's version 1 (no boot)
    QMsg("r2", 99, 0.0, 0.5).encode()[:-3],  # truncated
    QMsg("r2", 99, 0.0, 0.5).encode() + b"\x00",  # trailing byte
    b"\x01\xff\xff\xff\xff\xff\xff\xff\xff\x7f",  # length prefix of 2**63
    os.urandom(64),
    b"\x01" * 4096,  # oversized
]


def test_malformed_payloads_on_every_subscribed_key_are_counted_and_dropped(pair):
    pred, foll, _ = pair
    k = FleetKeys(FLEET)
    # latch one good value per key first
    for key in (k.teleop("r1"), k.pose_ext("r1")):
        wait_matching(foll.session, key)
    foll.publish_q(0.5)
    foll.session.put(k.teleop("r1"), TeleopMsg(5, 1.0, 0.2, 0.1).encode())
    foll.session.put(k.pose_ext("r1"), PoseMsg(1.0, 2.0, 3.0, 0.5).encode())
    foll.publish_estop(True, "op")
    latched = (pred.latest_q, pred.latest_teleop, pred.latest_pose_ext)
    wait_until(lambda: pred.estop_engaged() and all(get() is not None for get in latched))
    before = (pred.latest_q(), pred.latest_teleop(), pred.latest_pose_ext())
    nan_q = bytearray(QMsg("r2", 99, 0.0, 0.5).encode())
    nan_q[-8:] = bytes.fromhex("000000000000f87f")  # q = NaN
    specific = {
        k.q("r2"): [bytes(nan_q), QMsg("r3", 99, 0.0, 0.5).encode()],  # NaN, foreign sender
        k.teleop("r1"): [b"\x01" + bytes(8) + b"\x00" * 16 + bytes.fromhex("000000000000f07f")],
        k.pose_ext("r1"): [PoseMsg(1.0, 2.0, 3.0, 0.5).encode()[:-1] + b"\x7f"],
        k.estop(): [EstopMsg(False, 99, 0.0, "op").encode()[:1] + b"\x05" + bytes(20)],
    }
    block = zenoh.CongestionControl.BLOCK  # the counts below need every message delivered
    for key, extra in specific.items():
        for payload in [*MALFORMED, *extra]:
            foll.session.put(key, payload, congestion_control=block)
        foll.session.delete(key, congestion_control=block)  # no payload: malformed too
    expected = {key: len(MALFORMED) + len(extra) + 1 for key, extra in specific.items()}
    wait_until(lambda: all(pred.counters()[key]["malformed"] == n for key, n in expected.items()))
    after = (pred.latest_q(), pred.latest_teleop(), pred.latest_pose_ext())
    assert after == before
    assert pred.estop_engaged()
    for key, c in pred.counters().items():
        assert c["errors"] == 0, key


def test_follower_close_seen_dead_well_within_the_lease(pair):
    pred, foll, clock = pair
    assert pred.follower_alive() is True
    clock.t = 200.0
    t0 = time.monotonic()
    foll.close()
    wait_until(lambda: pred.follower_alive() is False, timeout=LEASE_MS / 1000 * 2)
    elapsed = time.monotonic() - t0
    assert pred.follower_alive_since() == 200.0
    print(f"\n[measured] follower close() start -> seen dead after {elapsed * 1e3:.1f} ms")
    assert elapsed < LEASE_MS / 1000


def test_restarted_follower_counting_from_one_is_accepted(port):
    pred = Link(listen_cfg(port), FLEET, "r1", "r2")
    foll = foll2 = None
    try:
        foll = Link(connect_cfg(port), FLEET, "r2", None)
        wait_until(lambda: pred.follower_alive() is True)
        wait_until(foll.q_has_subscriber)
        for q in (0.1, 0.2, 0.3):
            foll.publish_q(q)
        # the property is "a restart counting from 1 is accepted", not "every q of
        # a burst arrives" (DROP may thin a burst): wait for any q of the old life
        wait_until(lambda: pred.latest_q() is not None and pred.latest_q().msg.boot == foll.boot)
        foll.close()
        wait_until(lambda: pred.follower_alive() is False)
        foll2 = Link(connect_cfg(port), FLEET, "r2", None)
        wait_until(lambda: pred.follower_alive() is True, timeout=10.0)
        wait_until(foll2.q_has_subscriber, timeout=10.0)
        foll2.publish_q(0.9)  # seq 1, below the old life's 3; re-sent if dropped
        wait_until(lambda: pred.latest_q().msg.boot == foll2.boot, timeout=10.0)
        assert pred.latest_q().msg.q == 0.9 and pred.latest_q().msg.seq == 1
    finally:
        for link in (foll2, foll, pred):
            if link is not None:
                link.close()


CHILD = """
import sys, time
sys.path.insert(0, {root!r})
from agent.link.link import Link, LinkConfig
cfg = LinkConfig(connect=["tcp/127.0.0.1:{port}"], lease_ms={lease})
link = Link(cfg, {fleet!r}, "r2", None)
print("ready", flush=True)
try:
    while True:
        link.publish_q(0.5)
        time.sleep(0.05)
finally:
    link.close()
"""


def _spawn_follower(port: int) -> subprocess.Popen:
    code = CHILD.format(root=str(ROOT), port=port, lease=LEASE_MS, fleet=FLEET)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _reap(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()  # SIGKILL also ends a SIGSTOPped process
    proc.wait(timeout=5)
    proc.stdout.close()


def test_frozen_and_killed_follower_process_seen_dead_within_the_lease(port):
    """A frozen process keeps its TCP socket open: only the lease can tell.
    A killed one gets its socket reset by the kernel: seen at once."""
    pred = Link(listen_cfg(port), FLEET, "r1", "r2")
    procs = []
    try:
        procs.append(_spawn_follower(port))
        wait_until(lambda: pred.follower_alive() is True, timeout=10)
        wait_until(lambda: pred.latest_q() is not None)
        os.kill(procs[0].pid, signal.SIGSTOP)
        frozen = wait_until(lambda: pred.follower_alive() is False, timeout=3 * LEASE_MS / 1000)
        print(f"\n[measured] frozen follower (lease {LEASE_MS} ms) seen dead after {frozen:.3f} s")
        assert frozen > 0.5 * LEASE_MS / 1000  # it really was the lease, not a socket close
        assert frozen < 1.5 * LEASE_MS / 1000
        _reap(procs[0])

        procs.append(_spawn_follower(port))
        wait_until(lambda: pred.follower_alive() is True, timeout=10)
        procs[1].kill()
        killed = wait_until(lambda: pred.follower_alive() is False, timeout=3 * LEASE_MS / 1000)
        print(f"[measured] SIGKILLed follower seen dead after {killed * 1e3:.1f} ms")
        assert killed < LEASE_MS / 1000
    finally:
        for proc in procs:
            _reap(proc)
        pred.close()


def test_estop_latched_until_release_by_the_same_operator(pair):
    pred, foll, _ = pair
    key = FleetKeys(FLEET).estop()
    assert pred.estop_engaged() is False
    engage = foll.publish_estop(True, "alice")
    wait_until(pred.estop_engaged)
    wait_until(foll.estop_engaged)  # the publisher's own subscriber latches it too
    # nothing but a release clears it: time passing, q traffic, other operators
    foll.publish_q(0.5)
    foll.session.put(key, EstopMsg(False, 1000, 0.0, "bob").encode(), congestion_control=BLOCK)
    # a release not newer than the latched engage is stale
    foll.session.put(
        key, EstopMsg(False, engage.seq, 0.0, "alice").encode(), congestion_control=BLOCK
    )
    wait_until(lambda: pred.counters()[key]["out_of_order"] == 1)
    time.sleep(0.05)
    assert pred.estop_engaged() and pred.estop_holders() == ["alice"]
    # two holders: released only when both released
    foll.session.put(key, EstopMsg(True, 1, 0.0, "bob").encode())
    wait_until(lambda: pred.estop_holders() == ["alice", "bob"])
    foll.publish_estop(False, "alice")
    wait_until(lambda: pred.estop_holders() == ["bob"])
    assert pred.estop_engaged()
    foll.session.put(key, EstopMsg(False, 2, 0.0, "bob").encode())
    wait_until(lambda: not pred.estop_engaged())
    assert foll.counters()[key]["malformed"] == 0


def test_status_published_on_own_key(pair):
    pred, foll, _ = pair
    got = []
    sub = pred.session.declare_subscriber(
        FleetKeys(FLEET).status("r2"), lambda s: got.append(decode_status(s.payload.to_bytes()))
    )
    try:
        wait_until(lambda: foll._pub_status.matching_status.matching)  # remote knows our sub
        sent = foll.publish_status("follow", 1.0, 0.4, None, None, 0.3, 0.0, stamp=7.0)
        wait_until(lambda: got)
        assert got[0] == sent and got[0].d == 0.0 and got[0].flags & 1
    finally:
        sub.undeclare()
    with pytest.raises(ValueError):
        foll.publish_status("follow", 1.0, math.nan, 1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        foll.publish_q(1.2)


def test_close_is_idempotent_and_leaves_a_given_session_open(port):
    session = zenoh.open(make_zenoh_config(listen_cfg(port)))
    try:
        link = Link(listen_cfg(port), FLEET, "r1", "r2", session=session)
        link.close()
        link.close()
        assert link.publish_q(0.5) is None and link.publish_estop(True) is None
        assert not session.is_closed()
    finally:
        session.close()
    own = Link(listen_cfg(free_port()), FLEET, "r1", None)
    own.close()
    own.close()
    assert own.session.is_closed()
    with Link(listen_cfg(free_port()), FLEET, "r1", None) as ctx:
        pass
    assert ctx.session.is_closed()


def test_forgotten_link_does_not_keep_the_interpreter_alive():
    """Without the shutdown hook this process never exits (zenoh's callback
    threads are non-daemon and are joined before atexit runs)."""
    code = (
        f"import sys; sys.path.insert(0, {str(ROOT)!r})\n"
        "from agent.link.link import Link, LinkConfig\n"
        f"Link(LinkConfig(listen=['tcp/127.0.0.1:{free_port()}']), 't', 'r1', 'r2')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], timeout=20, capture_output=True)
    assert proc.returncode == 0, proc.stderr


def test_link_config_validation_and_zenoh_config():
    cfg = LinkConfig(connect=["tcp/10.0.0.2:7447"], lease_ms=1500, gossip_scouting=False)
    zc = make_zenoh_config(cfg)
    got = {
        k: json.loads(zc.get_json(k))
        for k in (
            "scouting/multicast/enabled",
            "scouting/gossip/enabled",
            "transport/link/tx/lease",
            "connect/endpoints",
            "listen/endpoints",
            "mode",
        )
    }
    assert got == {
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tx/lease": 1500,
        "connect/endpoints": ["tcp/10.0.0.2:7447"],
        "listen/endpoints": [],
        "mode": "peer",
    }
    bad = [
        (LinkConfig(), "listen"),
        (LinkConfig(mode="client", listen=["tcp/0.0.0.0:1"]), "connect"),
        (LinkConfig(listen=["127.0.0.1:7447"]), r"listen\[0\]"),
        (LinkConfig(listen=["tcp/a:1"], lease_ms=50), "lease_ms"),
        (LinkConfig(listen=["tcp/a:1"], keep_alive=0), "keep_alive"),
        (LinkConfig(listen=["tcp/a:1"], prefix="a/*"), "prefix"),
        (LinkConfig(listen=["tcp/a:1"], seq_reset_s=math.nan), "seq_reset_s"),
        (LinkConfig(mode="router", listen=["tcp/a:1"]), "mode"),
    ]
    for cfg, field in bad:
        with pytest.raises(ValueError, match=f"^{field}"):
            cfg.validate()
    # rejected before any session is opened
    with pytest.raises(ValueError, match=r"^follower"):
        Link(LinkConfig(listen=["tcp/127.0.0.1:1"]), FLEET, "r1", "r1")
    with pytest.raises(ValueError, match=r"^robot_id"):
        Link(LinkConfig(listen=["tcp/127.0.0.1:1"]), FLEET, "r/1", None)


def test_link_bench_runs_and_receives_everything():
    """The benchmark runner's entry points work (numbers are reported, not asserted)."""
    from agent.link.bench import measure_plain_ping, measure_q_latency

    for result in (measure_q_latency(20), measure_plain_ping(20)):
        assert result["received"] == 20
        assert 0 < result["min_us"] <= result["p50_us"] <= result["max_us"]


def test_out_of_order_halt_is_latched_not_only_its_q(pair):
    """Before the fix an out-of-order q could lower the latched q but its halt
    flag was dropped, so the halt was forwarded only once the latched q aged out."""
    pred, foll, _ = pair
    key = FleetKeys(FLEET).q("r2")
    foll.publish_q(0.0)  # latched: q = 0 without halt (a slow follower, not a fault)
    foll.publish_q(0.0)
    wait_until(lambda: pred.latest_q() is not None and pred.latest_q().msg.seq == 2)
    assert not pred.latest_q().msg.halt
    late = QMsg("r2", 1, 0.0, 0.0, True)  # an older q that carried the halt
    foll.session.put(key, replace_boot(late, foll).encode())
    wait_until(lambda: pred.counters()[key]["out_of_order"] == 1)
    got = pred.latest_q()
    assert got.msg.halt and got.msg.q == 0.0 and got.msg.seq == 2
    assert pred.q_as_of(got.msg.stamp).msg.halt  # the lockstep read sees it too


class _DropFirstCopy:
    """A publisher that loses the first ``n`` puts of one payload (what DROP
    congestion control may do to the last message of a burst and its copies)."""

    def __init__(self, pub, victim: bytes, n: int = 1) -> None:
        self.pub, self.victim, self.n, self.dropped, self.sent = pub, victim, n, 0, 0

    def put(self, payload: bytes) -> None:
        if payload == self.victim:
            if self.dropped < self.n:
                self.dropped += 1
                return
            self.sent += 1
        self.pub.put(payload)

    def __getattr__(self, name: str):
        return getattr(self.pub, name)


def test_last_q_of_a_burst_is_not_the_only_copy(pair):
    """Issue 16: q goes with DROP; before the fix, when the last q of a burst was
    the one dropped, the predecessor kept an older value for good. Now the
    newest q is re-sent q_resend_ms after it (and again) unless a newer one followed."""
    pred, foll, _ = pair
    key = FleetKeys(FLEET).q("r2")
    last = QMsg("r2", 20, 0.0, 0.0, True, foll.boot)
    real = foll._pub_q
    foll._pub_q = lossy = _DropFirstCopy(real, last.encode())
    try:
        for i in range(20):
            foll.publish_q(0.0 if i == 19 else 0.5, stamp=0.0, halt=i == 19)
        assert lossy.dropped == 1  # the newest q's first copy never left
        wait_until(lambda: pred.latest_q() is not None and pred.latest_q().msg.seq == 20)
        assert pred.latest_q().msg == last
        # the re-send thread counts a copy after its put returns, and the copy may
        # reach the predecessor before that (CI run 34, loaded, saw 0 here)
        wait_until(lambda: foll.q_resent >= 1)
        # the copy of a q already latched is a repeat: not received, not out of order
        wait_until(lambda: pred.counters()[key]["accepted"] >= 1)
        time.sleep(3 * foll.cfg.q_resend_ms / 1000)
        assert pred.counters()[key]["out_of_order"] == 0
    finally:
        foll._pub_q = real


def test_a_dropped_resend_is_not_the_last_chance(pair):
    """Issue 16: the starvation that drops the newest q may drop its first copy
    too; the copies follow on a bounded schedule (50/100/200 ms) until a newer q."""
    pred, foll, _ = pair
    last = QMsg("r2", 5, 0.0, 0.25, False, foll.boot)
    real = foll._pub_q
    foll._pub_q = lossy = _DropFirstCopy(real, last.encode(), n=2)
    try:
        for i in range(5):
            foll.publish_q(0.5 if i < 4 else 0.25, stamp=0.0)
        wait_until(lambda: pred.latest_q() is not None and pred.latest_q().msg == last)
        assert lossy.dropped == 2  # the q and its first copy never left
        # bounded: the schedule ends after Q_RESEND_COPIES copies
        wait_until(lambda: foll.q_resent == Q_RESEND_COPIES)
        assert lossy.sent == Q_RESEND_COPIES - 1
        # a newer q ends the old schedule: no copy of seq 5 follows seq 6
        foll.publish_q(0.75, stamp=0.0)
        newer = QMsg("r2", 6, 0.0, 0.75, False, foll.boot)
        wait_until(lambda: pred.latest_q().msg == newer)
        wait_until(lambda: foll.q_resent == 2 * Q_RESEND_COPIES)
        assert lossy.sent == Q_RESEND_COPIES - 1
    finally:
        foll._pub_q = real


def test_open_link_beyond_loopback_warns_once_at_start(capfd):
    """The non-secure peer mode is open: a robot listening beyond loopback
    without link.security says so in one line at start; on loopback it is quiet."""
    from agent.link.link import open_link_warning

    assert open_link_warning(LinkConfig(listen=["tcp/127.0.0.1:7447"])) is None
    assert open_link_warning(LinkConfig(listen=["tcp/[::1]:7447"])) is None
    assert open_link_warning(LinkConfig(connect=["tcp/localhost:7447"])) is None
    for cfg in (
        LinkConfig(listen=["tcp/0.0.0.0:7447"]),
        LinkConfig(listen=["tcp/127.0.0.1:7447"], connect=["tcp/192.168.1.11:7447"]),
        LinkConfig(listen=["udp/[::]:7447"]),
        LinkConfig(connect=["tcp/robot1.lab:7447"]),
    ):
        assert "without link.security" in open_link_warning(cfg), cfg
    with Link(LinkConfig(listen=[f"tcp/127.0.0.1:{free_port()}"]), FLEET, "r1", None):
        pass
    assert capfd.readouterr().err == ""
    with Link(LinkConfig(listen=[f"tcp/0.0.0.0:{free_port()}"]), FLEET, "r1", None):
        pass
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "r1" in err and "tcp/0.0.0.0" in err
    assert "forge q" in err and "docs/safety.md" in err


@pytest.mark.parametrize("name", ["amigobot", "pioneer3dx"])
def test_shipped_robot_configs_are_not_open_beyond_loopback(name):
    """They listened on tcp/0.0.0.0:7447 without security (anyone on the network
    could forge q or release an e-stop); now loopback until the user opts in."""
    from agent.core.config import load_robot_config
    from agent.core.schema import load_dataclass
    from agent.link.link import open_link_warning

    cfg = load_robot_config(ROOT / "configs" / f"{name}.yaml")
    assert open_link_warning(load_dataclass(LinkConfig, cfg.link, "link")) is None


def test_tick_status_is_rate_limited_and_flags_what_held_the_robot(pair):
    pred, foll, clock = pair
    got: list = []
    sub = foll.session.declare_subscriber(
        FleetKeys(FLEET).status("r1"), lambda s: got.append(decode_status(s.payload.to_bytes()))
    )
    try:
        wait_until(lambda: pred._pub_status.matching_status.matching)
        pred.publish_estop(True, "op")
        wait_until(pred.estop_engaged)
        diag = {"u": 0.0, "w": 0.1, "q_out": 0.0, "d": math.nan, "beta": math.nan}
        first = pred.publish_tick_status(clock.t, "follow", 0.7, diag, ["scan"], q_stale=True)
        assert pred.publish_tick_status(clock.t + 0.1, "follow", 0.7, diag) is None  # 2 Hz
        clock.t += 0.5
        second = pred.publish_tick_status(clock.t, "follow", 1.0, {**diag, "d": 1.2, "beta": 0.1})
        wait_until(lambda: len(got) == 2)
        assert got == [first, second]
        want = Flags.DETECTION_STALE | Flags.SCAN_STALE | Flags.Q_IN_STALE | Flags.ESTOP
        assert first.flags == want and first.q_in == 0.7 and first.omega == 0.1
        assert second.d == 1.2 and not second.flags & Flags.DETECTION_STALE
        # out-of-range diagnostics never raise into the control loop
        clock.t += 0.5
        assert pred.publish_tick_status(clock.t, "follow", 0.5, {"u": math.inf}) is None
        assert pred.status_errors == 1
    finally:
        sub.undeclare()


def test_a_running_agent_publishes_its_status(tmp_path):
    """docs/link.md documented <robot>/status but no agent published it."""
    from tests.system.test_leader_modes import LEADER, LeaderBench, leader_config

    bench = LeaderBench(tmp_path)
    got: list = []
    try:
        sub = bench.session.declare_subscriber(
            FleetKeys("lab").status(LEADER),
            lambda s: got.append(decode_status(s.payload.to_bytes())),
        )
        bench.start(leader_config("teleop", None))
        wait_until(lambda: len(got) >= 2, timeout=15.0)
        assert got[0].robot == LEADER and got[0].mode == "lead"
        assert all(m is not None for m in got) and got[1].seq > got[0].seq
        bench.others.estop(True, seq=1)
        wait_until(lambda: got[-1].flags & Flags.ESTOP, timeout=10.0)
        sub.undeclare()
    finally:
        bench.close()
