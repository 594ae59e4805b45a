"""The multi-process backend of ``platoon-sim``: a bridge process plus one
``platoon-agent`` process per robot, each with its own Zenoh session on
loopback (explicit endpoints, no multicast).

Processes are started with :mod:`subprocess` (never a fork after
``zenoh.open``), each in its own process group, and none outlives the run:
a ``finally`` sends SIGTERM, waits, then SIGKILLs, whether the run ended,
failed or was interrupted. An agent that dies before the bridge finishes is
reported in ``process_failures`` and fails the run, unless a fault killed it:
after ``agent_kill`` the run goes on without it (``killed_by_fault``; the bridge
gives its wheels zero), after ``agent_restart`` it is started again.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import yaml

from sim_bridge.faults.spec import RESPAWN_TAG, sim_faults_section
from sim_bridge.scenario import LoadedScenario, robot_dict_for

TERM_GRACE_S = 5.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def agent_configs(
    ls: LoadedScenario,
    out: Path,
    bridge_ep: str,
    rrd_dir: Path | None,
    recording_id: str,
    viewer_url: str | None,
    step_timeout: float = 5.0,
) -> list[Path]:
    """Write each robot's YAML: the scenario's robot config with sim drivers,
    lockstep at the scenario's step, loopback endpoints and telemetry."""
    from agent.core.config import _read_yaml

    base = _read_yaml((ls.path.parent / ls.scenario.robot_config).resolve()) or {}
    cfg_dir = out / "configs"
    cfg_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    dt = ls.scenario.dt
    for i, rid in enumerate(ls.ids):
        data = robot_dict_for(base, ls.scenario, i)
        # Lockstep: a tick comes only with a sense message, and the bridge may
        # take up to its step timeout for one under load; judging the sim motor
        # "disconnected" after 1 s of wall time then zeroed a step at random
        # (a CI run lost bit-for-bit reproducibility to one such step).
        sim = {"type": "sim", "connected_timeout_s": max(1.0, float(step_timeout))}
        data["drivers"] = (
            {"motor": sim, "pose": sim, "lidar": sim}  # the lidar: the leader's clearance rules
            if i == 0
            else {"motor": sim, "lidar": sim, "camera": sim}
        )
        data["loop"] = {
            **data.get("loop", {}),
            "rate_hz": 1.0 / dt,
            "lockstep": True,
            "lockstep_timeout": step_timeout,
        }
        data["safety"] = {
            **data.get("safety", {}),
            # the sim camera reports every step: one missed step is "not seen",
            # exactly as the in-process backend treats it
            "detection_timeout": 0.5 * dt,
        }
        data["link"] = {
            "mode": "peer",
            "listen": [f"tcp/127.0.0.1:{free_port()}"],
            "connect": [bridge_ep],
            "reliable_q": True,
            "multicast_scouting": False,
        }
        tel: dict[str, Any] = {"recording_id": recording_id}
        if viewer_url:
            tel.update(sink="grpc", url=viewer_url)
        elif rrd_dir is not None:
            tel.update(sink="file", path=str(rrd_dir / f"{rid}.rrd"))
        else:
            tel.update(enabled=False)
        data["telemetry"] = tel
        faults = sim_faults_section(ls, i)  # q_drop / q_delay / q_cut on the q from i's follower
        if faults is not None:
            data["sim_faults"] = faults
        p = cfg_dir / f"{rid}.yaml"
        p.write_text(yaml.safe_dump(data, sort_keys=False))
        paths.append(p)
    return paths


