"""A fake ARCOS robot (AmigoBot / AmigoBot-SH / P3-DX) on a pseudo-terminal.

It speaks the real bytes and, on purpose, shares no code with the driver:
framing, checksum and SIP encoding are written again here, so a mistake in
``drivers/arcos/protocol.py`` cannot hide behind an identical mistake in its
test partner. Behaviour copied from the real robots (protocols.md, ARCOS):

- SYNC0/SYNC1 are echoed, SYNC2 answers with name, type, subtype (NUL-terminated);
  OPEN starts a SIP every 100 ms, CLOSE stops it.
- While open, 0/1/2 are PULSE/OPEN/CLOSE: a robot left open by an earlier
  client does not echo a sync, it keeps streaming SIPs.
- Watchdog: no command for ``watchdog_s`` stops the wheels; the next command
  of any kind *resumes the last setpoint* (the dangerous real behaviour).
- Wheel speeds are integrated into XPOS/YPOS/THPOS with the robot's
  conversion factors.

Tests drive it in-process (:class:`FakeArcos`); the runtime can start it as a
process: ``python -m tests.fakes.fake_arcos --link PATH --log FILE``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import select
import struct
import sys
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass

from agent.core.stop_signals import set_on_signals

# Conversion factors of the ARIA parameter files (protocols.md), repeated here on purpose.
ROBOTS: dict[str, dict[str, float | str]] = {
    "amigo": {"type": "Pioneer", "angle": 0.001534, "dist": 0.5083, "vel": 0.6154, "diff": 0.011},
    "amigo-sh": {"type": "Pioneer", "angle": 0.00153, "dist": 1.0, "vel": 1.0, "diff": 0.011},
    "p3dx-sh": {"type": "Pioneer", "angle": 0.001534, "dist": 1.0, "vel": 1.0, "diff": 0.0056},
}

NAMES = {
    0: "PULSE",
    1: "OPEN",
    2: "CLOSE",
    4: "ENABLE",
    11: "VEL",
    18: "CONFIG",
    21: "RVEL",
    29: "STOP",
    32: "VEL2",
    50: "HOSTBAUD",
    55: "ESTOP",
}


def fake_checksum(data: bytes) -> int:
    """ARCOS checksum, written independently of the driver's (struct words)."""
    even = len(data) - len(data) % 2
    words = struct.unpack(f">{even // 2}H", data[:even])
    total = sum(words) & 0xFFFF
    if len(data) % 2:
        total ^= data[-1]
    return total


def fake_frame(data: bytes, corrupt_checksum: bool = False) -> bytes:
    ck = fake_checksum(data)
    if corrupt_checksum:
        ck ^= 0x0101
    return b"\xfa\xfb" + struct.pack("B", len(data) + 2) + data + struct.pack(">H", ck)


def fake_int_arg(data: bytes) -> int | None:
    """The integer argument of a command, or None when it has none."""
    if len(data) >= 4 and data[1] in (0x3B, 0x1B):
        mag = data[2] | data[3] << 8
        return mag if data[1] == 0x3B else -mag
    return None


@dataclass(frozen=True)
class ReceivedFrame:
    """A valid command frame the robot received."""

    t: float
    data: bytes
    name: str
    """Command name; 0/1/2 received during the sync are SYNC0/SYNC1/SYNC2."""

    @property
    def cmd(self) -> int:
        return self.data[0]

    @property
    def arg(self) -> int | None:
        return fake_int_arg(self.data)


