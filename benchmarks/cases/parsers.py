"""Serial protocol parsing throughput: ARCOS SIPs, RPLIDAR scan nodes, RPLIDAR
express and dense capsules, LDRobot packets.

Streams are built with the drivers' own encoders (``arcos_packets.frame``,
``rplidar_protocol.encode_node``), so the bytes are the real protocol's. Each
sample parses the whole stream with a fresh parser, fed the way the drivers'
I/O threads feed it (``ser.read(in_waiting)`` chunks).

Two ratios per parser: against the device's real rate (SIPs arrive at 10 Hz;
an RPLIDAR A1 delivers about 8000 samples/s at most), which says how much of a
core the parser needs, and against a plain ``struct`` decode of the same bytes
measured in the same run (the floor any Python parser pays), which says how
much the validation and resync logic cost.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.cases.common import (
    Baseline,
    Ctx,
    Paired,
    Result,
    make_result,
    paired,
    time_each,
)
from drivers.arcos import protocol as ap
from drivers.ldlidar import protocol as lp
from drivers.rplidar import protocol as rp

SIP_RATE_HZ = 10.0
RPLIDAR_A1_SAMPLES_PER_S = 8000.0


def sip_stream(count: int) -> list[bytes]:
    """``count`` framed standard SIPs with 4 sonar readings and 7 trailing bytes."""
    frames = []
    for i in range(count):
        data = bytes([ap.SIP_MOVING if i % 3 else ap.SIP_STOPPED])
        data += struct.pack("<HHh", (1000 + 7 * i) & 0x7FFF, (2000 + 3 * i) & 0x7FFF, i % 4096)
        data += struct.pack("<hh", 300 - i % 50, 310 - i % 40)
        data += struct.pack("<B", 125)
        data += struct.pack("<HhH", 0, 0, 0x0001)
        data += struct.pack("<BB", 0, 4)
        for s in range(4):
            data += struct.pack("<BH", (i + s) % 16, 500 + 10 * s + i % 100)
        data += bytes([0, 0, 0, 0, 0, 125, 0])
        frames.append(ap.frame(data))
    return frames


def sip(ctx: Ctx) -> list[Result]:
    """Receiver + parse_sip per packet; no target in the brief (headroom is stated)."""
    count = 200
    frames = sip_stream(count)
    datas = [ap.parse_frame(f) for f in frames]
    stream = b"".join(frames)
    chunks32 = [stream[i : i + 32] for i in range(0, len(stream), 32)]
    head = ap._SIP_HEAD  # the struct the parser itself uses: the plain-decode floor

    def one_per_read() -> int:
        rx = ap.PacketReceiver()
        n = 0
        for i, f in enumerate(frames):
            for data in rx.feed(f, now=i * 0.1):
                ap.parse_sip(data)
                n += 1
        return n

    def chunked() -> int:
        rx = ap.PacketReceiver()
        n = 0
        for i, c in enumerate(chunks32):
            for data in rx.feed(c, now=i * 0.003):
                ap.parse_sip(data)
                n += 1
        return n

    def plain() -> None:
        for d in datas:
            head.unpack_from(d)

    assert one_per_read() == count and chunked() == count
    samples = ctx.pick(60, 10)
    pr = paired(one_per_read, plain, samples=samples, warmup=3)
    c_ns = time_each(chunked, samples=samples, warmup=3)
    pps_chunked = count / (float(np.median(c_ns)) / 1e9)
    return [
        throughput_result(
            pr,
            count,
            name="sip.parse",
            title="ARCOS: PacketReceiver.feed + parse_sip, one SIP per read",
            item="packet",
            baseline_name="struct_unpack_sip_head",
            baseline_text="struct.unpack_from of the SIP's fixed header (no framing, no checksum)",
            ratio_meaning="parse time per packet over a bare struct unpack of its header",
            rate_key="packets_per_s",
            device_rate=SIP_RATE_HZ,
            device_rate_key="device_rate_hz",
            more={"packets_per_s_32B_chunks": pps_chunked, "sip_bytes": len(frames[0])},
            headline=lambda rate, ratio: (
                f"{rate:,.0f} packets/s = {ratio:,.0f}x the 10 Hz SIP rate"
            ),
        )
    ]


def node_stream(rotations: int, per_rotation: int = 360) -> bytes:
    out = bytearray()
    for r in range(rotations):
        for k in range(per_rotation):
            angle = (k + 0.37 * r) * 360.0 / per_rotation % 360.0
            dist = 0.0 if k % 17 == 0 else 500.0 + 3000.0 * abs(np.sin(k / 40.0))
            out += rp.encode_node(k == 0, 15 + k % 40, angle, dist)
    return bytes(out)


def rplidar(ctx: Ctx) -> list[Result]:
    """ScanNodeParser.feed throughput in nodes/s (plus the rotation assembler)."""
    rotations, per_rot = 5, 360
    stream = node_stream(rotations, per_rot)
    total = rotations * per_rot
    chunk = 250  # 50 nodes: ~6 ms of A1 output at 8 kS/s, a typical in_waiting
    chunks = [stream[i : i + chunk] for i in range(0, len(stream), chunk)]

    def parse() -> int:
        p = rp.ScanNodeParser()
        return sum(len(p.feed(c)) for c in chunks)

    def parse_assemble() -> int:
        p = rp.ScanNodeParser()
        a = rp.RotationAssembler()
        n = 0
        for c in chunks:
            n += len(a.push_many(p.feed(c)))
        return n

    def plain() -> None:
        list(struct.iter_unpack("<BHH", stream))

    assert parse() == total
    samples = ctx.pick(60, 10)
    pr = paired(parse, plain, samples=samples, warmup=3)
    a_ns = time_each(parse_assemble, samples=samples, warmup=3)
    nps_asm = total / (float(np.median(a_ns)) / 1e9)
    return [
        throughput_result(
            pr,
            total,
            name="rplidar.parse",
            title="RPLIDAR: ScanNodeParser.feed, 250-byte reads",
            item="node",
            baseline_name="struct_iter_unpack_nodes",
            baseline_text=(
                "list(struct.iter_unpack('<BHH', stream)) over the same bytes (no checks)"
            ),
            ratio_meaning="parse time per node over a bare struct decode of the node",
            rate_key="nodes_per_s",
            device_rate=RPLIDAR_A1_SAMPLES_PER_S,
            more={
                "nodes_per_s_with_rotation_assembler": nps_asm,
                "device_ratio_with_rotation_assembler": nps_asm / RPLIDAR_A1_SAMPLES_PER_S,
            },
            headline=lambda rate, ratio: f"{rate:,.0f} nodes/s = {ratio:.0f}x an A1's 8 kS/s",
        )
    ]


# ------------------------------------------------------------------ newer lidars
# Device sample rates each format is measured against (the fastest model that
# uses it, drivers/rplidar/protocol.py RPLIDAR_MODELS, drivers/ldlidar/driver.py):
EXPRESS_SAMPLES_PER_S = 8000.0  # A2M12 / A3 in legacy express
DENSE_SAMPLES_PER_S = 32000.0  # S2 DenseBoost
LDLIDAR_SAMPLES_PER_S = 21600.0  # STL-27L (LD06 / LD19: 4500)


def capsule_stream(dense: bool, capsules: int) -> bytes:
    per = rp.DENSE_SAMPLES if dense else rp.EXPRESS_SAMPLES
    out = bytearray()
    span = 360.0 * per / 800.0
    for k in range(capsules):
        dists = [0 if (k + j) % 17 == 0 else 500 + (k * 31 + j * 7) % 3000 for j in range(per)]
        if dense:
            body = rp.encode_dense_body(dists)
        else:
            body = rp.encode_express_body(dists, [(j * 5) % 24 for j in range(per)])
        out += rp.encode_capsule((k * span) % 360.0, k == 0, body)
    return bytes(out)


def ld_stream(packets: int) -> bytes:
    out = bytearray()
    step = 0.8
    for k in range(packets):
        a = (k * 12 * step) % 360.0
        dists = [0 if (k + j) % 13 == 0 else 300 + (k * 17 + j * 11) % 5000 for j in range(12)]
        out += lp.encode_packet(3600, a, (a + 11 * step) % 360.0, dists, [200] * 12, k % 30000)
    return bytes(out)


def throughput_result(
    pr: Paired,
    count: int,
    *,
    name: str,
    title: str,
    item: str,
    baseline_name: str,
    baseline_text: str,
    ratio_meaning: str,
    rate_key: str,
    device_rate: float,
    device_rate_key: str = "device_rate_per_s",
    more: dict[str, Any] | None = None,
    headline: Callable[[float, float], str],
) -> Result:
    """A parser's time per ``item`` (``count`` of them per call) against a bare struct
    decode, and its rate against the device's; ``headline(rate, ratio to the device)``."""
    per_us = pr.fn_ns / count / 1e3
    rate = 1e6 / float(np.median(per_us))
    return make_result(
        name=name,
        title=title,
        unit=f"us/{item}",
        samples=per_us,
        baseline=Baseline(
            baseline_name,
            baseline_text,
            float(np.median(pr.base_ns)) / count / 1e3,
            f"us/{item}",
        ),
        ratio_meaning=ratio_meaning,
        ratio=pr.ratio,
        extra={
            "baseline_calls_per_sample": pr.inner_base,
            rate_key: rate,
            device_rate_key: device_rate,
            "device_ratio": rate / device_rate,
            "core_share_at_device_rate": device_rate / rate,
            **(more or {}),
            "headline": headline(rate, rate / device_rate),
        },
    )


