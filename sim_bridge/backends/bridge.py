"""The sim bridge: owns the world and the clock, plays every robot's devices.

Each step k it publishes one sense message per robot on
``sim/<fleet>/<robot>/sense`` (the drivers' wire format, drivers/sim/wire.py):
the LiDAR scan when one is due, the camera's detection of the predecessor
(FOV, occlusion, noise; nothing when not visible), exact odometry, and the
leader's world pose (only the leader may localise). In lockstep it then waits
until every robot has answered step k on ``.../cmd_vel`` (a timeout counts a
miss and the missing robot's command is zero: its motors' watchdog), integrates
exactly and checks the step with the same :class:`~sim_bridge.world.monitor.Monitor`
as the in-process backend. It also listens to the robots' q signals so the
summary reports them.

Process faults (``agent_kill``, ``agent_freeze``, sim_bridge/faults/spec.py) are
sent by the bridge itself, to the pids in ``pids_file`` (written by
``platoon-sim``), at the first step whose sim time reaches the fault's start
or end, so they land at the same sim time on every run. ``agent_restart``
kills the agent at ``start`` and at ``end`` asks ``on_respawn`` (platoon-sim,
through a line on the bridge's stdout, :data:`RESPAWN_TAG`) to start it
again; that step the clock waits up to ``startup_timeout`` for the new agent,
so it rejoins at the same sim time on every run. The robot's world pose
never left the bridge; the new agent starts with a fresh controller state.

A robot that missed a step is *silent*: until it answers again, the bridge
waits for it only ``SILENT_GRACE_S`` per step instead of the full step
timeout (a frozen agent would otherwise cost a step timeout per sim step,
hours for a few seconds of sim time). A silent robot's wheels get zero.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from agent.control.leader import vfo_params, waypoint_progress
from agent.control.trace_leader import mirror_clock
from agent.core.joystick_trace import read_trace
from agent.core.keys import FleetKeys
from agent.link.wire import decode_q
from drivers.sim.wire import CmdVelMsg, SenseMsg, SimKeys, decode_cmd_vel
from sim_bridge.backends.runloop import Progress, run_steps, summarise
from sim_bridge.backends.stepper import WorldStepper
from sim_bridge.faults.report import FaultObserver
from sim_bridge.faults.spec import PROCESS_KINDS, FaultSpec
from sim_bridge.scenario import LoadedScenario
from sim_bridge.world.monitor import Monitor
from sim_bridge.world.realism import summary_of

SILENT_GRACE_S = 0.02
"""Wall seconds the bridge waits each step for a robot that missed the last
one (an agent that is alive answers within a few ms; a resumed one catches
up on the newest step)."""


def bridge_zenoh_config(listen: str) -> zenoh.Config:
    """A router on one loopback endpoint, multicast scouting off."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("router"))
    c.insert_json5("listen/endpoints", json.dumps([listen]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


class Bridge:
    def __init__(
        self,
        ls: LoadedScenario,
        session: zenoh.Session,
        telemetry: Any = None,
        step_timeout: float = 2.0,
        startup_timeout: float = 60.0,
        pids_file: str | os.PathLike[str] | None = None,
        on_respawn: Callable[[str], None] | None = None,
    ) -> None:
        self.ls = ls
        self.session = session
        self.telemetry = telemetry
        self.step_timeout = step_timeout
        self.startup_timeout = startup_timeout
        self.stepper = WorldStepper(ls)
        self.ids = ls.ids
        self.index = {rid: i for i, rid in enumerate(self.ids)}
        sc = ls.scenario
        fleet = ls.configs[0].robot.fleet
        self.keys = SimKeys(fleet)
        fcfg = ls.configs[1:]
        self.monitor = Monitor(
            ls.world,
            self.ids,
            self.stepper.radii,
            np.array([c.controller.d_col for c in fcfg]),
            self.stepper.d_con,
            self.stepper.beta_con,
            sc.monitor.stall_seconds,
            sc.monitor.stall_distance,
        )
        self.vfo = vfo_params(ls.configs[0])
        self.waypoints = np.asarray(ls.configs[0].leader.waypoints, dtype=float).reshape(-1, 2)
        self.wp = 0
        self.leader_done = False
        self.trace = None  # leader.trace: done when the replay's clock (mirrored) ends
        self.trace_clock = 0.0
        if ls.configs[0].leader.trace is not None:
            self.trace = read_trace(ls.configs[0].leader.trace)
        m = len(self.ids)
        self._cond = threading.Condition()
        self._cmd: dict[int, CmdVelMsg] = {}
        self._step = 0
        self.q_latest = np.zeros(m - 1)
        self.misses = np.zeros(m, dtype=int)
        self.miss_log: list[tuple[str, int]] = []
        self.malformed = 0
        self.silent = np.zeros(m, dtype=bool)
        self.pids_file = pids_file
        self._pids: dict[str, int] | None = None
        self.process_faults = [f for f in sc.faults if f.kind in PROCESS_KINDS]
        if self.process_faults and pids_file is None:
            raise ValueError("pids_file: process faults need the agents' pids (--pids-file)")
        self._sent: set[tuple[int, str]] = set()
        self._frozen: set[str] = set()
        self.on_respawn = on_respawn
        """``agent_restart``: asks whoever started the agents to start this one
        again (``platoon-sim`` reads a line on the bridge's stdout)."""
        self._rejoin: set[int] = set()
        self.dead: set[int] = set()
        """Robots whose agent the bridge killed (agent_kill, agent_restart until
        the respawn): their wheels get zero and nobody waits for them."""
        """Restarted robots the clock waits for (``startup_timeout``)."""
        self._t_wall0 = time.monotonic()
        self.observer = FaultObserver(
            sc.faults, self.ids, sc.dt, float(min(c.safety.q_timeout for c in ls.configs))
        )
        block = zenoh.CongestionControl.BLOCK  # lockstep: never drop a step
        self._pubs = [
            session.declare_publisher(self.keys.sense(r), congestion_control=block, express=True)
            for r in self.ids
        ]
        self._subs = [session.declare_subscriber(self.keys.all_cmd_vel(), self._on_cmd)]
        fk = FleetKeys(fleet)
        for j, rid in enumerate(self.ids[1:]):
            self._subs.append(session.declare_subscriber(fk.q(rid), self._q_handler(j)))

    # -- zenoh callbacks (latch only) ------------------------------------------

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        try:
            robot = str(sample.key_expr).split("/")[-2]
            msg = decode_cmd_vel(sample.payload.to_bytes())
            i = self.index.get(robot)
            with self._cond:
                if msg is None or i is None:
                    self.malformed += 1
                    return
                if msg.step == self._step:
                    self._cmd[i] = msg
                    self._cond.notify_all()
        except Exception:
            self.malformed += 1

    def _q_handler(self, j: int) -> Callable[[zenoh.Sample], None]:
        def cb(sample: zenoh.Sample) -> None:
            try:
                msg = decode_q(sample.payload.to_bytes())
                if msg is not None:
                    self.q_latest[j] = msg.q
            except Exception:
                pass

        return cb

    # -- one step ---------------------------------------------------------------

    def _publish(self) -> None:
        st = self.stepper
        sen = st.sense()
        odo = st.odometry()
        P = st.poses
        payloads = []
        # realism (sim_bridge/world/realism.py): a timed camera sends each frame's
        # detection once, when it is delivered (the agent ages it between frames);
        # each robot's clock runs ahead by its own offset
        cam = st.cam_timing
        off = st.clock_offset
        for i in range(len(self._pubs)):
            det = None
            if i > 0 and sen.visible[i - 1] and (cam is None or cam.fresh[i - 1]):
                det = (float(sen.rel[i - 1, 0]), float(sen.rel[i - 1, 1]), 1.0)
            x, y, th, u, w = (float(v) for v in odo[i])
            msg = SenseMsg(
                step=sen.step,
                sim_time=sen.t + float(off[i]),
                odom=(x, y, th, u, w),
                leader_pose=(float(P[0, 0]), float(P[0, 1]), float(P[0, 2])) if i == 0 else None,
                detection=det,
                scan=sen.scans[i] if sen.new_scan else None,
            )
            payloads.append(msg.encode())
        self._last_senses = sen
        self._last_payloads = payloads
        self._republish()

    def _collect(
        self, timeout: float, resend: float | None = None, must: set[int] | None = None
    ) -> dict[int, CmdVelMsg]:
        """Commands for this step; a silent robot gets only a grace unless it is
        in ``must`` (a restarted agent rejoining)."""
        t0 = time.monotonic()
        deadline = t0 + timeout
        grace = t0 + min(timeout, SILENT_GRACE_S)
        next_resend = t0 + (resend or timeout)
        must = must or set()
        # a robot whose agent we killed is not waited for at all (not even the
        # silent grace): it cannot answer until it is started again (``must``)
        expected = [i for i in range(len(self.ids)) if i not in self.dead or i in must]
        live = [i for i in expected if not self.silent[i] or i in must]
        with self._cond:
            while not all(i in self._cmd for i in expected):
                now = time.monotonic()
                if now >= deadline:
                    break
                if now >= grace and all(i in self._cmd for i in live):
                    break  # only silent robots missing: they had their grace
                if resend is not None and now >= next_resend:
                    self._cond.release()
                    try:
                        self._republish()
                    finally:
                        self._cond.acquire()
                    next_resend = now + resend
                wake = min(deadline, next_resend)
                if len(live) < len(expected):
                    wake = min(wake, max(grace, now + 0.001))
                self._cond.wait(wake - now)
            got = dict(self._cmd)
        return got

    def _republish(self) -> None:
        """Send the step's sense messages (again, at start-up: agents may
        subscribe late)."""
        for pub, payload in zip(self._pubs, self._last_payloads, strict=True):
            pub.put(payload)

    def step(self) -> bool:
        """Advance one step; False when the start-up handshake failed."""
        st = self.stepper
        k = st.k
        with self._cond:
            self._step = k
            self._cmd = {}
        P = st.poses.copy()
        if self.process_faults:
            self._apply_process_faults(st.t)
        self._publish()
        if k == 0:
            got = self._collect(self.startup_timeout, resend=0.1)
            if len(got) < len(self.ids):
                return False
        elif self._rejoin:
            # a restarted agent subscribes late: resend, and hold the clock for it
            got = self._collect(self.startup_timeout, resend=0.1, must=self._rejoin)
            for i in list(self._rejoin):
                back = i in got
                self.monitor.event(
                    st.t,
                    self.ids[i],
                    "fault",
                    "restarted agent rejoined" if back else "restarted agent did not answer",
                )
                self._rejoin.discard(i)
                self._pids = None  # platoon-sim wrote its new pid
        else:
            got = self._collect(self.step_timeout)
        u = np.zeros(len(self.ids))
        w = np.zeros(len(self.ids))
        for i in range(len(self.ids)):
            if i in got:
                u[i], w[i] = got[i].u, got[i].omega
                self.silent[i] = False
            else:
                self.silent[i] = True
                self.misses[i] += 1
                if len(self.miss_log) < 50:
                    self.miss_log.append((self.ids[i], k))
        self.leader_done = self.leader_done or self._leader_done(P, u[0], w[0])
        diag = {
            "exit_d": np.zeros(len(self.ids) - 1, bool),
            "exit_b": np.zeros(len(self.ids) - 1, bool),
            "q_out": self.q_latest.copy(),
        }
        self.monitor.update(st.t, P, diag, self.leader_done, los=self._last_senses.los_clearance)
        self.observer.update(st.t, u)
        st.advance(u, w)
        if self.telemetry is not None:
            self._log(P)
        return True

    def _leader_done(self, P: np.ndarray, u: float, w: float) -> bool:
        """The leader's goal, judged from ground truth (waypoints) or, for a trace
        replay, from its clock reconstructed from its command (trace_leader.py)."""
        if self.trace is not None:
            dt = self.ls.scenario.dt
            self.trace_clock = mirror_clock(self.trace, self.trace_clock, u, w, dt, self.vfo)
            return bool(self.trace_clock >= self.trace[-1, 0])
        self.wp, done = waypoint_progress(self.vfo, self.wp, P[0, 0], P[0, 1], self.waypoints)
        return done

    # -- process faults ------------------------------------------------------------

    def _pid(self, robot: str) -> int | None:
        if self._pids is None:
            try:
                with open(self.pids_file) as f:  # type: ignore[arg-type]
                    self._pids = {k: int(v) for k, v in json.load(f).items()}
            except (OSError, ValueError):
                return None  # not written yet: tried again next step
        return self._pids.get(robot)

    def _signal(self, j: int, robot: str, sig: signal.Signals, t: float, what: str) -> None:
        if (j, what) in self._sent:
            return
        pid = self._pid(robot)
        if pid is None:
            if (j, "warned") not in self._sent:
                self._sent.add((j, "warned"))
                self.monitor.event(t, robot, "fault", f"no pid for {robot}: {sig.name} delayed")
            return
        self._sent.add((j, what))
        ok = True
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            ok = False
        if sig == signal.SIGKILL:
            self.dead.add(self.index[robot])
        if sig == signal.SIGSTOP and ok:
            self._frozen.add(robot)
        elif sig == signal.SIGCONT:
            self._frozen.discard(robot)
        self.observer.signals.append(
            {
                "robot": robot,
                "signal": sig.name,
                "sim_time": round(t, 4),
                "wall_time": round(time.monotonic() - self._t_wall0, 3),
                "delivered": ok,
            }
        )
        self.monitor.event(t, robot, "fault", f"{sig.name} sent to its agent (pid {pid})")

    def _respawn(self, j: int, f: FaultSpec, t: float) -> None:
        if (j, "respawn") in self._sent or (j, "kill") not in self._sent:
            return
        robot = f.robot
        self._sent.add((j, "respawn"))
        if math.isinf(f.end):
            self.observer.ended(f, t)  # the report's window: [start, restart)
        self._rejoin.add(self.index[robot])
        self.dead.discard(self.index[robot])
        if self.on_respawn is not None:
            self.on_respawn(robot)
        self.observer.signals.append(
            {
                "robot": robot,
                "signal": "respawn",
                "sim_time": round(t, 4),
                "wall_time": round(time.monotonic() - self._t_wall0, 3),
                "delivered": self.on_respawn is not None,
            }
        )
        self.monitor.event(t, robot, "fault", "restart requested; clock held until it answers")

    def _apply_process_faults(self, t: float) -> None:
        eps = 1e-9
        for j, f in enumerate(self.process_faults):
            if f.kind in ("agent_kill", "agent_restart") and t >= f.start - eps:
                self._signal(j, f.robot, signal.SIGKILL, t, "kill")
            if f.kind == "agent_restart" and (math.isinf(f.end) or t >= f.end - eps):
                self._respawn(j, f, t)
            elif f.kind == "agent_freeze":
                if f.start - eps <= t < f.end - eps:
                    self._signal(j, f.robot, signal.SIGSTOP, t, "stop")
                elif t >= f.end - eps and (j, "stop") in self._sent:
                    self._signal(j, f.robot, signal.SIGCONT, t, "cont")

    def thaw(self) -> None:
        """Continue every agent this bridge froze (a stopped process acts on no
        signal but SIGKILL and SIGCONT)."""
        self._thaw()

    def _thaw(self) -> None:
        """Never leave an agent stopped (a stopped process ignores SIGTERM)."""
        for robot in list(self._frozen):
            pid = self._pid(robot)
            if pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
            self._frozen.discard(robot)

    def _log(self, P: np.ndarray) -> None:
        from sim_bridge.telemetry import log_platoon_step

        log_platoon_step(
            self.telemetry, self.ls, self.stepper.radii, self.stepper.t, P, self._last_senses
        )

    def run(self, progress: Progress | None = None, progress_every: float = 5.0) -> dict[str, Any]:
        if self.telemetry is not None:
            from sim_bridge.telemetry import log_world_of

            log_world_of(self.telemetry, self.ls.world)

        def info() -> dict[str, Any]:
            return {
                "waypoint": self.wp,
                "leader_done": self.leader_done,
                "q_leader": round(float(self.q_latest[0]), 3),
                "misses": int(self.misses.sum()),
            }

        try:
            wall, handshake_ok = run_steps(
                self.ls, self.monitor, self.step, info, progress, progress_every
            )
        finally:
            self._thaw()
        return summarise(
            self.ls,
            self.monitor,
            wall,
            "multiprocess",
            handshake_ok=handshake_ok,
            lockstep_misses={r: int(m) for r, m in zip(self.ids, self.misses, strict=True)},
            lockstep_miss_steps=self.miss_log,
            bridge_malformed=self.malformed,
            faults=self.observer.report(self.monitor.t),
            detections_dropped={
                r: int(n) for r, n in zip(self.ids[1:], self.stepper.dropped, strict=True)
            },
            spurious_returns={
                r: int(n) for r, n in zip(self.ids[1:], self.stepper.spurious, strict=True)
            },
            final_poses=self.stepper.poses.tolist(),
            **summary_of(self.ls, self.stepper),
        )

    def close(self) -> None:
        self._thaw()
        for e in self._subs + self._pubs:
            with contextlib.suppress(Exception):
                e.undeclare()
