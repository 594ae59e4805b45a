"""Telemetry writes real .rrd files that read back with the right entities and row counts.

Most tests use the bridge's :class:`WorldTelemetry` (the agent's writer plus the
world, poses, cameras and scans); the agent's own writer is tested on its own below."""

from __future__ import annotations

import math
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
import rerun.blueprint as rrb
from hypothesis import given, settings
from hypothesis import strategies as st
from rerun.chunk import RrdReader

from agent.telemetry.read import count_rows, merge_recordings, read_entity_paths, rerun_cli
from agent.telemetry.rrd import (
    QUEUE_ROWS,
    SIM_TIMELINE,
    WALL_TIMELINE,
    Telemetry,
    TelemetryConfig,
    _RateGate,
    _Writer,
)
from sim_bridge.telemetry import WorldTelemetry, default_blueprint

FULL_DIAG = {
    "e_d": 0.1,
    "e_beta": -0.05,
    "rho_lo_d": -0.5,
    "rho_hi_d": 0.6,
    "rho_lo_b": -0.4,
    "rho_hi_b": 0.4,
    "u_d": 0.3,
    "w_d": 0.0,
    "u": 0.29,
    "w": 0.01,
    "q_in": 0.2,
    "q_out": 0.1,
}


def _file_tel(path: Path, rid: str = "run-1", **kw: object) -> WorldTelemetry:
    return WorldTelemetry(TelemetryConfig(sink="file", path=str(path), recording_id=rid, **kw))


def _column(rrd: Path, entity: str, column: str) -> list[object]:
    """All values of one column of one entity's temporal rows; times as int nanoseconds."""
    values: list[object] = []
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        if chunk.entity_path == "/" + entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            col = batch.column(batch.schema.get_field_index(column))
            if pa.types.is_timestamp(col.type) or pa.types.is_duration(col.type):
                col = col.cast(pa.int64())
            values.extend(col.to_pylist())
    return values


def _log_robot(tel: WorldTelemetry, rid: str, t: float, leader: bool) -> None:
    x, y = 1.0 + t, 0.5
    tel.log_robot_pose(rid, t, x, y, 0.1, 0.2, leader)
    sector = np.array([[x, y], [x + 2, y - 1], [x + 2, y + 1]])
    tel.log_camera(rid, t, sector, np.array([[x, y], [x + 1, y]]))
    angles = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    tel.log_scan(rid, t, np.c_[x + np.cos(angles), y + np.sin(angles)])
    tel.log_follower(rid, t, FULL_DIAG)


def test_two_writers_share_one_recording_and_merge(tmp_path: Path) -> None:
    a_path, b_path = tmp_path / "r1.rrd", tmp_path / "r2.rrd"
    bp = default_blueprint(["r1", "r2"], ["r2"])
    a = WorldTelemetry(
        TelemetryConfig(sink="file", path=str(a_path), recording_id="shared"), blueprint=bp
    )
    b = _file_tel(b_path, "shared")
    a.log_world(
        segments=np.array([[[0, 0], [5, 0]], [[5, 0], [5, 5]]]),
        discs=np.array([[2.0, 2.0, 0.3]]),
        polygons=[np.array([[1, 3], [2, 3], [1.5, 4]])],
    )
    for k in range(5):
        _log_robot(a, "r1", 0.1 * k, True)
        _log_robot(b, "r2", 0.1 * k, False)
    a.log_event("r1", 0.2, "leader reached waypoint", "INFO")
    b.log_event("r2", 0.3, "envelope exit: e_d above rho_hi_d")
    a.close()
    b.close()
    assert a.stats["errors"] == 0 and b.stats["errors"] == 0

    per_robot = {
        "world/robots/{r}",
        "world/robots/{r}/fov",
        "world/robots/{r}/los",
        "world/robots/{r}/scan",
        "events/{r}",
        "plots/{r}/distance/e_d",
        "plots/{r}/distance/rho_lo_d",
        "plots/{r}/distance/rho_hi_d",
        "plots/{r}/bearing/e_beta",
        "plots/{r}/bearing/rho_lo_b",
        "plots/{r}/bearing/rho_hi_b",
        "plots/{r}/velocity/u_d",
        "plots/{r}/velocity/u",
        "plots/{r}/velocity/w_d",
        "plots/{r}/velocity/w",
        "plots/{r}/q/q_in",
        "plots/{r}/q/q_out",
    }
    paths_a, paths_b = read_entity_paths(a_path), read_entity_paths(b_path)
    assert {p.format(r="r1") for p in per_robot} <= paths_a
    assert {p.format(r="r2") for p in per_robot} <= paths_b
    assert {
        "world/obstacles/segments",
        "world/obstacles/discs",
        "world/obstacles/polygons",
    } <= paths_a
    assert not any("r2" in p for p in paths_a) and not any("r1" in p for p in paths_b)

    for path in (a_path, b_path):
        (entry,) = RrdReader(str(path)).recordings()
        assert (entry.application_id, entry.recording_id) == ("platoon", "shared")
    assert len(RrdReader(str(a_path)).blueprints()) == 1

    merged = tmp_path / "merged.rrd"
    subprocess.run(
        [*rerun_cli(), "rrd", "merge", str(a_path), str(b_path), "-o", str(merged)],
        check=True,
        capture_output=True,
        timeout=60,
    )
    compact = merge_recordings([a_path, b_path], tmp_path / "run.rrd")
    for path in (merged, compact):
        (entry,) = RrdReader(str(path)).recordings()
        assert entry.recording_id == "shared"
        assert paths_a | paths_b <= read_entity_paths(path)
        assert count_rows(path, "plots/r2/distance/e_d") == 5
        assert count_rows(path, "world/robots/r1") == 5


