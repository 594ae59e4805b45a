"""Simulation scenarios: one YAML per course (world, robots, leader, sensors).

A scenario names a robot parameter set (a robot YAML under ``configs/``) that
every robot of the platoon shares; the first robot listed is the leader, each
next one follows the one before it. ``overrides`` (dotted paths) are applied
to every robot's config, e.g. ``controller.q_reading: printed``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from agent.core.config import RobotConfig, _read_yaml, robot_config_from_dict, set_path
from agent.core.keys import id_problem
from agent.core.schema import ConfigError, load_dataclass, require, to_dict
from sim_bridge.faults.spec import FaultSpec, check_robot
from sim_bridge.world.realism import IDEAL, Realism, RealismConfig, normalise, resolve
from sim_bridge.world.rendered_camera import RenderedCameraConfig
from sim_bridge.world.sensors import CameraConfig, LidarConfig
from sim_bridge.world.world import World, WorldConfig

MAX_COORD = 1e6
"""Largest |coordinate| (m) of a scenario: beyond it squared distances overflow."""
MAX_STEPS = 1e8
"""A run of more steps than this (11.6 days at dt = 0.01 s) is a typo, not a soak."""


@dataclass
class RobotStart:
    id: str
    pose: list[float]

    def validate(self) -> None:
        require(not id_problem(self.id), "id", self.id, id_problem(self.id))
        require(len(self.pose) == 3, "pose", self.pose, "a start pose is [x, y, theta]")
        require(
            all(abs(v) <= MAX_COORD for v in self.pose),
            "pose",
            self.pose,
            f"coordinates must be within +-{MAX_COORD:g}",
        )


@dataclass
class ScenarioLeader:
    waypoints: list[list[float]] = field(default_factory=list)
    cruise_speed: float | None = None
    laps: int = 1
    """Drive the waypoint list this many times (a closed course for soak runs:
    the list is repeated, so the goal is the last waypoint of the last lap)."""
    goal_tolerance: float | None = None
    """m; None: the robot config's ``leader.goal_tolerance`` (the goal counts as reached
    within it)."""
    waypoint_tolerance: float | None = None
    """m; None: the robot config's ``leader.waypoint_tolerance``."""
    trace: str | None = None
    """A recorded joystick trace (CSV ``t,u,w``, relative to the scenario file) the
    leader replays instead of driving to waypoints (agent/control/trace_leader.py)."""

    def validate(self) -> None:
        require(
            len(self.waypoints) >= 1 or self.trace is not None,
            "waypoints",
            self.waypoints,
            "need at least one (or a trace)",
        )
        require(1 <= self.laps <= 10_000, "laps", self.laps, "must be in [1, 10000]")
        for i, wp in enumerate(self.waypoints):
            require(len(wp) == 2, f"waypoints[{i}]", wp, "a waypoint is [x, y]")
            require(
                all(abs(v) <= MAX_COORD for v in wp),
                f"waypoints[{i}]",
                wp,
                f"coordinates must be within +-{MAX_COORD:g}",
            )


@dataclass
class MonitorConfig:
    stall_seconds: float = 30.0
    """The leader short of its goal and moving less than stall_distance in this
    long is a stall: reported, and the run ends (not waited out)."""
    stall_distance: float = 0.05
    settle_seconds: float = 10.0
    """After the leader reaches its goal the run goes on this long, so the
    followers' last passages are checked too."""

    def validate(self) -> None:
        require(self.stall_seconds > 0, "stall_seconds", self.stall_seconds, "must be > 0")
        require(self.stall_distance > 0, "stall_distance", self.stall_distance, "must be > 0")