class FakeArcos:
    """A robot on the master side of a pty; clients open :attr:`path`.

    ``link``: a symlink path kept pointing at the current pty slave (needed
    to vanish and come back under the same name); by default a fresh one in
    a temporary directory. ``left_open``: start already open and streaming.
    """

    def __init__(
        self,
        robot: str = "amigo",
        name: str = "Amigo",
        link: str | None = None,
        left_open: bool = False,
        watchdog_s: float = 2.0,
        sip_period: float = 0.1,
        battery_v: float = 12.6,
        log_path: str | None = None,
    ) -> None:
        self.robot = robot
        self.conv = ROBOTS[robot]
        self.name = name
        if link is None:
            self._tmpdir = tempfile.mkdtemp(prefix="fake_arcos_")
            link = os.path.join(self._tmpdir, "ttyARCOS")
        else:
            self._tmpdir = None
        self.path = link
        self.watchdog_s = watchdog_s
        self.sip_period = sip_period
        self.battery_v = battery_v
        self.stall = (False, False)
        self.estop = False
        self._log = open(log_path, "a", buffering=1) if log_path else None  # noqa: SIM115
        self._lock = threading.RLock()
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._rx = bytearray()
        # robot state
        self.sync_state = 0  # 0: expect SYNC0, 1: SYNC1, 2: SYNC2, 3: synced
        self.is_open = False
        self.enabled = False
        self.x_mm = 0.0
        self.y_mm = 0.0
        self.th = 0.0
        self.set_vel = 0.0  # mm/s (VEL)
        self.set_rvel = 0.0  # deg/s (RVEL)
        self.set_wheels: tuple[float, float] | None = None  # mm/s (VEL2), overrides VEL/RVEL
        self.watchdog_tripped = False
        self.watchdog_trips = 0
        self.watchdog_resumes = 0
        self.hostbaud: int | None = None
        self.muted = False
        self.last_moving_t = -math.inf  # monotonic time the wheels last turned
        self.bad_frames = 0
        self.dropped_out = 0
        self.sips_sent = 0
        self._last_cmd_t = time.monotonic()
        self._corrupt_sips = 0
        self._garbage_before_sips = b""
        self.received: list[ReceivedFrame] = []
        if left_open:
            self.sync_state = 3
            self.is_open = True

    # ------------------------------------------------------------ lifecycle

    def start(self) -> FakeArcos:
        self._make_pty()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="fake-arcos", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._drop_pty()
        if self._log is not None:
            self._log.close()
            self._log = None
        if self._tmpdir:
            with contextlib.suppress(OSError):
                os.rmdir(self._tmpdir)

    def __enter__(self) -> FakeArcos:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _make_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline before a client configures it
        os.set_blocking(master, False)
        tmp = f"{self.path}.tmp{os.getpid()}"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)
        with self._lock:
            self._master, self._slave = master, slave
            self._rx.clear()

    def _drop_pty(self) -> None:
        with self._lock:
            fds = (self._master, self._slave)
            self._master = self._slave = None
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        for fd in fds:
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)

    def vanish(self) -> None:
        """Unplug: close the pty (clients get EIO) and remove the path."""
        self._drop_pty()

    def reappear(self, left_open: bool | None = None) -> None:
        """Plug back in under the same path (a new pty). By default the robot
        stays in whatever state it was, like a USB-serial adapter replugged."""
        if left_open is not None:
            self.is_open = left_open
            self.sync_state = 3 if left_open else 0
        self._make_pty()

    # -------------------------------------------------------------- controls

    def mute(self, on: bool = True) -> None:
        """Stop sending anything (SIPs and replies) while still listening."""
        self.muted = on

    def inject(self, raw: bytes) -> None:
        """Send raw bytes to the client now (garbage, half frames...)."""
        self._send_raw(raw)

    def corrupt_next_sips(self, n: int) -> None:
        """Send the next ``n`` SIPs with a wrong checksum."""
        self._corrupt_sips = n

    def garbage_before_sips(self, junk: bytes) -> None:
        """Prefix every following SIP with these bytes (b'' to stop)."""
        self._garbage_before_sips = junk

    def set_pose_raw(self, x_mm: float, y_mm: float, th: float) -> None:
        with self._lock:
            self.x_mm, self.y_mm, self.th = x_mm, y_mm, th

    def frames(self, cmd: int | None = None, since: float = -math.inf) -> list[ReceivedFrame]:
        with self._lock:
            return [f for f in self.received if (cmd is None or f.cmd == cmd) and f.t >= since]

    def wait_for(self, pred: Callable[[], bool], timeout: float = 2.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(0.01)
        return pred()

    def wheel_speeds(self) -> tuple[float, float]:
        """Actual (left, right) wheel speed in mm/s, after enable/watchdog/e-stop."""
        if not (self.is_open and self.enabled) or self.watchdog_tripped or self.estop:
            return 0.0, 0.0
        if self.set_wheels is not None:
            return self.set_wheels
        b = 1.0 / float(self.conv["diff"])  # half wheelbase, mm
        w = math.radians(self.set_rvel)
        return self.set_vel - w * b, self.set_vel + w * b

    # -------------------------------------------------------------- the loop

    def _run(self) -> None:
        next_sip = time.monotonic() + self.sip_period
        last_tick = time.monotonic()
        while self._running:
            with self._lock:
                master = self._master
            timeout = max(0.0, min(0.02, next_sip - time.monotonic()))
            if master is None:
                time.sleep(timeout or 0.01)
            else:
                self._read_pty(master, timeout)
            now = time.monotonic()
            with self._lock:
                self._integrate(now - last_tick)
                last_tick = now
                self._check_watchdog(now)
            if now >= next_sip:
                next_sip += self.sip_period
                if next_sip < now:
                    next_sip = now + self.sip_period
                if self.is_open:
                    self._send_sip()

    def _read_pty(self, master: int, timeout: float) -> None:
        """Wait up to ``timeout`` for the client's bytes and take what came."""
        try:
            ready, _, _ = select.select([master], [], [], timeout)
        except (OSError, ValueError):
            ready = []
        if ready:
            try:
                chunk = os.read(master, 4096)
            except BlockingIOError:
                chunk = b""
            except OSError:  # EIO: no client has the slave open right now
                chunk = b""
                time.sleep(0.005)
            if chunk:
                self._on_bytes(chunk)

    def _check_watchdog(self, now: float) -> None:
        """Caller holds _lock: trip the watchdog once commands stopped for watchdog_s."""
        expired = now - self._last_cmd_t > self.watchdog_s
        if self.is_open and not self.watchdog_tripped and expired:
            self.watchdog_tripped = True
            self.watchdog_trips += 1
            self._event("watchdog_stop")

    def _integrate(self, dt: float) -> None:
        v_left, v_right = self.wheel_speeds()
        if v_left or v_right:
            self.last_moving_t = time.monotonic()
        v = (v_left + v_right) / 2.0
        w = (v_right - v_left) * float(self.conv["diff"]) / 2.0
        self.x_mm += v * math.cos(self.th) * dt
        self.y_mm += v * math.sin(self.th) * dt
        self.th = (self.th + w * dt) % (2 * math.pi)

    def _send_raw(self, raw: bytes) -> None:
        if self.muted:
            return
        with self._lock:
            master = self._master
        if master is None:
            return
        try:
            os.write(master, raw)
        except (BlockingIOError, OSError):
            self.dropped_out += 1  # nobody reading: bytes fall off the wire

    def _reply(self, data: bytes) -> None:
        self._send_raw(fake_frame(data))

    def _send_sip(self) -> None:
        with self._lock:
            conv = self.conv
            v_left, v_right = self.wheel_speeds()
            moving = abs(v_left) > 0.5 or abs(v_right) > 0.5
            xpos = round(self.x_mm / float(conv["dist"])) & 0x7FFF
            ypos = round(self.y_mm / float(conv["dist"])) & 0x7FFF
            thpos = round((self.th % (2 * math.pi)) / float(conv["angle"]))
            lvel = round(v_left / float(conv["vel"]))
            rvel = round(v_right / float(conv["vel"]))
            stall = (0x0001 if self.stall[0] else 0) | (0x0100 if self.stall[1] else 0)
            flags = (0x0001 if self.enabled else 0) | (0x0020 if self.estop else 0)
            data = bytes([0x33 if moving else 0x32])
            data += struct.pack("<HHh", xpos, ypos, thpos)
            data += struct.pack("<hh", lvel, rvel)
            data += struct.pack("<B", round(self.battery_v * 10))
            data += struct.pack("<HhH", stall, 0, flags)
            data += struct.pack("<BB", 0, 2) + struct.pack("<BHBH", 0, 1500, 3, 2000)
            corrupt = self._corrupt_sips > 0
            if corrupt:
                self._corrupt_sips -= 1
            junk = self._garbage_before_sips
        self.sips_sent += 1
        self._send_raw(junk + fake_frame(data, corrupt_checksum=corrupt))

    # ------------------------------------------------------------- commands

    def _on_bytes(self, chunk: bytes) -> None:
        self._rx += chunk
        buf = self._rx
        while True:
            i = buf.find(b"\xfa\xfb")
            if i < 0:
                del buf[: max(0, len(buf) - 1)]
                return
            del buf[:i]
            if len(buf) < 3:
                return
            n = buf[2]
            if n < 3 or n > 202:
                self.bad_frames += 1
                del buf[:1]
                continue
            if len(buf) < 3 + n:
                return
            data = bytes(buf[3 : 1 + n])
            ck = struct.unpack(">H", bytes(buf[1 + n : 3 + n]))[0]
            if ck != fake_checksum(data):
                self.bad_frames += 1
                del buf[:1]
                continue
            del buf[: 3 + n]
            self._on_command(data)

    def _event(self, what: str) -> None:
        if self._log is not None:
            self._log.write(json.dumps({"t": time.monotonic(), "event": what}) + "\n")

    def _on_command(self, data: bytes) -> None:
        now = time.monotonic()
        with self._lock:
            cmd = data[0]
            syncing = not self.is_open and cmd <= 2 and not (cmd == 1 and self.sync_state == 3)
            name = f"SYNC{cmd}" if syncing else NAMES.get(cmd, f"CMD{cmd}")
            rec = ReceivedFrame(now, data, name)
            self.received.append(rec)
            if self._log is not None:
                self._log.write(
                    json.dumps(
                        {
                            "t": now,
                            "wall": time.time(),
                            "cmd": rec.cmd,
                            "name": rec.name,
                            "arg": rec.arg,
                            "hex": fake_frame(data).hex(" "),
                        }
                    )
                    + "\n"
                )
            if not self.is_open:
                self._on_sync_or_open(cmd)
                return
            self._last_cmd_t = now
            if self.watchdog_tripped:
                # The real robot resumes its last setpoints when commands return.
                self.watchdog_tripped = False
                self.watchdog_resumes += 1
                self._event("watchdog_resume")
            self._on_open_command(cmd, rec.arg)

    def _on_open_command(self, cmd: int, arg: int | None) -> None:
        """A command of an open connection (caller holds _lock)."""
        if cmd == 2:  # CLOSE
            self.is_open = False
            self.sync_state = 0
            self.enabled = False
            self.set_vel = self.set_rvel = 0.0
            self.set_wheels = None
            self._event("closed")
        elif cmd == 4 and arg is not None:  # ENABLE
            self.enabled = arg != 0
        elif cmd == 11 and arg is not None:  # VEL mm/s
            self.set_vel = float(arg)
            self.set_wheels = None
        elif cmd == 21 and arg is not None:  # RVEL deg/s
            self.set_rvel = float(arg)
            self.set_wheels = None
        elif cmd == 32 and arg is not None:  # VEL2
            w = arg & 0xFFFF
            left, right = struct.unpack("bb", bytes([w >> 8, w & 0xFF]))
            self.set_wheels = (left * 20.0, right * 20.0)
        elif cmd == 29:  # STOP
            self.set_vel = self.set_rvel = 0.0
            self.set_wheels = None
        elif cmd == 50 and arg is not None:  # HOSTBAUD (a pty has no baud rate)
            self.hostbaud = arg

    def _on_sync_or_open(self, cmd: int) -> None:
        if cmd == 0:
            self.sync_state = 1
            self._reply(b"\x00")
        elif cmd == 1 and self.sync_state == 1:
            self.sync_state = 2
            self._reply(b"\x01")
        elif cmd == 2 and self.sync_state == 2:
            self.sync_state = 3
            subtype = self.robot
            info = f"{self.name}\0{self.conv['type']}\0{subtype}\0".encode("latin-1")
            self._reply(b"\x02" + info)
        elif cmd == 1 and self.sync_state == 3:
            self.is_open = True
            self.enabled = False
            self.set_vel = self.set_rvel = 0.0
            self.set_wheels = None
            self._last_cmd_t = time.monotonic()
            self._event("opened")
        else:
            self.sync_state = 0


def main(argv: list[str] | None = None) -> int:
    """Run a fake robot until SIGTERM/SIGINT; log received frames as JSON lines."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--link", required=True, help="symlink to create for the pty slave")
    ap.add_argument("--log", default=None, help="JSON-lines file of received frames")
    ap.add_argument("--robot", default="amigo", choices=sorted(ROBOTS))
    ap.add_argument("--name", default="Amigo")
    ap.add_argument("--left-open", action="store_true", help="start open, streaming SIPs")
    ap.add_argument("--watchdog", type=float, default=2.0, help="robot watchdog, s")
    args = ap.parse_args(argv)
    done = threading.Event()
    set_on_signals(done)  # SIGTERM, SIGINT; a handler that takes no lock
    fake = FakeArcos(
        robot=args.robot,
        name=args.name,
        link=args.link,
        left_open=args.left_open,
        watchdog_s=args.watchdog,
        log_path=args.log,
    ).start()
    print(f"READY {fake.path}", flush=True)
    try:
        while not done.wait(0.2):
            pass
    finally:
        fake.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