_SOFTWARE_VULKAN = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")


@pytest.mark.slow
@pytest.mark.skipif(
    not _SOFTWARE_VULKAN.exists(), reason="headless viewer needs a Vulkan driver (lavapipe)"
)
def test_viewer_opens_two_files_as_one_recording(tmp_path: Path) -> None:
    """What ``rerun a.rrd b.rrd`` does: the viewer pools both files by recording id."""
    from rerun.experimental import ViewerClient

    paths = []
    for rid in ("r1", "r2"):
        path = tmp_path / f"{rid}.rrd"
        tel = _file_tel(path, "one-run")
        _log_robot(tel, rid, 0.0, rid == "r1")
        tel.close()
        paths.append(str(path))
    viewer = ViewerClient.spawn(
        headless=True, port=_free_port(), hide_welcome_screen=True, detach_process=False
    )
    try:
        viewer.open(paths)
        state = viewer.get_state()
        (recording,) = state.recordings
        assert recording.store_id.endswith(":one-run")
        schema = viewer.get_recording_schema(recording.store_id, paths_only=True)
        entities = {e.entity_path for e in schema.entities}
        assert {"/world/robots/r1/scan", "/world/robots/r2/scan"} <= entities
    finally:
        viewer.quit()


def test_rate_limit_keeps_ten_hz_of_a_hundred_hz_loop(tmp_path: Path) -> None:
    path = tmp_path / "rate.rrd"
    tel = _file_tel(path, rate_hz=10.0, scan_rate_hz=2.0)
    for k in range(1000):  # 10 s of sim time at 100 Hz
        _log_robot(tel, "f1", k * 0.01, False)
    tel.close()
    assert count_rows(path, "plots/f1/distance/e_d") == pytest.approx(100, abs=2)
    assert count_rows(path, "world/robots/f1") == pytest.approx(100, abs=2)
    assert count_rows(path, "world/robots/f1/fov") == pytest.approx(100, abs=2)
    assert count_rows(path, "world/robots/f1/scan") == pytest.approx(20, abs=1)
    times = sorted(_column(path, "plots/f1/distance/e_d", SIM_TIMELINE))
    gaps = np.diff(times) * 1e-9
    assert gaps.min() == pytest.approx(0.1, abs=0.011)
    assert tel.stats["rate_limited"] > 3000


def test_rate_gate_restarts_when_time_goes_back() -> None:
    gate = _RateGate(10.0)
    assert gate.admit(("r", "pose"), 5.0)
    assert not gate.admit(("r", "pose"), 5.05)
    assert gate.admit(("r", "pose"), 0.0)  # sim restarted
    assert gate.admit(("r", "other"), 0.01)  # families are independent


@settings(max_examples=60, deadline=None)
@given(
    gaps=st.lists(st.floats(min_value=1e-4, max_value=0.5), min_size=1, max_size=300),
    rate=st.floats(min_value=0.5, max_value=50.0),
)
def test_rate_gate_never_exceeds_its_rate(gaps: list[float], rate: float) -> None:
    gate = _RateGate(rate)
    times = np.concatenate([[0.0], np.cumsum(gaps)])
    admitted = [t for t in times if gate.admit(("r", "x"), float(t))]
    assert admitted[0] == 0.0
    assert len(admitted) <= (admitted[-1] - admitted[0]) * rate + 1 + 1e-6
    # no sample is ever delayed past one period plus one input gap
    assert times[-1] - admitted[-1] <= 1.0 / rate + max(gaps) + 1e-9


def test_slower_input_is_not_thinned() -> None:
    gate = _RateGate(10.0)
    assert all(gate.admit(("r", "x"), 0.2 * k) for k in range(50))


