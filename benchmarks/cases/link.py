"""One-way q-signal latency over Zenoh, beside a plain zenoh-python ping.

Uses ``agent.link.bench`` (two sessions in this process on TCP loopback, one
message at a time, the receive stamp taken in the subscriber callback). The
plain ping is the baseline: an 8-byte ``Publisher.put`` (express, as the link's
q publisher) to a callback subscriber, over the same kind of session pair.

The machine is loaded, so the two are measured in alternating rounds (ping, q,
ping, q, ...) and each statistic is the median over rounds; the ratio is taken
per round and its median reported, so a load swing between rounds cancels.
"""

from __future__ import annotations

import statistics
import timeit

from agent.link import bench as link_bench
from agent.link.wire import QMsg, decode_q
from benchmarks.cases.common import Baseline, Ctx, Result, Target, make_result


def _link_cpu_floor_us(number: int = 20000) -> float:
    """Median us of what the link adds on the CPU per q: QMsg encode + decode_q
    (the wire codec both ends run), timed in this process with timeit."""
    msg = QMsg("foll", 1, 123.456, 0.5)
    payload = msg.encode()

    def both() -> object:
        QMsg("foll", 2, 123.456, 0.5).encode()
        return decode_q(payload)

    runs = [timeit.timeit(both, number=number // 5) / (number // 5) for _ in range(5)]
    return float(statistics.median(runs)) * 1e6


def q_latency(ctx: Ctx) -> list[Result]:
    """Target: q latency (median and p99) < 1.5x the plain ping's."""
    rounds = ctx.pick(8, 1)
    n = ctx.pick(300, 150)
    qs, pings = [], []
    for _ in range(rounds):
        pings.append(link_bench.measure_plain_ping(n, express=True))
        qs.append(link_bench.measure_q_latency(n))
    for s in (*qs, *pings):
        if not s.get("received"):
            raise RuntimeError(f"no samples received: {s}")

    floor_us = _link_cpu_floor_us()

    def med(rows: list[dict], key: str) -> float:
        return float(statistics.median(r[key] for r in rows))

    results = []
    for stat in ("p50", "p99"):
        ratios = [q[f"{stat}_us"] / p[f"{stat}_us"] for q, p in zip(qs, pings, strict=True)]
        ratio = float(statistics.median(ratios))
        q_stat = med(qs, f"{stat}_us")
        res = make_result(
            name=f"link.q_latency.{stat}",
            title=f"Link q one-way latency, {stat} (median over {rounds} round(s) of {n})",
            unit="us",
            samples=[q_stat],
            baseline=Baseline(
                "zenoh_plain_ping",
                f"plain zenoh put -> callback, 8 B, express, {stat} (same rounds)",
                med(pings, f"{stat}_us"),
                "us",
            ),
            ratio_meaning=f"q {stat} over plain-ping {stat}, median of per-round ratios",
            ratio=ratio,
            target=Target("<", 1.5, "x plain ping", stat="ratio"),
            extra={
                "rounds": rounds,
                "messages_per_round": n,
                "per_round_ratio": ratios,
                "link_cpu_floor_us": floor_us,
                "q_rounds": qs,
                "ping_rounds": pings,
            },
        )
        if stat == "p50":
            res.p90 = med(qs, "p90_us")
            res.p99 = med(qs, "p99_us")
        results.append(res)
    return results
