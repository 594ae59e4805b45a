"""A fake ODrive (CANSimple, firmware 0.5.x or 0.6.x behaviour) on python-can's virtual bus.

``firmware="0.6"`` (ODrive S1 / Pro): the 0.6 heartbeat (procedure result,
trajectory done), 0.6 error bits (watchdog 0x1000000), answers Get_Version and
Get_Error (active errors, disarm reason) and takes 0.6's one-byte Clear_Errors.
On "0.5" Get_Version gets no answer, as on the real 0.5 firmware.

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
    disarm_reason: int = 0
    procedure_result: int = 0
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
        firmware: str = "0.5",
        version: tuple[int, int, int] = (0, 6, 10),
    ) -> None:
        self.firmware = firmware
        self.version = version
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
            self._disarm(ax, error)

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
    def _disarm(self, ax: FakeAxis, reason: int = 0) -> None:
        if ax.state == proto.AxisState.CLOSED_LOOP_CONTROL and self.firmware == "0.6":
            ax.disarm_reason = reason
            ax.procedure_result = 3 if reason else 0  # DISARMED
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
        if msg.is_remote_frame:
            return self._answer(ax, node, cmd)
        self._apply(ax, cmd, data)
        return []

    def _answer(self, ax: FakeAxis, node: int, cmd: int) -> list[can.Message]:
        """A remote (request) frame: the answer, if this firmware has one."""
        out: list[can.Message] = []
        if cmd == proto.Cmd.GET_ENCODER_ESTIMATES:
            out.append(proto.encode_encoder_estimates(node, ax.pos, ax.vel))
        elif cmd == proto.Cmd.GET_VBUS_VOLTAGE:
            out.append(proto.encode_vbus_voltage(node, self.vbus, 0.5))
        elif cmd == proto.Cmd.GET_VERSION and self.firmware == "0.6":
            major, minor, rev = self.version
            out.append(proto.encode_version(node, proto.Version(2, 4, 0, 1, major, minor, rev, 0)))
        elif cmd == proto.Cmd.GET_ERROR and self.firmware == "0.6":
            out.append(
                proto.encode_error_status(node, proto.ErrorStatus(ax.error, ax.disarm_reason))
            )
        return out

    def _apply(self, ax: FakeAxis, cmd: int, data: bytes) -> None:
        """A command frame: change the axis as the firmware would."""
        if cmd == proto.Cmd.SET_AXIS_STATE:
            self._request_state(ax, proto.decode_set_axis_state(data))
        elif cmd == proto.Cmd.SET_CONTROLLER_MODE:
            ax.control_mode, ax.input_mode = proto.decode_set_controller_mode(data)
        elif cmd == proto.Cmd.SET_INPUT_VEL:
            ax.input_vel, ax.torque_ff = proto.decode_set_input_vel(data)
        elif cmd == proto.Cmd.SET_LIMITS:
            ax.vel_limit, ax.current_limit = proto.decode_set_limits(data)
        elif cmd == proto.Cmd.CLEAR_ERRORS:
            ax.error = ax.sticky_error
            if not ax.error:
                ax.disarm_reason = 0
        elif cmd == proto.Cmd.ESTOP:
            ax.error |= proto.ESTOP_BIT[self.firmware]  # ESTOP_REQUESTED
            self._disarm(ax, proto.ESTOP_BIT[self.firmware])

    def _request_state(self, ax: FakeAxis, state: int) -> None:
        ax.state_requests.append(state)
        if state == proto.AxisState.CLOSED_LOOP_CONTROL:
            if ax.error == 0:  # the firmware refuses to arm with an active error
                ax.state = state
                ax.procedure_result = 0
        elif state == proto.AxisState.IDLE:
            self._disarm(ax)

    def _step(self, ax: FakeAxis, now: float, dt: float) -> None:
        if ax.state != proto.AxisState.CLOSED_LOOP_CONTROL:
            ax.vel = 0.0
            return
        if now - ax.last_feed > self.watchdog_timeout:
            ax.error |= proto.WATCHDOG_BIT[self.firmware]
            self._disarm(ax, proto.WATCHDOG_BIT[self.firmware])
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
                                    ax.node,
                                    proto.Heartbeat(
                                        ax.error,
                                        int(ax.state),
                                        procedure_result=ax.procedure_result,
                                        trajectory_done=True,
                                    ),
                                    self.firmware,
                                )
                            )
            for m in out:
                self._bus.send(m)
