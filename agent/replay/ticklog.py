"""The tick log: every tick's :class:`TickInputs` and :class:`TickRecord`, lossless.

Why a sidecar and not the .rrd: the .rrd is rate-limited, batched (5 s lost
on a SIGKILL) and float32 in places; a replay needs every tick, exactly. Why
not MCAP on board: the export (``platoon-export``) writes MCAP for the tools;
the log itself has to survive a killed process up to its last whole tick with
nothing but ``write()`` per tick, and to stay small, which a framed, deflated
stream does with the standard library alone.

File (``*.ticks``), version 1::

    b"PLATOON-TICKS\\n" b"1\\n"            magic, format version (text line)
    zlib stream, sync-flushed after every frame:
        frame = u32 length | u32 crc32(payload) | payload
        payload = u32 json length | JSON (UTF-8) | binary blobs

The first frame is the header (robot id, the config as run, wall-clock and
robot-clock stamps at the start, segment number). Every other frame is one
tick: ``{"k", "wall", "in", "out"}``. Floats are JSON numbers written with
``repr`` (round-trips float64 exactly; NaN/Infinity as Python's json writes
them); arrays (the scan's points) are raw little-endian blobs, float32 when
that is exact (the sim's wire packing), float64 otherwise. The controller's
state (:class:`TickState`) is written on a keyframe only: the first tick of a
segment and the tick after any dropped one; a replay carries it on from
there, and so checks the state chain too. A scan that did not change since
the last written tick is written as its stamp alone.

A reader decompresses what is there (a truncated deflate stream still yields
every byte before the cut) and stops at the first frame that is not whole or
whose CRC fails: a killed process leaves a log readable up to its last tick.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import itertools
import json
import os
import queue
import struct
import threading
import time
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.control.apc import ApcState
from agent.control.leader import LeaderState
from agent.runtime.tick import FollowerQ, Teleop, TickInputs, TickRecord, TickState
from drivers.base import Detection, Odometry, Pose2D, Scan

MAGIC = b"PLATOON-TICKS\n"
VERSION = 1
SUFFIX = ".ticks"
_HEAD = struct.Struct("<II")
_SESSIONS = itertools.count()
"""Logs opened by this process: part of the session name, so two never share files."""
_U32 = struct.Struct("<I")


# -- encoding ----------------------------------------------------------------------


def _f(v: Any) -> Any:
    """A JSON-safe scalar that keeps its type (numpy scalars to Python)."""
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    return float(v)


def scalar_apc(*values: Any, **named: Any) -> ApcState:
    """The on-board (scalar) APC state: four floats, two counters and whether
    the envelope has started (the dataclass is typed for the batch's arrays)."""
    return ApcState(*values, **named)


def encode_state(s: TickState) -> dict[str, Any]:
    a = s.apc
    return {
        # every field of ApcState by name, so a field added to the law's state
        # is recorded (and compared on replay) without a change here
        "apc": {f.name: _f(getattr(a, f.name)) for f in dataclasses.fields(a)},
        "leader": [
            int(s.leader.waypoint),
            bool(s.leader.done),
            _f(s.leader.prev_u),
            _f(s.leader.clock),
        ],
        "lost": bool(s.lost),
        "fwa": s.follower_was_alive,
        "odom": [[_f(v) for v in o] for o in s.odom],
    }


def decode_state(d: dict[str, Any]) -> TickState:
    wp, done, prev_u, *rest = d["leader"]  # logs before the trace leader have no clock
    return TickState(
        apc=scalar_apc(**d["apc"]),
        leader=LeaderState(waypoint=wp, done=done, prev_u=prev_u, clock=rest[0] if rest else 0.0),
        lost=d["lost"],
        follower_was_alive=d["fwa"],
        odom=tuple((o[0], o[1], o[2], o[3]) for o in d["odom"]),
    )


def _blob(a: np.ndarray, blobs: list[bytes]) -> dict[str, Any]:
    a64 = np.ascontiguousarray(a, dtype="<f8")
    a32 = a64.astype("<f4")
    exact = bool(np.array_equal(a32.astype("<f8"), a64, equal_nan=True))
    data = (a32 if exact else a64).tobytes()
    blobs.append(data)
    return {"shape": list(a64.shape), "dtype": "f4" if exact else "f8", "n": len(data)}


def encode_record(r: TickRecord) -> dict[str, Any]:
    """A TickRecord as the log holds it (its ``state`` only on a keyframe's inputs)."""
    return {
        "u": _f(r.u),
        "w": _f(r.w),
        "q_out": None if r.q_out is None else _f(r.q_out),
        "halt": bool(r.halt),
        "stale": list(r.stale),
        "zeroed": list(r.zeroed),
        "diag": {k: _f(v) for k, v in r.diag.items()},
        "events": [[e.text, e.level, e.repeat] for e in r.events],
        "q_in": _f(r.q_in),
        "q_stale": bool(r.q_stale),
    }


class Encoder:
    """Tick -> frame payload; remembers the last scan written (written once)."""

    def __init__(self) -> None:
        self._scan: Scan | None = None

    def reset(self) -> None:
        self._scan = None

    def tick(self, k: int, wall: float, x: TickInputs, r: TickRecord, keyframe: bool) -> bytes:
        blobs: list[bytes] = []
        xi: dict[str, Any] = {"now": _f(x.now), "mc": bool(x.motor_connected)}
        o = x.odometry
        if o is not None:
            xi["odom"] = [_f(o.stamp), _f(o.x), _f(o.y), _f(o.theta), _f(o.u), _f(o.omega)]
        xi["estop"] = bool(x.estop)
        if x.q is not None:
            xi["q"] = [_f(x.q.q), bool(x.q.halt), _f(x.q.age)]
        xi["qw"], xi["qd"], xi["fa"] = bool(x.q_waived), bool(x.q_due), x.follower_alive
        if x.detection is not None:
            d = x.detection
            xi["det"] = [_f(d.stamp), _f(d.x), _f(d.y), _f(d.confidence)]
        if x.scan is not None:
            if not keyframe and self._scan is x.scan:
                xi["scan"] = {"stamp": _f(x.scan.stamp), "same": True}
            else:
                xi["scan"] = {"stamp": _f(x.scan.stamp), **_blob(x.scan.points, blobs)}
            self._scan = x.scan
        if x.pose is not None:
            p = x.pose
            xi["pose"] = [_f(p.stamp), _f(p.x), _f(p.y), _f(p.theta)]
        if x.teleop is not None:
            t = x.teleop
            xi["teleop"] = [_f(t.rx_stamp), _f(t.u), _f(t.omega)]
        if keyframe:
            xi["state"] = encode_state(x.state)
        out = encode_record(r)
        doc = json.dumps({"k": k, "wall": wall, "in": xi, "out": out}, separators=(",", ":"))
        j = doc.encode()
        return _U32.pack(len(j)) + j + b"".join(blobs)


@dataclass(frozen=True)
class Tick:
    """One recorded tick, decoded."""

    k: int
    wall: float
    """``time.time()`` when it was recorded (the shared epoch of an export)."""
    inputs: TickInputs
    """``inputs.state`` is the recorded state on a keyframe, else None-like
    (:attr:`keyframe` False: carry the replay's own state on)."""
    record: dict[str, Any]
    """The recorded TickRecord's fields (state excluded), as JSON values."""
    keyframe: bool


def _split(payload: bytes) -> tuple[dict[str, Any], bytes]:
    (n,) = _U32.unpack_from(payload)
    return json.loads(payload[4 : 4 + n]), payload[4 + n :]


class Decoder:
    def __init__(self) -> None:
        self._scan: Scan | None = None

    def tick(self, payload: bytes, placeholder: TickState) -> Tick:
        doc, blobs = _split(payload)
        xi = doc["in"]
        scan = None
        if "scan" in xi:
            s = xi["scan"]
            if s.get("same"):
                if self._scan is None or self._scan.stamp != s["stamp"]:
                    raise ValueError("a repeated scan without the scan it repeats")
                scan = self._scan
            else:
                a = np.frombuffer(blobs[: s["n"]], dtype="<" + s["dtype"]).astype(float)
                scan = Scan(s["stamp"], a.reshape(s["shape"]))
                self._scan = scan
        keyframe = "state" in xi
        state = decode_state(xi["state"]) if keyframe else placeholder
        q = xi.get("q")
        inputs = TickInputs(
            now=xi["now"],
            state=state,
            motor_connected=xi["mc"],
            odometry=Odometry(*xi["odom"]) if "odom" in xi else None,
            estop=xi["estop"],
            q=FollowerQ(q[0], q[1], q[2]) if q is not None else None,
            q_waived=xi["qw"],
            q_due=xi["qd"],
            follower_alive=xi["fa"],
            detection=Detection(*xi["det"]) if "det" in xi else None,
            scan=scan,
            pose=Pose2D(*xi["pose"]) if "pose" in xi else None,
            teleop=Teleop(*xi["teleop"]) if "teleop" in xi else None,
        )
        return Tick(doc["k"], doc["wall"], inputs, doc["out"], keyframe)


# -- files -------------------------------------------------------------------------


def _frame(payload: bytes) -> bytes:
    return _HEAD.pack(len(payload), zlib.crc32(payload)) + payload


def read_frames(path: str | os.PathLike[str]) -> tuple[list[bytes], bool]:
    """Every whole frame of a log file, and whether the file ended cleanly
    (False: truncated, e.g. a killed process; what is returned is still whole)."""
    raw = Path(path).read_bytes()
    head = MAGIC + f"{VERSION}\n".encode()
    if not raw.startswith(MAGIC):
        raise ValueError(f"{path}: not a tick log (no {MAGIC[:-1].decode()} header)")
    if not raw.startswith(head):
        version = raw[len(MAGIC) :].split(b"\n", 1)[0].decode(errors="replace")
        raise ValueError(f"{path}: tick log version {version}, this reader knows {VERSION}")
    d = zlib.decompressobj()
    try:
        data = d.decompress(raw[len(head) :])
    except zlib.error:
        data = b""  # corrupt past the header: whatever decoded before is lost too
    clean = d.eof
    frames: list[bytes] = []
    pos = 0
    while pos + _HEAD.size <= len(data):
        n, crc = _HEAD.unpack_from(data, pos)
        end = pos + _HEAD.size + n
        if end > len(data):
            clean = False
            break
        payload = data[pos + _HEAD.size : end]
        if zlib.crc32(payload) != crc:
            clean = False
            break
        frames.append(payload)
        pos = end
    if pos != len(data):
        clean = False
    return frames, clean


@dataclass
class Segment:
    path: Path
    header: dict[str, Any]
    ticks: list[Tick]
    clean: bool


def read_segment(path: str | os.PathLike[str]) -> Segment:
    frames, clean = read_frames(path)
    if not frames:
        raise ValueError(f"{path}: no header frame (empty or cut before it)")
    header, _ = _split(frames[0])
    dec = Decoder()
    placeholder = TickState(apc=scalar_apc(0.0, 0.0, 0.0, 0.0, 0, 0))
    ticks = [dec.tick(f, placeholder) for f in frames[1:]]
    return Segment(Path(path), header, ticks, clean)


def default_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local/state")
    return Path(base) / "platoon" / "ticks"


@dataclass
class _Stats:
    ticks: int = 0
    written: int = 0
    dropped: int = 0
    errors: int = 0
    bytes: int = 0
    segments: int = 0
    deleted: int = 0
    """Old segments deleted to keep the bound."""
    first_error: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


class TickLog:
    """Append ticks to segment files, on a writer thread; never blocks the caller.

    ``record(x, r)`` puts the frozen pair on a bounded queue (the only cost in
    the control loop); the thread encodes, deflates, writes and sync-flushes
    each tick, and starts a new segment (deleting the oldest beyond
    ``segments``) when one passes ``max_bytes / segments``.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        robot: str,
        config: dict[str, Any],
        *,
        max_bytes: float = 0.0,
        segments: int = 8,
        queue_size: int = 20000,
        clock_start: float | None = None,
        threaded: bool = True,
        header_extra: dict[str, Any] | None = None,
    ) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.robot = robot
        self.config = config
        self.segments = segments
        self.max_bytes = max_bytes
        self.seg_bytes = max_bytes / segments if max_bytes > 0 else 0.0
        self.stats = _Stats()
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        self.session = f"{stamp}-{os.getpid()}-{next(_SESSIONS)}"
        self._clock_start = clock_start
        self._extra = header_extra or {}
        self._seq = -1
        self._file: Any = None
        self._z: Any = None
        self._size = 0
        self._enc = Encoder()
        self._k = 0
        self._need_key = True
        self._files: list[Path] = []
        self._q: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="ticklog", daemon=True)
            self._thread.start()

    # -- the control loop's side -----------------------------------------------------

    def record(self, x: TickInputs, r: TickRecord) -> None:
        k = self._k
        self._k += 1
        self.stats.ticks += 1
        item = (k, time.time(), x, r)
        if self._thread is None:
            self._write(*item)
            return
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.stats.dropped += 1

    def close(self, timeout_s: float = 5.0) -> None:
        if self._thread is not None:
            with contextlib.suppress(queue.Full):
                self._q.put(None, timeout=timeout_s)
            self._thread.join(timeout_s)
            self._thread = None
        if self._file is not None:
            self._finish()

    # -- the writer ------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            self._write(*item)

    def _write(self, k: int, wall: float, x: TickInputs, r: TickRecord) -> None:
        try:
            if k != self.stats.written + self.stats.extra.get("gap", 0):
                self.stats.extra["gap"] = k - self.stats.written  # ticks dropped before this
                self._need_key = True
            if self._file is None or (self.seg_bytes and self._size >= self.seg_bytes):
                self._rotate(x.now, wall)
            payload = self._enc.tick(k, wall, x, r, self._need_key)
            self._need_key = False
            self._put(payload)
            self.stats.written += 1
        except Exception as exc:  # never reaches the control loop; counted
            self.stats.errors += 1
            if not self.stats.first_error:
                self.stats.first_error = f"{type(exc).__name__}: {exc}"
            self._need_key = True

    def _put(self, payload: bytes) -> None:
        data = self._z.compress(_frame(payload)) + self._z.flush(zlib.Z_SYNC_FLUSH)
        self._file.write(data)
        self._file.flush()  # to the OS: a SIGKILL loses nothing written so far
        self._size += len(data)
        self.stats.bytes += len(data)

    def _rotate(self, now: float, wall: float) -> None:
        if self._file is not None:
            self._finish()
        self._seq += 1
        path = self.dir / f"{self.robot}.{self.session}.{self._seq:04d}{SUFFIX}"
        self._file = open(path, "xb")  # noqa: SIM115 (closed in _finish); never overwrite
        self._file.write(MAGIC + f"{VERSION}\n".encode())
        self._z = zlib.compressobj(6)
        self._size = 0
        self._enc.reset()
        self._need_key = True
        header = {
            "format": "platoon-ticks",
            "version": VERSION,
            "robot": self.robot,
            "session": self.session,
            "segment": self._seq,
            "wall_start": wall,
            "clock_start": self._clock_start if self._clock_start is not None else now,
            "segment_clock": now,
            "config": self.config,
            **self._extra,
        }
        j = json.dumps(header).encode()
        self._put(_U32.pack(len(j)) + j)
        self._files.append(path)
        self.stats.segments += 1
        if self.seg_bytes:
            self._enforce_bound(path)

    def _enforce_bound(self, current: Path) -> None:
        """Delete this robot's oldest segments (of any session: a robot restarted
        by systemd a hundred times must not fill its disk) until they and the
        new one's budget fit in ``max_bytes``."""
        mine = []
        for p in self.dir.glob(f"{glob.escape(self.robot)}.*{SUFFIX}"):
            if p == current:
                continue
            try:
                st = p.stat()
                if read_header(p).get("robot") == self.robot:
                    mine.append((st.st_mtime, p.name, p, st.st_size))
            except (OSError, ValueError):
                continue
        mine.sort()
        total = sum(m[3] for m in mine) + self.seg_bytes
        for _, _, p, size in mine:
            if total <= self.max_bytes + 1e-9:
                break
            with contextlib.suppress(OSError):
                p.unlink()
                self.stats.deleted += 1
            total -= size

    def _finish(self) -> None:
        try:
            self._file.write(self._z.flush(zlib.Z_FINISH))
            self._file.close()
        finally:
            self._file = None


