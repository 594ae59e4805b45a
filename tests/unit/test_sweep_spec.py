"""platoon-sweep's inputs and files, without running a simulation: axes, seeds, sweep
files and run ids; wrong input as one line and exit 2; the random courses' guaranteed
route; results.csv replaced atomically."""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.schema import load_dataclass
from sim_bridge.sweep import cli
from sim_bridge.sweep.courses import WALL, course_scenario, route_of
from sim_bridge.sweep.results import read_rows, write_results
from sim_bridge.sweep.spec import (
    build_sweep,
    parse_fault_axis,
    parse_grid,
    parse_random,
    parse_seeds,
    parse_variant,
    sweep_from_file,
)
from sim_bridge.world.world import World, WorldConfig


def test_grid_lists_ranges_and_yaml_values() -> None:
    assert parse_grid("controller.k_d=0.5,1,2").values == (0.5, 1, 2)
    assert parse_grid("controller.rho_inf_d=0.05:0.2:4").values == (0.05, 0.1, 0.15, 0.2)
    assert parse_grid("controller.q_reading=guarded,printed").values == ("guarded", "printed")
    assert parse_grid("a.b=3:3:1").values == (3.0,)
    assert parse_random("controller.k_d=0.5:2") == ("controller.k_d", 0.5, 2.0)
    assert parse_variant("lit:controller.q_reading=printed;controller.obstacle_sign=printed") == (
        "lit",
        ("controller.q_reading=printed", "controller.obstacle_sign=printed"),
    )
    assert parse_variant("default:") == ("default", ())


def test_seeds_ranges_and_lists() -> None:
    assert parse_seeds("0-9") == list(range(10))
    assert parse_seeds("1,4,7") == [1, 4, 7]
    assert parse_seeds("0-2,10") == [0, 1, 2, 10]


def test_runs_are_the_product_in_a_fixed_order_with_stable_distinct_ids() -> None:
    args: tuple[Any, ...] = (
        ["short"],
        [],
        ["controller.k_d=0.5,1"],
        [],
        None,
        None,
        "0-2",
        ["duration=5"],
        [],
    )
    a, b = build_sweep(*args).runs(), build_sweep(*args).runs()
    assert len(a) == 6
    assert [r.run_id for r in a] == [r.run_id for r in b]  # stable (not Python's salted hash)
    assert len({r.run_id for r in a}) == 6
    assert [(dict(r.values)["controller.k_d"], r.seed) for r in a[:3]] == [
        (0.5, 0),
        (0.5, 1),
        (0.5, 2),
    ]
    assert a[0].overrides() == ["duration=5", "controller.k_d=0.5"]
    other = build_sweep(
        ["short"], [], ["controller.k_d=0.5,1"], [], None, None, "0-2", ["duration=6"], []
    )
    assert not {r.run_id for r in a} & {r.run_id for r in other.runs()}  # a changed --set: new runs


# ids written by the sweep code before the fault axis existed (the old study's
# results.csv, /work/wt/sweep/runs_study, and HEAD's spec.py): a sweep that does not
# use the axis must keep them, or its results.csv would no longer resume
LITERAL = (
    "literal:controller.q_reading=printed;controller.obstacle_sign=printed;"
    "controller.start_envelope=printed"
)
OLD_IDS: list[tuple[tuple[Any, ...], list[str]]] = [
    (
        ([], ["discs,density=0,first=0"], [], [], None, None, None, [], [], ["default:", LITERAL]),
        ["e1eefaa6cd55", "278dafc135eb"],
    ),
    (
        (
            [],
            ["discs,density=0.05,robots=3,duration=120,first=0"],
            [],
            [],
            None,
            None,
            None,
            [],
            [],
            ["default:", LITERAL],
        ),
        ["aa0e0286bb9c", "8f51b471f866"],
    ),
    (
        (
            ["short"],
            [],
            ["controller.k_d=0.5,1"],
            [],
            None,
            None,
            "0-1",
            ["duration=5"],
            ["kind=q_drop,robot=f2,start=1,p=0.5"],
            ["default:", "literal:controller.q_reading=printed"],
        ),
        [
            "edaf0a8077f1",
            "e028f3482bd1",
            "529af9695ebf",
            "8a87544eda56",
            "2476ae643144",
            "554ad183cb58",
            "89e2f7cb1187",
            "eb0a9d079bb8",
        ],
    ),
]


