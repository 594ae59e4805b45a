"""The tick log: every tick's :class:`TickInputs` and :class:`TickRecord`, lossless.

Why a sidecar and not the .rrd: the .rrd is rate-limited, batched (5 s lost
on a SIGKILL) and float32 in places; a replay needs every tick, exactly. Why
not MCAP on board: the export (``platoon-export``) writes MCAP for the tools;
the log itself has to survive a killed process up to its last whole tick with
nothing but ``write()`` per tick, and to stay small, which a framed, deflated
stream does with the standard library alone.

File (``*.ticks``)::

    b"PLATOON-TICKS\\n" b"2\\n"            magic, format version (text line)
    zlib stream, sync-flushed after every frame:
        frame = u32 length | u32 crc32(payload) | payload
        header payload = u32 json length | JSON (UTF-8)
        tick payload: version 1 the same and binary blobs; version 2 binary

The first frame is the header (robot id, the config as run, wall-clock and
robot-clock stamps at the start, segment number). Every other frame is one
tick. This writer writes version 2 (binary ticks: :class:`Encoder2`, see the
comment above it); the reader reads 1 and 2. Version 1 (:class:`Encoder`,
:class:`Decoder`), kept for the logs written before it: a tick is
``{"k", "wall", "in", "out"}``. Floats are JSON numbers written with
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
import math
import os
import queue
import struct
import threading
import time
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from agent.control.apc import ApcState
from agent.control.leader import LeaderState
from agent.replay import scanq
from agent.runtime.tick import FollowerQ, Teleop, TickInputs, TickRecord, TickState
from drivers.base import Detection, Odometry, Pose2D, Scan

MAGIC = b"PLATOON-TICKS\n"
VERSION = 2
"""What this writer writes; the reader reads 1 (JSON ticks) and 2 (binary)."""
VERSIONS = (1, 2)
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
        "diag": {k: v if type(v) is float else _f(v) for k, v in r.diag.items()},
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


class Tick:
    """One recorded tick, decoded.

    ``record`` is built on first use (a replay whose tick is identical never
    needs it: it compares :attr:`bits`, the recorded floats' bytes, instead)."""

    __slots__ = ("_lazy", "_record", "bits", "inputs", "k", "keyframe", "wall")

    def __init__(
        self,
        k: int,
        wall: float,
        inputs: TickInputs,
        record: dict[str, Any] | None,
        keyframe: bool,
        lazy: Any = None,
        bits: RecordBits | None = None,
    ) -> None:
        self.k = k
        self.wall = wall
        """``time.time()`` when it was recorded (the shared epoch of an export)."""
        self.inputs = inputs
        """``inputs.state`` is the recorded state on a keyframe, else None-like
        (:attr:`keyframe` False: carry the replay's own state on)."""
        self.keyframe = keyframe
        self.bits = bits
        self._record = record
        self._lazy = lazy

    @property
    def record(self) -> dict[str, Any]:
        """The recorded TickRecord's fields (state excluded), as JSON values."""
        if self._record is None:
            self._record = self._lazy()
            self._lazy = None
        return self._record


def _digest_of(v: float) -> int:
    """The digest a float slot carries (its bits)."""
    return int(_Q.unpack(_D.pack(v))[0])


def _record_dict(
    u: float,
    w: float,
    q_out: float | None,
    q_in: float,
    flags: int,
    extra: dict[str, Any],
    diag: dict[str, float] | None,
    digest: int | None,
) -> dict[str, Any]:
    """A record as the log holds it; ``diag`` None and ``diag_digest`` on a
    tick that has the diagnostics' digest only."""
    rec = {
        "u": u,
        "w": w,
        "q_out": q_out,
        "halt": bool(flags & _F_HALT),
        "stale": extra.get("stale", []),
        "zeroed": extra.get("zeroed", []),
        "diag": diag,
        "events": extra.get("events", []),
        "q_in": q_in,
        "q_stale": bool(flags & _F_QSTALE),
    }
    if digest is not None:
        rec["diag_digest"] = digest
    return rec


class RecordBits(NamedTuple):
    """A version 2 tick's record as the bulk decoder leaves it, for a fast
    compare: the bytes of u, w, (q out), q in and the diagnostics (float64 LE),
    the diagnostics' keys, the halt and q-stale flags, and whether the record
    has stale inputs, guard reasons or events (then the full compare runs)."""

    floats: bytes
    keys: tuple[str, ...]
    halt: bool
    q_stale: bool
    has_q_out: bool
    rare: bool
    digest: int | None = None
    """The diagnostics' CRC-32 when the tick has only that (``floats`` then ends at q in)."""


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


# -- version 2: binary ---------------------------------------------------------------
#
# A tick of version 1 was ~330 B of JSON numbers (deflated) plus its scan
# blob: 327 MB per robot-hour at 100 Hz with a 360-beam float64 scan at 10 Hz.
# Version 2 keeps the framing and the deflate stream and changes the payload:
#
#   payload = u8 kind (1: tick) | u8 flags2 | u16 flags | varint k - last k - 1
#             | varint n floats | n x 8 B floats, XOR the last tick's, byte-planed
#             | varint json length | JSON of what is rare (state, events, diag keys)
#             | scan blob (a new scan only)
#
# The floats are every float of the tick in a fixed order the flags decide
# (stamps, odometry, q, detection, pose, teleop, u, w, q out, q in, the
# diagnostics in the order of the keys last written); XOR with the last tick's
# floats (same layout) leaves zero bytes where a value did not change or
# changed only in its low bits, and storing byte plane after byte plane (all
# the floats' top bytes, then the next, ...) puts those zeros together for
# deflate. A new scan is stored the same way: its values (float32 when that is
# exact, else float64), XOR the last scan's when the shape matches, byte-planed.
# Lossless: XOR and byte planes are exact permutations of bits.
#
# Added within version 2 (2026-12-17 10:00; the reader reads both): a new scan
# may be the LiDAR driver's integer codes (scan spec ``[shape, "q", 0, codes
# spec]``, :mod:`agent.replay.scanq`: only when they give every float back bit
# for bit); flags2 bit 2 marks a tick whose diagnostics are a CRC-32 in the
# vector's last slot (``recorder.diag_every``); a delta tick is XORed with the
# last tick of its vector length (before: the tick just before, which always
# had that length), so full-diagnostics ticks between digest ticks keep both
# chains.

_F_ODOM, _F_Q, _F_QHALT, _F_ESTOP, _F_MC, _F_QW, _F_QD = 1, 2, 4, 8, 16, 32, 64
_F_DET, _F_SCAN, _F_SCANNEW, _F_POSE, _F_TELEOP, _F_QOUT, _F_HALT, _F_QSTALE = (
    1 << 7,
    1 << 8,
    1 << 9,
    1 << 10,
    1 << 11,
    1 << 12,
    1 << 13,
    1 << 14,
)
_F_XOR = 1 << 15
_FA = {None: 0, False: 1, True: 2}
_F2_DIGEST = 4
"""flags2: the diagnostics are a digest (:func:`diag_digest`), the vector's last slot."""
_FA_BACK = (None, False, True)
_HEAD2 = struct.Struct("<BBH")


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    n = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        n |= (b & 0x7F) << shift
        if not b & 0x80:
            return n, pos
        shift += 7


def _zigzag(n: int) -> int:
    return n * 2 if n >= 0 else -n * 2 - 1


def _unzigzag(n: int) -> int:
    return n >> 1 if not n & 1 else -(n >> 1) - 1


def _planes(a: np.ndarray) -> bytes:
    """The array's bytes, plane by plane (every value's byte 0, then byte 1, ...)."""
    return a.view(np.uint8).reshape(-1, a.itemsize).T.tobytes()


def _unplanes(data: bytes, dtype: str, n: int) -> np.ndarray:
    size = np.dtype(dtype).itemsize
    raw = np.frombuffer(data, dtype=np.uint8, count=n * size).reshape(size, n)
    return np.ascontiguousarray(raw.T).view(dtype).reshape(n)


def _input_floats(x: TickInputs, vals: list[float]) -> int:
    """Append the inputs' floats before the scan stamp; their flags."""
    flags = (
        (_F_MC if x.motor_connected else 0)
        | (_F_ESTOP if x.estop else 0)
        | (_F_QW if x.q_waived else 0)
        | (_F_QD if x.q_due else 0)
    )
    o = x.odometry
    if o is not None:
        flags |= _F_ODOM
        vals += (o.stamp, o.x, o.y, o.theta, o.u, o.omega)
    if x.q is not None:
        flags |= _F_Q | (_F_QHALT if x.q.halt else 0)
        vals += (x.q.q, x.q.age)
    d = x.detection
    if d is not None:
        flags |= _F_DET
        vals += (d.stamp, d.x, d.y, d.confidence)
    if x.pose is not None:
        flags |= _F_POSE
    if x.teleop is not None:
        flags |= _F_TELEOP
    return flags


def _extra_inputs(x: TickInputs, vals: list[float]) -> None:
    """Append the leader's inputs (after the scan stamp)."""
    if x.pose is not None:
        p = x.pose
        vals += (p.stamp, p.x, p.y, p.theta)
    if x.teleop is not None:
        t = x.teleop
        vals += (t.rx_stamp, t.u, t.omega)


def diag_digest(diag: Mapping[str, Any]) -> int | None:
    """CRC-32 of the diagnostics' float64 bytes in key order (None: one is not a float)."""
    try:
        return zlib.crc32(struct.pack(f"<{len(diag)}d", *diag.values()))
    except struct.error:
        return None


_D = struct.Struct("<d")
_Q = struct.Struct("<Q")


def _record_floats(r: TickRecord, vals: list[float], digest: int | None = None) -> int:
    """Append the record's floats (u, w, q out, q in, and the diagnostics or,
    given ``digest``, that digest as a float slot's bits); their flags."""
    vals += (r.u, r.w)
    flags = (_F_HALT if r.halt else 0) | (_F_QSTALE if r.q_stale else 0)
    if r.q_out is not None:
        flags |= _F_QOUT
        vals.append(r.q_out)
    vals.append(r.q_in)
    if digest is None:
        vals += r.diag.values()
    else:
        vals.append(_D.unpack(_Q.pack(digest))[0])
    return flags


def _rare(x: TickInputs, r: TickRecord, keyframe: bool, extra: dict[str, Any]) -> None:
    """What most ticks do not have, as JSON: the state (keyframes), the stale
    inputs, the guard's reasons, the events."""
    if keyframe:
        extra["state"] = encode_state(x.state)
    if r.stale:
        extra["stale"] = list(r.stale)
    if r.zeroed:
        extra["zeroed"] = list(r.zeroed)
    if r.events:
        extra["events"] = [[e.text, e.level, e.repeat] for e in r.events]


class Encoder2:
    """Tick -> version 2 payload; keeps the last tick's floats, diag keys and scan.

    ``formulas``: the LiDAR formulas a new scan is tried under (:mod:`.scanq`:
    the driver's integer codes when they give the points back bit for bit);
    None or empty: the floats alone (what format 2 wrote before 2026-12-17 10:00)."""

    def __init__(self, formulas: list[scanq.Formula] | None = None, diag_every: int = 1) -> None:
        self.formulas = list(formulas or [])
        self.diag_every = diag_every
        """1: the diagnostics on every tick; N: on keyframes, every Nth tick and
        when their keys change, else a CRC-32 of them (flags2 ``_F2_DIGEST``)."""
        self.reset()

    def reset(self) -> None:
        self._scan: Scan | None = None
        self._scan_vals: np.ndarray | None = None
        self._new_scan_vals: np.ndarray | None = None
        self._pending: tuple[Any, ...] = (-1, None, None, None, None, None)
        self._bases: dict[int, tuple[tuple[int, int], np.ndarray]] = {}
        """The last tick written of each vector length: its layout and floats (a
        tick is XORed with the last one of its length, when the layout is the same)."""
        self._keys: tuple[str, ...] | None = None
        self._k = -1

    def tick(self, k: int, wall: float, x: TickInputs, r: TickRecord, keyframe: bool) -> bytes:
        vals: list[float] = [wall, x.now]
        extra: dict[str, Any] = {}
        flags = _input_floats(x, vals)
        blob = b""
        self._new_scan_vals = self._scan_vals
        if x.scan is not None:
            flags |= _F_SCAN
            vals.append(x.scan.stamp)
            if keyframe or self._scan is not x.scan:
                flags |= _F_SCANNEW
                blob = self._scan_blob(x.scan.points, extra, keyframe)
        _extra_inputs(x, vals)
        keys = tuple(r.diag)
        digest = None
        if self.diag_every > 1 and not keyframe and keys == self._keys and k % self.diag_every:
            digest = diag_digest(r.diag)
        flags |= _record_floats(r, vals, digest)
        if keys != self._keys or keyframe:
            extra["diag"] = list(keys)
        _rare(x, r, keyframe, extra)
        f = np.array(vals, dtype="<f8")
        layout = (flags & ~(_F_SCANNEW | _F_QHALT | _F_HALT | _F_QSTALE), len(f))
        cur = f
        base = self._bases.get(len(f))
        if not keyframe and base is not None and base[0] == layout:
            flags |= _F_XOR
            cur = (f.view("<u8") ^ base[1].view("<u8")).view("<f8")
        j = json.dumps(extra, separators=(",", ":")).encode() if extra else b""
        self._pending = (k, f, layout, keys, x.scan, self._new_scan_vals)
        flags2 = _FA[x.follower_alive] | (_F2_DIGEST if digest is not None else 0)
        return b"".join(
            (
                _HEAD2.pack(1, flags2, flags),
                _varint(_zigzag(k - self._k - 1)),
                _varint(len(f)),
                _planes(cur),
                _varint(len(j)),
                j,
                blob,
            )
        )

    def commit(self) -> None:
        """The tick :meth:`tick` last encoded was written: the next one may be
        a delta of it (not called after a failed write: the next is then a keyframe)."""
        self._k, f, layout, self._keys, self._scan, self._scan_vals = self._pending
        if f is not None:
            self._bases[len(f)] = (layout, f)

    def _scan_blob(self, points: np.ndarray, extra: dict[str, Any], keyframe: bool) -> bytes:
        a64 = np.ascontiguousarray(points, dtype="<f8")
        q = scanq.quantise(a64, self.formulas) if self.formulas else None
        if q is not None:
            self._new_scan_vals = None  # the next float scan is stored whole
            extra["scan"] = [list(a64.shape), "q", 0, q[0]]
            return q[1]
        with np.errstate(over="ignore", invalid="ignore"):  # inf, NaN: not exact anyway
            a32 = a64.astype("<f4")
        # the bytes, not array_equal: a NaN's payload and -0.0 must come back too
        exact = a32.astype("<f8").tobytes() == a64.tobytes()
        v = (a32 if exact else a64).reshape(-1)
        prev = None if keyframe else self._scan_vals
        xor = prev is not None and prev.dtype == v.dtype and prev.shape == v.shape
        ut = "<u4" if exact else "<u8"
        cur = (v.view(ut) ^ prev.view(ut)).view(v.dtype) if xor and prev is not None else v
        self._new_scan_vals = v
        extra["scan"] = [list(a64.shape), "f4" if exact else "f8", int(xor)]
        return _planes(cur)


def _inputs_of(
    v: list[float], flags: int, flags2: int, scan: Scan | None, state: TickState, i: int
) -> tuple[TickInputs, int]:
    """The TickInputs of a version 2 tick's floats, and where the record's floats begin."""
    at = 2
    odo = q = det = pose = teleop = None
    if flags & _F_ODOM:
        odo = Odometry(*v[at : at + 6])
        at += 6
    if flags & _F_Q:
        q = FollowerQ(v[at], bool(flags & _F_QHALT), v[at + 1])
        at += 2
    if flags & _F_DET:
        det = Detection(*v[at : at + 4])
    if flags & _F_POSE:
        pose = Pose2D(*v[i : i + 4])
        i += 4
    if flags & _F_TELEOP:
        teleop = Teleop(*v[i : i + 3])
        i += 3
    # TickInputs(**fields) without the frozen dataclass's 13 object.__setattr__
    # calls (~1.6 us a tick; it has no __post_init__ and no slots)
    x = object.__new__(TickInputs)
    x.__dict__.update(
        now=v[1],
        state=state,
        motor_connected=bool(flags & _F_MC),
        odometry=odo,
        estop=bool(flags & _F_ESTOP),
        q=q,
        q_waived=bool(flags & _F_QW),
        q_due=bool(flags & _F_QD),
        follower_alive=_FA_BACK[flags2 & 3],
        detection=det,
        scan=scan,
        pose=pose,
        teleop=teleop,
    )
    return x, i


class Decoder2:
    """Version 2, a tick at a time (every record a dict)."""

    def __init__(self) -> None:
        self._scan: Scan | None = None
        self._scan_vals: np.ndarray | None = None
        self._bases: dict[int, np.ndarray] = {}
        """The last tick's floats of each vector length (what a delta is XORed with)."""
        self._keys: list[str] = []
        self._k = -1

    def tick(self, payload: bytes, placeholder: TickState) -> Tick:
        kind, flags2, flags = _HEAD2.unpack_from(payload)
        if kind != 1:
            raise ValueError(f"not a tick frame (kind {kind})")
        dk, pos = _read_varint(payload, _HEAD2.size)
        k = self._k + 1 + _unzigzag(dk)
        self._k = k
        n, pos = _read_varint(payload, pos)
        f = _unplanes(payload[pos : pos + 8 * n], "<f8", n)
        pos += 8 * n
        if flags & _F_XOR:
            base = self._bases.get(n)
            if base is None:
                raise ValueError("a delta tick without the tick it is a delta of")
            f = (f.view("<u8") ^ base.view("<u8")).view("<f8")
        self._bases[n] = f
        nj, pos = _read_varint(payload, pos)
        extra = json.loads(payload[pos : pos + nj]) if nj else {}
        v = f.tolist()
        scan_at = 2 + 6 * bool(flags & _F_ODOM) + 2 * bool(flags & _F_Q) + 4 * bool(flags & _F_DET)
        scan = None
        if flags & _F_SCAN:
            scan = self._scan_of(v[scan_at], flags, payload[pos + nj :], extra)
        i = scan_at + bool(flags & _F_SCAN)
        keyframe = "state" in extra
        state = decode_state(extra["state"]) if keyframe else placeholder
        inputs, i = _inputs_of(v, flags, flags2, scan, state, i)
        rec = self._record_of(v, flags, i, extra, bool(flags2 & _F2_DIGEST))
        return Tick(k, v[0], inputs, rec, keyframe)

    def _scan_of(self, stamp: float, flags: int, blob: bytes, extra: dict[str, Any]) -> Scan:
        if flags & _F_SCANNEW:
            self._scan = Scan(stamp, self._scan_points(blob, extra["scan"]))
        elif self._scan is None or self._scan.stamp != stamp:
            raise ValueError("a repeated scan without the scan it repeats")
        return self._scan

    def _record_of(
        self, v: list[float], flags: int, i: int, extra: dict[str, Any], digest: bool = False
    ) -> dict[str, Any]:
        u, w = v[i], v[i + 1]
        i += 2
        q_out = None
        if flags & _F_QOUT:
            q_out = v[i]
            i += 1
        q_in = v[i]
        i += 1
        if "diag" in extra:
            self._keys = extra["diag"]
        if digest:
            if len(v) - i != 1:
                raise ValueError("a diagnostics digest that is not one slot")
            return _record_dict(u, w, q_out, q_in, flags, extra, None, _digest_of(v[i]))
        if len(self._keys) != len(v) - i:
            raise ValueError("diagnostics without their keys")
        return {
            "u": u,
            "w": w,
            "q_out": q_out,
            "halt": bool(flags & _F_HALT),
            "stale": extra.get("stale", []),
            "zeroed": extra.get("zeroed", []),
            "diag": dict(zip(self._keys, v[i:], strict=True)),
            "events": extra.get("events", []),
            "q_in": q_in,
            "q_stale": bool(flags & _F_QSTALE),
        }

    def _scan_points(self, blob: bytes, spec: list[Any]) -> np.ndarray:
        shape, dtype, xor = spec[:3]
        n = math.prod(shape)
        if dtype == "q":  # the driver's integer codes (scanq)
            self._scan_vals = None
            pts = scanq.dequantise(spec[3], shape[0], blob).reshape(shape)
            pts.flags.writeable = False
            return pts
        vals = _unplanes(blob, "<" + dtype, n)
        if xor:
            prev = self._scan_vals
            if prev is None or prev.dtype != vals.dtype or prev.shape != vals.shape:
                raise ValueError("a delta scan without the scan it is a delta of")
            ut = "<u4" if dtype == "f4" else "<u8"
            vals = (vals.view(ut) ^ prev.view(ut)).view(vals.dtype)
        self._scan_vals = vals
        pts = vals.astype(float).reshape(shape)
        pts.flags.writeable = False  # a frozen reading (perception may keep it)
        return pts


class BulkDecoder2(Decoder2):
    """Version 2 ticks decoded together: every tick's float vector un-planed
    and un-XORed in one numpy pass per run of equal layout (instead of ~6
    small numpy calls a tick), one ``tolist()`` for the run, and each tick's
    record left as :class:`RecordBits` (its dict built only when asked)."""

    def ticks(self, frames: Sequence[bytes], placeholder: TickState) -> list[Tick]:
        heads = []
        for payload in frames:
            kind, flags2, flags = _HEAD2.unpack_from(payload)
            if kind != 1:
                raise ValueError(f"not a tick frame (kind {kind})")
            dk, pos = _read_varint(payload, _HEAD2.size)
            n, pos = _read_varint(payload, pos)
            heads.append((payload, flags2, flags, dk, n, pos))
        rows = self._floats_of(heads)
        out = []
        for (payload, flags2, flags, dk, n, pos), (f, v) in zip(heads, rows, strict=True):
            k = self._k + 1 + _unzigzag(dk)
            self._k = k
            pos += 8 * n
            nj, pos = _read_varint(payload, pos)
            extra = json.loads(payload[pos : pos + nj]) if nj else {}
            at = 2 + 6 * bool(flags & _F_ODOM) + 2 * bool(flags & _F_Q) + 4 * bool(flags & _F_DET)
            scan = None
            if flags & _F_SCAN:
                scan = self._scan_of(v[at], flags, payload[pos + nj :], extra)
            i = at + bool(flags & _F_SCAN)
            keyframe = "state" in extra
            state = decode_state(extra["state"]) if keyframe else placeholder
            inputs, i = _inputs_of(v, flags, flags2, scan, state, i)
            if "diag" in extra:
                self._keys = extra["diag"]
                self._keys_t = tuple(self._keys)
            nrec = 3 + bool(flags & _F_QOUT)
            digest = None
            if flags2 & _F2_DIGEST:
                if n - i - nrec != 1:
                    raise ValueError("a diagnostics digest that is not one slot")
                digest = int(f[n - 1 :].view("<u8")[0])
            elif len(self._keys) != n - i - nrec:
                raise ValueError("diagnostics without their keys")
            bits = RecordBits(
                f[i : n - (digest is not None)].tobytes(),
                self._keys_t,
                bool(flags & _F_HALT),
                bool(flags & _F_QSTALE),
                bool(flags & _F_QOUT),
                bool(extra.keys() & {"stale", "zeroed", "events"}),
                digest,
            )
            lazy = _LazyRecord(self._keys, f, flags, i, extra, digest)
            out.append(Tick(k, v[0], inputs, None, keyframe, lazy, bits))
        return out

    _keys_t: tuple[str, ...] = ()

    def _floats_of(self, heads: list[Any]) -> list[tuple[np.ndarray, list[float]]]:
        """Every tick's float vector (and as a list), runs of equal length at once."""
        out: list[tuple[np.ndarray, list[float]]] = []
        start = 0
        while start < len(heads):
            n = heads[start][4]
            end = start
            while end < len(heads) and heads[end][4] == n:
                end += 1
            run = heads[start:end]
            raw = b"".join(p[pos : pos + 8 * n] for p, _, _, _, _, pos in run)
            planes = np.frombuffer(raw, dtype=np.uint8).reshape(len(run), 8, n)
            u = np.ascontiguousarray(planes.transpose(0, 2, 1)).view("<u8").reshape(len(run), n)
            xor = np.fromiter((h[2] & _F_XOR != 0 for h in run), dtype=bool, count=len(run))
            if xor[0]:
                base = self._bases.get(n)
                if base is None:
                    raise ValueError("a delta tick without the tick it is a delta of")
                u[0] ^= base.view("<u8")
            chain = [*np.flatnonzero(~xor).tolist(), len(run)]
            if chain[0] != 0:
                chain.insert(0, 0)
            for a, b in itertools.pairwise(chain):
                np.bitwise_xor.accumulate(u[a:b], axis=0, out=u[a:b])
            f = u.view("<f8")
            self._bases[n] = f[-1].copy()
            # Python floats for the inputs only (decide() takes them); the
            # record's stay in the array until a difference needs them
            m = max(_n_inputs(h[2]) for h in run)
            out += zip(f, f[:, :m].tolist(), strict=True)
            start = end
        return out


def _n_inputs(flags: int) -> int:
    """How many of a version 2 tick's floats are inputs (wall first)."""
    return (
        2
        + 6 * bool(flags & _F_ODOM)
        + 2 * bool(flags & _F_Q)
        + 4 * bool(flags & _F_DET)
        + bool(flags & _F_SCAN)
        + 4 * bool(flags & _F_POSE)
        + 3 * bool(flags & _F_TELEOP)
    )


class _LazyRecord:
    """The record dict of a bulk-decoded tick, built when first asked for."""

    __slots__ = ("digest", "extra", "f", "flags", "i", "keys")

    def __init__(
        self,
        keys: list[str],
        f: np.ndarray,
        flags: int,
        i: int,
        extra: dict[str, Any],
        digest: int | None = None,
    ) -> None:
        self.keys, self.f, self.flags, self.i, self.extra = keys, f, flags, i, extra
        self.digest = digest

    def __call__(self) -> dict[str, Any]:
        flags, i = self.flags, 0
        v = self.f[self.i :].tolist()
        u, w = v[i], v[i + 1]
        i += 2
        q_out = None
        if flags & _F_QOUT:
            q_out = v[i]
            i += 1
        extra = self.extra
        if self.digest is not None:
            return _record_dict(u, w, q_out, v[i], flags, extra, None, self.digest)
        return {
            "u": u,
            "w": w,
            "q_out": q_out,
            "halt": bool(flags & _F_HALT),
            "stale": extra.get("stale", []),
            "zeroed": extra.get("zeroed", []),
            "diag": dict(zip(self.keys, v[i + 1 :], strict=True)),
            "events": extra.get("events", []),
            "q_in": v[i],
            "q_stale": bool(flags & _F_QSTALE),
        }


# -- files -------------------------------------------------------------------------


def _frame(payload: bytes) -> bytes:
    return _HEAD.pack(len(payload), zlib.crc32(payload)) + payload


def read_frames(path: str | os.PathLike[str]) -> tuple[list[bytes], bool]:
    """Every whole frame of a log file, and whether the file ended cleanly
    (False: truncated, e.g. a killed process; what is returned is still whole)."""
    frames, clean, _ = _read_frames(path)
    return frames, clean


def _version_of(raw: bytes, path: str | os.PathLike[str]) -> int:
    if not raw.startswith(MAGIC):
        raise ValueError(f"{path}: not a tick log (no {MAGIC[:-1].decode()} header)")
    version = raw[len(MAGIC) : len(MAGIC) + 16].split(b"\n", 1)[0].decode(errors="replace")
    if version not in {str(v) for v in VERSIONS}:
        known = ", ".join(str(v) for v in VERSIONS)
        raise ValueError(f"{path}: tick log version {version}, this reader knows {known}")
    return int(version)


def _read_frames(path: str | os.PathLike[str]) -> tuple[list[bytes], bool, int]:
    raw = Path(path).read_bytes()
    version = _version_of(raw, path)
    head = MAGIC + f"{version}\n".encode()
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
    return frames, clean, version


@dataclass
class Segment:
    path: Path
    header: dict[str, Any]
    ticks: list[Tick]
    clean: bool


def read_segment(path: str | os.PathLike[str], bulk: bool = True) -> Segment:
    """A segment file's header and ticks. ``bulk`` False: version 2 decoded a
    tick at a time with every record a dict (the decoder before 2026-12-17
    10:00, kept as the benchmark's baseline)."""
    frames, clean, version = _read_frames(path)
    if not frames:
        raise ValueError(f"{path}: no header frame (empty or cut before it)")
    header, _ = _split(frames[0])
    placeholder = TickState(apc=scalar_apc(0.0, 0.0, 0.0, 0.0, 0, 0))
    if version == 2 and bulk:
        ticks = BulkDecoder2().ticks(frames[1:], placeholder)
    else:
        dec: Decoder | Decoder2 = Decoder() if version == 1 else Decoder2()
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
        diag_every: int = 1,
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
        self._enc = Encoder2(scanq.formulas_of(config), diag_every)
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
            self._put(payload)
            self._enc.commit()
            self._need_key = False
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
            "diag_every": self._enc.diag_every,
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
    with open(path, "rb") as fh:
        raw = fh.read(len(MAGIC) + 65536)
    version = _version_of(raw, path)
    head = MAGIC + f"{version}\n".encode()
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
