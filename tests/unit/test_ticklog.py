"""The tick log's format: lossless, bounded, readable after a cut (agent/replay/ticklog.py)."""

from __future__ import annotations

import math
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agent.core.config import load_robot_config
from agent.replay.replay import replay_segments, same_bits, ulps
from agent.replay.ticklog import (
    MAGIC,
    TickLog,
    iter_robot_segments,
    read_segment,
    segments_of,
)
from agent.runtime.tick import FollowerQ, Policy, TickInputs, TickRecord, TickState, decide
from drivers.base import Detection, Odometry, Scan

ROOT = Path(__file__).resolve().parents[2]


def _ticks(n: int, f32: bool = False) -> tuple[Policy, list[tuple[TickInputs, TickRecord]]]:
    """n ticks of a study_a follower at 100 Hz from the real decide(): a noisy
    360-beam scan every 10 ticks, a detection lost for ticks 30-39."""
    policy = Policy.from_config(load_robot_config(ROOT / "configs" / "study_a.yaml"))
    rng = np.random.default_rng(1)
    ang = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    state = TickState.initial(policy)
    out, scan = [], None
    for k in range(n):
        t = k * 0.01
        if k % 10 == 0:
            r = 2.0 + rng.normal(0, 0.01, 360)
            pts = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
            scan = Scan(t, pts.astype(np.float32).astype(float) if f32 else pts)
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


def test_inputs_come_back_lossless_and_the_replay_is_bit_for_bit(tmp_path) -> None:
    policy, ticks = _ticks(120)
    log = TickLog(tmp_path, "f1", {}, threaded=False)
    for x, r in ticks:
        log.record(x, r)
    log.close()
    (seg,) = [read_segment(p) for p in segments_of(tmp_path)]
    assert seg.clean and len(seg.ticks) == 120 and seg.header["robot"] == "f1"
    assert seg.ticks[0].keyframe and not any(t.keyframe for t in seg.ticks[1:])
    assert seg.ticks[0].inputs.state == ticks[0][0].state
    for t, (x, _) in zip(seg.ticks, ticks, strict=True):
        got = t.inputs
        assert got.scan is not None and x.scan is not None
        assert got.odometry == x.odometry and got.detection == x.detection and got.q == x.q
        assert same_bits(got.now, x.now) and got.q_due == x.q_due
        assert got.scan.stamp == x.scan.stamp
        assert got.scan.points.dtype == np.float64
        assert got.scan.points.tobytes() == x.scan.points.tobytes()  # float64, bit for bit
    odo = seg.ticks[5].inputs.odometry
    assert odo is not None and math.copysign(1.0, odo.omega) == -1.0  # -0.0 kept
    rep = replay_segments(policy, "f1", [seg])
    assert rep.identical and rep.ticks == 120, rep.line()


def test_float32_exact_scans_are_stored_as_float32(tmp_path) -> None:
    sizes = {}
    for f32 in (False, True):
        _, ticks = _ticks(50, f32=f32)
        log = TickLog(tmp_path / str(f32), "f1", {}, threaded=False)
        for x, r in ticks:
            log.record(x, r)
        log.close()
        (p,) = segments_of(tmp_path / str(f32))
        sizes[f32] = p.stat().st_size
        seg = read_segment(p)
        assert all(
            t.inputs.scan is not None
            and x.scan is not None
            and t.inputs.scan.points.tobytes() == x.scan.points.tobytes()
            for t, (x, _) in zip(seg.ticks, ticks, strict=True)
        )
    assert sizes[True] < 0.7 * sizes[False]


def test_a_ring_keeps_its_bound_across_sessions_and_each_segment_replays(tmp_path) -> None:
    policy, ticks = _ticks(300)
    bound = 60_000
    for _ in range(3):  # three lives of the same robot (restarts)
        log = TickLog(tmp_path, "f1", {}, max_bytes=bound, segments=4, threaded=False)
        for x, r in ticks:
            log.record(x, r)
        log.close()
    files = segments_of(tmp_path)
    total = sum(p.stat().st_size for p in files)
    assert total <= bound + 20_000  # one segment may pass its share by a tick
    assert log.stats.deleted > 0 and len(files) >= 2
    (rid, segs), *_ = list(iter_robot_segments(tmp_path))
    for seg in segs:  # every kept segment starts with a keyframe: replays on its own
        assert seg.ticks[0].keyframe
        rep = replay_segments(policy, rid, [seg])
        assert rep.identical and rep.ticks == len(seg.ticks) > 0, rep.line()


def test_a_gap_writes_a_keyframe_and_the_replay_goes_on(tmp_path) -> None:
    policy, ticks = _ticks(60)
    log = TickLog(tmp_path, "f1", {}, threaded=False)
    for i, (x, r) in enumerate(ticks):
        if 20 <= i < 25:
            log._k += 1  # as a full queue would drop them
            continue
        log.record(x, r)
    log.close()
    (seg,) = [read_segment(p) for p in segments_of(tmp_path)]
    assert [t.k for t in seg.ticks if t.keyframe] == [0, 25]
    rep = replay_segments(policy, "f1", [seg])
    assert rep.identical and rep.ticks == 55, rep.line()


