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
import copy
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

from agent.core.files import require_free_space, write_atomic, write_json
from agent.core.lifetime import child_env
from sim_bridge.faults.spec import RESPAWN_TAG, sim_faults_section
from sim_bridge.scenario import LoadedScenario, robot_dict_for

TERM_GRACE_S = 5.0

RUN_MIN_FREE = 64 << 10
"""Bytes OUT must keep free while a recording run goes on; below it the run stops.

Why: once OUT is full every recording (the ``.rrd`` files, the agents' tick logs)
is cut anyway, and the run no longer depends only on the control law but on how
each of five processes and the SDKs inside them behave on a full disk (one CI
run, issue 16's run 11, did not end in 240 s and was never reproduced). Stopping
there ends the run in one line, ``no space left on OUT (the run stopped)``,
whatever a child does with its ENOSPC. 64 KiB is what an agent needs free to open
its recording (``agent.telemetry.rrd.MIN_FREE_TO_OPEN``)."""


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
    from sim_bridge.world.camera_timing import detection_hold

    base = _read_yaml((ls.path.parent / ls.scenario.robot_config).resolve()) or {}
    cfg_dir = out / "configs"
    cfg_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    dt = ls.scenario.dt
    for i, rid in enumerate(ls.ids):
        data = robot_dict_for(base, ls.scenario, i)
        # Lockstep: a tick comes only with a sense message, and the bridge may
        # take up to its step timeout for one under load; judging the sim motor
        # "disconnected" after 1 s of wall time would zero a step at random and
        # break bit-for-bit reproducibility (docs/benchmarks.md "Figures behind the tests' bounds").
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
            # the sim camera reports every step (or, with realism's frame rate,
            # every frame): one missed report is "not seen", exactly as the
            # in-process backend treats it
            "detection_timeout": detection_hold(ls.realism, dt),
        }
        data["link"] = {
            "mode": "peer",
            "listen": [f"tcp/127.0.0.1:{free_port()}"],
            "connect": [bridge_ep],
            "reliable_q": True,
            "multicast_scouting": False,
            # nobody reads an agent's odom/scan keys in a simulation: platoon-ros2
            # takes both from the bridge's sense key, every step (docs/ros2.md)
            "odom_hz": 0.0,
            "scan_hz": 0.0,
        }
        tel: dict[str, Any] = {"recording_id": recording_id}
        if viewer_url:
            tel.update(sink="grpc", url=viewer_url)
        elif rrd_dir is not None:
            tel.update(sink="file", path=str(rrd_dir / f"{rid}.rrd"))
        else:
            tel.update(enabled=False)
        data["telemetry"] = tel
        # every tick's inputs and record, for platoon-replay (the whole run: unbounded)
        data["recorder"] = (
            {"enabled": False}
            if rrd_dir is None
            else {**data.get("recorder", {}), "dir": str(out / "ticks"), "max_mb": 0}
        )
        faults = sim_faults_section(ls, i)  # q_drop / q_delay / q_cut on the q from i's follower
        if faults is not None:
            data["sim_faults"] = faults
        p = cfg_dir / f"{rid}.yaml"
        write_atomic(p, yaml.safe_dump(data, sort_keys=False))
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
    """Run the scenario as a bridge plus one agent process per robot; the summary."""
    return _Run(args, ls, out).execute()


