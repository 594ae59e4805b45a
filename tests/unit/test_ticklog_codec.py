"""The tick log's scan codec (agent/replay/scanq.py) and the bulk decoder.

A scan the RPLIDAR driver produced is stored as its integer codes and comes
back bit for bit; anything else (float noise, NaN, inf, -0.0, subnormals, one
element an ulp off) falls back to the float path, just as lossless. Version 2
logs written before the codec (floats only) still read, and the bulk decoder
gives what the per-tick one gives."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from agent.core.config import load_robot_config
from agent.replay import scanq
from agent.replay.replay import replay_segments
from agent.replay.ticklog import (
    BulkDecoder2,
    Decoder2,
    Encoder2,
    Tick,
    TickLog,
    read_segment,
    segments_of,
)
from agent.runtime.tick import FollowerQ, Policy, TickInputs, TickRecord, TickState, decide
from drivers.base import Detection, Odometry, Scan
from drivers.rplidar import protocol as proto
from drivers.rplidar.driver import RplidarConfig, nodes_to_points

ROOT = Path(__file__).resolve().parents[2]
RPLIDAR_HEADER = {"drivers": {"lidar": {"type": "rplidar", "mount_x": 0.1, "mount_y": -0.02}}}


def driver_scan(angle_q6: list[int], dist_q2: list[int], cfg: RplidarConfig) -> np.ndarray:
    """The points the RPLIDAR driver makes of these node codes: the device's
    bytes through its parser and ``nodes_to_points``."""
    data = b"".join(
        proto.encode_node(i == 0, 47, a / 64.0, d / 4.0)
        for i, (a, d) in enumerate(zip(angle_q6, dist_q2, strict=True))
    )
    return nodes_to_points(proto.ScanNodeParser().feed(data), cfg)


codes = st.lists(
    st.tuples(st.integers(0, 360 * 64 - 1), st.integers(1, 0xFFFF)), min_size=1, max_size=400
)
mounts = st.floats(-0.5, 0.5, allow_subnormal=True)


@settings(max_examples=120, deadline=None)
@given(codes, mounts, mounts, st.floats(-math.pi, math.pi))
def test_a_driver_scan_is_its_integer_codes_and_comes_back_bit_for_bit(nodes, mx, my, yaw) -> None:
    cfg = RplidarConfig(mount_x=mx, mount_y=my, mount_yaw=yaw, min_range=0.0, max_range=20.0)
    pts = driver_scan([a for a, _ in nodes], [d for _, d in nodes], cfg)
    q = scanq.quantise(pts, [scanq.rplidar(mx, my, yaw)])
    assert q is not None
    spec, blob = q
    assert len(blob) == scanq.blob_size(spec, len(pts)) <= 6 * len(pts)  # vs 16 B a point
    assert scanq.dequantise(spec, len(pts), blob).tobytes() == pts.tobytes()


def _one_tick() -> tuple[TickInputs, TickRecord]:
    policy = Policy.from_config(load_robot_config(ROOT / "configs" / "study_a.yaml"))
    x = TickInputs(
        now=0.0,
        state=TickState.initial(policy),
        motor_connected=True,
        odometry=Odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        estop=False,
        q=FollowerQ(1.0, False, 0.01),
        detection=Detection(0.0, 1.2, 0.0),
    )
    return x, decide(policy, x)


_X, _R = _one_tick()


def _points(t: Tick) -> np.ndarray:
    assert t.inputs.scan is not None
    return t.inputs.scan.points


def roundtrip(arrays: list[np.ndarray], formulas: list[scanq.Formula]) -> list[np.ndarray]:
    """Each array as a new scan of its own tick, encoded and decoded by the bulk
    decoder (and the per-tick one, which must agree)."""
    from dataclasses import replace

    enc = Encoder2(formulas)
    payloads = []
    for k, a in enumerate(arrays):
        payloads.append(enc.tick(k, 0.0, replace(_X, now=k * 0.01, scan=Scan(k, a)), _R, k == 0))
        enc.commit()
    ph = _X.state
    bulk = [_points(t) for t in BulkDecoder2().ticks(payloads, ph)]
    dec = Decoder2()
    one = [_points(dec.tick(p, ph)) for p in payloads]
    assert [b.tobytes() for b in bulk] == [o.tobytes() for o in one]
    return bulk


specials = st.sampled_from(
    [math.nan, -math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, -2.2e-308, 1e308]
)
anyfloat = st.one_of(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True), specials)
nan_payload = st.integers(0x7FF0000000000001, 0x7FFFFFFFFFFFFFFF).map(
    lambda b: np.array([b], dtype="<u8").view("<f8")[0]
)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        hnp.arrays(
            np.float64,
            st.tuples(st.integers(0, 40), st.just(2)),
            elements=st.one_of(anyfloat, nan_payload.map(float)),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_any_float_scan_falls_back_and_stays_lossless(arrays) -> None:
    got = roundtrip(arrays, [scanq.rplidar()])
    assert [g.tobytes() for g in got] == [np.ascontiguousarray(a).tobytes() for a in arrays]


@settings(max_examples=60, deadline=None)
@given(codes, st.data())
def test_one_element_off_the_driver_s_codes_falls_back_whole(nodes, data) -> None:
    cfg = RplidarConfig(min_range=0.0, max_range=20.0)
    pts = driver_scan([a for a, _ in nodes], [d for _, d in nodes], cfg)
    bad = pts.copy()
    i = data.draw(st.integers(0, bad.size - 1))
    v = data.draw(st.one_of(specials, st.just(float(np.nextafter(bad.flat[i], np.inf)))))
    bad.flat[i] = v
    if bad.tobytes() != pts.tobytes():
        assert scanq.quantise(bad, [scanq.rplidar()]) is None
    got = roundtrip([pts, bad, pts], [scanq.rplidar()])
    assert [g.tobytes() for g in got] == [pts.tobytes(), bad.tobytes(), pts.tobytes()]


def test_points_this_machine_recomputes_otherwise_are_refused() -> None:
    pts = driver_scan([0, 64, 128], [8000, 8004, 8008], RplidarConfig())
    q = scanq.quantise(pts, [scanq.rplidar()])
    assert q is not None
    spec, blob = q
    spec[3] ^= 1  # as if the recorder's cos gave other bits
    with pytest.raises(ValueError, match="cos/sin"):
        scanq.dequantise(spec, len(pts), blob)


def _rplidar_ticks(n: int) -> tuple[Policy, list]:
    """n ticks of a study_a follower with a 10 Hz scan from the RPLIDAR driver
    (mounted as RPLIDAR_HEADER says) and a noisy detection."""
    policy = Policy.from_config(load_robot_config(ROOT / "configs" / "study_a.yaml"))
    cfg = RplidarConfig(mount_x=0.1, mount_y=-0.02)
    rng = np.random.default_rng(3)
    state, out, scan = TickState.initial(policy), [], None
    for k in range(n):
        t = k * 0.01
        if k % 10 == 0:
            d = 8000 + rng.integers(-40, 40, 360)
            scan = Scan(t, driver_scan(list(range(0, 360 * 64, 64)), d.tolist(), cfg))
        x = TickInputs(
            now=t,
            state=state,
            motor_connected=True,
            odometry=Odometry(t, 0.3 * t, 0.0, 0.001 * k, 0.3, -0.0),
            estop=False,
            q=FollowerQ(0.9 + 0.1 * rng.random(), False, 0.01) if k > 0 else None,
            q_due=k > 0,
            detection=None if 30 <= k < 40 else Detection(t, 1.2 + rng.normal(0, 0.01), 0.02),
            scan=scan,
        )
        rec = decide(policy, x)
        state = rec.state
        out.append((x, rec))
    return policy, out


def test_a_driver_scan_log_replays_bit_for_bit_and_an_old_version_2_log_still_reads(
    tmp_path,
) -> None:
    policy, ticks = _rplidar_ticks(120)
    sizes, segs = {}, {}
    for name, formulas in (("codes", None), ("floats", [])):
        log = TickLog(tmp_path / name, "f1", RPLIDAR_HEADER, threaded=False)
        if formulas is not None:
            log._enc = Encoder2(formulas)  # the version 2 writer before the codec
        for i, (x, r) in enumerate(ticks):
            if 50 <= i < 53:
                log._k += 1  # dropped: the next is a keyframe
                continue
            log.record(x, r)
        log.close()
        sizes[name] = log.stats.bytes
        (path,) = segments_of(tmp_path / name)
        segs[name] = (read_segment(path), read_segment(path, bulk=False))
    assert sizes["codes"] < 0.7 * sizes["floats"]
    want = [x.scan.points.tobytes() for i, (x, _) in enumerate(ticks) if not 50 <= i < 53]
    for bulk, one in segs.values():
        assert [_points(t).tobytes() for t in bulk.ticks] == want
        assert [t.record for t in bulk.ticks] == [t.record for t in one.ticks]
        assert [t.keyframe for t in bulk.ticks] == [t.keyframe for t in one.ticks]
        for seg in (bulk, one):
            rep = replay_segments(policy, "f1", [seg])
            assert rep.identical and rep.ticks == 117, rep.line()


def test_diagnostics_kept_as_a_digest_still_replay_bit_for_bit_and_a_change_shows(
    tmp_path,
) -> None:
    from dataclasses import replace

    policy, ticks = _rplidar_ticks(60)
    changed = dict(ticks[23][1].diag)
    changed["e_d"] = float(np.nextafter(changed["e_d"], np.inf))  # an ulp, on a digest tick
    sizes = {}
    for name, every, tk in (
        ("all", 1, ticks),
        ("digest", 10, ticks),
        (
            "changed",
            10,
            [*ticks[:23], (ticks[23][0], replace(ticks[23][1], diag=changed)), *ticks[24:]],
        ),
    ):
        log = TickLog(tmp_path / name, "f1", RPLIDAR_HEADER, threaded=False, diag_every=every)
        for x, r in tk:
            log.record(x, r)
        log.close()
        sizes[name] = log.stats.bytes
        (path,) = segments_of(tmp_path / name)
        for bulk in (True, False):
            seg = read_segment(path, bulk)
            rep = replay_segments(policy, "f1", [seg])
            if name == "changed":
                assert rep.first is not None and rep.first.tick == 23, rep.line()
                assert rep.first.field.startswith("diag (digest")
                assert rep.first_command is None  # the command and q: still identical
            else:
                assert rep.identical and rep.ticks == 60, rep.line()
                assert rep.series["e_d"] == [r.diag["e_d"] for _, r in ticks]  # the plot's
    assert [t.record["diag"] is None for t in seg.ticks] == [k % 10 != 0 for k in range(60)]
    assert sizes["digest"] < 0.75 * sizes["all"]
