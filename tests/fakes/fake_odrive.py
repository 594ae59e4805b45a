"""A fake ODrive (CANSimple, firmware 0.5.x behaviour) on python-can's virtual bus.

Each axis: heartbeats every ``heartbeat_period``; answers RTR Get_Encoder_Estimates
and Get_Vbus_Voltage; integrates its velocity setpoint into position in closed
loop; its watchdog (fed by every frame addressed to the axis) sets axis error
0x800 and drops to IDLE on expiry, as the real firmware does. Tests can inject
axis errors (optionally sticky: Clear_Errors does not clear them), silence the
heartbeat, or disconnect an axis entirely (nothing in, nothing out).
"""

from __future__ import annotations

import copy
import threading
import time
from dataclasses import dataclass, field

import can

from drivers.odrive import protocol as proto


@dataclass
class FakeAxis:
    node: int
    state: int = proto.AxisState.IDLE
    error: int = 0
    sticky_error: int = 0
    control_mode: int = proto.ControlMode.POSITION
    input_mode: int = proto.InputMode.PASSTHROUGH
    input_vel: float = 0.0
    torque_ff: float = 0.0
    vel: float = 0.0
    pos: float = 0.0
    vel_limit: float = 1e9
    current_limit: float = 10.0
    last_feed: float = 0.0
    heartbeat_silent: bool = False
    disconnected: bool = False
    state_requests: list[int] = field(default_factory=list)


@dataclass(frozen=True)
class Frame:
    t: float
    node: int
    cmd: int
    data: bytes
    rtr: bool


class FakeOdrive:
    def __init__(
        self,
        channel: str,
        nodes: tuple[int, ...] = (0, 1),
        *,
        heartbeat_period: float = 0.1,
        watchdog_timeout: float = 0.5,
        vbus: float = 24.0,
        tick: float = 0.002,
    ) -> None:
        self.heartbeat_period = heartbeat_period
        self.watchdog_timeout = watchdog_timeout
        self.vbus = vbus
        self._tick = tick
        self._bus = can.Bus(interface="virtual", channel=channel)
        self._lock = threading.Lock()
        self._axes = {n: FakeAxis(n, last_feed=time.monotonic()) for n in nodes}
        self.frames: list[Frame] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-odrive", daemon=True)
        self._thread.start()

    # -------------------------------------------------------------- test controls
    def axis(self, node: int) -> FakeAxis:
        with self._lock:
            return copy.deepcopy(self._axes[node])

    def inject_axis_error(self, node: int, error: int, sticky: bool = False) -> None:
        with self._lock:
            ax = self._axes[node]
            ax.error |= error
            if sticky:
                ax.sticky_error |= error
            self._disarm(ax)

    def clear_sticky(self, node: int) -> None:
        with self._lock:
            self._axes[node].sticky_error = 0

    def silence_heartbeat(self, node: int, silent: bool = True) -> None:
        with self._lock:
            self._axes[node].heartbeat_silent = silent

    def disconnect(self, node: int, off: bool = True) -> None:
        with self._lock:
            self._axes[node].disconnected = off

    def frames_for(self, node: int | None = None, cmd: int | None = None) -> list[Frame]:
        with self._lock:
            return [
                f
                for f in self.frames
                if (node is None or f.node == node) and (cmd is None or f.cmd == cmd)
            ]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._bus.shutdown()

    # -------------------------------------------------------------- firmware behaviour
    @staticmethod
    def _disarm(ax: FakeAxis) -> None:
        ax.state = proto.AxisState.IDLE
        ax.vel = 0.0

    def _handle(self, msg: can.Message, now: float) -> list[can.Message]:
        node, cmd = proto.split_arbitration_id(msg.arbitration_id)
        ax = self._axes.get(node)
        if ax is None or ax.disconnected or msg.is_extended_id:
            return []
        data = bytes(msg.data)
        self.frames.append(Frame(now, node, cmd, data, msg.is_remote_frame))
        ax.last_feed = now
        out: list[can.Message] = []
        if msg.is_remote_frame:
            if cmd == proto.Cmd.GET_ENCODER_ESTIMATES:
                out.append(proto.encode_encoder_estimates(node, ax.pos, ax.vel))
            elif cmd == proto.Cmd.GET_VBUS_VOLTAGE:
                out.append(proto.encode_vbus_voltage(node, self.vbus))
            return out
        if cmd == proto.Cmd.SET_AXIS_STATE:
            state = proto.decode_set_axis_state(data)
            ax.state_requests.append(state)
            if state == proto.AxisState.CLOSED_LOOP_CONTROL:
                if ax.error == 0:  # the firmware refuses to arm with an active error
                    ax.state = state
            elif state == proto.AxisState.IDLE:
                self._disarm(ax)
        elif cmd == proto.Cmd.SET_CONTROLLER_MODE:
            ax.control_mode, ax.input_mode = proto.decode_set_controller_mode(data)
        elif cmd == proto.Cmd.SET_INPUT_VEL:
            ax.input_vel, ax.torque_ff = proto.decode_set_input_vel(data)
        elif cmd == proto.Cmd.SET_LIMITS:
            ax.vel_limit, ax.current_limit = proto.decode_set_limits(data)
        elif cmd == proto.Cmd.CLEAR_ERRORS:
            ax.error = ax.sticky_error
        elif cmd == proto.Cmd.ESTOP:
            ax.error |= 0x4000  # ESTOP_REQUESTED
            self._disarm(ax)
        return out

    def _step(self, ax: FakeAxis, now: float, dt: float) -> None:
        if ax.state != proto.AxisState.CLOSED_LOOP_CONTROL:
            ax.vel = 0.0
            return
        if now - ax.last_feed > self.watchdog_timeout:
            ax.error |= proto.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED
            self._disarm(ax)
            return
        if ax.control_mode == proto.ControlMode.VELOCITY:
            ax.vel = max(-ax.vel_limit, min(ax.vel_limit, ax.input_vel))
        else:
            ax.vel = 0.0
        ax.pos += ax.vel * dt

    def _run(self) -> None:
        last = time.monotonic()
        next_hb = last
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=self._tick)
            now = time.monotonic()
            out: list[can.Message] = []
            with self._lock:
                while msg is not None:
                    out += self._handle(msg, now)
                    msg = self._bus.recv(timeout=0)
                dt, last = now - last, now
                for ax in self._axes.values():
                    self._step(ax, now, dt)
                if now >= next_hb:
                    next_hb = now + self.heartbeat_period
                    for ax in self._axes.values():
                        if not (ax.heartbeat_silent or ax.disconnected):
                            out.append(
                                proto.encode_heartbeat(
                                    ax.node, proto.Heartbeat(ax.error, int(ax.state))
                                )
                            )
            for m in out:
                self._bus.send(m)