def bridge_command(
    args: Any,
    ls: LoadedScenario,
    out: Path,
    bridge_ep: str,
    recording_id: str,
    step_timeout: float,
    rrd_dir: Path | None,
    viewer_url: str | None,
) -> list[str]:
    """``platoon-sim-bridge``'s command line for this run."""
    cmd = [
        sys.executable,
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
        cmd += ["--fault", spec]
    for o in getattr(args, "overrides", []):
        cmd += ["--set", o]
    if rrd_dir is not None and not viewer_url:
        cmd += ["--rrd", str(rrd_dir / "bridge.rrd")]
    if viewer_url:
        cmd += ["--viewer-url", viewer_url]
    if getattr(args, "quiet", False):
        cmd.append("--quiet")
    cmd += ["--log-level", str(getattr(args, "log_level", "info"))]
    return cmd


def _clear_stale_results(out: Path, stats_dir: Path) -> None:
    """An earlier run's result files in OUT would pass for this run's."""
    ticks = [*(out / "ticks").glob("*.ticks")]  # an earlier run's tick logs would be replayed too
    for p in [out / "bridge_summary.json", out / "pids.json", *stats_dir.glob("*.json"), *ticks]:
        p.unlink(missing_ok=True)


class _Run:
    """One multi-process run: start, supervise (respawns, deaths), tear down, summarise."""

    def __init__(self, args: Any, ls: LoadedScenario, out: Path) -> None:
        self.ls = ls
        self.out = out
        self.log_level = str(getattr(args, "log_level", "info"))
        out.mkdir(parents=True, exist_ok=True)
        self.stats_dir = out / "stats"
        self.stats_dir.mkdir(exist_ok=True)
        self.logs = out / "logs"
        self.logs.mkdir(exist_ok=True)
        _clear_stale_results(out, self.stats_dir)
        bridge_ep = f"tcp/127.0.0.1:{free_port()}"
        self.recording_id = str(uuid.uuid4())
        self.rrd_dir = None if getattr(args, "no_record", False) else out / "rrd"
        if self.rrd_dir is not None:
            self.rrd_dir.mkdir(parents=True, exist_ok=True)
        viewer_url = None
        if getattr(args, "viewer", False):
            from sim_bridge.viewer import ensure_viewer

            viewer_url = ensure_viewer(int(args.viewer))  # --viewer [PORT]
        step_timeout = float(getattr(args, "step_timeout", 5.0))
        paths = agent_configs(
            ls, out, bridge_ep, self.rrd_dir, self.recording_id, viewer_url, step_timeout
        )
        self.cfg_of = dict(zip(ls.ids, paths, strict=True))
        self.bridge_cmd = bridge_command(
            args, ls, out, bridge_ep, self.recording_id, step_timeout, self.rrd_dir, viewer_url
        )
        self.ros2 = getattr(args, "ros2", None)
        self.ros2_ep = f"tcp/127.0.0.1:{free_port()}" if self.ros2 else ""
        self.procs: dict[str, subprocess.Popen] = {}
        self.failures: list[dict[str, Any]] = []
        # every child ends with platoon-sim, even if it is SIGKILLed (agent/core/lifetime.py);
        # they are all started from this (the main) thread, as PR_SET_PDEATHSIG requires
        self.env = child_env({**os.environ, "PYTHONUNBUFFERED": "1"})
        self.files = contextlib.ExitStack()
        # agent_restart: the bridge kills the agent, later asks for it on stdout
        self.restartable = {f.robot for f in ls.scenario.faults if f.kind == "agent_restart"}
        self.killable = {f.robot for f in ls.scenario.faults if f.kind == "agent_kill"}
        self.killed: list[str] = []
        self.respawn_asked: queue.Queue[str] = queue.Queue()
        self.respawn_due: set[str] = set()
        self.restarts: dict[str, int] = {}

    # -- processes ----------------------------------------------------------------

    def _log(self, name: str, mode: str = "w") -> Any:
        return self.files.enter_context(open(self.logs / name, mode))

    def _start_agent(
        self, rid: str, cfg_path: Path, mode: str = "w", life: str | None = None
    ) -> None:
        cmd = [
            sys.executable,
            "-m",
            "agent.runtime.cli",
            "--config",
            str(cfg_path),
            "--stats-out",
            str(self.stats_dir / f"{life or rid}.json"),
            # platoon-sim's --log-level reaches every process (OUT/logs/<robot>.err)
            "--log-level",
            self.log_level,
        ]
        self.procs[rid] = subprocess.Popen(
            cmd,
            stdout=self._log(f"{rid}.out", mode),
            stderr=self._log(f"{rid}.err", mode),
            start_new_session=True,
            env=self.env,
        )

    def _start_ros2(self) -> None:
        """platoon-ros2 for the whole fleet (docs/ros2.md); it ends with the run."""
        bridge_ep = self.bridge_cmd[self.bridge_cmd.index("--listen") + 1]
        cmd = [sys.executable, "-m", "agent.ros2.cli", "--config", str(self.cfg_of[self.ls.ids[0]])]
        cmd += ["--convention", str(self.ros2), "--connect", bridge_ep, "--listen", self.ros2_ep]
        cmd += ["--stats-out", str(self.out / "ros2.json")]
        for rid in self.ls.ids:
            cmd += ["--robot", rid]
        self.procs["ros2"] = subprocess.Popen(
            cmd,
            stdout=self._log("ros2.out"),
            stderr=self._log("ros2.err"),
            start_new_session=True,
            env=self.env,
        )
        print(f"[platoon-sim] ROS 2 ({self.ros2}) at {self.ros2_ep}", flush=True)

    def _write_pids(self) -> None:
        # atomically: the bridge (and a soak benchmark) may read it at any time
        write_json(self.out / "pids.json", {k: p.pid for k, p in self.procs.items()}, indent=None)

    def _start(self) -> threading.Thread:
        self.procs["bridge"] = subprocess.Popen(
            self.bridge_cmd,
            stdout=subprocess.PIPE,
            stderr=self._log("bridge.err"),
            text=True,
            start_new_session=True,
            env=self.env,
        )
        for rid, path in self.cfg_of.items():
            self._start_agent(rid, path)
        if self.ros2:
            self._start_ros2()
        self._write_pids()
        th = threading.Thread(target=self._relay, daemon=True)
        th.start()
        return th

    def _relay(self) -> None:
        """The bridge's stdout to ours; its respawn requests to the main loop."""
        assert self.procs["bridge"].stdout is not None
        for line in self.procs["bridge"].stdout:
            if line.startswith(RESPAWN_TAG):
                self.respawn_asked.put(line[len(RESPAWN_TAG) :].strip())
            print(line.rstrip(), flush=True)

    # -- supervision --------------------------------------------------------------

    def _supervise(self) -> None:
        """Until the bridge ends, an agent dies on its own, or OUT fills up (recording on)."""
        while self.procs["bridge"].poll() is None:
            if self.rrd_dir is not None:
                # ENOSPC: the finally of execute() ends every child; one line from the CLI
                require_free_space(self.out, RUN_MIN_FREE)
            self._respawn()
            self._check_agents()
            if self.failures:
                break
            time.sleep(0.1)

    def _respawn(self) -> None:
        while not self.respawn_asked.empty():
            self.respawn_due.add(self.respawn_asked.get())
        for rid in sorted(self.respawn_due):
            if rid in self.procs and self.procs[rid].poll() is not None:  # the killed one is gone
                n = self.restarts.get(rid, 0) + 1
                # its own recording and stats: the same paths would truncate the
                # first life's .rrd (measured in the soak: every earlier life lost)
                life = f"{rid}.restart{n}"
                self._start_agent(rid, _relife(self.cfg_of[rid], life), "a", life)
                self.restarts[rid] = n
                self.respawn_due.discard(rid)
                self._write_pids()
                pid = self.procs[rid].pid
                print(f"[platoon-sim] agent {rid} restarted (pid {pid})", flush=True)

    def _check_agents(self) -> None:
        for rid in self.ls.ids:
            code = self.procs[rid].poll()
            if code == -signal.SIGKILL and rid in self.restartable:
                continue  # killed by an agent_restart fault: started again when asked
            if code == -signal.SIGKILL and rid in self.killable:
                # killed by an agent_kill fault: the run goes on without it (the
                # bridge gives its wheels zero), to show what the others do
                if rid not in self.killed:
                    self.killed.append(rid)
                    print(f"[platoon-sim] agent {rid} killed by a fault", flush=True)
                continue
            if code is not None and self._add_failure(rid, code):
                print(f"[platoon-sim] agent {rid} died (exit {code}); stopping the run", flush=True)

    def _add_failure(self, name: str, code: int | None, reason: str | None = None) -> bool:
        if any(f["process"] == name for f in self.failures):
            return False
        failure: dict[str, Any] = {
            "process": name,
            "exit_code": code,
            "stderr_tail": _tail(self.logs / f"{name}.err"),
        }
        if reason:
            failure["reason"] = reason
        self.failures.append(failure)
        return True

    # -- the run ------------------------------------------------------------------

    def execute(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        try:
            relay = self._start()
            self._supervise()
            relay.join(timeout=2.0)
        finally:
            codes = _terminate(self.procs)
            self.files.close()
        summary = self._summary(codes)
        summary["wall_time_total"] = round(time.perf_counter() - t0, 3)
        return summary

    def _bridge_summary(self, code: int | None) -> dict[str, Any]:
        """The bridge's summary, or a failed one (a process died, or the bridge
        wrote none: it failed, or it had no space left, see its stderr tail)."""
        path = self.out / "bridge_summary.json"
        if not self.failures:
            try:
                return dict(json.loads(path.read_text()))
            except FileNotFoundError:
                if code not in (0, None):
                    self._add_failure("bridge", code)
            except (OSError, ValueError) as exc:
                self._add_failure("bridge", code, f"{path.name} unreadable: {exc}")
        return _failed_summary(self.ls, self.failures)

    def _summary(self, codes: dict[str, int | None]) -> dict[str, Any]:
        if self.rrd_dir is not None and (self.failures or codes.get("bridge") != 0):
            # a process that failed on a full OUT (a bridge with no room for its
            # summary; its own "no space left" line went to a log on that disk)
            # failed for that: said so, not as a process failure
            require_free_space(self.out, RUN_MIN_FREE)
        summary = self._bridge_summary(codes.get("bridge"))
        for rid, code in codes.items():
            # An agent_kill the watch loop had no poll left to see (the run ended first).
            if code == -signal.SIGKILL and rid in self.killable and rid not in self.killed:
                self.killed.append(rid)
            if (
                rid != "bridge"
                and code not in (0, None, -signal.SIGTERM)
                and not (rid in self.killed and code == -signal.SIGKILL)
            ):
                self._add_failure(rid, code)
        _merge_stats(summary, self.stats_dir, self.ls)
        summary["process_failures"] = self.failures
        if self.killable:
            summary["killed_by_fault"] = self.killed
        if self.restartable:
            summary["agent_restarts"] = {
                rid: self.restarts.get(rid, 0) for rid in sorted(self.restartable)
            }
        summary["exit_codes"] = codes
        if self.rrd_dir is not None:
            summary["recordings"] = sorted(str(p) for p in self.rrd_dir.glob("*.rrd"))
            summary["recording_id"] = self.recording_id
        if self.failures:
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
    write_atomic(path, yaml.safe_dump(data, sort_keys=False))
    return path


def _tail(path: Path, n: int = 5) -> str:
    try:
        return "\n".join(path.read_text().splitlines()[-n:])
    except OSError:
        return ""


FAILED_FLEET: dict[str, Any] = {
    "collisions": None,
    "obstacle_collisions": None,
    "robot_collisions": None,
    "visibility_breaks": None,
    "constraint_violations": None,
    "envelope_exits": None,
    "reached_goal": False,
    "goal_time": None,
    "stall": False,
    "stall_time": None,
    "sim_time": None,
    "wall_time": None,
    "steps": None,
    "leader_min_clearance": None,
    "leader_collided": None,
    "passed": False,
    "hard_constraints_ok": None,
    "fault_failures": [],
}
"""The fleet of a run no bridge summary describes: every key of
``Monitor.summary``'s fleet (so the CLI's table prints it), nothing measured."""


def _failed_summary(ls: LoadedScenario, failures: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "fleet": copy.deepcopy(FAILED_FLEET),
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
