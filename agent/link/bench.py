"""Measure the link's one-way q latency, and a plain Zenoh put/subscribe for comparison.

Why in-process: both sessions share one monotonic clock, so one-way latency is
measured directly (send stamp to receive stamp taken inside the subscriber
callback) without clock sync. Both sessions still talk over real TCP on
loopback (explicit endpoints, multicast scouting off), so the number covers
Zenoh's transport, routing and the Python callback hand-off, plus (for q) our
encode, decode, order check and latch. Messages go one at a time (the next
is sent after the previous arrived, plus a short gap) so batching does not
flatter or hurt the result. Numbers only: nothing here asserts a timing.

Run: ``python -m agent.link.bench [n]``.
"""

from __future__ import annotations

import json
import socket
import statistics
import sys
import threading
import time

import zenoh

from agent.link.link import Link, LinkConfig, make_zenoh_config

GAP_S = 0.001


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _summary(latencies_s: list[float], n: int, what: str) -> dict:
    us = sorted(v * 1e6 for v in latencies_s)
    if not us:
        return {"what": what, "n": n, "received": 0}

    def pct(p: float) -> float:
        return us[min(len(us) - 1, int(p / 100 * len(us)))]

    return {
        "what": what,
        "n": n,
        "received": len(us),
        "min_us": round(us[0], 1),
        "p50_us": round(statistics.median(us), 1),
        "p90_us": round(pct(90), 1),
        "p99_us": round(pct(99), 1),
        "max_us": round(us[-1], 1),
        "mean_us": round(statistics.fmean(us), 1),
    }


def _wait(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.0001)
    return True


def measure_q_latency(n: int = 1000, timeout_s: float = 1.0) -> dict:
    """One-way latency of ``Link.publish_q`` -> the predecessor's latched value.

    Sent stamp: ``time.monotonic()`` just before the put; received: the
    predecessor's injected clock, called in its callback before latching.
    """
    port = _free_port()
    listen = LinkConfig(listen=[f"tcp/127.0.0.1:{port}"], lease_ms=1000)
    connect = LinkConfig(connect=[f"tcp/127.0.0.1:{port}"], lease_ms=1000)
    called = threading.Event()

    def rx_clock() -> float:
        """The predecessor's clock: also wakes the sender (no polling on the GIL)."""
        t = time.monotonic()
        called.set()
        return t

    pred = Link(listen, "bench", "pred", "foll", clock=rx_clock)
    foll = None
    lat: list[float] = []
    try:
        foll = Link(connect, "bench", "foll", None)
        if not _wait(foll.q_has_subscriber, 5.0):
            raise RuntimeError("follower never saw the predecessor's subscriber")
        for _ in range(n):
            called.clear()
            sent = foll.publish_q(0.5, stamp=time.monotonic())
            assert sent is not None
            if called.wait(timeout_s) and _wait(
                lambda s=sent: (r := pred.latest_q()) is not None and r.msg.seq >= s.seq, timeout_s
            ):
                got = pred.latest_q()
                if got is not None and got.msg.seq == sent.seq:
                    lat.append(got.rx_stamp - sent.stamp)
            time.sleep(GAP_S)
    finally:
        if foll is not None:
            foll.close()
        pred.close()
    return _summary(lat, n, "Link q one-way (encode+put, TCP loopback, decode+latch)")


def measure_plain_ping(n: int = 1000, timeout_s: float = 1.0, express: bool = True) -> dict:
    """One-way latency of a bare ``Publisher.put`` of 8 bytes to a callback subscriber."""
    port = _free_port()
    cfg_a = make_zenoh_config(LinkConfig(listen=[f"tcp/127.0.0.1:{port}"]))
    cfg_b = make_zenoh_config(LinkConfig(connect=[f"tcp/127.0.0.1:{port}"]))
    a = zenoh.open(cfg_a)
    b = sub = pub = None
    lat: list[float] = []
    arrived = threading.Event()
    rx: list[float] = [0.0]
    try:
        b = zenoh.open(cfg_b)

        def on_sample(_sample: zenoh.Sample) -> None:
            rx[0] = time.monotonic()
            arrived.set()

        sub = a.declare_subscriber("bench/ping", on_sample)
        pub = b.declare_publisher("bench/ping", express=express)
        # the stub says matching_status is a bool; it is a MatchingStatus
        if not _wait(lambda: getattr(pub.matching_status, "matching", False), 5.0):
            raise RuntimeError("publisher never saw the subscriber")
        payload = b"\x00" * 8
        for _ in range(n):
            arrived.clear()
            t0 = time.monotonic()
            pub.put(payload)
            if arrived.wait(timeout_s):
                lat.append(rx[0] - t0)
            time.sleep(GAP_S)
    finally:
        for entity in (pub, sub):
            if entity is not None:
                entity.undeclare()
        if b is not None:
            b.close()
        a.close()
    return _summary(lat, n, f"plain put/subscribe one-way, 8 B, express={express}")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    n = int(args[0]) if args else 1000
    for result in (
        measure_q_latency(n),
        measure_plain_ping(n),
        measure_plain_ping(n, express=False),
    ):
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