@pytest.mark.parametrize(("args", "ids"), OLD_IDS, ids=["density", "length", "short+fault"])
def test_sweeps_without_a_fault_axis_keep_their_run_ids(
    args: tuple[Any, ...], ids: list[str]
) -> None:
    assert [r.run_id for r in build_sweep(*args).runs()] == ids


def test_a_fault_axis_is_one_named_column_with_its_faults_added_to_the_sweeps() -> None:
    assert parse_fault_axis("none:") == ("none", ())
    assert parse_fault_axis(
        "two:kind=q_drop,robot=f2,start=1,p=0.5; kind=q_cut,robot=f1,start=2"
    ) == (
        "two",
        ("kind=q_drop,robot=f2,start=1,p=0.5", "kind=q_cut,robot=f1,start=2"),
    )
    fixed = "kind=lidar_noise,robot=f1,start=0,sigma=0.01"
    sw = build_sweep(
        ["short"],
        [],
        ["controller.k_d=0.5,1"],
        [],
        None,
        None,
        "0",
        [],
        [fixed],
        ["default:"],
        ["none:", "cut:kind=q_cut,robot=f2,start=1"],
    )
    runs = sw.runs()
    assert sw.swept_paths() == ["variant", "faults", "controller.k_d"]
    assert [(dict(r.values)["faults"], r.faults) for r in runs] == [
        ("none", (fixed,)),
        ("none", (fixed,)),
        ("cut", (fixed, "kind=q_cut,robot=f2,start=1")),
        ("cut", (fixed, "kind=q_cut,robot=f2,start=1")),
    ]
    assert len({r.run_id for r in runs}) == 4
    assert all(o.startswith("controller.k_d=") for r in runs for o in r.overrides())
    # the same axis from a sweep file's faults: mapping
    items = _file_items(
        "scenarios: [short]\ngrid: {controller.k_d: [0.5, 1]}\nseeds: [0]\n"
        "variants: {default: {}}\n"
        "faults: {none: [], cut: ['kind=q_cut,robot=f2,start=1']}\n"
    )
    from_file = build_sweep(
        items["scenarios"],
        [],
        items["grid"],
        [],
        None,
        None,
        items["seeds"],
        [],
        [fixed],
        items["variants"],
        items["fault_axis"],
    ).runs()
    assert [r.run_id for r in from_file] == [r.run_id for r in runs]


def _file_items(text: str) -> dict[str, Any]:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "sweep.yaml"
        f.write_text(text)
        return sweep_from_file(f)


def test_the_progress_line_counts_runs_inside_a_batch_and_ignores_late_reports(
    capsys: pytest.CaptureFixture[str],
) -> None:
    p = cli.Progress(4, quiet=False, batch_of={"a": 0, "b": 0, "c": 1, "d": 1})
    p.run_done(1, 1)
    p.run_done(1, 1)  # a repeat (the ensemble's 5 s report): no new line
    p.add([{"run_id": "a", "passed": "true"}, {"run_id": "b", "passed": "false"}])
    p.run_done(0, 2)  # batch 0's last report arrives after its rows: not counted twice
    p.run_done(1, 2)
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split(" runs")[0] for ln in lines] == [
        "[platoon-sweep] 1/4",
        "[platoon-sweep] 3/4",
        "[platoon-sweep] 4/4",
    ]
    assert "1 not passed" in lines[-1] and "ETA 0m00s" in lines[-1]


def test_random_draws_are_seeded_and_inside_their_bounds() -> None:
    sw = build_sweep(["short"], [], [], ["controller.k_d=0.5:2"], 20, 3, None, [], [])
    vals = [dict(r.values)["controller.k_d"] for r in sw.runs()]
    assert len(vals) == 20 and all(0.5 <= v <= 2 for v in vals) and len(set(vals)) == 20
    again = build_sweep(["short"], [], [], ["controller.k_d=0.5:2"], 20, 3, None, [], [])
    assert vals == [dict(r.values)["controller.k_d"] for r in again.runs()]


