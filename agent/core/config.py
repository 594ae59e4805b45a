"""The robot's configuration: one YAML file per robot, validated at load.

Field names follow the paper (Anogiatis, Trakas, Bechlioulis 2024). The
cross-field conditions are the ones its guarantees need:

* ``d_col > r_prev + r`` (Sec. 3, below eq. 2),
* ``d_col < d_des < d_con`` (Problem 1),
* ``0 < beta_con < pi/2`` (needed by 1/cos(beta) in eq. 20),
* ``zeta_d < d_con``, ``zeta_beta < beta_con`` (below eq. 25),
* ``0 < eps < 1`` (projection, eq. 30),
* the diamond of eq. 22 inside the wheel limit of eq. 2:
  ``u_max <= a`` and ``w_max <= a / b``.

Every violation is a :class:`~agent.core.schema.ConfigError` naming the field.
Unknown keys are errors: a typo must never silently fall back to a default.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from agent.core.keys import id_problem
from agent.core.schema import ConfigError, load_dataclass, require

QReading = Literal["printed", "excess", "width", "guarded"]
ObstacleSign = Literal["printed", "closing"]
StartEnvelope = Literal["printed", "centred"]
FollowerMask = Literal["none", "sector"]
ScanFilter = Literal["none", "isolated"]


@dataclass
class RobotIdentity:
    """Who this robot is and who it follows (the platoon is a chain)."""

    id: str = "r0"
    fleet: str = "default"
    role: Literal["leader", "follower"] = "follower"
    predecessor: str | None = None
    follower: str | None = None

    def validate(self) -> None:
        for name in ("id", "fleet", "predecessor", "follower"):
            v = getattr(self, name)
            if v is None:
                continue
            problem = id_problem(v)
            require(not problem, name, v, problem)
        if self.role == "follower":
            require(
                self.predecessor is not None,
                "predecessor",
                None,
                "a follower needs a predecessor id",
            )
        else:
            require(
                self.predecessor is None,
                "predecessor",
                self.predecessor,
                "the leader has no predecessor",
            )
        require(
            self.predecessor != self.id,
            "predecessor",
            self.predecessor,
            "a robot cannot follow itself",
        )
        require(
            self.follower != self.id,
            "follower",
            self.follower,
            "a robot cannot be its own follower",
        )
        require(
            self.follower is None or self.follower != self.predecessor,
            "follower",
            self.follower,
            "the follower cannot also be the predecessor",
        )


@dataclass
class Geometry:
    """Disc robot of radius ``radius``; differential drive with half wheel base
    ``half_wheelbase`` (b) and wheel-speed limit ``max_wheel_speed`` (a), eq. 2."""

    radius: float = 0.2
    half_wheelbase: float = 0.15
    max_wheel_speed: float = 0.5
    predecessor_radius: float = 0.2

    def validate(self) -> None:
        for name in ("radius", "half_wheelbase", "max_wheel_speed", "predecessor_radius"):
            require(getattr(self, name) > 0, name, getattr(self, name), "must be > 0")


@dataclass
class ControllerConfig:
    """Parameters of the follower law, eqs. (8)-(30), plus the readings the
    printed text leaves open (see docs/control-law.md)."""

    d_des: float = 1.0
    d_col: float = 0.5
    d_con: float = 4.0
    beta_con: float = 0.48
    lam: float = 1.0
    rho_inf_d: float = 0.1
    rho_inf_beta: float = 0.1
    k_d: float = 1.0
    k_beta: float = 1.0
    delta: float = 0.5
    eps: float = 0.75
    u_max: float = 0.5
    w_max: float = 0.56
    zeta_d: float = 0.5
    zeta_beta: float | None = None
    """Defaults to 0.85 beta_con, the value of all three of the paper's studies."""
    q_reading: QReading = "guarded"
    obstacle_sign: ObstacleSign = "closing"
    guard_margin_d: float = 0.5
    """``guarded`` reading: start slowing the predecessor this far before ``d_con``."""
    guard_margin_beta: float = 0.1
    """``guarded`` reading: start slowing the predecessor this far (rad) before ``beta_con``."""
    envelope_margin: float = 1e-3
    """Normalised errors are clamped to (m, 1-m) before the log of Step 2."""
    min_gap: float | None = None
    """Smallest allowed rho_hi - rho_lo after a discrete step (default: rho_inf)."""
    f_max: float = 50.0
    """Cap of each obstacle term f_l, f_r (1/m): keeps the rates finite as a
    clearance reaches zero; the projection bounds the envelope anyway."""
    mask_margin: float = 0.15
    """Scan points within predecessor_radius + mask_margin of the camera's
    estimate are the predecessor itself, not an obstacle."""
    start_envelope: StartEnvelope = "centred"
    """Initial performance functions: ``printed`` (the values below eq. 29, the
    widest envelope, centred beyond d_des) or ``centred`` (the widest envelope
    inside the projection sets of eq. 30 centred on the first measured error:
    nobody must back off, so start-up does not cascade down the platoon)."""
    follower_mask: FollowerMask = "sector"
    """``sector``: a robot with a follower ignores scan points in the sector
    behind it where that follower is expected (half-angle
    ``follower_mask_angle``), so its own follower does not feed f_l, f_r (the
    paper defines them from the static obstacles); ``none``: every return counts."""
    follower_mask_angle: float = 1.0
    """Half-angle (rad) about straight behind of the follower mask."""
    beta_envelope_share: float = 1.0
    """Bearing priority (ours): the bearing envelope's projection sets (eq. 30) are
    those of ``beta_envelope_share * beta_con``, so avoidance can push the tracked
    bearing only that far and the rest of the field of view absorbs camera latency and
    motor lag; 1: the printed law (agent/control/apc.py ``ApcParams.intervals``)."""
    scan_filter: ScanFilter = "none"
    """``isolated``: a scan return with no neighbouring beam's return within
    ``scan_filter_radius`` is a ghost (dust, a reflection, a glint: the "sudden and
    extreme measurements" of the paper's experiment, Sec. 5.3) and feeds no obstacle
    term; ``none``: every return counts (agent/control/perception.py, docs/results.md)."""
    scan_filter_radius: float = 0.15
    """m; a real surface returns on neighbouring beams closer than this (360 beams:
    1 degree, 0.14 m apart at 8 m)."""
    loop_delay: float = 0.0
    """s; the loop's dead time (camera latency + half a frame period + the motor's lag
    tau). When > 0, k_d and k_beta are each capped at ``pi rho_inf / (8 loop_delay)``,
    half the edge past which the law rings and the envelope widens (the paper's Remark 4 made
    a rule: agent/control/gains.py, docs/results.md); 0: the gains as set."""

    def __post_init__(self) -> None:
        if self.zeta_beta is None:
            self.zeta_beta = 0.85 * self.beta_con
        if self.min_gap is None:
            self.min_gap = min(self.rho_inf_d, self.rho_inf_beta)

    def validate(self) -> None:
        assert self.zeta_beta is not None and self.min_gap is not None  # set by __post_init__
        positive = (
            "d_des",
            "d_col",
            "d_con",
            "beta_con",
            "lam",
            "rho_inf_d",
            "rho_inf_beta",
            "k_d",
            "k_beta",
            "delta",
            "u_max",
            "w_max",
            "zeta_d",
            "zeta_beta",
            "guard_margin_d",
            "guard_margin_beta",
            "f_max",
            "envelope_margin",
        )
        for name in positive:
            require(getattr(self, name) > 0, name, getattr(self, name), "must be > 0")
        require(self.mask_margin >= 0, "mask_margin", self.mask_margin, "must be >= 0")
        ld = self.loop_delay
        require(
            isinstance(ld, int | float) and math.isfinite(ld) and 0 <= ld <= 10,
            "loop_delay",
            ld,
            "must be a number of seconds in [0, 10]",
        )
        r = self.scan_filter_radius
        require(r > 0, "scan_filter_radius", r, "must be > 0")
        b = self.beta_envelope_share
        require(0 < b <= 1, "beta_envelope_share", b, "must be in (0, 1]")
        require(
            b * self.beta_con > self.rho_inf_beta,
            "beta_envelope_share",
            b,
            f"leaves no bearing envelope: share x beta_con must exceed rho_inf_beta = "
            f"{self.rho_inf_beta}",
        )
        require(
            0 <= self.follower_mask_angle < math.pi,
            "follower_mask_angle",
            self.follower_mask_angle,
            "must be in [0, pi)",
        )
        require(
            self.d_col < self.d_des,
            "d_des",
            self.d_des,
            f"must exceed d_col = {self.d_col} (d_col < d_des < d_con)",
        )
        require(
            self.d_des < self.d_con,
            "d_des",
            self.d_des,
            f"must be below d_con = {self.d_con} (d_col < d_des < d_con)",
        )
        require(
            self.beta_con < math.pi / 2,
            "beta_con",
            self.beta_con,
            "must be in (0, pi/2): eq. 20 divides by cos(beta)",
        )
        require(
            self.zeta_d < self.d_con,
            "zeta_d",
            self.zeta_d,
            f"must be below d_con = {self.d_con} (eq. 25)",
        )
        require(
            self.zeta_beta < self.beta_con,
            "zeta_beta",
            self.zeta_beta,
            f"must be below beta_con = {self.beta_con} (eq. 25)",
        )
        require(
            0 < self.eps < 1, "eps", self.eps, "projection parameter must be in (0, 1) (eq. 30)"
        )
        require(
            self.envelope_margin < 0.1, "envelope_margin", self.envelope_margin, "must be < 0.1"
        )
        # The projection intervals of eq. (30) must be non-empty.
        require(
            2 * self.rho_inf_d < self.d_con - self.d_col,
            "rho_inf_d",
            self.rho_inf_d,
            "2 rho_inf_d must be below d_con - d_col (eq. 30 intervals)",
        )
        require(
            2 * self.rho_inf_beta < 2 * self.beta_con,
            "rho_inf_beta",
            self.rho_inf_beta,
            "rho_inf_beta must be below beta_con (eq. 30 intervals)",
        )
        require(
            self.rho_inf_d < self.d_des - self.d_col,
            "rho_inf_d",
            self.rho_inf_d,
            "the steady envelope (-rho_inf, rho_inf) must fit above d_col",
        )
        require(
            0 < self.min_gap <= 2 * min(self.rho_inf_d, self.rho_inf_beta),
            "min_gap",
            self.min_gap,
            "must be in (0, 2 rho_inf]",
        )