def test_a_cut_file_reads_to_its_last_whole_tick(tmp_path) -> None:
    policy, ticks = _ticks(80)
    log = TickLog(tmp_path, "f1", {}, threaded=False)
    for x, r in ticks:
        log.record(x, r)
    (p,) = segments_of(tmp_path)
    raw = p.read_bytes()  # not closed: no end of the deflate stream, as after SIGKILL
    assert read_segment(p).ticks[-1].k == 79
    # 3 bytes short: only the last sync-flush marker is gone, the last tick is whole
    for cut, most in ((len(raw) - 3, 80), (len(raw) - 40, 79), (len(raw) // 2, 60)):
        p.write_bytes(raw[:cut])
        seg = read_segment(p)
        assert not seg.clean and 0 < len(seg.ticks) <= most
        assert [t.k for t in seg.ticks] == list(range(len(seg.ticks)))
        rep = replay_segments(policy, "f1", [seg])
        assert rep.identical and rep.truncated
    log.close()


def test_a_changed_record_is_reported_with_its_tick_and_size(tmp_path) -> None:
    policy, ticks = _ticks(50)
    log = TickLog(tmp_path, "f1", {}, threaded=False)
    for i, (x, r) in enumerate(ticks):
        if i == 42:
            r = replace(r, u=math.nextafter(r.u, math.inf))
        log.record(x, r)
    log.close()
    rep = replay_segments(policy, "f1", [read_segment(p) for p in segments_of(tmp_path)])
    assert rep.first is not None and rep.first.tick == 42 and rep.first.field == "u"
    assert rep.first.ulps == 1 and rep.differing == 1 and rep.first_material is None
    assert "tick 42" in rep.line() and "1 ulp" in rep.line()


def test_other_files_and_versions_are_refused(tmp_path) -> None:
    bad = tmp_path / "x.ticks"
    bad.write_bytes(b"hello")
    with pytest.raises(ValueError, match="not a tick log"):
        read_segment(bad)
    bad.write_bytes(MAGIC + b"9\n")
    with pytest.raises(ValueError, match="version 9"):
        read_segment(bad)


def test_same_bits_and_ulps() -> None:
    assert same_bits(math.nan, math.nan) and not same_bits(0.0, -0.0)
    assert same_bits({"a": [1.0, None]}, {"a": [1.0, None]}) and not same_bits(1, 1.0)
    assert ulps(1.0, math.nextafter(1.0, 2.0)) == 1 and ulps(-0.0, 0.0) == 0
    assert ulps(-(2.0**-1074), 2.0**-1074) == 2
    assert struct.calcsize("<d") == 8


def test_an_unwritable_recorder_dir_leaves_the_robot_driving_and_check_refuses_it(
    tmp_path, capsys
) -> None:
    from agent.core.schema import ConfigError
    from agent.replay.recorder import NullRecorder, open_recorder
    from agent.runtime.preflight import check_run_files

    blocker = tmp_path / "file"
    blocker.write_text("x")
    cfg = load_robot_config(ROOT / "configs" / "study_a.yaml", [f"recorder.dir={blocker}/ticks"])
    assert isinstance(open_recorder(cfg), NullRecorder)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "recorder off" in err[0] and str(blocker) in err[0]
    with pytest.raises(ConfigError, match=r"recorder\.dir"):
        check_run_files(cfg)


def _write_v1(path: Path, ticks: list[tuple[TickInputs, TickRecord]]) -> int:
    """A version 1 log of ``ticks`` (JSON ticks), as the writer before format 2
    wrote it; returns the bytes its ticks took."""
    import json
    import zlib

    from agent.replay.ticklog import Encoder

    z = zlib.compressobj(6)

    def frame(payload: bytes) -> bytes:
        data = struct.pack("<II", len(payload), zlib.crc32(payload)) + payload
        return z.compress(data) + z.flush(zlib.Z_SYNC_FLUSH)

    head = json.dumps({"robot": "f1", "session": "s", "segment": 0, "wall_start": 0.0}).encode()
    enc = Encoder()
    first = frame(struct.pack("<I", len(head)) + head)  # the stream's order: header first
    body = [frame(enc.tick(k, 0.0, x, r, k == 0)) for k, (x, r) in enumerate(ticks)]
    path.write_bytes(MAGIC + b"1\n" + first + b"".join(body) + z.flush())
    return sum(len(b) for b in body)


def test_a_version_1_log_still_replays_and_version_2_is_smaller(tmp_path) -> None:
    policy, ticks = _ticks(200)
    v1 = tmp_path / "old" / "f1.s.0000.ticks"
    v1.parent.mkdir()
    v1_bytes = _write_v1(v1, ticks)
    rep = replay_segments(policy, "f1", [read_segment(v1)])
    assert rep.identical and rep.ticks == 200, rep.line()
    assert len(rep.series["t"]) == 200
    bare = replay_segments(policy, "f1", [read_segment(v1)], series=False)  # no --plot
    assert bare.identical and bare.ticks == 200 and bare.series == {}
    log = TickLog(tmp_path / "new", "f1", {}, threaded=False)
    for x, r in ticks:
        log.record(x, r)
    log.close()
    (v2,) = segments_of(tmp_path / "new")
    assert v2.read_bytes().startswith(MAGIC + b"2\n")
    seg = read_segment(v2)
    assert [t.record for t in seg.ticks] == [t.record for t in read_segment(v1).ticks]
    assert log.stats.bytes < v1_bytes


def test_decoded_inputs_are_whole_tick_inputs(tmp_path) -> None:
    """The decoder builds TickInputs without its __init__: every field is there
    and equal, so they compare and replace like any other."""
    from dataclasses import fields, replace

    _, ticks = _ticks(12)
    log = TickLog(tmp_path, "f1", {}, threaded=False)
    for x, r in ticks:
        log.record(x, r)
    log.close()
    (seg,) = [read_segment(p) for p in segments_of(tmp_path)]
    for t, (x, _) in zip(seg.ticks, ticks, strict=True):
        got = t.inputs
        assert set(vars(got)) == {f.name for f in fields(TickInputs)}
        assert replace(got, state=x.state, scan=x.scan) == replace(x, scan=x.scan)