def test_events_are_never_rate_limited(tmp_path: Path) -> None:
    path = tmp_path / "events.rrd"
    tel = _file_tel(path, rate_hz=1.0)
    for k in range(50):
        assert tel.log_event("f2", k * 0.001, f"stall {k}", "ERROR")
    tel.close()
    assert count_rows(path, "events/f2") == 50
    levels = _column(path, "events/f2", "TextLog:level")
    assert {lv for row in levels for lv in row} == {"ERROR"}


def test_scan_drops_non_finite_points_and_decimates(tmp_path: Path) -> None:
    path = tmp_path / "scan.rrd"
    tel = _file_tel(path, max_scan_points=100)
    pts = np.c_[np.arange(10.0), np.zeros(10)]
    pts[3] = [np.nan, 1.0]
    pts[7] = [np.inf, 0.0]
    tel.log_scan("f1", 0.0, pts)
    tel.log_scan("f1", 1.0, np.random.default_rng(1).normal(size=(1000, 2)))
    tel.close()
    sizes = [len(p) for p in _column(path, "world/robots/f1/scan", "Points2D:positions")]
    assert sizes == [8, 100]


def test_disabled_writes_nothing_and_never_raises(tmp_path: Path) -> None:
    for cfg in (
        TelemetryConfig(enabled=False, sink="file", path=str(tmp_path / "off.rrd")),
        TelemetryConfig(sink="none", path=str(tmp_path / "none.rrd")),
    ):
        tel = WorldTelemetry(cfg)
        assert not tel.active
        assert tel.log_world(np.zeros((1, 2, 2)), np.zeros((0, 3)), []) is False
        _log_robot(tel, "f1", 0.0, False)
        assert tel.log_event("f1", 0.0, "e-stop") is False
        assert tel.flush() is False
        tel.close()
        tel.close()
        assert tel.stats["rows"] == 0 and tel.stats["errors"] == 0
    assert list(tmp_path.iterdir()) == []


def test_nan_and_garbage_never_raise(tmp_path: Path) -> None:
    path = tmp_path / "nan.rrd"
    tel = _file_tel(path)
    nan = math.nan
    assert tel.log_robot_pose("f1", 0.0, nan, 0.0, 0.0, 0.2) is False
    assert tel.log_robot_pose("f1", nan, 0.0, 0.0, 0.0, 0.2) is False
    assert tel.log_follower("f1", 0.0, {"e_d": nan, "rho_hi_d": math.inf, "u": "x"}) is True
    assert tel.log_camera("f1", 0.0, np.full((4, 2), nan), None) is True
    assert tel.log_scan("f1", 0.0, np.full((5, 2), nan)) is True
    assert tel.log_event("f1", nan, "lost predecessor") is True
    assert tel.log_scan("f1", 5.0, [1.0, 2.0, 3.0]) is False  # not (N, 2): caught, counted
    assert tel.stats["errors"] == 1 and "log_scan" in tel.last_error
    tel.close()
    tel.close()  # idempotent
    assert tel.log_event("f1", 1.0, "after close") is False
    values = _column(path, "plots/f1/distance/e_d", "Scalars:scalars")
    assert len(values) == 1 and math.isnan(values[0][0])
    assert count_rows(path, "plots/f1/velocity/u") == 0
    assert count_rows(path, "world/robots/f1") == 0
    assert count_rows(path, "events/f1") == 1


def test_wall_clock_uses_a_timestamp_timeline(tmp_path: Path) -> None:
    path = tmp_path / "wall.rrd"
    tel = _file_tel(path, clock="wall")
    tel.log_follower("r7", 12.5, {"e_d": 0.0})
    tel.close()
    (stamp,) = _column(path, "plots/r7/distance/e_d", WALL_TIMELINE)
    assert abs(stamp * 1e-9 - (time.time() - time.monotonic() + 12.5)) < 5.0
    assert SIM_TIMELINE not in {
        name for c in RrdReader(str(path)).stream().to_chunks() for name in c.timeline_names
    }


def test_batch_columns_are_rate_limited_too(tmp_path: Path) -> None:
    path = tmp_path / "batch.rrd"
    tel = _file_tel(path, rate_hz=5.0)
    t = np.arange(0, 10, 0.01)
    assert tel.log_follower_batch("f3", t, {"e_d": np.sin(t), "rho_hi_d": np.ones_like(t)})
    tel.close()
    assert count_rows(path, "plots/f3/distance/e_d") == pytest.approx(50, abs=1)
    assert count_rows(path, "plots/f3/distance/rho_hi_d") == pytest.approx(50, abs=1)


