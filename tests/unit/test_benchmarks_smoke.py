"""Smoke test of the benchmark runner: it runs, and its JSON has the promised shape.

Not a timing test: nothing here looks at how fast anything is. The numbers are
checked only for internal consistency (ratio = median / baseline, the target
verdict agrees with the number it was judged on).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import run as bench
from benchmarks.cases.common import Baseline, Ctx, Result, Target, make_result

ROOT = Path(__file__).resolve().parents[2]

RESULT_KEYS = {
    "name": str,
    "title": str,
    "unit": str,
    "median": float,
    "n": int,
    "baseline": dict,
    "ratio": float,
    "ratio_meaning": str,
    "extra": dict,
    "case": str,
}


def _check_result(r: dict) -> None:
    for key, typ in RESULT_KEYS.items():
        assert isinstance(r[key], typ), (r["name"], key, r[key])
    for key in ("p90", "p99", "target", "target_text", "meets_target", "target_stat_value"):
        assert key in r
    assert r["n"] >= 1
    assert math.isfinite(r["median"]) and r["median"] > 0
    b = r["baseline"]
    assert {"name", "description", "median", "unit"} <= set(b)
    assert isinstance(b["name"], str) and b["name"]
    assert math.isfinite(b["median"]) and b["median"] > 0
    assert math.isfinite(r["ratio"]) and r["ratio"] > 0
    if r["p90"] is not None:
        assert r["p90"] >= r["median"]
    if r["p99"] is not None:
        assert r["p99"] >= r["p90"]
    if r["target"] is not None:
        t = r["target"]
        assert t["op"] in ("<", "<=", ">", ">=")
        assert isinstance(r["meets_target"], bool)
        v = r["target_stat_value"]
        expect = {"<": v < t["value"], "<=": v <= t["value"], ">": v > t["value"]}.get(
            t["op"], v >= t["value"]
        )
        assert r["meets_target"] == expect
    else:
        assert r["meets_target"] is None


def test_quick_run_writes_schema(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, "benchmarks/run.py", "--quick", "--only", "apc,sip", "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    doc = json.loads(out.read_text())
    assert doc["schema"] == bench.SCHEMA
    assert doc["quick"] is True
    assert doc["cases_run"] == ["apc", "sip"]
    assert doc["errors"] == []
    assert isinstance(doc["machine"]["cpu_count"], int)
    for key in ("loadavg_start", "loadavg_end"):
        assert len(doc[key]) == 3 and all(isinstance(v, float | int) for v in doc[key])
    assert [c["case"] for c in doc["case_runs"]] == ["apc", "sip"]
    names = [r["name"] for r in doc["results"]]
    assert names == ["apc_step.m1.scalar", "apc_step.m1", "apc_step.m1000", "sip.parse"]
    for r in doc["results"]:
        _check_result(r)
    by = {r["name"]: r for r in doc["results"]}
    m1 = by["apc_step.m1.scalar"]
    # Paired cases report the median of per-sample ratios, with the baseline
    # repeated per sample to last about as long as one sample of the code.
    assert isinstance(m1["extra"]["baseline_calls_per_sample"], int)
    assert m1["extra"]["baseline_calls_per_sample"] >= 1
    # The < 50 us target is the on-board (scalar) tick's; the array row has none.
    assert m1["target"] == {"op": "<", "value": 50.0, "unit": "us", "stat": "median"}
    assert m1["extra"]["namespace"] == "SCALAR"
    assert by["apc_step.m1"]["target"] is None
    assert by["apc_step.m1"]["extra"]["namespace"] == "NUMPY"
    assert by["apc_step.m1000"]["extra"]["followers"] == 1000
    sip = by["sip.parse"]["extra"]
    assert sip["device_ratio"] == pytest.approx(sip["packets_per_s"] / 10.0)
    # The table names every result.
    for n in names:
        assert n in proc.stdout


def test_unknown_case_is_an_argument_error(tmp_path: Path) -> None:
    out = tmp_path / "x.json"
    assert bench.main(["--only", "no_such_case", "--json", str(out)]) == 2
    assert not out.exists()


def _ok_case(ctx: Ctx) -> list[Result]:
    base = Baseline("unit", "a fixed number", 2.0, "us")
    return [make_result("ok.one", "ok", "us", [1.0, 3.0, 5.0], base, "x", Target("<", 4, "us"))]


def _broken_case(ctx: Ctx) -> list[Result]:
    raise RuntimeError("deliberately broken")


def test_a_failing_case_is_recorded_and_the_rest_still_run(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    cases = {"broken": _broken_case, "ok": _ok_case}
    assert bench.main(["--json", str(out)], cases=cases) == 1
    doc = json.loads(out.read_text())
    assert [e["case"] for e in doc["errors"]] == ["broken"]
    assert "deliberately broken" in doc["errors"][0]["error"]
    (r,) = doc["results"]
    _check_result(r)
    # Unpaired: the ratio is median over the baseline's median.
    assert r["median"] == 3.0 and r["ratio"] == 1.5 and r["meets_target"] is True
    assert r["p90"] is None and r["p99"] is None  # too few samples for tail percentiles


def test_target_verdicts() -> None:
    assert Target("<", 5, "ms").met(4.9) is True
    assert Target("<", 5, "ms").met(5.0) is False
    assert Target(">=", 50, "x").met(50.0) is True
    assert Target("<=", 1.1, "").met(float("nan")) is None
    with pytest.raises(ValueError):
        Target("==", 1, "")


def test_quick_without_only_leaves_the_runtime_cases_out(tmp_path: Path) -> None:
    ran: list[str] = []

    def case(name: str):
        def fn(ctx: Ctx) -> list[Result]:
            ran.append(name)
            return _ok_case(ctx)

        return fn

    cases = {"ok": case("ok"), "runtime_slow": case("runtime_slow")}
    assert bench.main(["--quick", "--json", str(tmp_path / "a.json")], cases=cases) == 0
    assert ran == ["ok"]
    assert json.loads((tmp_path / "a.json").read_text())["cases_run"] == ["ok"]
    ran.clear()
    args = ["--quick", "--only", "runtime_slow", "--json", str(tmp_path / "b.json")]
    assert bench.main(args, cases=cases) == 0
    assert ran == ["runtime_slow"]
    assert set(bench.CASES) >= {
        "runtime_q_latency",
        "runtime_tick",
        "runtime_lockstep",
        "runtime_memory",
    }


def test_procwatch_reads_this_process() -> None:
    import os

    from benchmarks.cases import procwatch

    pid = os.getpid()
    hwm = procwatch.status_kb(pid, "VmHWM")
    assert hwm is not None and hwm >= procwatch.status_kb(pid, "VmRSS") > 0
    threads = procwatch.thread_cpu(pid)
    assert pid in threads and threads[pid][1] >= 0  # the main thread's tid is the pid
    w = procwatch.Watcher({"me": pid})
    a = w.snapshot()
    sum(i * i for i in range(200_000))  # burn a little CPU between the snapshots
    b = w.snapshot()
    win = procwatch.cpu_between(a, b)
    assert win["wall_s"] > 0 and win["per_process_s"]["me"] >= 0
    # busy time comes in 10 ms jiffies, capacity is wall time x cores: allow a jiffy a core
    jiffies = 0.01 * (os.cpu_count() or 1)
    assert win["machine_capacity_s"] + jiffies >= win["machine_busy_s"] >= 0
    assert sum(win["per_thread_group_s"]["me"].values()) == pytest.approx(
        win["per_process_s"]["me"]
    )
    assert w.hwm_kb["me"] >= hwm
    assert procwatch.status_kb(2**22 + 12345, "VmHWM") is None  # no such pid
    assert procwatch.thread_group("rx-12") == "rx" and procwatch.thread_group("python") == "python"


def test_q_between_two_processes_delivers_both_paths() -> None:
    from agent.link.wire import QMsg

    """The cross-process q benchmark's machinery (two real processes, one Zenoh
    session each, loopback): every message is accounted for and matched to its
    round. Arrival counts and shape only, never speed."""
    from benchmarks.cases.runtime import measure_q_two_processes

    m = measure_q_two_processes(rounds=2, n=20, period=0.002)
    assert m["payload_bytes"] == len(QMsg("foll", 1, 0.0, 0.5).encode())  # a q of a 4-char id
    assert [r["round"] for r in m["rounds"]] == [0, 1]
    for r in m["rounds"]:
        # The harness, not the delivery rate, is under test here: both paths publish
        # with Zenoh's DROP congestion control, which sheds puts on a loaded machine
        # (docs/benchmarks.md "Figures behind the tests' bounds"; a put right after
        # matching may be lost too). Most must arrive, none twice.
        assert 10 <= r["q_received"] <= 20 and 10 <= r["ping_received"] <= 20
        assert 0 < r["q_p50_us"] <= r["q_p99_us"] and 0 < r["ping_p50_us"] <= r["ping_p99_us"]


def test_lockstep_column_scenario_loads(tmp_path: Path) -> None:
    from benchmarks.cases.runtime import ROBOT_CONFIG, column_scenario
    from sim_bridge.scenario import load_scenario

    ls = load_scenario(column_scenario(4, tmp_path, 3.0))
    assert ls.ids == ["r0", "r1", "r2", "r3"]
    assert ls.scenario.duration == 3.0
    assert (tmp_path / "column_4.yaml").read_text().count(str(ROBOT_CONFIG)) == 1


def test_step_profile_splits_cpu_per_step() -> None:
    from benchmarks.cases.runtime import SimRun, step_profile

    window = {
        "wall_s": 1.0,
        "per_process_s": {"sim": 0.01, "bridge": 0.5, "r0": 0.3, "r1": 0.2},
        "per_thread_group_s": {
            "sim": {"python": 0.01},
            "bridge": {"python": 0.35, "rx": 0.15},
            "r0": {"python": 0.2, "tx": 0.1},
            "r1": {"python": 0.2},
        },
        "machine_busy_s": 1.8,
        "machine_capacity_s": 2.0,
    }
    run = SimRun([], {}, {}, {}, window, 1.0, 1.0, [], [])
    prof = step_profile(run, dt=0.01)  # 1 s of sim time = 100 steps
    assert prof["window_steps"] == 100
    assert prof["wall_ms_per_step"] == pytest.approx(10.0)
    assert prof["bridge_cpu_ms_per_step"] == pytest.approx(5.0)
    assert prof["agents_cpu_ms_per_step"] == pytest.approx(5.0)
    assert prof["agent_cpu_ms_per_step_max"] == pytest.approx(3.0)
    assert prof["ours_cpu_ms_per_step"] == pytest.approx(10.1)
    assert prof["others_cpu_ms_per_step"] == pytest.approx(7.9)
    assert prof["thread_groups_ms_per_step"]["agent:python"] == pytest.approx(4.0)
    assert next(iter(prof["thread_groups_ms_per_step"])) == "agent:python"  # largest first
    assert step_profile(SimRun([], {}, {}, {}, None, None, 1.0, [], []), 0.01) is None


def test_soak_fault_schedule_and_memory_report() -> None:
    """The soak's pure parts: a seeded schedule of valid specs inside the run,
    only of the kinds the simulator knows; the memory slope of a known line."""
    from benchmarks import soak
    from sim_bridge.faults.spec import KINDS, parse_fault_spec

    a = soak.random_faults(["f1", "f2"], 600.0, 40.0, 3, KINDS)
    assert a == soak.random_faults(["f1", "f2"], 600.0, 40.0, 3, KINDS) and len(a) >= 10
    for spec in a:
        f = parse_fault_spec(spec)
        assert f.kind in KINDS and f.robot in ("f1", "f2") and 20.0 <= f.start < f.end <= 570.0
    only = soak.random_faults(["f1"], 600.0, 40.0, 3, ("agent_freeze",))
    assert {parse_fault_spec(s).kind for s in only} == {"agent_freeze"}
    # 100 MB rising 36 MB/h, sampled every 10 s for an hour, CPU 0.25 s per s
    series = [soak.ProcSample(10.0 * i, 100.0 + 0.1 * i, 2.5 * i) for i in range(361)]
    m = soak.memory_report(series, warmup=0.2)
    assert m["slope_mb_per_h"] == pytest.approx(36.0, rel=1e-6)
    assert m["growth_mb"] == pytest.approx(36.0 * 0.8, abs=0.2)
    assert m["cpu_share"] == pytest.approx(0.25) and m["samples"] == 361