def _terminate(procs: dict[str, subprocess.Popen]) -> dict[str, int | None]:
    for p in procs.values():
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
                # an agent frozen by a fault (SIGSTOP) only acts on SIGTERM once continued
                os.killpg(p.pid, signal.SIGCONT)
    deadline = time.monotonic() + TERM_GRACE_S
    codes: dict[str, int | None] = {}
    for name, p in procs.items():
        try:
            codes[name] = p.wait(max(0.05, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            codes[name] = p.wait()
    return codes


def run_multiprocess(args: Any, ls: LoadedScenario, out: Path) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    bridge_ep = f"tcp/127.0.0.1:{free_port()}"
    recording_id = str(uuid.uuid4())
    rrd_dir = None if getattr(args, "no_record", False) else out / "rrd"
    if rrd_dir is not None:
        rrd_dir.mkdir(parents=True, exist_ok=True)
    viewer_url = None
    if getattr(args, "viewer", False):
        from sim_bridge.viewer import ensure_viewer

        viewer_url = ensure_viewer()
    step_timeout = float(getattr(args, "step_timeout", 5.0))
    paths = agent_configs(ls, out, bridge_ep, rrd_dir, recording_id, viewer_url, step_timeout)
    stats_dir = out / "stats"
    stats_dir.mkdir(exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    py = sys.executable
    bridge_cmd = [
        py,
        "-m",
        "sim_bridge.backends.bridge_cli",
        "--scenario",
        str(ls.path),
        "--listen",
        bridge_ep,
        "--summary",
        str(out / "bridge_summary.json"),
        "--recording-id",
        recording_id,
        "--duration",
        str(ls.scenario.duration),
        "--seed",
        str(ls.scenario.seed),
        "--step-timeout",
        str(step_timeout),
        "--pids-file",
        str(out / "pids.json"),
    ]
    for spec in getattr(args, "fault", []):
        bridge_cmd += ["--fault", spec]
    for o in getattr(args, "overrides", []):
        bridge_cmd += ["--set", o]
    if rrd_dir is not None and not viewer_url:
        bridge_cmd += ["--rrd", str(rrd_dir / "bridge.rrd")]
    if viewer_url:
        bridge_cmd += ["--viewer-url", viewer_url]
    if getattr(args, "quiet", False):
        bridge_cmd.append("--quiet")
    procs: dict[str, subprocess.Popen] = {}
    failures: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    files = contextlib.ExitStack()

    def log(name: str, mode: str = "w") -> Any:
        return files.enter_context(open(logs / name, mode))

    def agent_cmd(rid: str, cfg_path: Path, stats_name: str) -> list[str]:
        return [
            py,
            "-m",
            "agent.runtime.cli",
            "--config",
            str(cfg_path),
            "--stats-out",
            str(stats_dir / f"{stats_name}.json"),
        ]

    def start_agent(
        rid: str, cfg_path: Path, mode: str = "w", stats_name: str | None = None
    ) -> subprocess.Popen:
        return subprocess.Popen(
            agent_cmd(rid, cfg_path, stats_name or rid),
            stdout=log(f"{rid}.out", mode),
            stderr=log(f"{rid}.err", mode),
            start_new_session=True,
            env=env,
        )

    def write_pids() -> None:
        # atomically: the bridge (and a soak benchmark) may read it at any time
        tmp = out / "pids.json.tmp"
        tmp.write_text(json.dumps({k: p.pid for k, p in procs.items()}))
        os.replace(tmp, out / "pids.json")

    # agent_restart: the bridge kills the agent, later asks for it on stdout
    restartable = {f.robot for f in ls.scenario.faults if f.kind == "agent_restart"}
    killable = {f.robot for f in ls.scenario.faults if f.kind == "agent_kill"}
    killed: list[str] = []
    respawn_asked: queue.Queue[str] = queue.Queue()
    respawn_due: set[str] = set()
    restarts: dict[str, int] = {}
    cfg_of = dict(zip(ls.ids, paths, strict=True))

    try:
        procs["bridge"] = subprocess.Popen(
            bridge_cmd,
            stdout=subprocess.PIPE,
            stderr=log("bridge.err"),
            text=True,
            start_new_session=True,
            env=env,
        )
        for rid, p in zip(ls.ids, paths, strict=True):
            procs[rid] = start_agent(rid, p)

        write_pids()

        def relay() -> None:
            assert procs["bridge"].stdout is not None
            for line in procs["bridge"].stdout:
                if line.startswith(RESPAWN_TAG):
                    respawn_asked.put(line[len(RESPAWN_TAG) :].strip())
                print(line.rstrip(), flush=True)

        th = threading.Thread(target=relay, daemon=True)
        th.start()
        while procs["bridge"].poll() is None:
            while not respawn_asked.empty():
                respawn_due.add(respawn_asked.get())
            for rid in sorted(respawn_due):
                if rid in procs and procs[rid].poll() is not None:  # the killed one is gone
                    n = restarts.get(rid, 0) + 1
                    # its own recording and stats: the same paths would truncate the
                    # first life's .rrd (measured in the soak: every earlier life lost)
                    life = f"{rid}.restart{n}"
                    procs[rid] = start_agent(rid, _relife(cfg_of[rid], life), "a", life)
                    restarts[rid] = n
                    respawn_due.discard(rid)
                    write_pids()
                    print(f"[platoon-sim] agent {rid} restarted (pid {procs[rid].pid})", flush=True)
            for rid in ls.ids:
                code = procs[rid].poll()
                if code == -signal.SIGKILL and rid in restartable:
                    continue  # killed by an agent_restart fault: started again when asked
                if code == -signal.SIGKILL and rid in killable:
                    # killed by an agent_kill fault: the run goes on without it (the
                    # bridge gives its wheels zero), to show what the others do
                    if rid not in killed:
                        killed.append(rid)
                        print(f"[platoon-sim] agent {rid} killed by a fault", flush=True)
                    continue
                if code is not None and not any(f["process"] == rid for f in failures):
                    failures.append(
                        {
                            "process": rid,
                            "exit_code": code,
                            "stderr_tail": _tail(logs / f"{rid}.err"),
                        }
                    )
                    print(
                        f"[platoon-sim] agent {rid} died (exit {code}); stopping the run",
                        flush=True,
                    )
            if failures:
                break
            time.sleep(0.1)
        th.join(timeout=2.0)
    finally:
        codes = _terminate(procs)
        files.close()
    bridge_code = codes.get("bridge")
    summary_path = out / "bridge_summary.json"
    if summary_path.exists() and not failures:
        summary = json.loads(summary_path.read_text())
    else:
        summary = _failed_summary(ls, failures)
        if bridge_code not in (0, None) and not failures:
            failures.append(
                {
                    "process": "bridge",
                    "exit_code": bridge_code,
                    "stderr_tail": _tail(logs / "bridge.err"),
                }
            )
    for rid, code in codes.items():
        if (
            rid != "bridge"
            and code not in (0, None, -signal.SIGTERM)
            and not (rid in killed and code == -signal.SIGKILL)
            and not any(f["process"] == rid for f in failures)
        ):
            failures.append(
                {"process": rid, "exit_code": code, "stderr_tail": _tail(logs / f"{rid}.err")}
            )
    _merge_stats(summary, stats_dir, ls)
    summary["process_failures"] = failures
    if killable:
        summary["killed_by_fault"] = killed
    if restartable:
        summary["agent_restarts"] = {rid: restarts.get(rid, 0) for rid in sorted(restartable)}
    summary["exit_codes"] = codes
    summary["wall_time_total"] = round(time.perf_counter() - t0, 3)
    if rrd_dir is not None:
        summary["recordings"] = sorted(str(p) for p in rrd_dir.glob("*.rrd"))
        summary["recording_id"] = recording_id
    if failures:
        summary["fleet"]["passed"] = False
    return summary


def _relife(cfg_path: Path, life: str) -> Path:
    """A copy of an agent's config for its next life (``agent_restart``) whose
    recording goes to ``rrd/<life>.rrd`` beside the first life's."""
    data = yaml.safe_load(cfg_path.read_text())
    tel = data.get("telemetry") or {}
    if tel.get("sink") == "file" and tel.get("path"):
        tel["path"] = str(Path(tel["path"]).with_name(f"{life}.rrd"))
    path = cfg_path.with_name(f"{life}.yaml")
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _tail(path: Path, n: int = 5) -> str:
    try:
        return "\n".join(path.read_text().splitlines()[-n:])
    except OSError:
        return ""


def _failed_summary(ls: LoadedScenario, failures: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "fleet": {
            "collisions": None,
            "visibility_breaks": None,
            "constraint_violations": None,
            "envelope_exits": None,
            "reached_goal": False,
            "goal_time": None,
            "stall": False,
            "sim_time": None,
            "wall_time": None,
            "passed": False,
            "hard_constraints_ok": None,
        },
        "followers": [],
        "events": [],
        "scenario": ls.scenario.name,
        "backend": "multiprocess",
        "robots": ls.ids,
    }


def _merge_stats(summary: dict[str, Any], stats_dir: Path, ls: LoadedScenario) -> None:
    """Envelope exits are counted by the agents (the bridge never sees their bounds)."""
    agents = {}
    for rid in ls.ids:
        p = stats_dir / f"{rid}.json"
        with contextlib.suppress(OSError, ValueError):
            agents[rid] = json.loads(p.read_text())
    summary["agents"] = agents
    q_faults = {}  # keyed by the sender, as in the in-process summary
    for j, rid in enumerate(ls.ids[:-1]):
        counters = agents.get(rid, {}).get("q_faults")
        if counters is not None:
            q_faults[ls.ids[j + 1]] = counters
    if q_faults:
        summary["q_faults"] = q_faults
    total = 0
    for f in summary.get("followers", []):
        st = agents.get(f["id"])
        if st:
            f["envelope_exits_d"] = st["envelope_exits_d"]
            f["envelope_exits_beta"] = st["envelope_exits_beta"]
            total += st["envelope_exits_d"] + st["envelope_exits_beta"]
    if summary.get("followers"):
        summary["fleet"]["envelope_exits"] = total