@dataclass
class LeaderConfig:
    """The leader's waypoint follower (VFO, Michalek & Kozlowski 2010)."""

    cruise_speed: float = 0.4
    k_p: float = 1.0
    """Gain of the convergence field h = k_p (p_goal - p)."""
    k_a: float = 2.0
    """Orientation gain of VFO's angular channel."""
    goal_tolerance: float = 0.3
    waypoint_tolerance: float = 0.5
    clearance_check: bool = True
    """Use the leader's LiDAR to keep it clear of obstacles (false: the plain VFO
    of the paper's [39], which trusts the waypoints)."""
    clearance_margin: float = 0.1
    """With a LiDAR the leader keeps radius + this off every obstacle: a
    barrier on u and a line check before it moves on to the next waypoint
    (agent/control/leader.py, docs/control-law.md)."""
    k_clear: float = 2.0
    """Rate (1/s) of the leader's clearance barrier."""
    waypoints: list[list[float]] = field(default_factory=list)
    pose_source: Literal["sim", "odometry", "external", "teleop"] = "sim"
    teleop_timeout: float = 0.5
    trace: str | None = None
    """A recorded joystick trace (CSV ``t,u,w``, agent/core/joystick_trace.py) the
    leader replays instead of following waypoints (agent/control/trace_leader.py);
    None: waypoints (or live tele-operation with ``pose_source: teleop``)."""

    def validate(self) -> None:
        if self.trace is not None:
            from agent.core.joystick_trace import read_trace

            try:
                read_trace(self.trace)
            except ValueError as exc:
                raise ConfigError("trace", self.trace, str(exc)) from None
        for name in (
            "cruise_speed",
            "k_p",
            "k_a",
            "goal_tolerance",
            "waypoint_tolerance",
            "teleop_timeout",
            "k_clear",
        ):
            require(getattr(self, name) > 0, name, getattr(self, name), "must be > 0")
        require(
            self.clearance_margin >= 0, "clearance_margin", self.clearance_margin, "must be >= 0"
        )
        for i, wp in enumerate(self.waypoints):
            require(len(wp) == 2, f"waypoints[{i}]", wp, "a waypoint is [x, y]")