@dataclass
class Scenario:
    name: str
    world: WorldConfig
    robots: list[RobotStart]
    leader: ScenarioLeader
    description: str = ""
    robot_config: str = "../study_a.yaml"
    fleet: str = "sim"
    overrides: dict[str, Any] = field(default_factory=dict)
    duration: float = 120.0
    dt: float = 0.01
    seed: int = 0
    lidar: LidarConfig = field(default_factory=LidarConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    rendered_camera: RenderedCameraConfig = field(default_factory=RenderedCameraConfig)
    """Render each follower's view and run the real ball detector on it."""
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    expect: Literal["pass", "stall"] = "pass"
    """``stall``: a shipped known-limitation course (documented in docs)."""
    faults: list[FaultSpec] = field(default_factory=list)
    realism: RealismConfig = field(default_factory=RealismConfig)
    """The imperfections of real robots (docs/realism.md): ``realism: realistic``
    for the robot config's defaults, or a mapping that sets fields; all off by default."""

    def validate(self) -> None:
        require(self.duration > 0, "duration", self.duration, "must be > 0")
        require(0 < self.dt <= 0.1, "dt", self.dt, "must be in (0, 0.1]")
        require(self.seed >= 0, "seed", self.seed, "must be >= 0")
        require(
            self.duration / self.dt <= MAX_STEPS,
            "duration",
            self.duration,
            f"is more than {MAX_STEPS:.0e} steps of dt = {self.dt:g} s",
        )
        require(not id_problem(self.fleet), "fleet", self.fleet, id_problem(self.fleet))
        for key in self.overrides:
            require(
                key.split(".")[0] != "robot",
                f"overrides.{key}",
                self.overrides[key],
                "the scenario sets each robot's identity (robot.*) from its robots list",
            )
        require(len(self.robots) >= 2, "robots", len(self.robots), "a platoon needs >= 2 robots")
        ids = [r.id for r in self.robots]
        require(len(set(ids)) == len(ids), "robots", ids, "robot ids must be unique")
        for i, f in enumerate(self.faults):
            check_robot(f, ids, f"faults[{i}]")


@dataclass
class LoadedScenario:
    """A validated scenario with its world and one validated config per robot."""

    scenario: Scenario
    path: Path
    world: World
    configs: list[RobotConfig]
    realism: Realism = IDEAL
    """The ``realism:`` section resolved for the scenario's robot config."""

    @property
    def ids(self) -> list[str]:
        return [r.id for r in self.scenario.robots]

    def start_poses(self) -> np.ndarray:
        return np.array([r.pose for r in self.scenario.robots], dtype=float)


def robot_dict_for(base: dict[str, Any], sc: Scenario, i: int) -> dict[str, Any]:
    """The raw robot config of robot i of the platoon (before validation)."""
    data = copy.deepcopy(base)
    ids = [r.id for r in sc.robots]
    ident = data.setdefault("robot", {})
    ident.update(
        {
            "id": ids[i],
            "fleet": sc.fleet,
            "role": "leader" if i == 0 else "follower",
            "predecessor": None if i == 0 else ids[i - 1],
            "follower": ids[i + 1] if i + 1 < len(ids) else None,
        }
    )
    lead = data.setdefault("leader", {})
    lead["waypoints"] = [list(w) for w in sc.leader.waypoints] * sc.leader.laps
    for key in ("cruise_speed", "goal_tolerance", "waypoint_tolerance", "trace"):
        value = getattr(sc.leader, key)
        if value is not None:  # else the robot config's (its validation checks the range)
            lead[key] = value
    for k, v in sc.overrides.items():
        set_path(data, k, v)
    return data


def check_start(ls: LoadedScenario) -> None:
    """Conditions (6, 7): every follower starts with its predecessor in view,
    inside (d_col, d_con), with a clear LOS, and every robot clear of obstacles."""
    poses = ls.start_poses()
    for i, cfg in enumerate(ls.configs):
        r = cfg.geometry.radius
        cl = float(ls.world.clearance(poses[i : i + 1, :2])[0])
        b = ls.world.bounds
        x, y = float(poses[i, 0]), float(poses[i, 1])
        if b is not None and not (b[0] <= x <= b[2] and b[1] <= y <= b[3]):
            why = f"starts outside the world's bounds {[float(v) for v in b]}"
        elif cl <= 0:
            why = f"starts inside an obstacle ({-cl:.3f} m deep)"
        else:
            why = f"starts {cl:.3f} m from an obstacle, less than its radius {r:g} (eq. 7)"
        require(cl > r, f"robots[{i}].pose", [round(float(v), 6) for v in poses[i]], why)
        if i == 0:
            continue
        c = cfg.controller
        dx, dy = poses[i - 1, :2] - poses[i, :2]
        d = math.hypot(dx, dy)
        beta = math.atan2(
            math.sin(math.atan2(dy, dx) - poses[i, 2]), math.cos(math.atan2(dy, dx) - poses[i, 2])
        )
        require(
            c.d_col < d < c.d_con,
            f"robots[{i}].pose",
            [float(v) for v in poses[i]],
            f"distance to predecessor {d:.3f} m not in "
            f"(d_col, d_con) = ({c.d_col}, {c.d_con}) (eq. 6)",
        )
        require(
            abs(beta) < c.beta_con,
            f"robots[{i}].pose",
            [float(v) for v in poses[i]],
            f"bearing to predecessor {beta:.3f} rad not within beta_con = {c.beta_con} (eq. 6)",
        )
        los = float(ls.world.segment_clearance(poses[i : i + 1, :2], poses[i - 1 : i, :2])[0])
        require(
            los > 0,
            f"robots[{i}].pose",
            [float(v) for v in poses[i]],
            "line of sight blocked (eq. 7)",
        )


def _check_magnitudes(node: Any, path: str) -> None:
    """Every number of the world within +-MAX_COORD (ConfigError naming the first one)."""
    stack = [(path, node)]
    while stack:
        where, value = stack.pop()
        if isinstance(value, dict):
            stack.extend(reversed([(f"{where}.{k}", v) for k, v in value.items()]))
        elif isinstance(value, list | tuple):
            stack.extend(reversed([(f"{where}[{i}]", v) for i, v in enumerate(value)]))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            require(abs(value) <= MAX_COORD, where, value, f"must be within +-{MAX_COORD:g}")


def check_waypoints(ls: LoadedScenario) -> None:
    """Every waypoint of the leader inside the world's bounds and clear of obstacles by
    the leader's radius (else the run would only end "goal not reached")."""
    sc = ls.scenario
    if "leader.waypoints" in sc.overrides:
        field_name, waypoints = "overrides.leader.waypoints", ls.configs[0].leader.waypoints
    else:
        field_name, waypoints = "leader.waypoints", sc.leader.waypoints
    if not waypoints:
        return
    r = ls.configs[0].geometry.radius
    pts = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    clear = ls.world.clearance(pts)
    b = ls.world.bounds
    for i, (x, y) in enumerate(pts):
        where, wp = f"{field_name}[{i}]", [float(x), float(y)]
        if b is not None and not (b[0] <= x <= b[2] and b[1] <= y <= b[3]):
            raise ConfigError(where, wp, f"outside the world's bounds {list(b)}")
        if clear[i] < 0:
            raise ConfigError(where, wp, "inside an obstacle")
        if clear[i] < r:
            raise ConfigError(
                where,
                wp,
                f"{clear[i]:.3f} m from an obstacle, less than the leader's radius {r:g}",
            )


SCENARIO_ONLY = frozenset(
    {
        *("name", "description", "robot_config", "fleet", "duration", "dt", "seed"),
        *("world", "robots", "lidar", "camera", "rendered_camera", "monitor", "expect"),
        "faults",
        "realism",
    }
)
"""Top-level scenario keys no robot config has: ``--set dt=0.001`` or
``--set monitor.stall_seconds=90`` changes the scenario; every other path (also
``leader.*``, which the scenario copies into the leader's config) every robot's config."""


def load_scenario(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> LoadedScenario:
    """Read and validate a scenario and the configs of all its robots.

    ``overrides`` are ``--set PATH=VALUE`` items: a path starting with one of
    :data:`SCENARIO_ONLY` sets that scenario field, any other a field of every
    robot's config (``controller.q_reading=printed``)."""
    p = Path(path)
    data = _read_yaml(p)
    if not isinstance(data, dict):
        raise ConfigError("", data, "the top level must be a mapping", str(p))
    normalise(data)  # realism: NAME is {profile: NAME}, before and after --set
    _apply_overrides(data, overrides, p)
    normalise(data)
    sc, world = _scenario_and_world(data, p)
    if sc.leader.trace is not None:  # relative to the scenario; the agents run elsewhere
        sc.leader.trace = str((p.parent / sc.leader.trace).resolve())
    base = _base_robot_config(sc, p)
    configs = []
    for i in range(len(sc.robots)):
        configs.append(robot_config_from_dict(robot_dict_for(base, sc, i), f"{p} (robot {i})"))
    ls = LoadedScenario(sc, p, world, configs, resolve(sc.realism, configs[0]))
    try:
        check_start(ls)
        check_waypoints(ls)
    except ConfigError as exc:
        raise exc.in_file(str(p)) from None
    return ls


def _apply_overrides(data: dict[str, Any], overrides: Sequence[str], p: Path) -> None:
    """Add each ``--set PATH=VALUE`` to the scenario's ``overrides`` mapping (not ``robot.*``)."""
    for item in overrides:
        from agent.core.config import parse_override

        try:
            k, v = parse_override(item)
        except ConfigError as exc:
            raise exc.in_file(str(p)) from None
        if k.split(".")[0] in SCENARIO_ONLY:
            # the scenario's own fields (dt, duration, monitor.*, lidar.*, ...): the
            # same --set syntax, applied to the scenario before it is validated
            try:
                set_path(data, k, v)
            except ConfigError as exc:
                raise exc.in_file(str(p)) from None
            normalise(data)  # --set realism=realistic then --set realism.motor.tau=0.3
            continue
        if k.split(".")[0] == "robot":
            raise ConfigError(
                f"--set {k}",
                v,
                "would give every robot the same identity; the scenario's robots list "
                "sets each robot's id, fleet, predecessor and follower",
                str(p),
            )
        section = data.setdefault("overrides", {})
        if not isinstance(section, dict):
            raise ConfigError("overrides", section, "must be a mapping", str(p))
        section[k] = v


def _scenario_and_world(data: dict[str, Any], p: Path) -> tuple[Scenario, World]:
    try:
        sc = load_dataclass(Scenario, data)
        _check_magnitudes(to_dict(sc.world), "world")
        world = World.from_config(sc.world)
    except ConfigError as exc:
        raise exc.in_file(str(p)) from None
    except ValueError as exc:
        fld, _, reason = str(exc).partition(": ")
        raise ConfigError(f"world.{fld}", None, reason or str(exc), str(p)) from None
    return sc, world


def _base_robot_config(sc: Scenario, p: Path) -> dict[str, Any]:
    """The robot YAML the scenario names (``robot_config``, relative to it), as a mapping."""
    base_path = (p.parent / sc.robot_config).resolve()
    if not base_path.exists():
        from configs import resolve

        base_path = resolve(sc.robot_config, "robot")  # a shipped name: study_a, amigobot
        if not base_path.is_absolute():
            base_path = (p.parent / sc.robot_config).resolve()
    try:
        base = _read_yaml(base_path)
    except ConfigError as exc:
        reason = f"{exc.reason} ({base_path})"
        if sc.robot_config == Scenario.robot_config:  # the default: likely not set
            reason += "; robot_config is not set and defaults to ../study_a.yaml beside the "
            reason += "scenario: set it to a robot YAML or a shipped name (study_a)"
        raise ConfigError("robot_config", sc.robot_config, reason, str(p)) from None
    if base is None:
        base = {}
    if not isinstance(base, dict):
        raise ConfigError(
            "robot_config",
            sc.robot_config,
            f"{base_path} holds a {type(base).__name__}, not a robot config mapping",
            str(p),
        )
    return base


def add_faults(ls: LoadedScenario, specs: list[str], backend: str) -> None:
    """Append ``--fault`` specs to the scenario's faults and check that the
    backend can inject every fault (raises ConfigError, one line)."""
    from sim_bridge.faults.spec import INPROCESS_ONLY, PROCESS_KINDS, parse_fault_spec

    for text in specs:
        f = parse_fault_spec(text)
        check_robot(f, ls.ids, "fault")
        ls.scenario.faults.append(f)
    for i, f in enumerate(ls.scenario.faults):
        wrong = PROCESS_KINDS if backend == "inprocess" else INPROCESS_ONLY
        if f.kind in wrong:
            other = "multi-process" if backend == "inprocess" else "in-process"
            raise ConfigError(f"faults[{i}].kind", f.kind, f"only the {other} backend injects it")


def load_run(
    path: str | Path,
    overrides: list[str],
    faults: list[str],
    backend: str,
    duration: float | None = None,
    seed: int | None = None,
) -> LoadedScenario:
    """A scenario as a run uses it: loaded with its ``--set`` overrides, the
    ``--fault`` specs added and checked for the backend, ``--duration`` and
    ``--seed`` applied. Raises ConfigError (one line) before anything starts."""
    if duration is not None:
        require(math.isfinite(duration) and duration > 0, "--duration", duration, "must be > 0")
    if seed is not None:
        require(0 <= seed < 2**63, "--seed", seed, "must be in [0, 2**63)")
    ls = load_scenario(path, overrides)
    add_faults(ls, faults, backend)
    if duration is not None:
        require(
            duration / ls.scenario.dt <= MAX_STEPS,
            "--duration",
            duration,
            f"is more than {MAX_STEPS:.0e} steps of dt = {ls.scenario.dt:g} s",
        )
        ls.scenario.duration = duration
    if seed is not None:
        ls.scenario.seed = seed
    return ls
