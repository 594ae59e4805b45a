"""agent/core/files.py: result files are replaced whole or not at all, and a
full disk (ENOSPC) leaves the old file intact and no temporary behind.

The end-to-end check (platoon-sim on a full ``--out``) mounts a tiny tmpfs in
a private user and mount namespace (``unshare -rm``); it is skipped where that
is not allowed."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agent.core import files
from tests.sim_procs import REPO, SHORT

CHECK_JSON = (
    "for f in $(find \"$T/run\" -name '*.json'); do "
    f"{sys.executable} -c 'import json,sys; json.load(open(sys.argv[1]))' \"$f\" 2>/dev/null "
    '|| echo "unreadable $f"; done'
)
"""sh: name every JSON file under $T/run that does not read back."""

OLD = {"fleet": {"passed": True}, "note": "the previous, complete file"}


def _enospc_halfway(fd: int, data: bytes) -> None:
    """A disk that fills half-way through the write."""
    import os

    os.write(fd, data[: len(data) // 2])
    raise OSError(errno.ENOSPC, "No space left on device")


def test_write_json_replaces_the_file_whole_and_leaves_no_temporary(tmp_path: Path) -> None:
    p = tmp_path / "summary.json"
    files.write_json(p, OLD)
    files.write_json(p, {"x": list(range(1000))})
    assert json.loads(p.read_text()) == {"x": list(range(1000))}
    assert [q.name for q in tmp_path.iterdir()] == ["summary.json"]


def test_a_result_file_gets_the_mode_a_plain_open_would_give(tmp_path: Path) -> None:
    files.write_json(tmp_path / "a.json", OLD)
    (tmp_path / "b.json").write_text("{}")
    assert (tmp_path / "a.json").stat().st_mode == (tmp_path / "b.json").stat().st_mode


def test_a_full_disk_mid_write_leaves_the_old_file_intact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = tmp_path / "summary.json"
    files.write_json(p, OLD)
    monkeypatch.setattr(files, "_write_all", _enospc_halfway)
    with pytest.raises(OSError) as exc:
        files.write_json(p, {"x": "y" * 100_000})
    assert files.no_space(exc.value)
    assert json.loads(p.read_text()) == OLD  # the old file, whole
    assert [q.name for q in tmp_path.iterdir()] == ["summary.json"]  # no temporary left
    with pytest.raises(OSError):
        files.write_json(tmp_path / "new.json", {"a": 1})
    assert not (tmp_path / "new.json").exists()  # not an empty or partial new file


def test_atomic_output_keeps_the_old_file_when_the_writer_fails(tmp_path: Path) -> None:
    p = tmp_path / "trace.npz"
    with files.atomic_output(p) as f:
        np.savez_compressed(f, a=np.arange(3))
    with pytest.raises(OSError), files.atomic_output(p) as f:
        f.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")
    assert list(np.load(p)["a"]) == [0, 1, 2]
    assert [q.name for q in tmp_path.iterdir()] == ["trace.npz"]


def test_unserialisable_object_leaves_the_old_file(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    files.write_json(p, OLD)
    with pytest.raises(TypeError):
        files.write_json(p, {"bad": object()})
    assert json.loads(p.read_text()) == OLD


def _in_tiny_tmpfs(kb: int, script: str, timeout: float) -> subprocess.CompletedProcess:
    """Run ``script`` (sh) with a ``kb`` KiB tmpfs mounted on $T, in a private
    user + mount namespace (nothing outside sees the mount)."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare")
    probe = subprocess.run(
        ["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=4k tmpfs /mnt"],
        capture_output=True,
    )
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs in a namespace: {probe.stderr.decode().strip()}")
    wrapped = f'T=$(mktemp -d) && mount -t tmpfs -o size={kb}k tmpfs "$T" && {script}'
    # its own process group: on a timeout the whole tree goes (platoon-sim run from
    # a shell watches no parent, so killing the shell alone left it and its
    # bridge and agents running), and the failure shows what the run printed
    proc = subprocess.Popen(
        ["unshare", "-rm", "sh", "-c", wrapped],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"no end within {timeout} s; stdout: {out[-2000:]!r}; stderr: {err[-3000:]!r}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_platoon_sim_on_a_full_out_says_so_in_one_line_and_exits_nonzero() -> None:
    """In-process run into a 48 KiB --out holding an earlier run's summary.json:
    the trace (about 48 KB) fills it. One line on stderr, exit 1, no empty or partial
    result file (the earlier run's summary is removed before the run starts,
    so a summary.json present after a run is that run's)."""
    sim = f"{sys.executable} -m sim_bridge.cli --backend inprocess --scenario {SHORT} --quiet"
    script = (
        f'mkdir "$T/run" && echo \'{json.dumps(OLD)}\' > "$T/run/summary.json" && '
        f'{sim} --out "$T/run"; echo "exit=$?"; ls -a "$T/run"; {CHECK_JSON}'
    )
    res = _in_tiny_tmpfs(48, script, timeout=120)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("platoon-sim: no space left on ") and "/run" in lines[0]
    assert "exit=1" in res.stdout, res.stdout
    assert "unreadable" not in res.stdout, res.stdout
    assert ".tmp" not in res.stdout, res.stdout  # no temporary left behind
    # neither the earlier run's summary (it would pass for this run's) nor a broken one
    assert "summary.json" not in res.stdout, res.stdout


@pytest.mark.slow
def test_multiprocess_run_on_a_full_out_fails_with_one_line_and_no_broken_json() -> None:
    """Multi-process, --no-record, 20 KiB: the configs and pids.json fit; of the
    files written at the end (the agents' stats, the bridge's summary,
    summary.json) not all do. platoon-sim says so in one line and exits
    non-zero; every JSON file left reads back whole, no temporary is left."""
    sim = (
        f"{sys.executable} -m sim_bridge.cli --scenario {SHORT} --quiet --no-record "
        "--step-timeout 20"
    )
    script = (
        f'{sim} --out "$T/run"; echo "exit=$?"; find "$T/run" -name "*.json" -o -name "*.tmp"; '
        f"{CHECK_JSON}"
    )
    res = _in_tiny_tmpfs(20, script, timeout=240)
    lines = res.stderr.strip().splitlines()
    assert lines and lines[-1].startswith("platoon-sim: no space left on "), res.stderr
    assert "Traceback" not in res.stderr and "JSONDecodeError" not in res.stderr, res.stderr
    assert "exit=0" not in res.stdout, res.stdout
    assert "unreadable" not in res.stdout and ".tmp" not in res.stdout, res.stdout
    assert "/run/summary.json" not in res.stdout, res.stdout  # not written, not empty


def test_an_unreadable_bridge_summary_is_a_failure_not_a_json_error(tmp_path: Path) -> None:
    """Whatever leaves bridge_summary.json broken (it is written atomically now,
    so not a full disk), platoon-sim reports the bridge's failure; no
    JSONDecodeError escapes."""
    from types import SimpleNamespace

    from sim_bridge.backends.multiproc import _Run
    from sim_bridge.scenario import load_scenario

    run = _Run(SimpleNamespace(no_record=True), load_scenario(SHORT), tmp_path)
    (tmp_path / "bridge_summary.json").write_text("")
    s = run._bridge_summary(0)
    assert s["fleet"]["passed"] is False
    (f,) = run.failures
    assert f["process"] == "bridge" and f["reason"].startswith("bridge_summary.json unreadable")


def test_a_failed_runs_fleet_has_every_key_of_a_measured_one() -> None:
    """``FAILED_FLEET`` repeats the keys of ``Monitor.summary``'s fleet (the CLI's
    table reads them all: a missing one was a KeyError on every failed run)."""
    from sim_bridge.backends.multiproc import FAILED_FLEET
    from sim_bridge.world.monitor import Monitor
    from sim_bridge.world.world import World, WorldConfig

    m = Monitor(
        World.from_config(WorldConfig()),
        ["l", "a", "b"],
        np.full(3, 0.2),
        np.full(2, 0.5),
        np.full(2, 4.0),
        np.full(2, 0.48),
        stall_seconds=30.0,
        stall_distance=0.05,
    )
    m.update(0.1, np.array([[0.0, 0, 0], [-1.0, 0, 0], [-2.0, 0, 0]]), None, False)
    assert set(m.summary(0.0)["fleet"]) <= set(FAILED_FLEET)


def test_a_run_clears_the_previous_runs_result_files(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from sim_bridge.backends.multiproc import _Run
    from sim_bridge.scenario import load_scenario

    (tmp_path / "stats").mkdir()
    stale = [
        tmp_path / "bridge_summary.json",
        tmp_path / "pids.json",
        tmp_path / "stats" / "f1.json",
    ]
    for p in stale:
        p.write_text(json.dumps(OLD))
    _Run(SimpleNamespace(no_record=True), load_scenario(SHORT), tmp_path)
    assert not any(p.exists() for p in stale)


READ_RRDS = (
    "import glob, sys\n"
    "from agent.telemetry.read import read_entity_paths\n"
    "for p in sorted(glob.glob(sys.argv[1] + '/rrd/*.rrd')):\n"
    "    try:\n"
    "        print('rrd', p.rsplit('/', 1)[1], len(read_entity_paths(p)))\n"
    "    except Exception as e:\n"
    "        print('rrd', p.rsplit('/', 1)[1], 'UNREADABLE', repr(e)[:200])\n"
)


@pytest.mark.slow
def test_recordings_on_a_full_out_read_back_up_to_their_last_whole_message() -> None:
    """Recording on, 400 KiB (a whole short run records about 1.1 MB): the disk
    fills mid-run. platoon-sim stops the run there (``RUN_MIN_FREE``), in one
    line, whatever each child does on a full disk; every recording still opens
    and holds entities (the reader drops only the incomplete last message)."""
    sim = f"{sys.executable} -m sim_bridge.cli --scenario {SHORT} --quiet --step-timeout 20"
    script = (
        f'{sim} --out "$T/run"; echo "exit=$?"; '
        f'{sys.executable} -c "{READ_RRDS}" "$T/run" 2>/dev/null'
    )
    res = _in_tiny_tmpfs(400, script, timeout=240)
    lines = res.stderr.strip().splitlines()
    assert lines and lines[-1].startswith("platoon-sim: no space left on "), res.stderr
    # stopped when OUT filled (sim time about 5 s of the course's 20), not at the end
    assert lines[-1].endswith("(the run stopped)"), res.stderr
    assert "exit=0" not in res.stdout, res.stdout
    rrds = {
        ln.split()[1]: ln.split()[2:] for ln in res.stdout.splitlines() if ln.startswith("rrd ")
    }
    assert set(rrds) == {"bridge.rrd", "leader.rrd", "f1.rrd", "f2.rrd"}, res.stdout
    for name, rest in rrds.items():
        assert rest[0] != "UNREADABLE" and int(rest[0]) > 0, (name, rest)