def _throughput(
    ctx: Ctx,
    *,
    name: str,
    title: str,
    parse,
    plain,
    samples_total: int,
    device_rate: float,
    device: str,
    baseline_name: str,
    baseline_text: str,
) -> Result:
    samples = ctx.pick(40, 8)
    pr = paired(parse, plain, samples=samples, warmup=2)
    return throughput_result(
        pr,
        samples_total,
        name=name,
        title=title,
        item="sample",
        baseline_name=baseline_name,
        baseline_text=baseline_text,
        ratio_meaning="parse time per sample over a bare struct decode of the same bytes",
        rate_key="samples_per_s",
        device_rate=device_rate,
        headline=lambda rate, ratio: f"{rate:,.0f} samples/s = {ratio:.1f}x {device}",
    )


def rplidar_capsules(ctx: Ctx) -> list[Result]:
    """CapsuleParser.feed (express 0x82 and dense 0x85) in samples/s, 512-byte reads."""
    results = []
    for dense in (False, True):
        caps = 200
        stream = capsule_stream(dense, caps)
        chunks = [stream[i : i + 512] for i in range(0, len(stream), 512)]
        per = rp.DENSE_SAMPLES if dense else rp.EXPRESS_SAMPLES
        total = (caps - 1) * per  # the last capsule waits for a successor

        def parse(chunks=chunks, dense=dense) -> int:
            p = rp.CapsuleParser(dense)
            return sum(len(p.feed(c)) for c in chunks)

        fmt = "<40H" if dense else "<" + "HHB" * 16

        def plain(stream=stream, fmt=fmt) -> None:
            st = struct.Struct(fmt)
            for off in range(0, len(stream), rp.CAPSULE_LEN):
                st.unpack_from(stream, off + 4)

        assert parse() == total
        kind = "dense" if dense else "express"
        results.append(
            _throughput(
                ctx,
                name=f"rplidar.{kind}",
                title=f"RPLIDAR {kind} capsules: CapsuleParser.feed, 512-byte reads",
                parse=parse,
                plain=plain,
                samples_total=total,
                device_rate=DENSE_SAMPLES_PER_S if dense else EXPRESS_SAMPLES_PER_S,
                device="an S2's 32 kS/s" if dense else "an A3 express 8 kS/s",
                baseline_name="struct_unpack_capsule_bodies",
                baseline_text="struct.unpack_from of each capsule body (no checksum, no angles)",
            )
        )
    return results


def ldlidar(ctx: Ctx) -> list[Result]:
    """PacketParser.feed + Packet.nodes (LD06/LD19/STL-27L) in samples/s, 512-byte reads."""
    packets = 400
    stream = ld_stream(packets)
    chunks = [stream[i : i + 512] for i in range(0, len(stream), 512)]
    total = packets * lp.POINTS_PER_PACKET
    body = struct.Struct("<HH" + "HB" * 12 + "HH")

    def parse() -> int:
        p = lp.PacketParser()
        return sum(len(pkt.nodes()) for c in chunks for pkt in p.feed(c))

    def plain() -> None:
        for off in range(0, len(stream), lp.PACKET_LEN):
            body.unpack_from(stream, off + 2)

    assert parse() == total
    return [
        _throughput(
            ctx,
            name="ldlidar.parse",
            title="LDRobot: PacketParser.feed (CRC8) + Packet.nodes, 512-byte reads",
            parse=parse,
            plain=plain,
            samples_total=total,
            device_rate=LDLIDAR_SAMPLES_PER_S,
            device="an STL-27L's 21.6 kS/s",
            baseline_name="struct_unpack_packet_bodies",
            baseline_text="struct.unpack_from of each packet's fields (no CRC, no framing)",
        )
    ]