def test_writer_drops_rows_instead_of_blocking_the_caller(tmp_path: Path) -> None:
    release = threading.Event()
    errors: list[str] = []
    rec = rr.RecordingStream("platoon", recording_id="writer-test")
    rec.set_sinks(rr.FileSink(str(tmp_path / "w.rrd")))
    writer = _Writer(rec, lambda where, exc: errors.append(where))
    started, finished = threading.Event(), threading.Event()

    def stuck(rec: rr.RecordingStream) -> None:  # the SDK "blocks" here
        started.set()
        release.wait(30)
        finished.set()

    assert writer.submit(stuck)
    assert started.wait(10)  # the writer thread holds it: the queue is empty again
    accepted = [writer.submit(lambda rec: None) for _ in range(QUEUE_ROWS + 10)]
    # every submit returned while the SDK was still stuck (no stopwatch: whatever
    # the load, a submit that waited for the writer could not return before it)
    assert not finished.is_set()
    assert accepted.count(False) == 10 and all(accepted[:QUEUE_ROWS])
    assert writer.stop(0.05) is False  # full and stuck: stop gives up, never hangs
    release.set()
    assert writer.stop(5.0) is True
    assert errors == []


def test_close_gives_up_on_a_stuck_writer(tmp_path: Path) -> None:
    tel = _file_tel(tmp_path / "stuck.rrd")
    release, finished = threading.Event(), threading.Event()
    assert tel._rec is not None

    def stuck(rec: object) -> None:
        release.wait(30)
        finished.set()

    tel._rec.submit(stuck)
    tel.close(timeout_s=0.2)
    assert not finished.is_set()  # close returned while the writer was still stuck
    assert tel.stats["errors"] == 1 and "stuck" in tel.last_error
    assert tel.log_event("f1", 0.0, "after close") is False
    release.set()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_serve_sink_never_blocks_without_a_viewer(tmp_path: Path) -> None:
    path = tmp_path / "served.rrd"
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    tel = WorldTelemetry(
        TelemetryConfig(
            sink="serve", url=url, path=str(path), memory_limit="8MB", scan_rate_hz=1000.0
        )
    )
    pts = np.random.default_rng(2).normal(size=(360, 2))
    start = time.monotonic()
    for k in range(3000):  # ~8.6 MB of scans, more than the server keeps
        tel.log_scan("f1", k * 0.001, pts)
    assert time.monotonic() - start < 10.0
    tel.close()
    assert tel.stats["errors"] == 0
    assert count_rows(path, "world/robots/f1/scan") == tel.stats["rows"] - 1  # minus style row


def test_blueprint_is_built_and_checks_followers() -> None:
    bp = default_blueprint(["leader", "f1", "f2"], ["f1", "f2"])
    assert isinstance(bp, rrb.Blueprint)
    assert isinstance(default_blueprint(["leader"], []), rrb.Blueprint)
    with pytest.raises(ValueError, match="follower_ids"):
        default_blueprint(["leader"], ["ghost"])


@pytest.mark.parametrize(
    ("fields", "field"),
    [
        ({"sink": "file", "path": ""}, "path"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"scan_rate_hz": math.nan}, "scan_rate_hz"),
        ({"sink": "grpc", "url": "http://127.0.0.1:9876"}, "url"),
        ({"memory_limit": "lots"}, "memory_limit"),
        ({"application_id": " "}, "application_id"),
        ({"max_scan_points": 0}, "max_scan_points"),
        ({"sink": "udp"}, "sink"),
        ({"sink": "serve", "url": "rerun+http://0.0.0.0/proxy"}, "url"),
    ],
)
def test_config_errors_name_the_field(fields: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}:"):
        TelemetryConfig(**fields).validate()  # type: ignore[arg-type]


def test_default_config_is_valid() -> None:
    TelemetryConfig().validate()
    TelemetryConfig(sink="grpc").validate()
    TelemetryConfig(sink="serve", url="rerun+http://0.0.0.0:9876/proxy").validate()


def test_agent_writer_logs_series_and_events_only(tmp_path: Path) -> None:
    """The agent's Telemetry: its two calls, read back from a real file; the
    world calls are the bridge's, and the agent module does not load them."""
    import sys

    path = tmp_path / "f1.rrd"
    tel = Telemetry(TelemetryConfig(sink="file", path=str(path), recording_id="run"))
    assert not hasattr(tel, "log_world") and not hasattr(tel, "log_scan")
    for k in range(20):
        assert tel.log_follower("f1", 0.1 * k, FULL_DIAG) is True
    tel.log_event("f1", 0.5, "lost predecessor")
    tel.close()
    assert tel.stats["errors"] == 0
    paths = read_entity_paths(path)
    assert "plots/f1/distance/e_d" in paths and "events/f1" in paths
    assert not any(p.startswith("world/robots") for p in paths)
    assert count_rows(path, "plots/f1/q/q_out") == 20 and count_rows(path, "events/f1") == 1
    code = (
        "import sys, agent.telemetry.rrd; "
        "bad = [m for m in sys.modules if m.split('.')[0] == 'sim_bridge' "
        "or m == 'agent.telemetry.read']; sys.exit(bool(bad))"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
