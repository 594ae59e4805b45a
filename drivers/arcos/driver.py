"""ARCOS serial motor board: AmigoBot, AmigoBot-SH and Pioneer 3-DX over RS-232.

Why the driver looks the way it does (facts from protocols.md, ARCOS section):

- The robot stops when nothing arrives for its watchdog time (2 s) and,
  when commands arrive again, *resumes its last setpoint*. A link that drops
  and comes back would therefore restart old motion. So the driver latches
  zero on every fault, sends an explicit zero right after each (re)connect,
  and moves again only for a :meth:`~ArcosMotorBoard.command` issued after
  that reconnect.
- ARIA resends motion every 500 ms and a PULSE when idle; we do the same
  (``resend_period``), well inside the watchdog.
- A robot left open by an earlier client answers the sync with SIPs: send
  CLOSE and start over.
- All port I/O happens on one I/O thread; :meth:`command` only stores the
  newest setpoint, so the control loop never blocks on the serial port.

Odometry is reported relative to the pose at the first SIP and stays
continuous across reconnects (the robot may reset its own pose on OPEN).

Errors stay on the I/O thread, which retries: a connection attempt that fails
raises :class:`~drivers.base.DriverInitError` (or
:class:`~drivers.base.DriverTimeoutError` when the robot does not echo a SYNC
step, which also switches to the other baud rate), a running link that breaks
:class:`~drivers.base.DriverIOError`; the reason becomes the status's ``fault``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Literal

import serial

from drivers.arcos import protocol as ap
from drivers.base import (
    Clock,
    DriverConfigError,
    DriverError,
    DriverInitError,
    DriverIOError,
    DriverTimeoutError,
    MotorBoard,
    MotorStatus,
    Odometry,
    monotonic_clock,
)


def is_url(port: str) -> bool:
    """A pyserial URL (``socket://host:port``, ``rfc2217://...``), not a device path."""
    return "://" in port


log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ParamSet:
    """Conversion factors of one ARIA parameter file.

    ``angle_conv`` rad per THPOS unit, ``dist_conv`` mm per XPOS/YPOS unit,
    ``vel_conv`` mm/s per LVEL/RVEL unit, ``diff_conv`` such that
    ``omega [rad/s] = (vR - vL) [mm/s] * diff_conv / 2``.
    """

    subtype: str
    angle_conv: float
    dist_conv: float
    vel_conv: float
    diff_conv: float


PARAM_SETS: dict[str, ParamSet] = {
    # Source: AriaCoda params/amigo.p, amigo-sh.p, p3dx-sh.p as collected in
    # /work/shared/design/protocols.md ("Conversions"). p2os gives 1.3746 for the
    # AmigoBot-SH VelConvFactor; we follow ARIA. Check on the real robot.
    "amigo": ParamSet(
        "amigo", angle_conv=0.001534, dist_conv=0.5083, vel_conv=0.6154, diff_conv=0.011
    ),
    "amigo-sh": ParamSet(
        "amigo-sh", angle_conv=0.00153, dist_conv=1.0, vel_conv=1.0, diff_conv=0.011
    ),
    "p3dx-sh": ParamSet(
        "p3dx-sh", angle_conv=0.001534, dist_conv=1.0, vel_conv=1.0, diff_conv=0.0056
    ),
}


@dataclass
class ArcosConfig:
    """Configuration of one ARCOS motor board (a section of the robot's YAML)."""

    port: str = "/dev/ttyUSB0"
    baud: int = 9600
    """Baud rate of the sync; the robots start at 9600."""
    host_baud: int | None = 38400
    """Switch to this rate with HOSTBAUD after OPEN; None keeps ``baud``."""
    robot_params: Literal["amigo", "amigo-sh", "p3dx-sh"] = "amigo"
    command: Literal["vel_rvel", "vel2"] = "vel_rvel"
    """VEL (mm/s) + RVEL (deg/s), or VEL2 (two wheel speeds, 20 mm/s units)."""
    resend_period: float = 0.5
    """Resend the setpoint (or PULSE when idle) this often, s (ARIA: 0.5)."""
    watchdog_s: float = 2.0
    """The robot's watchdog, s. The driver also holds its caller to it: a
    setpoint older than this is stale and replaced by zero."""
    silence_timeout: float = 2.0
    """No byte from the robot for this long: fault, latch zero, reconnect."""
    reconnect_backoff_min: float = 0.5
    reconnect_backoff_max: float = 8.0
    """Reconnect attempts back off by doubling from min to max seconds."""
    sync_timeout: float = 1.0
    """Wait this long for each SYNC echo (ARIA waits 1 s a step)."""
    sync_attempts: int = 3
    """Sync rounds per connection attempt (a left-open robot costs one)."""
    max_wheel_speed: float = 1.0
    """m/s; clamps VEL and each VEL2 wheel (AmigoBot MaxVelocity 1000 mm/s)."""
    max_rot_speed: float = 5.235987755982989
    """rad/s; clamps RVEL (AmigoBot MaxRVelocity 300 deg/s)."""
    half_wheelbase: float | None = None
    """m, for VEL2; None derives it as 1/DiffConvFactor so that commands and
    the odometry's rotation formula agree."""
    read_timeout: float = 0.02
    """Serial read timeout, s: the I/O thread's reaction time to a new command."""
    body_timeout: float = 0.2
    """Inter-byte timeout inside a packet, s."""
    min_send_interval: float = 0.05
    """Rate limit for sending changed setpoints, s."""
    close_timeout: float = 1.0
    """How long close() waits for the I/O thread to send STOP and CLOSE, s."""

    def validate(self) -> None:
        """Raises :class:`DriverConfigError` naming the first bad field."""
        self._check_choices()
        self._check_periods()
        self._check_relations()

    def _check_choices(self) -> None:
        """Port, baud rates, parameter set and command packet."""
        if not self.port:
            raise DriverConfigError("port", "must not be empty")
        if self.baud not in ap.HOSTBAUD_INDEX:
            raise DriverConfigError("baud", f"must be one of {sorted(ap.HOSTBAUD_INDEX)}")
        if self.host_baud is not None and self.host_baud not in ap.HOSTBAUD_INDEX:
            raise DriverConfigError(
                "host_baud", f"must be null or one of {sorted(ap.HOSTBAUD_INDEX)}"
            )
        if self.robot_params not in PARAM_SETS:
            raise DriverConfigError("robot_params", f"must be one of {', '.join(PARAM_SETS)}")
        if self.command not in ("vel_rvel", "vel2"):
            raise DriverConfigError("command", "must be vel_rvel or vel2")

    def _check_periods(self) -> None:
        """Every period, timeout and speed limit is a positive number."""
        for name in (
            "resend_period",
            "watchdog_s",
            "silence_timeout",
            "reconnect_backoff_min",
            "reconnect_backoff_max",
            "sync_timeout",
            "max_wheel_speed",
            "max_rot_speed",
            "read_timeout",
            "body_timeout",
            "close_timeout",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise DriverConfigError(name, "must be a positive number")
        if not (math.isfinite(self.min_send_interval) and self.min_send_interval >= 0):
            raise DriverConfigError("min_send_interval", "must be >= 0")

    def _check_relations(self) -> None:
        """The bounds between fields (resend vs watchdog, SIP period, VEL2's range)."""
        if self.resend_period > self.watchdog_s / 2:
            raise DriverConfigError("resend_period", "must be at most half of watchdog_s")
        if self.silence_timeout < 0.3:
            raise DriverConfigError("silence_timeout", "must be >= 0.3 s (SIPs come every 100 ms)")
        if self.reconnect_backoff_max < self.reconnect_backoff_min:
            raise DriverConfigError("reconnect_backoff_max", "must be >= reconnect_backoff_min")
        if self.sync_attempts < 1:
            raise DriverConfigError("sync_attempts", "must be >= 1")
        if self.read_timeout > self.resend_period / 2:
            raise DriverConfigError("read_timeout", "must be at most half of resend_period")
        if self.half_wheelbase is not None and not (
            math.isfinite(self.half_wheelbase) and 0 < self.half_wheelbase < 1.0
        ):
            raise DriverConfigError("half_wheelbase", "must be null or in (0, 1) m")
        if self.command == "vel2" and self.max_wheel_speed * 1000 > ap.VEL2_LIMIT * 20:
            raise DriverConfigError("max_wheel_speed", "VEL2 cannot exceed 2.54 m/s")

    @property
    def params(self) -> ParamSet:
        return PARAM_SETS[self.robot_params]

    @property
    def half_wheelbase_m(self) -> float:
        if self.half_wheelbase is not None:
            return self.half_wheelbase
        return 1.0 / self.params.diff_conv / 1000.0


@dataclass(frozen=True)
class RobotIdentity:
    """The three strings of the SYNC2 reply."""

    name: str
    type: str
    subtype: str


@dataclass
class DriverStats:
    """Counters for diagnosis (not thread-synchronised; read for display only)."""

    connects: int = 0
    connect_failures: int = 0
    faults: int = 0
    left_open_closed: int = 0
    non_finite_commands: int = 0
    stale_commands: int = 0
    sips: int = 0
    bad_sips: int = 0
    frames_sent: int = 0
    pulses_sent: int = 0


def wrap_angle(a: float) -> float:
    """Wrap to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class OdometryTracker:
    """SIP -> :class:`Odometry` in SI units, continuous over 15-bit wraps and reconnects.

    XPOS/YPOS use 15 bits: a jump of more than half the range between two SIPs
    is a wrap, unwrapped as ARIA does. THPOS times AngleConvFactor is the
    heading in rad. Velocities: LVEL/RVEL times VelConvFactor are mm/s;
    ``u = (vL + vR) / 2``, ``omega = (vR - vL) * DiffConvFactor / 2``.
    """

    def __init__(self, params: ParamSet) -> None:
        self._p = params
        self._base = (0.0, 0.0, 0.0)
        self._last_pose = (0.0, 0.0, 0.0)
        self._origin: tuple[float, float, float] | None = None
        self._raw = (0, 0)
        self._acc = (0, 0)

    def new_link(self) -> None:
        """The next SIP starts a new link: keep the pose where it was."""
        self._base = self._last_pose
        self._origin = None

    @staticmethod
    def _unwrap(prev: int, cur: int) -> int:
        d = cur - prev
        if d > 0x4000:
            d -= 0x8000
        elif d < -0x4000:
            d += 0x8000
        return d

    def update(self, sip: ap.Sip, stamp: float) -> Odometry:
        p = self._p
        if self._origin is None:
            self._acc = (sip.xpos, sip.ypos)
        else:
            self._acc = (
                self._acc[0] + self._unwrap(self._raw[0], sip.xpos),
                self._acc[1] + self._unwrap(self._raw[1], sip.ypos),
            )
        self._raw = (sip.xpos, sip.ypos)
        xr = self._acc[0] * p.dist_conv / 1000.0
        yr = self._acc[1] * p.dist_conv / 1000.0
        thr = wrap_angle(sip.thpos * p.angle_conv)
        if self._origin is None:
            self._origin = (xr, yr, thr)
        ox, oy, oth = self._origin
        c, s = math.cos(oth), math.sin(oth)
        dx, dy = xr - ox, yr - oy
        rx, ry, rth = c * dx + s * dy, -s * dx + c * dy, thr - oth
        bx, by, bth = self._base
        cb, sb = math.cos(bth), math.sin(bth)
        pose = (bx + cb * rx - sb * ry, by + sb * rx + cb * ry, wrap_angle(bth + rth))
        self._last_pose = pose
        v_left = sip.lvel * p.vel_conv
        v_right = sip.rvel * p.vel_conv
        return Odometry(
            stamp=stamp,
            x=pose[0],
            y=pose[1],
            theta=pose[2],
            u=(v_left + v_right) / 2.0 / 1000.0,
            omega=(v_right - v_left) * p.diff_conv / 2.0,
        )


def motion_frames(cfg: ArcosConfig, u: float, omega: float) -> bytes:
    """The frames that command (u [m/s], omega [rad/s]) in the configured mode.

    Non-finite inputs never get here (command() zeroes them); clamping to
    the device limits happens here. VEL2 scales both wheels together so a
    clamp keeps the curvature.
    """
    omega = max(-cfg.max_rot_speed, min(cfg.max_rot_speed, omega))
    if cfg.command == "vel_rvel":
        u = max(-cfg.max_wheel_speed, min(cfg.max_wheel_speed, u))
        vel = round(u * 1000.0)
        rvel = round(math.degrees(omega))
        return ap.command(ap.Cmd.VEL, vel) + ap.command(ap.Cmd.RVEL, rvel)
    b = cfg.half_wheelbase_m
    v_left, v_right = u - omega * b, u + omega * b
    peak = max(abs(v_left), abs(v_right))
    if peak > cfg.max_wheel_speed:
        v_left *= cfg.max_wheel_speed / peak
        v_right *= cfg.max_wheel_speed / peak

    def units(v: float) -> int:
        return max(-ap.VEL2_LIMIT, min(ap.VEL2_LIMIT, round(v * 1000.0 / ap.VEL2_DIVISOR_MM_S)))

    return ap.command(ap.Cmd.VEL2, ap.vel2_word(units(v_left), units(v_right)))


_LOCK_TIMEOUT = 0.5
"""Every lock is taken with a timeout, so close() from a signal handler never deadlocks."""


@dataclass(frozen=True)
class _Setpoint:
    """One command() call. Replaced whole (an atomic assignment), never edited,
    so command(), stop() and the I/O thread need no lock between them."""

    u: float
    omega: float
    t: float
    latched: bool = False
    """True: a zero the driver imposed (stop, fault, reconnect, stale); only a
    later command() replaces it."""


_LATCHED_ZERO = _Setpoint(0.0, 0.0, 0.0, latched=True)


class ArcosMotorBoard(MotorBoard):
    """ARCOS motor board on a serial port, with its own I/O thread.

    ``start()`` returns at once (it never raises: the thread connects, and
    reconnects with back-off). Use :meth:`wait_connected` where a caller needs
    the link.
    """

    config_type = ArcosConfig

    def __init__(self, cfg: ArcosConfig, clock: Clock = monotonic_clock) -> None:
        cfg.validate()
        self._cfg = cfg
        self._clock = clock
        self._params = cfg.params
        self._setpoint = _LATCHED_ZERO
        self._write_lock = threading.Lock()
        self._ser: serial.Serial | None = None
        self._stop_evt = threading.Event()
        self._connected_evt = threading.Event()
        self._thread: threading.Thread | None = None
        self._receiver = ap.PacketReceiver(body_timeout=cfg.body_timeout)
        self._tracker = OdometryTracker(self._params)
        self._odom: Odometry | None = None
        self._status: MotorStatus = MotorStatus(stamp=clock(), connected=False, fault="not started")
        self._identity: RobotIdentity | None = None
        self._baud_turn = 0
        self.stats = DriverStats()

    # ---------------------------------------------------------------- public API

    def _open(self) -> None:
        self._thread = threading.Thread(target=self._run, name="arcos-io", daemon=True)
        self._thread.start()

    def command(self, u: float, omega: float) -> None:
        """Store the newest setpoint (m/s, rad/s); the I/O thread sends it."""
        try:
            u, omega = float(u), float(omega)
        except (TypeError, ValueError):
            u = omega = math.nan
        if not (math.isfinite(u) and math.isfinite(omega)):
            self.stats.non_finite_commands += 1
            u = omega = 0.0
        self._setpoint = _Setpoint(u, omega, time.monotonic())

    def stop(self) -> None:
        """Latch zero and send STOP plus a zero setpoint now, from the caller's thread.

        While the link is down or still syncing only the latch applies (a
        motion frame in the middle of the sync would derail it); the handshake
        ends with an explicit zero anyway.
        """
        self._latch_zero()
        if self._connected_evt.is_set():
            zero = ap.command(ap.Cmd.STOP) + motion_frames(self._cfg, 0.0, 0.0)
            self._write(zero, best_effort=True)

    def _shutdown(self) -> None:
        """STOP then CLOSE, release the port (close() is safe in a signal handler)."""
        self._latch_zero()
        self._stop_evt.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=self._cfg.close_timeout)
        if thread is None or thread.is_alive():
            # The I/O thread never ran or is stuck: say goodbye from here.
            self._shutdown_link()
        self._status = MotorStatus(stamp=self._clock(), connected=False, fault="closed")

    def odometry(self) -> Odometry | None:
        return self._odom

    def status(self) -> MotorStatus | None:
        return self._status

    @property
    def identity(self) -> RobotIdentity | None:
        """Name, type and subtype the robot reported at the last sync."""
        return self._identity

    @property
    def receiver_stats(self) -> ap.ReceiverStats:
        return self._receiver.stats

    def wait_connected(self, timeout: float) -> bool:
        """Block until the handshake has completed (or ``timeout`` s passed)."""
        return self._connected_evt.wait(timeout)

    # ------------------------------------------------------------- setpoints

    def _latch_zero(self) -> None:
        # Racing a command() is fine either way: the zero wins, or the command
        # came after it. The guard re-issues its command every cycle.
        self._setpoint = _LATCHED_ZERO

    def _target(self, now: float) -> tuple[float, float]:
        sp = self._setpoint
        if sp.latched:
            return 0.0, 0.0
        if now - sp.t > self._cfg.watchdog_s:
            self.stats.stale_commands += 1
            log.warning("setpoint older than %.1f s: latching zero", self._cfg.watchdog_s)
            self._latch_zero()
            return 0.0, 0.0
        return sp.u, sp.omega

    # ------------------------------------------------------------------ port

    def _write(self, data: bytes, best_effort: bool = False) -> None:
        """Write under the lock; a lock timeout writes anyway (a stuck holder must
        not keep STOP off the wire, and the robot's receiver resyncs)."""
        got = self._write_lock.acquire(timeout=self._lock_timeout())
        try:
            ser = self._ser
            if ser is None:
                if best_effort:
                    return
                raise DriverIOError("port closed")
            ser.write(data)
            self.stats.frames_sent += 1
        except (OSError, ValueError, TypeError, AttributeError) as exc:
            # pyserial raises SerialException (an OSError), or TypeError /
            # AttributeError when the port was closed under it.
            if not best_effort:
                raise DriverIOError(f"write failed: {exc}") from exc
        finally:
            if got:
                self._write_lock.release()

    def _lock_timeout(self) -> float:
        # Closing (perhaps from a signal handler that interrupted the lock's
        # holder): do not wait long, the goodbye frames matter more.
        return 0.05 if self._stop_evt.is_set() else _LOCK_TIMEOUT

    def _close_port(self) -> None:
        got = self._write_lock.acquire(timeout=self._lock_timeout())
        try:
            ser, self._ser = self._ser, None
        finally:
            if got:
                self._write_lock.release()
        if ser is not None:
            with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
                ser.close()

    def _shutdown_link(self) -> None:
        self._write(ap.command(ap.Cmd.STOP) + ap.command(ap.Cmd.CLOSE), best_effort=True)
        self._close_port()
        self._connected_evt.clear()

    # ------------------------------------------------------------- I/O thread

    def _run(self) -> None:
        backoff = self._cfg.reconnect_backoff_min
        try:
            while not self._stop_evt.is_set():
                try:
                    self._connect()
                except (DriverError, OSError) as exc:  # DriverInitError, -IOError, -TimeoutError
                    if self._stop_evt.is_set():
                        break  # the finally clause says STOP/CLOSE and closes the port
                    self._close_port()
                    self.stats.connect_failures += 1
                    self._set_disconnected(str(exc))
                    log.warning("ARCOS connect failed: %s (retry in %.1f s)", exc, backoff)
                    self._stop_evt.wait(backoff)
                    backoff = min(2 * backoff, self._cfg.reconnect_backoff_max)
                    continue
                backoff = self._cfg.reconnect_backoff_min
                try:
                    self._serve()
                except DriverIOError as exc:
                    self._fault(str(exc))
                    self._stop_evt.wait(self._cfg.reconnect_backoff_min)
        finally:
            self._latch_zero()
            self._shutdown_link()

    def _set_disconnected(self, reason: str) -> None:
        old = self._status
        self._status = MotorStatus(
            stamp=self._clock(), connected=False, battery_v=old.battery_v, fault=reason
        )

    def _fault(self, reason: str) -> None:
        """Latch zero, tell the robot STOP if it still listens, drop the port."""
        self._latch_zero()
        self.stats.faults += 1
        log.warning("ARCOS link fault: %s; latched zero, reconnecting", reason)
        self._set_disconnected(reason)
        self._write(ap.command(ap.Cmd.STOP), best_effort=True)
        self._close_port()
        self._connected_evt.clear()
        self._tracker.new_link()

    def _open_port(self, baud: int) -> serial.Serial:
        port = self._cfg.port
        try:
            if is_url(port):  # socket://host:8101 (MobileSim, serial-to-network adapters)
                return serial.serial_for_url(
                    port, baudrate=baud, timeout=self._cfg.read_timeout, write_timeout=1.0
                )
            if not os.path.exists(port):
                raise DriverInitError(f"port missing: {port}")
            ser = serial.Serial(
                port,
                baud,
                timeout=self._cfg.read_timeout,
                write_timeout=1.0,
                exclusive=True,
            )
        except (OSError, ValueError) as exc:  # SerialException is an OSError
            raise DriverInitError(f"cannot open {port}: {exc}") from exc
        return ser

    def _read_packets(self, ser: serial.Serial) -> list[bytes]:
        try:
            chunk = ser.read(max(1, ser.in_waiting))
        except (OSError, TypeError, AttributeError) as exc:
            raise DriverIOError(f"read failed: {exc}") from exc
        now = time.monotonic()
        if chunk:
            self._last_rx = now
            return self._receiver.feed(chunk, now)
        return self._receiver.poll(now)

    def _await(self, ser: serial.Serial, step: int, timeout: float) -> bytes | str | None:
        """Wait for the echo of sync ``step``; 'open' if SIPs arrive instead."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._stop_evt.is_set():
                raise DriverInitError("closing")
            for data in self._read_packets(ser):
                if data[0] in ap.SIP_TYPES:
                    return "open"
                if data[0] == step:
                    return data
        return None

    def _sync(self, ser: serial.Serial, baud: int) -> RobotIdentity:
        timeout = self._cfg.sync_timeout
        for _ in range(self._cfg.sync_attempts):
            reply: bytes | str | None = None
            for step in (ap.SYNC0, ap.SYNC1, ap.SYNC2):
                self._write(ap.command(step))
                reply = self._await(ser, step, timeout)
                if not isinstance(reply, bytes):
                    break
            if isinstance(reply, bytes):
                return RobotIdentity(*ap.parse_sync2_reply(reply))
            if reply == "open":
                # Left open by an earlier client: CLOSE, let the SIPs stop, start over.
                self.stats.left_open_closed += 1
                log.info("robot was left open: sending CLOSE and syncing again")
                self._write(ap.command(ap.Cmd.CLOSE))
                self._stop_evt.wait(0.25)
                ser.reset_input_buffer()
                self._receiver.reset()
                continue
            raise DriverTimeoutError(f"no answer to SYNC{step} within {timeout:g} s at {baud} baud")
        raise DriverInitError(f"robot kept streaming after CLOSE ({self._cfg.sync_attempts} tries)")

    @property
    def sync_bauds(self) -> list[int]:
        """Rates the sync is tried at, in turn: ``baud``, then ``host_baud``
        (a robot still open from an earlier session may be listening there)."""
        cfg = self._cfg
        if cfg.host_baud is None or cfg.host_baud == cfg.baud:
            return [cfg.baud]
        return [cfg.baud, cfg.host_baud]

    def _connect(self) -> None:
        bauds = self.sync_bauds
        baud = bauds[self._baud_turn % len(bauds)]
        try:
            self._connect_at(baud)
        except DriverTimeoutError:
            self._baud_turn += 1  # no answer at this rate: the next try uses the other
            raise
        self._baud_turn = 0

    def _connect_at(self, baud: int) -> None:
        cfg = self._cfg
        ser = self._open_port(baud)
        got = self._write_lock.acquire(timeout=_LOCK_TIMEOUT)
        self._ser = ser
        if got:
            self._write_lock.release()
        try:
            ser.reset_input_buffer()
        except OSError as exc:
            raise DriverInitError(f"cannot use {cfg.port}: {exc}") from exc
        self._receiver.reset()
        # First frame on a fresh port: STOP. A robot still open from before
        # (ours or an earlier client's) resumes its last setpoint on the next
        # frame it gets after its watchdog; STOP makes that setpoint zero. A
        # robot that is not open ignores it while it waits for SYNC0.
        self._write(ap.command(ap.Cmd.STOP))
        ident = self._sync(ser, baud)
        self._identity = ident
        if ident.subtype.lower() != cfg.robot_params:
            log.warning(
                "robot reports subtype %r but robot_params is %r: check the conversion factors",
                ident.subtype,
                cfg.robot_params,
            )
        self._write(ap.command(ap.Cmd.OPEN))
        self._write(ap.command(ap.Cmd.PULSE))
        if cfg.host_baud is not None and cfg.host_baud != baud:
            self._write(ap.command(ap.Cmd.HOSTBAUD, ap.HOSTBAUD_INDEX[cfg.host_baud]))
            self._stop_evt.wait(0.05)  # let the frame leave at the old rate
            try:
                ser.baudrate = cfg.host_baud
            except (OSError, ValueError) as exc:
                raise DriverInitError(f"cannot switch to {cfg.host_baud} baud: {exc}") from exc
            self._receiver.reset()
        self._write(ap.command(ap.Cmd.ENABLE, 1))
        # Never resume old motion: zero now, and ignore setpoints from before.
        self._latch_zero()
        self._write(motion_frames(cfg, 0.0, 0.0))
        self.stats.connects += 1
        self._status = MotorStatus(stamp=self._clock(), connected=True)
        self._connected_evt.set()
        log.info("ARCOS connected: %s %s %s on %s", ident.name, ident.type, ident.subtype, cfg.port)

    def _serve(self) -> None:
        cfg = self._cfg
        ser = self._ser
        if ser is None:
            raise DriverIOError("port closed")
        self._last_rx = time.monotonic()
        last_frames = motion_frames(cfg, 0.0, 0.0)
        last_send = time.monotonic()
        zeros_sent = 1
        while not self._stop_evt.is_set():
            for data in self._read_packets(ser):
                self._handle(data)
            now = time.monotonic()
            if now - self._last_rx > cfg.silence_timeout:
                raise DriverIOError(f"robot silent for {cfg.silence_timeout:g} s")
            u, omega = self._target(now)
            frames = motion_frames(cfg, u, omega)
            is_zero = u == 0.0 and omega == 0.0
            if frames != last_frames:
                if now - last_send < cfg.min_send_interval:
                    continue
                zeros_sent = 0
            elif now - last_send < cfg.resend_period:
                continue
            if is_zero and zeros_sent >= 3 and frames == last_frames:
                self._write(ap.command(ap.Cmd.PULSE))  # idle keep-alive
                self.stats.pulses_sent += 1
            else:
                self._write(frames)
                if is_zero:
                    zeros_sent += 1
            last_frames = frames
            last_send = now

    def _handle(self, data: bytes) -> None:
        kind = data[0]
        if kind in ap.SIP_TYPES:
            try:
                sip = ap.parse_sip(data)
            except ap.PacketError as exc:
                self.stats.bad_sips += 1
                log.debug("bad SIP dropped: %s", exc)
                return
            stamp = self._clock()
            self.stats.sips += 1
            odom = self._tracker.update(sip, stamp)
            # Status first: whoever sees this SIP's odometry also sees its status.
            self._status = MotorStatus(
                stamp=stamp,
                connected=True,
                motors_enabled=sip.motors_enabled,
                estop=sip.estop,
                battery_v=sip.battery * 0.1,
                stall_left=sip.stall_left,
                stall_right=sip.stall_right,
            )
            self._odom = odom
        elif kind == ap.ROBOT_RESET:
            raise DriverIOError("robot reset")
