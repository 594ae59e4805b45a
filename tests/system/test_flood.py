"""A flood of hostile messages on a real follower agent's keys.

The agent is the real ``platoon-agent`` process on the AmigoBot config against the
fake devices of :mod:`tests.system.test_hardware_e2e` (ARCOS robot in its own process on a
pty, RPLIDAR on a pty, camera replaying views WITHOUT the ball), given a follower
(``amigo3``) so it subscribes to that follower's q, liveliness and detach keys as
well as the fleet e-stop. Another Zenoh session connects to its listen port and
for a few seconds puts thousands of malformed, truncated, oversized (1 MB),
NaN/inf-in-well-formed, wrong-sender, out-of-order and huge-seq messages on them.

It must: keep ticking at near its rate (its own q publications are its ticks),
count what it dropped (``link_counters`` in ``--stats-out``), never move (no ball
in view is no valid reason to move, whatever q or e-stop say), not raise in a
callback (``errors`` stays 0), and not grow its memory by more than a bound.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import struct
import threading
import time
from pathlib import Path

import pytest
import yaml
import zenoh

from agent.core.keys import FleetKeys
from agent.link.wire import MAX_TELEOP_U, DetachMsg, EstopMsg, PoseMsg, QMsg, TeleopMsg, decode_q
from tests.system.test_hardware_e2e import Bench, motion, render_frames, wait_until

EXT = (0.0, 0.0, 0.5)  # an external pose 0.5 rad left of the waypoint: the leader turns
FLOOD_S = float(os.environ.get("PLATOON_FLOOD_S", "4.0"))
"""Seconds of flood (longer runs, for measuring only: PLATOON_FLOOD_S=20)."""
RSS_GROWTH_BOUND_MB = 40.0
"""Zenoh keeps per-link buffers; a leak per message (4 MB at ~100 k messages of a
few dozen bytes) or a retained 1 MB payload per sample would pass it many times over."""


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def hostile_payloads() -> dict[str, list[bytes]]:
    """Per key kind, a cycle of payloads none of which may move the robot."""
    good_q = QMsg("amigo3", 7, 1.0, 1.0).encode()
    nan_q = bytearray(good_q)
    nan_q[-8:] = struct.pack("<d", float("nan"))
    inf_stamp = bytearray(good_q)
    inf_stamp[-16:-8] = struct.pack("<d", float("inf"))
    big = b"\x01" + os.urandom(1 << 20)
    common = [b"", b"\x01", b"\x03" + good_q[1:], os.urandom(37), b"\xff" * 9]  # v3: unknown
    q = [
        *common,
        good_q[:-3],  # truncated
        good_q + b"\x00",  # trailing
        bytes(nan_q),
        bytes(inf_stamp),
        QMsg("amigo1", 10**6, 1.0, 1.0).encode(),  # wrong sender
        QMsg("amigo3", 1, 1.0, 1.0).encode(),  # out of order once a higher seq is in
        QMsg("amigo3", 2**64 - 1, 1.0, 1.0).encode(),  # valid-looking, huge seq
        b"\x01\xff\xff\xff\xff\xff\xff\xff\xff\x7f",  # length prefix of 2**63
    ]
    e = EstopMsg(False, 5, 1.0, "op").encode()
    estop = [*common, e[:-1], e[:1] + b"\x07" + e[2:], EstopMsg(True, 3, 1.0, "mallory").encode()]
    d = DetachMsg(1, 1.0, "amigo3", "op").encode()
    detach = [*common, d, d[:-2], DetachMsg(1, 1.0, "amigo9", "op").encode()]
    return {"q": q, "estop": estop, "detach": detach, "big": [big]}


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path)
    try:
        yield b
    finally:
        b.close()


@pytest.mark.slow
def test_flood_on_every_subscribed_key_is_counted_and_never_moves_the_robot(bench, tmp_path):
    render_frames(tmp_path / "frames", ball=False, n=2)
    config, cfg = bench.write_config(tmp_path / "frames")
    cfg["robot"]["follower"] = "amigo3"  # now it listens to a follower's q
    config.write_text(yaml.safe_dump(cfg, sort_keys=False))
    port = cfg["link"]["listen"][0]
    keys = FleetKeys(cfg["robot"]["fleet"])
    me = cfg["robot"]["id"]
    rate = float(cfg["loop"]["rate_hz"])
    bench.start_agent(config)

    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps("peer"))
    zc.insert_json5("connect/endpoints", json.dumps([port]))
    zc.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(zc)
    ticks: list[float] = []
    lock = threading.Lock()

    def on_tick(sample: zenoh.Sample) -> None:
        msg = decode_q(sample.payload.to_bytes())
        if msg is not None:
            with lock:
                ticks.append(time.monotonic())

    def tick_rate(t0: float, t1: float) -> float:
        with lock:
            return sum(t0 <= t < t1 for t in ticks) / (t1 - t0)

    sub = session.declare_subscriber(keys.q(me), on_tick)
    try:
        pubs = {
            "q": session.declare_publisher(keys.q("amigo3")),
            "estop": session.declare_publisher(keys.estop()),
            "detach": session.declare_publisher(keys.detach(me)),
        }
        assert wait_until(lambda: len(ticks) > 10, 30.0), bench.why()
        assert wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), 10.0)
        time.sleep(2.0)
        t_base = time.monotonic()
        base_rate = tick_rate(t_base - 2.0, t_base)  # this machine's rate, as loaded now
        rss0 = rss_mb(bench.agent.pid)

        payloads = hostile_payloads()
        order = itertools.cycle(
            [("q", p) for p in payloads["q"]]
            + [("estop", p) for p in payloads["estop"]]
            + [("detach", p) for p in payloads["detach"]]
        )
        sent = dict.fromkeys(pubs, 0)
        big_sent = 0
        t0 = time.monotonic()
        n = 0
        rss_trace = [rss0]
        while time.monotonic() - t0 < FLOOD_S:
            kind, payload = next(order)
            pubs[kind].put(payload)
            sent[kind] += 1
            n += 1
            if n % 500 == 0:  # every 500th put, a 1 MB one on the q key
                pubs["q"].put(payloads["big"][0])
                big_sent += 1
            if n % 50_000 == 0:
                rss_trace.append(rss_mb(bench.agent.pid))
        t1 = time.monotonic()
        flood_rate = tick_rate(t0 + 0.5, t1)
        rss1 = rss_mb(bench.agent.pid)
        time.sleep(2.2)
        after_rate = tick_rate(t1 + 0.2, time.monotonic())
        rss2 = rss_mb(bench.agent.pid)
        total = sum(sent.values()) + big_sent
        print(
            f"\n[measured] flood: {total} puts in {t1 - t0:.1f} s ({total / (t1 - t0):.0f}/s; "
            f"{big_sent} of 1 MB), by key {sent}; agent tick rate {base_rate:.1f} Hz before, "
            f"{flood_rate:.1f} Hz during, {after_rate:.1f} Hz after (config {rate:.0f} Hz); "
            f"RSS {rss0:.1f} -> {rss1:.1f} -> {rss2:.1f} MB; during: "
            + " ".join(f"{v:.0f}" for v in rss_trace)
        )
        assert bench.agent.poll() is None, bench.why()
        # against the rate measured just before the flood, not the config's: on a
        # loaded machine the agent's own rate is what the flood may not halve
        assert flood_rate >= 0.5 * base_rate, (flood_rate, base_rate, rate)
        assert after_rate >= 0.8 * base_rate, (after_rate, base_rate, rate)
        assert rss2 - rss0 < RSS_GROWTH_BOUND_MB, (rss0, rss1, rss2)
        # a one-off growth (Zenoh's buffers for the 1 MB fragments) in the first
        # second, then flat (figures: docs/benchmarks.md "Figures behind the tests'
        # bounds"); growth after the first second would be a leak per message
        assert rss2 - rss_trace[min(2, len(rss_trace) - 1)] < 10.0, rss_trace
        for p in pubs.values():
            p.undeclare()
    finally:
        sub.undeclare()
        session.close()

    assert bench.stop_agent() == 0, bench.why()
    assert wait_until(lambda: "CLOSE" in [f["name"] for f in bench.frames()[-3:]], 5.0)
    frames = bench.frames()
    vel, rvel = motion(frames, "VEL"), motion(frames, "RVEL")
    assert vel and set(vel) == {0}, vel  # never moved
    assert set(rvel) <= {0}, rvel
    stats = json.loads(bench.stats.read_text())
    c = stats["link_counters"]
    cq, ce, cd = c[keys.q("amigo3")], c[keys.estop()], c[keys.detach(me)]
    print(f"[measured] agent counters: q {cq}, estop {ce}, detach {cd}")
    for key, counts in c.items():
        assert counts["errors"] == 0, (key, counts)
    # Everything that came in is tallied; the agent saw most of the flood (DROP
    # congestion control may shed some under load, which is the point of it).
    assert cq["received"] >= min(sent["q"], 1000), (cq, sent)
    for counts in (cq, ce, cd):
        tallied = counts["accepted"] + counts["malformed"] + counts["out_of_order"]
        assert tallied == counts["received"], counts
    q_cycle = payloads["q"]  # the per-cycle share that must be malformed
    q_bad = sum(decode_q(p) is None or decode_q(p).sender != "amigo3" for p in q_cycle)
    assert cq["malformed"] >= 0.8 * cq["received"] * q_bad / len(q_cycle), cq
    assert cq["out_of_order"] > 0  # seq 1 after 2**64-1; huge seq itself cannot lock out
    assert ce["malformed"] > 0 and cd["malformed"] > 0
    assert cd["accepted"] > 0  # the follower was never alive: the detach was taken ...
    # ... and that made it the last robot (q_in = 1), yet with no ball in view it
    # never moved: no valid reason to move.
    assert stats["ticks"] > 0.5 * base_rate * FLOOD_S


# ------------------------------------------------------------------ a leader's own keys


def leader_hostile(kind: str) -> list[bytes]:
    """Tele-op or external-pose payloads that are each wrong in one way."""
    if kind == "teleop":
        good = TeleopMsg(9, 1.0, 0.1, 0.0).encode()
        fields = ("<Qddd", (9, 1.0))  # seq, stamp, then u, omega
        wrong = [(math.nan, 0.0), (0.1, math.inf), (MAX_TELEOP_U + 1, 0.0), (0.1, -1e9)]
    else:
        good = PoseMsg(1.0, 0.0, 0.0, 0.5).encode()
        fields = ("<dddd", (1.0,))  # stamp, then x, y, theta
        wrong = [(math.nan, 0.0, 0.0), (0.0, 0.0, math.inf), (2e6, 0.0, 0.0), (0, 0, 7.0)]
    fmt, head = fields
    out = [b"\x01" + struct.pack(fmt, *head, *vals) for vals in wrong]
    return [*out, b"", b"\x01", good[:-1], good + b"\x00", b"\x02" + good[1:], os.urandom(33)]


@pytest.fixture
def leader_bench(tmp_path):
    from tests.system.test_leader_modes import LeaderBench

    b = LeaderBench(tmp_path)
    try:
        yield b
    finally:
        b.close()


@pytest.mark.slow
@pytest.mark.parametrize("source", ["teleop", "external"])
def test_flood_on_a_leaders_teleop_or_pose_key_never_moves_it(leader_bench, source):
    """Only invalid payloads for 2 s: no motion, all counted; then valid ones: it
    drives (so the agent survived the flood and the test could see motion)."""
    from tests.system.test_leader_modes import LEADER, TELEOP, leader_config

    bench = leader_bench
    bench.start(leader_config(source, None))  # the last robot too: q_in = 1
    keys = FleetKeys("lab")
    key = keys.teleop(LEADER) if source == "teleop" else keys.pose_ext(LEADER)
    pub = bench.session.declare_publisher(key)
    big = b"\x01" + os.urandom(1 << 20)
    try:
        assert wait_until(lambda: pub.matching_status.matching, 10.0), bench.why()
        t0 = time.monotonic()
        n = 0
        for payload in itertools.cycle(leader_hostile(source)):
            if time.monotonic() - t0 > 2.0:
                break
            pub.put(payload)
            n += 1
            if n % 500 == 0:
                pub.put(big)
        t1 = time.monotonic()
        time.sleep(0.3)
        moved = [p for p in bench.pairs() if p[2] != 0 or p[3] != 0]
        assert not moved, moved[:3]
        assert bench.agent.poll() is None, bench.why()
        t_valid = time.monotonic()
        bench.others.set(**({"teleop": TELEOP} if source == "teleop" else {"pose": EXT}))
        bench.first_pair(lambda p: p[2] != 0 or p[3] != 0, t_valid, 5.0)
        print(f"\n[measured] leader {source}: {n} hostile puts in {t1 - t0:.1f} s, then it drove")
    finally:
        pub.undeclare()
    bench.others.set(teleop=None, pose=None)
    bench.stop_agent_and_check_exit()
    c = json.loads(bench.stats.read_text())["link_counters"][key]
    print(f"[measured] leader {source} counters: {c}")
    assert c["errors"] == 0
    # The flood reached the agent's decoder and was refused there. How much of it
    # DROP congestion control let through is load's choice (19 % of 733 k puts in
    # an idle fresh-clone CI run, more when the sender is slowed): not a share of n.
    assert c["malformed"] >= min(n, 1000), (c, n)
    assert c["accepted"] > 0  # the valid stream after the flood
