"""The ``realism:`` section of a scenario: the imperfections between the paper's
ideal simulation and the real robots (issue 17), and the ``realistic`` profile.

Every imperfection is off in the ``ideal`` profile (the default: Study A stays
the paper's ideal study, bit for bit). ``realism: realistic`` (or
``platoon-sim --realism realistic``) switches each one on with a default picked
from the robot config the scenario names: its motor driver (``arcos``,
``odrive``, ``ros2_twist``, or none), its camera's frame rate. Any field set in
the section overrides the profile's value (``None`` = the profile's).

What each model does and where each default comes from: docs/realism.md. The
models: :mod:`sim_bridge.world.actuation` (motor board, slip, odometry),
:mod:`sim_bridge.world.camera_timing`, :mod:`sim_bridge.world.lidar_timing`;
clock offsets and the q link's delay and jitter are applied where q is
received (sim_bridge/backends/inprocess.py, drivers/sim/faults.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

from agent.core.schema import require

PROFILES = ("ideal", "realistic")


def _nonneg(value: float | None, name: str, upper: float = math.inf) -> None:
    if value is None:
        return
    require(
        isinstance(value, int | float) and math.isfinite(value) and 0 <= value <= upper,
        name,
        value,
        f"must be a number in [0, {upper:g}]" if math.isfinite(upper) else "must be >= 0",
    )


@dataclass
class MotorRealism:
    """The motor board's response to a wheel-speed command (sim_bridge/world/actuation.py)."""

    tau: float | None = None
    """s; first-order lag of each wheel's speed toward its command (0: none). An
    ODrive's velocity loop of bandwidth f_bw (Hz) is tau = 1 / (2 pi f_bw)."""
    wheel_quantum: float | None = None
    """m/s; each wheel command is rounded to a multiple of this (0: exact)."""
    accel_limit: float | None = None
    """m/s^2; largest change of a wheel's speed per second (0: unlimited)."""

    def validate(self) -> None:
        _nonneg(self.tau, "tau", 10.0)
        _nonneg(self.wheel_quantum, "wheel_quantum", 1.0)
        _nonneg(self.accel_limit, "accel_limit", 100.0)


@dataclass
class SlipRealism:
    """Wheel slip: ground speed = wheel speed x (1 - share - noise), per wheel and step."""

    share: float | None = None
    """Mean share of each wheel's speed lost to slip, in [0, 0.9]. Odometry counts
    the wheel's turns, so it drifts from ground truth by this share."""
    noise_std: float | None = None
    """Standard deviation of the share, drawn per wheel and step (seeded)."""

    def validate(self) -> None:
        _nonneg(self.share, "share", 0.9)
        _nonneg(self.noise_std, "noise_std", 0.5)


@dataclass
class CameraRealism:
    """Frame timing of the predecessor detector (sim_bridge/world/camera_timing.py)."""

    fps: float | None = None
    """Frames per second (0: a detection every sim step, as the ideal camera)."""
    latency: float | None = None
    """s from exposure to the detection reaching the controller (0: none)."""
    blur_yaw_rate: float | None = None
    """rad/s; a frame exposed while the follower turns faster than this is
    blurred and yields no detection (0: never)."""

    def validate(self) -> None:
        _nonneg(self.fps, "fps", 1000.0)
        _nonneg(self.latency, "latency", 5.0)
        _nonneg(self.blur_yaw_rate, "blur_yaw_rate", 100.0)


@dataclass
class LidarRealism:
    """Rotation timing of the scan (sim_bridge/world/lidar_timing.py)."""

    rotation_timing: bool | None = None
    """Each beam is taken from the pose at its own time across the rotation
    (the scan's period is ``lidar.rate_hz``), not all from one pose."""

    def validate(self) -> None:
        require(
            self.rotation_timing is None or isinstance(self.rotation_timing, bool),
            "rotation_timing",
            self.rotation_timing,
            "must be true or false",
        )


@dataclass
class ClockRealism:
    """Clock offsets between the robots' clocks."""

    offset_max: float | None = None
    """s; each robot's clock runs ahead of the simulation's by a fixed offset drawn
    (seeded) uniformly in [0, offset_max]. It shifts the stamps of q between robots
    (the receiver ages a q by its own clock minus the sender's stamp)."""

    def validate(self) -> None:
        _nonneg(self.offset_max, "offset_max", 10.0)


@dataclass
class LinkRealism:
    """Delay and jitter of the q a follower sends its predecessor."""

    delay: float | None = None
    """s; every q arrives this much late (on top of the simulator's one step)."""
    jitter: float | None = None
    """s; plus a uniform [0, jitter) delay per message, fixed by (seed, sender, stamp)."""

    def validate(self) -> None:
        _nonneg(self.delay, "delay", 10.0)
        _nonneg(self.jitter, "jitter", 10.0)


