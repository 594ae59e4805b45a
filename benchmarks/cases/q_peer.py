"""One end of the cross-process q-latency benchmark (run as its own OS process).

Why a separate process per end: on the robots, q goes from one agent process
to another, so the number that matters includes two interpreters, two Zenoh
sessions and the kernel's loopback between them, not two sessions sharing one
GIL (agent/link/bench.py measures that). ``time.monotonic`` is CLOCK_MONOTONIC,
one clock for the whole machine on Linux, so ``receive - send`` across the two
processes is a valid one-way latency without clock sync.

Each process opens ONE session (explicit ``tcp/127.0.0.1`` endpoint, multicast
scouting off, :func:`agent.link.link.make_zenoh_config`) and uses it for both paths:

* ``q``: :meth:`agent.link.link.Link.publish_q` with a send stamp; the receiver's
  :class:`~agent.link.link.Link` latches it and stamps the receipt with its
  injected clock (``time.monotonic``) inside the Zenoh callback;
* ``ping``: a plain ``Publisher.put`` (express) of a payload of the same size
  carrying the send stamp; a plain callback subscriber stamps the receipt.

The sender alternates rounds (ping, q, ping, q, ...) on the same sessions so a
load swing hits both. Messages go at a fixed period (longer than a typical
latency), so they do not queue behind each other. Both processes end by
themselves: the sender after its rounds, the receiver on the sender's "done"
or after ``--timeout``; each writes one JSON file.

Run (the benchmark runner does this): ``python -m benchmarks.cases.q_peer
recv --listen tcp/127.0.0.1:P --out R.json`` and ``... send --connect
tcp/127.0.0.1:P --rounds 8 --n 300 --out S.json``.
"""

from __future__ import annotations

import argparse
import struct
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from agent.core.files import write_json  # noqa: E402
from agent.link.link import Link, LinkConfig, make_zenoh_config  # noqa: E402
from agent.link.wire import QMsg  # noqa: E402

FLEET = "bench"
PING_KEY = "bench/xping"
CTRL_KEY = "bench/xctrl"
PING_FMT = "<dII"
"""Ping payload head: send stamp (f64), round, index; zero-padded to the q size."""
Q_PAYLOAD_BYTES = len(QMsg("foll", 1, 0.0, 0.5).encode())


def _wait(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


def receive(listen: str, out: Path, timeout: float) -> int:
    cfg = LinkConfig(listen=[listen], lease_ms=1000)
    session = zenoh.open(make_zenoh_config(cfg))
    arrived = threading.Event()
    done = threading.Event()
    pings: list[tuple[float, bytes]] = []
    qs: list[tuple[int, float, float]] = []

    def rx_clock() -> float:
        t = time.monotonic()
        arrived.set()
        return t

    def on_ping(sample: zenoh.Sample) -> None:
        t = time.monotonic()  # first thing: the plain path's receive stamp
        pings.append((t, sample.payload.to_bytes()))
        arrived.set()

    def on_ctrl(_sample: zenoh.Sample) -> None:
        done.set()
        arrived.set()

    link = Link(cfg, FLEET, "pred", "foll", clock=rx_clock, session=session)
    subs = [
        session.declare_subscriber(PING_KEY, on_ping),
        session.declare_subscriber(CTRL_KEY, on_ctrl),
    ]
    last_seq = 0
    deadline = time.monotonic() + timeout
    try:
        # The same wait-then-read loop runs during both kinds of round, so the
        # receiver's main thread competes for the GIL equally on both paths.
        while not done.is_set() and time.monotonic() < deadline:
            if not arrived.wait(0.05):
                continue
            arrived.clear()
            t_wake = time.monotonic()
            # The clock is called just before the latch: look for up to 1 ms.
            while time.monotonic() - t_wake < 0.001:
                rx = link.latest_q()
                if rx is not None and rx.msg.seq > last_seq:
                    last_seq = rx.msg.seq
                    qs.append((rx.msg.seq, rx.msg.stamp, rx.rx_stamp))
                    break
                time.sleep(0.0001)
    finally:
        for s in subs:
            s.undeclare()
        link.close()
        session.close()
    ping_rows = []
    for t, payload in pings:
        stamp, rnd, idx = struct.unpack_from(PING_FMT, payload)
        ping_rows.append((rnd, idx, stamp, t, len(payload)))
    write_json(
        out,
        {"q": qs, "ping": ping_rows, "done": done.is_set(), "q_size": Q_PAYLOAD_BYTES},
        indent=None,
    )
    return 0


def send(connect: str, out: Path, rounds: int, n: int, period: float) -> int:
    cfg = LinkConfig(connect=[connect], lease_ms=1000)
    session = zenoh.open(make_zenoh_config(cfg))
    link = Link(cfg, FLEET, "foll", None, session=session)
    pub = session.declare_publisher(PING_KEY, express=True)
    ctrl = session.declare_publisher(CTRL_KEY)
    info: dict = {"rounds": [], "q_payload_bytes": Q_PAYLOAD_BYTES}
    try:
        ok = _wait(link.q_has_subscriber, 10.0) and _wait(
            lambda: pub.matching_status.matching, 10.0
        )
        info["matched"] = ok
        if ok:
            time.sleep(0.2)  # let the liveliness/declaration traffic settle
            pad = b"\x00" * (Q_PAYLOAD_BYTES - struct.calcsize(PING_FMT))
            for r in range(rounds):
                first_seq = None
                nxt = time.monotonic()
                for i in range(n):
                    nxt += period
                    pub.put(struct.pack(PING_FMT, time.monotonic(), r, i) + pad)
                    time.sleep(max(0.0, nxt - time.monotonic()))
                nxt = time.monotonic()
                for _ in range(n):
                    nxt += period
                    msg = link.publish_q(0.5, stamp=time.monotonic())
                    if first_seq is None and msg is not None:
                        first_seq = msg.seq
                    time.sleep(max(0.0, nxt - time.monotonic()))
                info["rounds"].append({"round": r, "q_first_seq": first_seq, "n": n})
            time.sleep(0.05)
        for _ in range(5):
            ctrl.put(b"done")
            time.sleep(0.02)
    finally:
        pub.undeclare()
        ctrl.undeclare()
        link.close()
        session.close()
    write_json(out, info, indent=None)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="role", required=True)
    r = sub.add_parser("recv")
    r.add_argument("--listen", required=True)
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--timeout", type=float, default=120.0)
    s = sub.add_parser("send")
    s.add_argument("--connect", required=True)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--rounds", type=int, default=8)
    s.add_argument("--n", type=int, default=300)
    s.add_argument("--period", type=float, default=0.004)
    a = ap.parse_args(argv)
    if a.role == "recv":
        return receive(a.listen, a.out, a.timeout)
    return send(a.connect, a.out, a.rounds, a.n, a.period)


if __name__ == "__main__":
    raise SystemExit(main())