def segments_of(path: str | os.PathLike[str]) -> list[Path]:
    """The segment files under ``path`` (a file, a ``ticks/`` directory or a run)."""
    p = Path(path)
    if p.is_file():
        return [p]
    for d in (p / "ticks", p):
        found = sorted(d.glob(f"*{SUFFIX}"))
        if found:
            return found
    return []


def read_header(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The header frame alone (decompresses only the file's beginning)."""
    head = MAGIC + f"{VERSION}\n".encode()
    with open(path, "rb") as fh:
        raw = fh.read(len(head) + 65536)
    if not raw.startswith(head):
        return read_segment(path).header  # raises the reason
    d = zlib.decompressobj()
    try:
        data = d.decompress(raw[len(head) :])
        n, crc = _HEAD.unpack_from(data)
        payload = data[_HEAD.size : _HEAD.size + n]
        if len(payload) == n and zlib.crc32(payload) == crc:
            return _split(payload)[0]
    except (zlib.error, struct.error):
        pass
    return read_segment(path).header


def iter_robot_segments(
    path: str | os.PathLike[str], robots: Sequence[str] = ()
) -> Iterator[tuple[str, list[Segment]]]:
    """(robot, its segments oldest first) for every robot (of ``robots``, if
    given) recorded under ``path``."""
    by: dict[str, list[Segment]] = {}
    for f in segments_of(path):
        if robots and read_header(f).get("robot") not in robots:
            continue
        seg = read_segment(f)
        by.setdefault(seg.header["robot"], []).append(seg)
    for rid in sorted(by):
        yield (
            rid,
            sorted(
                by[rid],
                key=lambda s: (s.header["wall_start"], s.header["session"], s.header["segment"]),
            ),
        )