@dataclass
class RealismConfig:
    """The scenario's ``realism:`` section (a profile name alone is shorthand
    for ``{profile: NAME}``)."""

    profile: Literal["ideal", "realistic"] = "ideal"
    """``ideal``: every imperfection off (the paper's Study A). ``realistic``:
    each on, with the defaults of the scenario's robot config (docs/realism.md)."""
    motor: MotorRealism = field(default_factory=MotorRealism)
    slip: SlipRealism = field(default_factory=SlipRealism)
    camera: CameraRealism = field(default_factory=CameraRealism)
    lidar: LidarRealism = field(default_factory=LidarRealism)
    clock: ClockRealism = field(default_factory=ClockRealism)
    link: LinkRealism = field(default_factory=LinkRealism)

    def validate(self) -> None:
        require(self.profile in PROFILES, "profile", self.profile, f"must be one of {PROFILES}")


@dataclass(frozen=True)
class Realism:
    """Resolved values (profile + overrides) for one scenario; all robots share
    the scenario's robot config, so one set of values."""

    tau: float = 0.0
    wheel_quantum: float = 0.0
    accel_limit: float = 0.0
    slip_share: float = 0.0
    slip_noise_std: float = 0.0
    fps: float = 0.0
    latency: float = 0.0
    blur_yaw_rate: float = 0.0
    rotation_timing: bool = False
    clock_offset_max: float = 0.0
    link_delay: float = 0.0
    link_jitter: float = 0.0
    source: dict[str, str] = field(default_factory=dict, compare=False)
    """Per field, where its value comes from (shown by docs/realism.md)."""

    @property
    def actuation(self) -> bool:
        return bool(self.tau or self.wheel_quantum or self.accel_limit or self.slip_share)

    @property
    def actuation_on(self) -> bool:
        return self.actuation or self.slip_noise_std > 0

    @property
    def camera_on(self) -> bool:
        return bool(self.fps or self.latency or self.blur_yaw_rate)

    @property
    def link_on(self) -> bool:
        return bool(self.link_delay or self.link_jitter or self.clock_offset_max)

    @property
    def any(self) -> bool:
        return self.actuation_on or self.camera_on or self.rotation_timing or self.link_on

    @property
    def loop_delay(self) -> float:
        """s; the control loop's dead time these values give, for
        ``controller.loop_delay`` (agent/control/gains.py): the camera's latency, half
        a frame period of hold, and the motor's lag tau (a first-order lag's phase at
        the loop's crossover is close to a delay of tau). The link's delay is left out:
        it delays q, not the loop's own feedback."""
        hold = 0.5 / self.fps if self.fps > 0 else 0.0
        return self.latency + hold + self.tau


IDEAL = Realism()

# Shared by every realistic profile (all assumed: no measurement in the project).
_COMMON: dict[str, tuple[Any, str]] = {
    "slip_share": (0.03, "assumed: rubber wheels on a lab floor lose a few per cent"),
    "slip_noise_std": (0.01, "assumed"),
    "latency": (0.1, "assumed: UVC/MJPG capture + decode + detection on an Odroid, ~3 frames"),
    "blur_yaw_rate": (
        1.5,
        "assumed: blur of 2 ball radii (R = 0.05 m) at 1 m with a 66 ms indoor exposure: "
        "2 R / (d T_exp)",
    ),
    "rotation_timing": (True, "every spinning LiDAR sweeps its beams across one rotation"),
    "clock_offset_max": (0.02, "assumed: chrony/NTP over Wi-Fi keeps clocks within ~10 ms"),
    "link_delay": (0.01, "assumed: one Wi-Fi hop, Zenoh peer to peer"),
    "link_jitter": (0.02, "assumed: Wi-Fi retries"),
}