def test_a_sweep_file_gives_the_same_runs_as_the_flags(tmp_path: Path) -> None:
    f = tmp_path / "sweep.yaml"
    f.write_text(
        "scenarios: [short]\n"
        "grid:\n  controller.k_d: [0.5, 1]\n  controller.rho_inf_d: '0.05:0.2:4'\n"
        "seeds: 0-1\nset: [duration=5]\n"
        "variants:\n  default: {}\n  literal: {controller.q_reading: printed}\n"
    )
    items = sweep_from_file(f)
    from_file = build_sweep(
        items["scenarios"],
        [],
        items["grid"],
        [],
        None,
        None,
        items["seeds"],
        items["set"],
        [],
        items["variants"],
    ).runs()
    flags = build_sweep(
        ["short"],
        [],
        ["controller.k_d=0.5,1", "controller.rho_inf_d=0.05:0.2:4"],
        [],
        None,
        None,
        "0-1",
        ["duration=5"],
        [],
        ["default:", 'literal:controller.q_reading="printed"'],
    ).runs()
    assert len(from_file) == 2 * 2 * 4 * 2
    assert [r.run_id for r in from_file] == [r.run_id for r in flags]


BAD = [
    (["--grid", "controller.k_d"], "--grid"),
    (["--grid", "controller.k_d="], "--grid controller.k_d"),
    (["--grid", "controller.k_d=0.5,,2"], "--grid controller.k_d"),
    (["--grid", "controller.rho_inf_d=0.05:0.2"], "--grid controller.rho_inf_d"),
    (["--grid", "controller.rho_inf_d=0.05:0.2:0"], "count >= 1"),
    (["--grid", "robot.id=a,b"], "--grid robot.id"),
    (["--grid", "controller.k_d=1,1"], "twice"),
    (["--random", "controller.k_d=2:1", "--draws", "3"], "lo < hi"),
    (["--random", "controller.k_d=0.5:2"], "--draws"),
    (["--seeds", "9-2"], "--seeds"),
    (["--seeds", "a-b"], "--seeds"),
    (["--scenario", "no_such_course"], "--scenario"),
    (["--course", "blobs,density=0.1"], "--course"),
    (["--course", "discs,density=0.9"], "--course density"),
    (["--course", "discs,colour=red"], "--course colour"),
    (["--grid", "controller.k_d=-1"], "k_d"),  # the config's own check, before anything runs
    (["--grid", "controller.no_such_gain=1"], "no_such_gain"),
    (["--fault", "kind=nonsense"], "kind"),
    (["--variant", "lit"], "--variant"),
    (["--fault-axis", "kind=q_drop,robot=f2,start=1"], "--fault-axis"),
    (["--fault-axis", "x:kind=nonsense,robot=f1,start=0"], "--fault-axis x"),
    (["--fault-axis", "x:kind=q_drop,robot=f2,start=0,p=2"], "--fault-axis x"),
    (["--fault-axis", "x:kind=q_drop,robot=nobody,start=0"], "robot"),  # when loaded
    (["--fault-axis", "x:kind=agent_kill,robot=f1,start=1"], "multi-process"),
    (["--fault-axis", "none:", "--fault-axis", "none:"], "twice"),
    (["--engine", "local", "--address", "tcp://127.0.0.1:1"], "--address"),
    (["--workers", "0"], "--workers"),
]


