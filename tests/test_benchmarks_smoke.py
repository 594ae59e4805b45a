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

ROOT = Path(__file__).resolve().parents[1]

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
    assert names == ["apc_step.m1", "apc_step.m1000", "sip.parse"]
    for r in doc["results"]:
        _check_result(r)
    by = {r["name"]: r for r in doc["results"]}
    m1 = by["apc_step.m1"]
    # Paired cases report the median of per-sample ratios, with the baseline
    # repeated per sample to last about as long as one sample of the code.
    assert isinstance(m1["extra"]["baseline_calls_per_sample"], int)
    assert m1["extra"]["baseline_calls_per_sample"] >= 1
    assert m1["target"] == {"op": "<", "value": 50.0, "unit": "us", "stat": "median"}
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