def _motor_defaults(robot: Any) -> dict[str, tuple[Any, str]]:
    """tau, wheel_quantum, accel_limit for the robot config's motor driver."""
    motor = dict(robot.drivers.get("motor", {}))
    kind = motor.get("type")
    if kind == "arcos":
        if motor.get("command", "vel_rvel") == "vel2":
            quantum = (0.02, "ARCOS VEL2 wheel unit: Vel2Divisor 20 mm/s (protocols.md)")
        else:
            quantum = (0.001, "ARCOS VEL command unit 1 mm/s (protocols.md)")
        return {
            "tau": (0.1, "assumed: the ARCOS wheel PID settles in ~0.3 s; measure on the robot"),
            "wheel_quantum": quantum,
            "accel_limit": (
                0.3,
                "assumed: ARIA's TransAccel 300 mm/s^2 (not in protocols.md; check SETA)",
            ),
        }
    if kind == "odrive":
        turns = float(motor.get("vel_ramp_rate", 0.0) or 0.0)
        r = float(motor.get("wheel_radius", 0.0825))
        accel = (
            (turns * 2 * math.pi * r, "ODrive vel_ramp_rate x 2 pi wheel_radius (robot config)")
            if motor.get("input_mode") == "vel_ramp" and turns > 0
            else (0.0, "ODrive passthrough input mode: no ramp (robot config)")
        )
        return {
            "tau": (
                1.0 / (2 * math.pi * 10.0),
                "assumed: ODrive velocity loop as first order, 10 Hz bandwidth "
                "(tau = 1 / (2 pi f_bw)); tune and measure with odrivetool",
            ),
            "wheel_quantum": (0.0, "ODrive Set_Input_Vel is a float32 (protocols.md)"),
            "accel_limit": accel,
        }
    if kind == "ros2_twist":
        return {
            "tau": (0.05, "assumed: the Create 3 base's wheel loop"),
            "wheel_quantum": (0.0, "geometry_msgs/Twist is float64"),
            "accel_limit": (0.9, "assumed: Create 3 safety limits (UNVERIFIED)"),
        }
    return {
        "tau": (0.1, "assumed: a generic small differential drive (no motor driver in config)"),
        "wheel_quantum": (0.0, "no motor driver in the robot config"),
        "accel_limit": (0.5, "assumed: a generic small differential drive"),
    }


def _camera_fps(robot: Any) -> tuple[float, str]:
    cam = dict(robot.drivers.get("camera", {}))
    if "fps" in cam:
        return float(cam["fps"]), "drivers.camera.fps of the robot config"
    return 30.0, "assumed: 30 fps (the robot config's camera driver names no fps)"


_OVERRIDE_MAP = {
    "tau": ("motor", "tau"),
    "wheel_quantum": ("motor", "wheel_quantum"),
    "accel_limit": ("motor", "accel_limit"),
    "slip_share": ("slip", "share"),
    "slip_noise_std": ("slip", "noise_std"),
    "fps": ("camera", "fps"),
    "latency": ("camera", "latency"),
    "blur_yaw_rate": ("camera", "blur_yaw_rate"),
    "rotation_timing": ("lidar", "rotation_timing"),
    "clock_offset_max": ("clock", "offset_max"),
    "link_delay": ("link", "delay"),
    "link_jitter": ("link", "jitter"),
}
"""Resolved field -> (section, field) of :class:`RealismConfig`."""


def profile_values(profile: str, robot: Any) -> dict[str, tuple[Any, str]]:
    """Each resolved field's profile value and its source, for this robot config."""
    if profile == "ideal":
        return {f.name: (getattr(IDEAL, f.name), "ideal") for f in fields(Realism)[:-1]}
    out = dict(_COMMON)
    out.update(_motor_defaults(robot))
    out["fps"] = _camera_fps(robot)
    return out


def resolve(cfg: RealismConfig, robot: Any) -> Realism:
    """The values the models use: the profile's, then every field the section sets."""
    vals = profile_values(cfg.profile, robot)
    kw: dict[str, Any] = {}
    source: dict[str, str] = {}
    for name, (section, fld) in _OVERRIDE_MAP.items():
        set_value = getattr(getattr(cfg, section), fld)
        if set_value is not None:
            kw[name], source[name] = set_value, "scenario"
        else:
            kw[name], source[name] = vals[name]
    if not kw["rotation_timing"]:
        kw["rotation_timing"] = False
    return replace(IDEAL, **kw, source=source)


def normalise(data: dict[str, Any]) -> None:
    """``realism: NAME`` -> ``realism: {profile: NAME}`` in a raw scenario mapping."""
    value = data.get("realism")
    if isinstance(value, str):
        data["realism"] = {"profile": value}
    elif value is None and "realism" in data:
        data["realism"] = {}


def clock_offsets(ls: Any) -> Any:
    """(M,) each robot's clock minus the simulation's (``clock.offset_max``), s:
    fixed per run, drawn from the scenario's seed (the same in both backends)."""
    import numpy as np

    m = len(ls.configs)
    r = ls.realism
    if r.clock_offset_max <= 0:
        return np.zeros(m)
    return np.random.default_rng([ls.scenario.seed, 0xC1]).uniform(0.0, r.clock_offset_max, m)


def summary_of(ls: Any, stepper: Any) -> dict[str, Any]:
    """The ``realism`` entry of summary.json (nothing when the run was ideal): the
    resolved values, and what the camera lost to motion blur."""
    r = ls.realism
    if not r.any:
        return {}
    out: dict[str, Any] = {f.name: getattr(r, f.name) for f in fields(Realism)[:-1]}
    cam = getattr(stepper, "cam_timing", None)
    if cam is not None:
        out["blurred_frames"] = {
            rid: int(n) for rid, n in zip(ls.ids[1:], cam.blurred, strict=True)
        }
    return {"realism": out}