@dataclass
class LoopConfig:
    rate_hz: float = 50.0
    lockstep: bool = False
    lockstep_timeout: float = 2.0

    def validate(self) -> None:
        require(0 < self.rate_hz <= 1000, "rate_hz", self.rate_hz, "must be in (0, 1000]")
        require(self.lockstep_timeout > 0, "lockstep_timeout", self.lockstep_timeout, "must be > 0")


@dataclass
class SafetyConfig:
    """Timeouts (seconds) after which an input is stale; stale means zero.
    The fail-safe table is docs/safety.md."""

    detection_timeout: float = 0.5
    scan_timeout: float = 0.5
    q_timeout: float = 0.5
    pose_timeout: float = 0.5
    motor_status_timeout: float = 1.0

    def validate(self) -> None:
        for name in (
            "detection_timeout",
            "scan_timeout",
            "q_timeout",
            "pose_timeout",
            "motor_status_timeout",
        ):
            require(getattr(self, name) > 0, name, getattr(self, name), "must be > 0")


@dataclass
class RobotConfig:
    """Everything one robot needs, from one YAML file."""

    robot: RobotIdentity = field(default_factory=RobotIdentity)
    geometry: Geometry = field(default_factory=Geometry)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    leader: LeaderConfig = field(default_factory=LeaderConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    drivers: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per-device sections (``motor``, ``lidar``, ``camera``, ``pose``), each with a
    ``type`` key; validated against the driver's own dataclass by agent.core.sections."""
    link: dict[str, Any] = field(default_factory=dict)
    telemetry: dict[str, Any] = field(default_factory=dict)
    recorder: dict[str, Any] = field(default_factory=dict)
    """Every tick's inputs and record (agent.replay.config.RecorderConfig)."""
    sim_faults: dict[str, Any] = field(default_factory=dict)
    """Simulation only: link faults on the q from the follower (written by
    ``platoon-sim``; drivers/sim/faults.py). Refused unless every driver is sim."""

    def validate(self) -> None:
        c, g = self.controller, self.geometry
        require(
            c.d_col > g.radius + g.predecessor_radius,
            "controller.d_col",
            c.d_col,
            f"must exceed radius + predecessor_radius = {g.radius + g.predecessor_radius:g}"
            " (no collision with the predecessor)",
        )
        require(
            c.u_max <= g.max_wheel_speed + 1e-12,
            "controller.u_max",
            c.u_max,
            f"must be <= geometry.max_wheel_speed = {g.max_wheel_speed:g} (eq. 2)",
        )
        w_lim = g.max_wheel_speed / g.half_wheelbase
        require(
            c.w_max <= w_lim + 1e-12,
            "controller.w_max",
            c.w_max,
            f"must be <= max_wheel_speed / half_wheelbase = {w_lim:g} (eq. 2)",
        )


MAX_DEPTH = 32
"""Deepest nesting a config may have (the schema needs 4; a YAML bomb of
thousands of levels would overflow the parser's or our recursion)."""

_YAML12_FLOAT = re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$")


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, plus YAML 1.2 floats: ``1e3`` and ``4e0`` are numbers
    (YAML 1.1 needs a dot, ``1.0e3``, and reads ``1e3`` as a string)."""


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _YAML12_FLOAT, list("-+.0123456789"))


def _depth_ok(data: Any, limit: int = MAX_DEPTH) -> bool:
    stack = [(data, 0)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            if depth >= limit:
                return False
            items = node.values() if isinstance(node, dict) else node
            stack.extend((v, depth + 1) for v in items)
    return True


def parse_yaml(text: str, file: str = "", field: str = "") -> Any:
    """``text`` as YAML (safe, YAML 1.2 floats), or a one-line ConfigError."""
    try:
        data = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = field or (f"line {mark.line + 1}" if mark else "?")
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ConfigError("", where, f"invalid YAML: {problem}", file) from None
    except RecursionError:
        raise ConfigError(field, "...", f"nested deeper than {MAX_DEPTH} levels", file) from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        reason = str(exc).split(";")[0]
        raise ConfigError(field, "...", f"invalid value: {reason}", file) from None
    if not _depth_ok(data):
        raise ConfigError(field, "...", f"nested deeper than {MAX_DEPTH} levels", file)
    return data


def _read_yaml(path: Path) -> Any:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError("", str(path), f"cannot read: {exc.strerror}", str(path)) from None
    try:
        if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
            text = raw.decode("utf-16")  # YAML allows UTF-16 with a byte-order mark
        else:
            text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            "",
            f"byte {exc.start}",
            f"not UTF-8 text ({exc.object[exc.start : exc.start + 1]!r}); save it as UTF-8",
            str(path),
        ) from None
    return parse_yaml(text, str(path))


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Apply ``--set a.b.c=value`` to a raw mapping (before validation)."""
    keys = dotted.split(".")
    node = data
    for k in keys[:-1]:
        nxt = node.get(k)
        if nxt is None:
            nxt = node[k] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(dotted, value, f"'{k}' is not a section")
        node = nxt
    node[keys[-1]] = value


def parse_override(item: str) -> tuple[str, Any]:
    """``path=value``; the value is parsed as YAML (so 0.5, true, [1, 2] work)."""
    if "=" not in item:
        raise ConfigError(item, item, "an override is path=value")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key or any(k == "" for k in key.split(".")):
        raise ConfigError(key, raw, "an override is path=value with a dotted path, e.g. a.b=1")
    try:
        value = parse_yaml(raw, field=key) if raw != "" else ""
    except ConfigError as exc:
        if "invalid YAML" not in exc.reason:
            raise
        value = raw
    return key, value


def robot_config_from_dict(data: Any, file: str = "") -> RobotConfig:
    try:
        cfg = load_dataclass(RobotConfig, data)
        from agent.core.sections import validate_sections  # late: optional driver modules

        validate_sections(cfg)
        return cfg
    except ConfigError as exc:
        raise exc.in_file(file) from None


def load_robot_config(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> RobotConfig:
    """Read, override and validate one robot's YAML; raises ConfigError.

    ``path`` is a file, or the name of a shipped robot config (``amigobot``:
    ``configs/amigobot.yaml``, installed as package data)."""
    from configs import resolve

    p = resolve(path, "robot")
    data = _read_yaml(p)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError("", data, "the top level must be a mapping", str(p))
    for item in overrides:
        try:
            k, v = parse_override(item)
            set_path(data, k, v)
        except ConfigError as exc:
            raise exc.in_file(str(p)) from None
    return robot_config_from_dict(data, str(p))