@pytest.mark.parametrize(("argv", "named"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_wrong_input_is_one_line_naming_it_and_exit_2(
    argv: list[str], named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["--out", str(tmp_path / "D"), "--set", "duration=2", *argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("platoon-sweep: "), err
    assert named in err, err
    assert not (tmp_path / "D" / "results.csv").exists()


def test_a_wrong_sweep_file_key_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "sweep.yaml"
    f.write_text("grids: {controller.k_d: [1]}\n")
    assert cli.main(["--out", str(tmp_path / "D"), "--file", str(f)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "grids" in err and "unknown key" in err


def _world(scenario: dict) -> World:
    return World.from_config(load_dataclass(WorldConfig, scenario["world"]))


@settings(max_examples=40)
@given(
    density=st.floats(0.0, 0.5),
    index=st.integers(0, 10_000),
    robots=st.integers(2, 12),
    free=st.floats(0.3, 1.0),
    width=st.floats(4.0, 8.0),
)
def test_a_disc_field_keeps_the_leaders_route_free(
    density: float, index: int, robots: int, free: float, width: float
) -> None:
    params = {
        "kind": "discs",
        "density": density,
        "robots": robots,
        "free": free,
        "width": width,
        "index": index,
    }
    route, _ = route_of(params)
    sc = course_scenario(params)
    w = _world(sc)
    clear = w.segment_clearance(route[:-1], route[1:])
    assert np.all(clear >= free - 2e-4), (clear.min(), free)  # 4-decimal YAML
    assert [list(map(float, x)) for x in route[2:]] == sc["leader"]["waypoints"]
    # the robots start on the route: the line of robots is its first segment
    starts = np.array([r["pose"][:2] for r in sc["robots"]])
    assert np.allclose(starts[:, 1], 0) and starts[:, 0].min() >= route[0, 0] - 1e-9
    b = sc["world"]["bounds"]
    assert np.all((route[:, 0] > b[0]) & (route[:, 0] < b[2]) & (np.abs(route[:, 1]) < b[3]))
    if density >= 0.05:
        covered = sum(np.pi * d["radius"] ** 2 for d in sc["world"]["discs"])
        assert covered > 0  # a dense field is not silently empty


@settings(max_examples=20)
@given(
    width=st.floats(0.8, 4.0),
    turns=st.integers(0, 5),
    index=st.integers(0, 10_000),
    robots=st.integers(2, 10),
)
def test_a_corridors_centre_line_is_free_by_half_its_width(
    width: float, turns: int, index: int, robots: int
) -> None:
    params = {
        "kind": "corridor",
        "width": width,
        "turns": turns,
        "robots": robots,
        "segment": 2 * width + 2,
        "index": index,
    }
    route, _ = route_of(params)
    w = _world(course_scenario(params))
    clear = w.segment_clearance(route[:-1], route[1:])
    assert np.all(clear >= width / 2 - 1e-4), (clear.min(), width)  # 4-decimal YAML
    assert WALL > 0


def test_generated_courses_load_as_scenarios() -> None:
    from sim_bridge.sweep.runs import load_spec
    from sim_bridge.sweep.spec import RunSpec, course_refs

    for ref in course_refs("discs,density=0.2,robots=6,count=2") + course_refs(
        "corridor,width=1.2,turns=3"
    ):
        ls = load_spec(RunSpec(0, "x", ref, (), None))  # check_start and check_waypoints pass
        assert len(ls.ids) == ref.course_params["robots"]


def test_results_csv_is_replaced_atomically(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A write that fails half way (a full disk) leaves the previous table whole and no
    temporary file: a reader, or a resumed sweep, never sees half a table."""
    import agent.core.files as files

    rows = [{"run_id": "a", "scenario": "s", "robots": "3", "seed": "0", "passed": "true"}]
    write_results(tmp_path, rows, [])
    before = (tmp_path / "results.csv").read_bytes()
    real = files._write_all

    def half_then_enospc(fd: int, data: bytes) -> None:
        real(fd, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files, "_write_all", half_then_enospc)
    more = [*rows, {**rows[0], "run_id": "b", "passed": "false"}]
    with pytest.raises(OSError):
        write_results(tmp_path, more, [])
    assert (tmp_path / "results.csv").read_bytes() == before
    assert read_rows(tmp_path / "results.csv") == rows
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["results.csv", *(["results.parquet"] if (tmp_path / "results.parquet").exists() else [])]
    )


def test_the_dask_engine_without_dask_is_one_line_naming_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "dask", None)  # import dask: ImportError, as uninstalled
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    argv = ["--engine", "dask", "--address", "tcp://127.0.0.1:1", "--out", str(tmp_path)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "pip install 'platoon[dask]'" in err


def test_without_matplotlib_one_line_says_so_and_the_table_is_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A finished sweep run again (nothing left to run) rewrites its summary and plots;
    without the plots extra it says so in one line and keeps results.csv."""
    import sys

    sw = build_sweep(["short"], [], ["controller.k_d=0.5,1"], [], None, None, None, [], [])
    rows = [
        {
            "run_id": r.run_id,
            "scenario": "short",
            "robots": "3",
            "seed": "7",
            "controller.k_d": str(dict(r.values)["controller.k_d"]),
            "passed": "true",
            "goal_time": "17.5",
        }
        for r in sw.runs()
    ]
    write_results(tmp_path, rows, sw.swept_paths())
    before = (tmp_path / "results.csv").read_text()
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    argv = ["--scenario", "short", "--grid", "controller.k_d=0.5,1", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "2 already in" in out and "running 0" in out
    assert [ln for ln in out.splitlines() if ln.startswith("plots:")] == [
        "plots: not written: they need matplotlib: pip install 'platoon[plots]'"
    ]
    assert (tmp_path / "results.csv").read_text() == before
    assert "| 0.5 | all | 1 | 1 | 1.00 | 17.50 | 0 | 0 |" in (tmp_path / "summary.md").read_text()
