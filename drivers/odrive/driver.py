"""Differential-drive motor board on an ODrive over CANSimple (python-can).

Two axes (two CAN node ids), one wheel each. The command thread sends
Set_Input_Vel to both axes every ``command_period``: that is what feeds the
ODrive's own watchdog, so if this process hangs or dies the wheels stop.

Kinematics (unicycle -> wheels, b = half wheelbase, r = wheel radius)::

    v_left  = u - b * omega        v_right = u + b * omega          [m/s]
    w_wheel = sign * v / (2 * pi * r)                                [turns/s]

and back for odometry from the encoder estimates (pos in turns)::

    ds = (s_r + s_l) / 2,  dtheta = (s_r - s_l) / (2 b),  s = sign * dpos * 2 pi r

Faults latch zero (see design/protocols.md: robots that resume their last
setpoint after a watchdog stop need the client to hold zero itself). A lost
heartbeat (older than ``heartbeat_timeout``) or a non-zero axis error on either
axis latches zero on both; recovery sends Clear_Errors to erroring axes, then
Set_Controller_Mode + Set_Axis_State CLOSED_LOOP_CONTROL once the errors are
gone and both heartbeats are back. Even then the wheels stay at zero until a
fresh :meth:`command` arrives after the recovery, so an old setpoint never
resumes by surprise. A command older than ``command_timeout`` also means zero.

Firmware lines (``firmware``): "0.5" (ODrive v3.6), "0.6" (ODrive S1 / Pro), or
"auto". Their heartbeats and error words differ (drivers/odrive/protocol.py), so
the driver must know which it talks to. At start it always asks each axis
Get_Version unless told "0.5" (0.6 answers; 0.5 stays silent, and id 0x00 is not
in its DBC: for node 0 it is CANopen's NMT id, so a 0.5 bus is not sent it
unasked). "auto" takes the answer (0.5 after ``version_timeout`` of silence);
"0.6" with no answer runs with a warning (the line cannot be proven from the
heartbeat, whose first five bytes agree); an answer naming a line this driver
does not speak is refused with :class:`DriverInitError`, because decoding those
error bits with the wrong table would name the wrong faults. On 0.6 a fault
also asks Get_Error, so the latch's message carries the active errors and the
disarm reason (with a hint), and the clear is 0.6's one-byte Clear_Errors.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

import can

from drivers.base import (
    Clock,
    DriverConfigError,
    DriverInitError,
    MotorBoard,
    MotorStatus,
    Odometry,
    monotonic_clock,
)
from drivers.latch import Latch
from drivers.odrive import protocol as proto

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi


@dataclass
class OdriveConfig:
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 250000
    left_node: int = 0
    right_node: int = 1
    wheel_radius: float = 0.0825  # m (6.5" hub motor); measure yours
    half_wheelbase: float = 0.2  # m, wheel contact to robot centre
    left_sign: int = 1  # +1/-1: which motor direction rolls the wheel forward
    right_sign: int = -1  # mirrored mounting is the usual diff-drive build; check on the bench
    heartbeat_timeout: float = 0.5  # s; ODrive heartbeat default period 100 ms
    command_period: float = 0.05  # s; must be well under the ODrive watchdog timeout
    command_timeout: float = 0.5  # s; a command older than this means zero
    max_wheel_turns_per_s: float = 5.0
    input_mode: Literal["passthrough", "vel_ramp"] = "passthrough"
    velocity_limit: float = 0.0  # turns/s sent with Set_Limits; 0 = leave the ODrive's own
    current_limit: float = 10.0  # A, only sent together with velocity_limit
    startup_timeout: float = 2.0  # s to see heartbeats and both axes in closed loop
    recovery_period: float = 0.5  # s between Clear_Errors / re-arm attempts
    poll_encoders: bool = True  # RTR Get_Encoder_Estimates each period (False if broadcast)
    vbus_period: float = 1.0  # s between RTR Get_Vbus_Voltage (0 = never)
    firmware: Literal["0.5", "0.6", "auto"] = "0.5"
    """CANSimple line: "0.5" (v3.6 boards), "0.6" (S1, Pro), "auto" (ask Get_Version)."""
    version_timeout: float = 0.3  # s to wait for a Get_Version answer at start

    def validate(self) -> None:
        """Raises :class:`DriverConfigError` naming the first bad field."""
        self._check_bus()
        self._check_numbers()
        self._check_protocol()

    def _check_bus(self) -> None:
        """Node ids, bitrate and wheel signs."""
        for name in ("left_node", "right_node"):
            v = getattr(self, name)
            if not 0 <= v <= proto.MAX_NODE_ID:
                raise DriverConfigError(name, f"{v} outside 0..{proto.MAX_NODE_ID}")
        if self.left_node == self.right_node:
            raise DriverConfigError("right_node", "must differ from left_node")
        if self.bitrate <= 0:
            raise DriverConfigError("bitrate", f"{self.bitrate} must be positive")
        for name in ("left_sign", "right_sign"):
            if getattr(self, name) not in (1, -1):
                raise DriverConfigError(name, "must be +1 or -1")

    def _check_numbers(self) -> None:
        """Geometry, periods and limits: finite, positive (or >= 0 where 0 means off)."""
        positive = (
            "wheel_radius",
            "half_wheelbase",
            "heartbeat_timeout",
            "command_period",
            "command_timeout",
            "max_wheel_turns_per_s",
            "startup_timeout",
            "recovery_period",
            "current_limit",
        )
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise DriverConfigError(name, f"{v} must be finite and > 0")
        for name in ("velocity_limit", "vbus_period"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise DriverConfigError(name, f"{v} must be finite and >= 0")

    def _check_protocol(self) -> None:
        """Heartbeat and version timing, firmware line and input mode."""
        if self.command_period >= self.heartbeat_timeout:
            raise DriverConfigError("command_period", "must be shorter than heartbeat_timeout")
        if self.firmware not in (*proto.FIRMWARES, "auto"):
            raise DriverConfigError("firmware", f"{self.firmware!r} not 0.5, 0.6 or auto")
        if not (math.isfinite(self.version_timeout) and self.version_timeout > 0.0):
            raise DriverConfigError("version_timeout", f"{self.version_timeout} must be > 0")
        if self.version_timeout >= self.startup_timeout:
            raise DriverConfigError("version_timeout", "must be shorter than startup_timeout")
        if self.input_mode not in ("passthrough", "vel_ramp"):
            raise DriverConfigError("input_mode", f"{self.input_mode!r} not passthrough/vel_ramp")


def wheel_turns_per_s(u: float, omega: float, cfg: OdriveConfig) -> tuple[float, float]:
    """(left, right) axis setpoints in turns/s, signs applied, clamped; zero if non-finite.

    Clamping scales both wheels by the same factor, so an over-fast command keeps
    its curvature (the path) and only slows down.
    """
    if not (math.isfinite(u) and math.isfinite(omega)):
        return 0.0, 0.0
    circ = TWO_PI * cfg.wheel_radius
    left = (u - cfg.half_wheelbase * omega) / circ
    right = (u + cfg.half_wheelbase * omega) / circ
    if not (math.isfinite(left) and math.isfinite(right)):
        return 0.0, 0.0
    peak = max(abs(left), abs(right))
    if peak > cfg.max_wheel_turns_per_s:
        scale = cfg.max_wheel_turns_per_s / peak
        left, right = left * scale, right * scale
    return cfg.left_sign * left, cfg.right_sign * right


@dataclass
class _Axis:
    name: str
    node: int
    sign: int
    hb: proto.Heartbeat | None = None
    hb_time: float = -math.inf
    pos: float | None = None
    vel: float = 0.0
    pos_used: float | None = None  # position already integrated into the odometry
    fresh: bool = False  # an encoder estimate arrived since the last integration step
    last_clear: float = -math.inf
    last_arm: float = -math.inf
    frames: int = field(default=0)
    version: proto.Version | None = None
    errors: proto.ErrorStatus | None = None  # 0.6 Get_Error, newest answer
    last_error_req: float = -math.inf

    def alive(self, now: float, timeout: float) -> bool:
        return self.hb is not None and now - self.hb_time <= timeout


class OdriveMotorBoard(MotorBoard):
    """MotorBoard for two ODrive axes on CAN; see the module docstring for the fault logic.

    :meth:`start` raises :class:`DriverInitError` when the bus does not open or
    both axes are not armed within ``startup_timeout``.
    """

    config_type = OdriveConfig

    def __init__(self, cfg: OdriveConfig, clock: Clock = monotonic_clock) -> None:
        cfg.validate()
        self.cfg = cfg
        self._clock = clock
        self._lock = threading.Lock()
        self._left = _Axis("left", cfg.left_node, cfg.left_sign)
        self._right = _Axis("right", cfg.right_node, cfg.right_sign)
        self._by_node = {cfg.left_node: self._left, cfg.right_node: self._right}
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._thread: threading.Thread | None = None
        self._stop_evt = threading.Event()
        self._wake = threading.Event()
        self._ready = threading.Event()
        # Setpoint state (under _lock): the newest command (turns/s per wheel),
        # stamped with its sequence number; its receive time ages it out.
        self._cmd: Latch[tuple[float, float]] = Latch()
        self._cmd_seq = 0
        self._honour_from_seq = 1  # commands with a lower sequence number are not obeyed
        self._latched = True
        self._fault = "starting"
        # Odometry (the pose under _lock).
        self._x = self._y = self._theta = 0.0
        self._odom: Latch[Odometry] = Latch()
        self._battery = float("nan")
        self._last_vbus_req = -math.inf
        self.recoveries = 0
        # The line in use: the configured one, or 0.5 until "auto" hears otherwise.
        self.firmware: str = "0.5" if cfg.firmware == "auto" else cfg.firmware
        self._version_evt = threading.Event()
        self.frames_dropped = 0
        """Frames for our nodes that did not decode (short, non-finite estimates):
        counted and ignored, never a reason to move or to stop."""

    # ---------------------------------------------------------------- lifecycle
    def _open(self) -> None:
        cfg = self.cfg
        try:
            self._bus = can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            raise DriverInitError(f"cannot open CAN {cfg.interface}:{cfg.channel}: {e}") from e
        self._notifier = can.Notifier(self._bus, [self._on_message], timeout=0.1)
        self._detect_firmware()
        self._thread = threading.Thread(target=self._run, name="odrive-cmd", daemon=True)
        self._thread.start()
        if not self._ready.wait(cfg.startup_timeout):
            raise DriverInitError(f"ODrive on {cfg.channel}: {self._startup_failure()}")

    def _detect_firmware(self) -> None:
        """Ask Get_Version; settle ``self.firmware`` or refuse a mismatch (module doc)."""
        cfg = self.cfg
        if cfg.firmware == "0.5":
            return
        for ax in (self._left, self._right):
            self._send(proto.request_version(ax.node))
        self._version_evt.wait(cfg.version_timeout)
        with self._lock:
            versions = [(ax, ax.version) for ax in (self._left, self._right) if ax.version]
        for ax, v in versions:
            if v.line not in proto.FIRMWARES:
                raise DriverInitError(
                    f"ODrive {ax.name} node {ax.node} runs firmware {v.firmware}, "
                    f"which speaks no CANSimple line this driver knows ({proto.FIRMWARES})"
                )
            if cfg.firmware != "auto" and v.line != cfg.firmware:
                raise DriverInitError(
                    f"ODrive {ax.name} node {ax.node} answers Get_Version with firmware "
                    f"{v.firmware}, but drivers.motor.firmware is {cfg.firmware!r}: "
                    f"set firmware: {v.line!r} (or 'auto')"
                )
        lines = {v.line for _, v in versions}
        if len(lines) > 1:
            raise DriverInitError(f"ODrive axes run different firmware lines: {sorted(lines)}")
        if not versions:
            log.warning(
                "ODrive on %s: no Get_Version answer within %.2f s; using firmware line %s",
                cfg.channel,
                cfg.version_timeout,
                "0.5" if cfg.firmware == "auto" else cfg.firmware,
            )
        if cfg.firmware == "auto":
            self.firmware = lines.pop() if lines else "0.5"
            log.info(
                "ODrive firmware line %s (%s)",
                self.firmware,
                "Get_Version" if versions else "no Get_Version answer",
            )

    def _startup_failure(self) -> str:
        now = time.monotonic()
        with self._lock:
            parts = []
            for ax in (self._left, self._right):
                if not ax.alive(now, self.cfg.heartbeat_timeout):
                    parts.append(
                        f"no heartbeat from {ax.name} node {ax.node} within "
                        f"{self.cfg.startup_timeout:.1f} s (power, wiring, node id, bitrate?)"
                    )
                elif ax.hb is not None and ax.hb.axis_error:
                    parts.append(
                        f"{ax.name} node {ax.node} axis error 0x{ax.hb.axis_error:X} "
                        f"({proto.describe_axis_error(ax.hb.axis_error, self.firmware)}) "
                        "does not clear"
                    )
                elif ax.hb is not None and ax.hb.axis_state != proto.AxisState.CLOSED_LOOP_CONTROL:
                    parts.append(
                        f"{ax.name} node {ax.node} stays in state {ax.hb.axis_state}, "
                        "not CLOSED_LOOP_CONTROL (calibrated? pre_calibrated saved?)"
                    )
            return "; ".join(parts) or "did not become ready"

    def _shutdown(self) -> None:
        self._stop_evt.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        bus = self._bus
        if bus is not None:
            for ax in (self._left, self._right):
                self._send(proto.set_input_vel(ax.node, 0.0))
                self._send(proto.set_axis_state(ax.node, proto.AxisState.IDLE))
        if self._notifier is not None:
            try:
                self._notifier.stop()
            except Exception as e:  # never let cleanup mask the exit path
                log.debug("notifier stop: %s", e)
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as e:
                log.debug("bus shutdown: %s", e)
        self._bus = None

    # ---------------------------------------------------------------- commands
    def command(self, u: float, omega: float) -> None:
        if not (math.isfinite(u) and math.isfinite(omega)):
            log.warning("non-finite command (u=%r, omega=%r): sending zero", u, omega)
        target = wheel_turns_per_s(u, omega, self.cfg)
        with self._lock:
            self._cmd_seq += 1
            self._cmd.put(target, self._cmd_seq)
        self._wake.set()

    def stop(self) -> None:
        with self._lock:
            self._cmd_seq += 1
            self._cmd.put((0.0, 0.0), self._cmd_seq)
        self._wake.set()

    def _setpoints(self, now: float) -> tuple[float, float]:
        with self._lock:
            cmd = self._cmd.get()
            if self._latched or cmd is None or cmd.stamp < self._honour_from_seq:
                return 0.0, 0.0
            if now - cmd.rx > self.cfg.command_timeout:
                return 0.0, 0.0
            return cmd.value

    # ---------------------------------------------------------------- I/O
    def _send(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            return
        try:
            bus.send(msg, timeout=0.05)
        except (can.CanError, OSError) as e:  # bus-off, TX queue full: the next period retries
            log.debug("CAN send failed: %s", e)

    def _on_message(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return
        node, cmd = proto.split_arbitration_id(msg.arbitration_id)
        ax = self._by_node.get(node)
        if ax is None:
            return
        try:
            if cmd == proto.Cmd.HEARTBEAT:
                self._on_heartbeat(ax, msg.data)
            elif cmd == proto.Cmd.GET_VERSION:
                self._on_version(ax, msg.data)
            elif cmd == proto.Cmd.GET_ERROR and self.firmware == "0.6":
                self._on_error_status(ax, msg.data)
            elif cmd == proto.Cmd.GET_ENCODER_ESTIMATES:
                self._on_encoder_estimates(ax, msg.data)
            elif cmd == proto.Cmd.GET_VBUS_VOLTAGE:
                self._battery = proto.decode_vbus_voltage(msg.data)
        except ValueError as e:  # short frame: ignore it, never kill the notifier
            self.frames_dropped += 1
            log.debug("bad frame %s: %s", msg, e)

    def _on_heartbeat(self, ax: _Axis, data: bytes | bytearray) -> None:
        hb = proto.decode_heartbeat(data, self.firmware)
        ask_errors = False
        with self._lock:
            ax.hb, ax.hb_time = hb, time.monotonic()
            bad = hb.axis_error or hb.axis_state != proto.AxisState.CLOSED_LOOP_CONTROL
            latch_now = bad and not self._latched and self._ready.is_set() and not self.closed
            if latch_now:  # react within one frame, not one command period
                self._latched = True
                self._fault = self._health(ax.hb_time)
            if bad and self.firmware == "0.6":
                ask_errors = ax.hb_time - ax.last_error_req >= self.cfg.recovery_period
                if ask_errors:
                    ax.last_error_req = ax.hb_time
        if latch_now:
            log.error("ODrive fault, latching zero: %s", self._fault)
            self._wake.set()
        if ask_errors:  # 0.6: the disarm reason says why, for the log and status
            self._send(proto.request_error(ax.node))

    def _on_version(self, ax: _Axis, data: bytes | bytearray) -> None:
        if len(data) < 8:
            raise ValueError(f"version: {len(data)} bytes")
        v = proto.decode_version(data)
        with self._lock:
            ax.version = v
            done = all(a.version for a in (self._left, self._right))
        if done:
            self._version_evt.set()

    def _on_error_status(self, ax: _Axis, data: bytes | bytearray) -> None:
        """0.6's Get_Error answer: kept for status, logged when an error is active."""
        st = proto.decode_error_status(data)
        with self._lock:
            ax.errors = st
            if self._latched and ax.hb is not None and self._ready.is_set():
                self._fault = self._health(time.monotonic()) or self._fault
        if st.disarm_reason or st.active_errors:
            log.warning(
                "ODrive %s node %d: active errors %s, disarm reason %s",
                ax.name,
                ax.node,
                proto.describe_axis_error(st.active_errors, "0.6"),
                proto.describe_axis_error(st.disarm_reason, "0.6"),
            )

    def _on_encoder_estimates(self, ax: _Axis, data: bytes | bytearray) -> None:
        pos, vel = proto.decode_encoder_estimates(data)
        if math.isfinite(pos) and math.isfinite(vel):
            with self._lock:
                ax.pos, ax.vel, ax.fresh = pos, vel, True
                self._integrate()
        else:
            self.frames_dropped += 1

    def _integrate(self) -> None:
        """Dead-reckon from wheel positions (midpoint rule); caller holds _lock.

        Steps only when both wheels have a new estimate: pairing them avoids the
        sideways drift of integrating one wheel's motion at a time.
        """
        left, right = self._left, self._right
        if not (left.fresh and right.fresh) or left.pos is None or right.pos is None:
            return
        left.fresh = right.fresh = False
        circ = TWO_PI * self.cfg.wheel_radius
        jump = self.cfg.max_wheel_turns_per_s  # a second's worth at full speed: a reboot
        moved = []
        for ax in (left, right):
            assert ax.pos is not None
            if ax.pos_used is None or abs(ax.pos - ax.pos_used) > jump:
                if ax.pos_used is not None:
                    jumped = ax.pos - ax.pos_used
                    log.warning("%s encoder jumped %.1f turns; re-basing", ax.name, jumped)
                ax.pos_used = ax.pos
            moved.append(ax.sign * (ax.pos - ax.pos_used) * circ)
            ax.pos_used = ax.pos
        s_l, s_r = moved
        b = self.cfg.half_wheelbase
        ds = 0.5 * (s_r + s_l)
        dth = (s_r - s_l) / (2.0 * b)
        mid = self._theta + 0.5 * dth
        self._x += ds * math.cos(mid)
        self._y += ds * math.sin(mid)
        self._theta = math.atan2(math.sin(self._theta + dth), math.cos(self._theta + dth))
        v_l = left.sign * left.vel * circ
        v_r = right.sign * right.vel * circ
        stamp = self._clock()
        odom = Odometry(
            stamp=stamp,
            x=self._x,
            y=self._y,
            theta=self._theta,
            u=0.5 * (v_r + v_l),
            omega=(v_r - v_l) / (2.0 * b),
        )
        self._odom.put(odom, stamp)  # in order already: integrated under _lock

    # ---------------------------------------------------------------- state machine
    def _health(self, now: float) -> str:
        """Empty string when both axes are alive, error-free and in closed loop."""
        problems = []
        for ax in (self._left, self._right):
            if not ax.alive(now, self.cfg.heartbeat_timeout):
                problems.append(f"{ax.name} node {ax.node}: heartbeat lost")
            elif ax.hb is not None and ax.hb.axis_error:
                err = ax.hb.axis_error
                problems.append(
                    f"{ax.name} node {ax.node}: axis error 0x{err:X} "
                    f"({proto.describe_axis_error(err, self.firmware)}){self._why(ax)}"
                )
            elif ax.hb is not None and ax.hb.axis_state != proto.AxisState.CLOSED_LOOP_CONTROL:
                problems.append(
                    f"{ax.name} node {ax.node}: state {ax.hb.axis_state}{self._why(ax)}"
                )
        return "; ".join(problems)

    def _why(self, ax: _Axis) -> str:
        """0.6 only: the disarm reason and procedure result, with a hint; caller holds _lock."""
        if self.firmware != "0.6" or ax.hb is None:
            return ""
        parts = []
        if ax.hb.procedure_result:
            name = proto.PROCEDURE_RESULTS_06.get(ax.hb.procedure_result)
            parts.append(f"procedure result {name or ax.hb.procedure_result}")
        if ax.errors is not None and ax.errors.disarm_reason:
            reason = ax.errors.disarm_reason
            parts.append(f"disarm reason 0x{reason:X} ({proto.describe_axis_error(reason, '0.6')})")
            hints = [h for bit, h in proto.ERROR_HINTS_06.items() if reason & bit]
            parts += hints
        return f" [{'; '.join(parts)}]" if parts else ""

    def _recover(self, now: float) -> None:
        """Latched: clear errors, re-arm, and unlatch once both axes are healthy."""
        cfg = self.cfg
        to_send: list[can.Message] = []
        with self._lock:
            axes = (self._left, self._right)
            if not all(ax.alive(now, cfg.heartbeat_timeout) for ax in axes):
                return
            for ax in axes:
                to_send += self._recovery_messages(ax, now)
            problem = self._health(now)
            if not problem:
                self._latched = False
                self._fault = ""
                for ax in axes:
                    ax.errors = None  # a later fault asks Get_Error afresh
                self._honour_from_seq = self._cmd_seq + 1
                first = not self._ready.is_set()
                self.recoveries += 0 if first else 1
        for msg in to_send:
            self._send(msg)
        if not problem:
            if first:
                log.info("ODrive axes %d/%d armed", cfg.left_node, cfg.right_node)
                self._ready.set()
            else:
                log.warning("ODrive recovered; holding zero until a fresh command")

    def _recovery_messages(self, ax: _Axis, now: float) -> list[can.Message]:
        """What one live axis needs now (caller holds _lock): clear its error, or re-arm it,
        each at most once per recovery_period."""
        assert ax.hb is not None
        if ax.hb.axis_error:
            if now - ax.last_clear >= self.cfg.recovery_period:
                ax.last_clear = now
                return [proto.clear_errors(ax.node, self.firmware)]
        elif (
            ax.hb.axis_state != proto.AxisState.CLOSED_LOOP_CONTROL
            and now - ax.last_arm >= self.cfg.recovery_period
        ):
            ax.last_arm = now
            return self._arm_messages(ax.node)
        return []

    def _arm_messages(self, node: int) -> list[can.Message]:
        cfg = self.cfg
        mode = (
            proto.InputMode.VEL_RAMP
            if cfg.input_mode == "vel_ramp"
            else proto.InputMode.PASSTHROUGH
        )
        msgs = [proto.set_controller_mode(node, proto.ControlMode.VELOCITY, mode)]
        if cfg.velocity_limit > 0:
            msgs.append(proto.set_limits(node, cfg.velocity_limit, cfg.current_limit))
        msgs.append(proto.set_input_vel(node, 0.0))
        msgs.append(proto.set_axis_state(node, proto.AxisState.CLOSED_LOOP_CONTROL))
        return msgs

    def _run(self) -> None:
        cfg = self.cfg
        next_tick = time.monotonic()
        min_gap = cfg.command_period / 5.0  # a command() storm must not flood the bus
        last_sent = -math.inf
        while not self._stop_evt.is_set():
            self._wake.wait(max(0.0, next_tick - time.monotonic()))
            self._wake.clear()
            if self._stop_evt.is_set():
                return
            now = time.monotonic()
            if now - last_sent < min_gap:
                time.sleep(min_gap - (now - last_sent))
                now = time.monotonic()
            with self._lock:
                problem = self._health(now)
                if problem and not self._latched:
                    self._latched = True
                    self._fault = problem
                    log.error("ODrive fault, latching zero: %s", problem)
                elif self._latched and self._ready.is_set():
                    self._fault = problem or self._fault
                latched = self._latched
            if latched:
                self._recover(now)
            left, right = self._setpoints(now)
            self._send(proto.set_input_vel(cfg.left_node, left))
            self._send(proto.set_input_vel(cfg.right_node, right))
            if cfg.poll_encoders:
                self._send(proto.request_encoder_estimates(cfg.left_node))
                self._send(proto.request_encoder_estimates(cfg.right_node))
            if cfg.vbus_period > 0 and now - self._last_vbus_req >= cfg.vbus_period:
                self._last_vbus_req = now
                self._send(proto.request_vbus_voltage(cfg.left_node))
            last_sent = now
            if now >= next_tick:
                next_tick = max(next_tick + cfg.command_period, now)

    # ---------------------------------------------------------------- readings
    @property
    def latched(self) -> bool:
        """True while zero is held because of a fault (or before the first arming)."""
        with self._lock:
            return self._latched

    def odometry(self) -> Odometry | None:
        return self._odom.value()

    def status(self) -> MotorStatus | None:
        if self._bus is None and not self.closed:
            return None
        now = time.monotonic()
        with self._lock:
            axes = (self._left, self._right)
            alive = all(ax.alive(now, self.cfg.heartbeat_timeout) for ax in axes)
            errors = [ax.hb.axis_error if ax.hb else 0 for ax in axes]
            states = [ax.hb.axis_state if ax.hb else 0 for ax in axes]
            fault = self._health(now) or (self._fault if self._latched else "")
        return MotorStatus(
            stamp=self._clock(),
            connected=alive and not any(errors) and not self.closed,
            motors_enabled=alive and all(s == proto.AxisState.CLOSED_LOOP_CONTROL for s in states),
            estop=any(e & proto.ESTOP_BIT[self.firmware] for e in errors),
            battery_v=self._battery,
            fault=fault,
        )
