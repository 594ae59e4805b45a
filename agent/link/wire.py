"""Every message of the robot-to-robot link: layout, encoding, defensive decoding.

Encoding: each message is one tuple in the Zenoh serialisation format
(zenoh-ext; see :mod:`drivers.codec`), first field a ``u8`` version. A
Rust peer reads a q message with
``z_deserialize::<(u8, String, u64, u64, f64, f64, bool)>(&payload)``; a C peer with
zenoh-c's ``ze_deserializer_deserialize_uint8`` / ``_string`` / ... in order.
Integers and floats are little-endian; ``str`` is a LEB128 length then UTF-8.

Layouts, version 1 except QMsg's 2 (``str<=N``: at most N UTF-8 bytes):

=========  ==================================================================
QMsg       u8 ver=2, str<=64 sender, u64 boot, u64 seq, f64 stamp, f64 q,
           bool halt
EstopMsg   u8 ver=1, bool engaged, u64 seq, f64 stamp, str<=64 operator
StatusMsg  u8 ver=1, str<=64 robot, u64 seq, f64 stamp, str<=16 mode,
           f64 q_in, f64 q_out, f64 d, f64 beta, f64 u, f64 omega, u32 flags
TeleopMsg  u8 ver=1, u64 seq, f64 stamp, f64 u, f64 omega
PoseMsg    u8 ver=1, f64 stamp, f64 x, f64 y, f64 theta
DetachMsg  u8 ver=1, u64 seq, f64 stamp, str<=64 follower, str<=64 operator
=========  ==================================================================

Versioning: a change of layout bumps the version; a decoder accepts only the
versions it knows (today: 2 for QMsg, 1 for the others) and drops the rest,
so mixed fleets fail safe (a robot that cannot read q treats it as stale, i.e. stops) instead of
misreading fields.

One layout per message: each message class declares its fields once
(``LAYOUT``: name and wire type, in wire order after the version byte) and one
generic encoder (``_Message.encode``) and decoder (``_decode``) serve them all;
docs/link.md's table is checked against the layouts (tests/unit/test_wire.py).

Defensive decoding: ``decode_*(payload) -> Msg | None`` never raises. None
for: payload over :data:`MAX_PAYLOAD` bytes, unknown version, truncation,
trailing bytes, bad bool / UTF-8 / id, any NaN or inf, and values out of their
stated range (q in [0, 1], and the bounds in each ``validate``). Encoders run
the same checks and raise ``ValueError``, so we never publish what we would drop.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntFlag
from typing import Any, ClassVar, Literal, TypeVar

from agent.core.keys import validate_id
from drivers.codec import DecodeError, Reader, Writer

WIRE_VERSION = 1
MAX_PAYLOAD = 512
"""Bytes. The largest valid message (StatusMsg, two 64-byte ids) is < 200."""

MAX_ID_BYTES = 64
MAX_MODE_BYTES = 16
MAX_TELEOP_U = 5.0
"""m/s: a sanity bound on the wire; the agent's guard applies the real limits."""
MAX_TELEOP_OMEGA = 10.0
MAX_POSE_XY = 1.0e6
MAX_U64 = (1 << 64) - 1


class Flags(IntFlag):
    """StatusMsg ``flags`` bits: which inputs were stale / what held the robot."""

    DETECTION_STALE = 1 << 0
    SCAN_STALE = 1 << 1
    Q_IN_STALE = 1 << 2
    ODOMETRY_STALE = 1 << 3
    POSE_STALE = 1 << 4
    MOTOR_FAULT = 1 << 5
    ESTOP = 1 << 6
    FOLLOWER_DEAD = 1 << 7
    NO_PROGRESS = 1 << 8


def _finite(name: str, v: float) -> None:
    if not isinstance(v, float | int) or isinstance(v, bool) or not math.isfinite(v):
        raise ValueError(f"{name}: must be a finite number")


def _in(name: str, v: float, lo: float, hi: float) -> None:
    _finite(name, v)
    if not lo <= v <= hi:
        raise ValueError(f"{name}: must be in [{lo}, {hi}]")


def _u64(name: str, v: int) -> None:
    if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= MAX_U64:
        raise ValueError(f"{name}: must be an integer in [0, 2**64)")


def _mode(v: str) -> None:
    if (
        not isinstance(v, str)
        or not v
        or len(v) > MAX_MODE_BYTES
        or not all(c.islower() or c.isdigit() or c == "_" for c in v)
        or not v.isascii()
    ):
        raise ValueError(f"mode: 1..{MAX_MODE_BYTES} chars of [a-z0-9_]")


# -- one layout per message, one encoder and one decoder for all --------------

Kind = Literal["u8", "u32", "u64", "f64", "bool", "id", "mode"]
"""A field's wire type: ``id`` is a str of at most MAX_ID_BYTES, ``mode`` of at
most MAX_MODE_BYTES (both ``str`` in docs/link.md)."""

_WRITE: dict[str, Callable[[Writer, Any], Writer]] = {
    "u8": Writer.u8,
    "u32": Writer.u32,
    "u64": Writer.u64,
    "f64": Writer.f64,
    "bool": Writer.boolean,
    "id": Writer.string,
    "mode": Writer.string,
}
_READ: dict[str, Callable[[Reader], Any]] = {
    "u8": Reader.u8,
    "u32": Reader.u32,
    "u64": Reader.u64,
    "f64": Reader.f64,
    "bool": Reader.boolean,
    "id": lambda r: r.string(MAX_ID_BYTES),
    "mode": lambda r: r.string(MAX_MODE_BYTES),
}
DOC_TYPE = {"id": "str", "mode": "str"}
"""How docs/link.md names a kind (the rest by their own name)."""


class _Message:
    """A link message: ``LAYOUT`` lists its fields in wire order after the ``u8``
    version ``VERSION``; :meth:`encode` and :func:`_decode` serve every message
    from it, and docs/link.md's table is checked against it
    (tests/unit/test_wire.py). Subclasses are frozen dataclasses whose field
    names are the layout's names, and define ``validate``."""

    VERSION: ClassVar[int] = WIRE_VERSION
    LAYOUT: ClassVar[tuple[tuple[str, Kind], ...]] = ()

    def validate(self) -> None:  # pragma: no cover - every message overrides it
        raise NotImplementedError

    def encode(self) -> bytes:
        """Validate (raise ValueError on what a decoder would drop), then write."""
        self.validate()
        w = Writer().u8(self.VERSION)
        for name, kind in self.LAYOUT:
            _WRITE[kind](w, getattr(self, name))
        return bytes(w)

    @classmethod
    def doc_fields(cls) -> str:
        """The layout as docs/link.md writes it: ``u8 ver, str sender, ...``."""
        items = ["u8 ver", *(f"{DOC_TYPE.get(k, k)} {n}" for n, k in cls.LAYOUT)]
        return ", ".join(items)


_M = TypeVar("_M", bound=_Message)
_PLANS: dict[type, tuple[tuple[str, ...], tuple[Callable[[Reader], Any], ...]]] = {}
"""Per message class: its field names and readers, in wire order (built once)."""


def _decode(cls: type[_M], payload: object) -> _M | None:
    """The one decoder: None for anything malformed, never raises (module doc)."""
    try:
        r = _reader(payload, cls.VERSION)
        plan = _PLANS.get(cls)
        if plan is None:
            plan = _PLANS[cls] = (
                tuple(name for name, _ in cls.LAYOUT),
                tuple(_READ[kind] for _, kind in cls.LAYOUT),
            )
        names, readers = plan
        values = [read(r) for read in readers]
        r.end()
        msg = cls(**dict(zip(names, values, strict=True)))
        msg.validate()
        return msg
    except Exception:  # a malformed payload is dropped, never raised
        return None


@dataclass(frozen=True)
class QMsg(_Message):
    """The q signal a follower sends its predecessor (control-law.md, Step 5)."""

    sender: str
    seq: int
    stamp: float
    q: float
    halt: bool = False
    """A fault behind the sender (a lost predecessor, a stale input, a silent
    follower): q is 0 and every robot ahead forwards the halt at once, instead
    of waiting for its own envelope to widen through eq. (23)."""
    boot: int = 0
    """The sender's life: a random u64 drawn when its Link opens. ``seq`` counts
    within one life, so (boot, seq) orders a sender's messages across restarts
    and a q recorded from an earlier life is recognised (agent/link/link.py)."""

    VERSION: ClassVar[int] = 2
    """Version 2 added ``boot`` (version 1: no boot; refused)."""
    LAYOUT: ClassVar[tuple[tuple[str, Kind], ...]] = (
        ("sender", "id"),
        ("boot", "u64"),
        ("seq", "u64"),
        ("stamp", "f64"),
        ("q", "f64"),
        ("halt", "bool"),
    )

    def validate(self) -> None:
        validate_id(self.sender, "sender")
        _u64("boot", self.boot)
        _u64("seq", self.seq)
        _finite("stamp", self.stamp)
        _in("q", self.q, 0.0, 1.0)
        if not isinstance(self.halt, bool):
            raise ValueError("halt: must be a bool")
        if self.halt and self.q != 0.0:
            raise ValueError("q: a halt carries q = 0")


@dataclass(frozen=True)
class EstopMsg(_Message):
    """Fleet e-stop. ``engaged`` latches at every robot until a release (see link)."""

    LAYOUT: ClassVar[tuple[tuple[str, Kind], ...]] = (
        ("engaged", "bool"),
        ("seq", "u64"),
        ("stamp", "f64"),
        ("operator", "id"),
    )

    engaged: bool
    seq: int
    stamp: float
    operator: str

    def validate(self) -> None:
        if not isinstance(self.engaged, bool):
            raise ValueError("engaged: must be a bool")
        _u64("seq", self.seq)
        _finite("stamp", self.stamp)
        validate_id(self.operator, "operator")


@dataclass(frozen=True)
class StatusMsg(_Message):
    """A robot's state for monitors and recordings. ``d``/``beta`` are 0 when
    ``flags`` has DETECTION_STALE (NaN never travels)."""

    LAYOUT: ClassVar[tuple[tuple[str, Kind], ...]] = (
        ("robot", "id"),
        ("seq", "u64"),
        ("stamp", "f64"),
        ("mode", "mode"),
        ("q_in", "f64"),
        ("q_out", "f64"),
        ("d", "f64"),
        ("beta", "f64"),
        ("u", "f64"),
        ("omega", "f64"),
        ("flags", "u32"),
    )

    robot: str
    seq: int
    stamp: float
    mode: str
    q_in: float
    q_out: float
    d: float
    beta: float
    u: float
    omega: float
    flags: int = 0

    def validate(self) -> None:
        validate_id(self.robot, "robot")
        _u64("seq", self.seq)
        _finite("stamp", self.stamp)
        _mode(self.mode)
        _in("q_in", self.q_in, 0.0, 1.0)
        _in("q_out", self.q_out, 0.0, 1.0)
        _in("d", self.d, 0.0, 1.0e3)
        _in("beta", self.beta, -math.pi, math.pi)
        _finite("u", self.u)
        _finite("omega", self.omega)
        if not isinstance(self.flags, int) or not 0 <= self.flags < (1 << 32):
            raise ValueError("flags: must be a u32")


@dataclass(frozen=True)
class TeleopMsg(_Message):
    """A velocity command for a tele-operated leader (body frame, SI)."""

    LAYOUT: ClassVar[tuple[tuple[str, Kind], ...]] = (
        ("seq", "u64"),
        ("stamp", "f64"),
        ("u", "f64"),
        ("omega", "f64"),
    )

    seq: int
    stamp: float
    u: float
    omega: float

    def validate(self) -> None:
        _u64("seq", self.seq)
        _finite("stamp", self.stamp)
        _in("u", self.u, -MAX_TELEOP_U, MAX_TELEOP_U)
        _in("omega", self.omega, -MAX_TELEOP_OMEGA, MAX_TELEOP_OMEGA)


@dataclass(frozen=True)
class PoseMsg(_Message):
    """An external localisation pose (world frame, metres, radians)."""

    LAYOUT: ClassVar[tuple[tuple[str, Kind], ...]] = (
        ("stamp", "f64"),
        ("x", "f64"),
        ("y", "f64"),
        ("theta", "f64"),
    )

    stamp: float
    x: float
    y: float
    theta: float

    def validate(self) -> None:
        _finite("stamp", self.stamp)
        _in("x", self.x, -MAX_POSE_XY, MAX_POSE_XY)
        _in("y", self.y, -MAX_POSE_XY, MAX_POSE_XY)
        _in("theta", self.theta, -2.0 * math.pi, 2.0 * math.pi)


@dataclass(frozen=True)
class DetachMsg(_Message):
    """An operator removes ``follower`` from the chain behind the robot it is sent to
    (key ``platoon/<fleet>/<robot>/detach``): that robot then runs as the last one
    (q_in = 1) while the follower is dead, and takes it back when its liveliness
    returns (docs/safety.md, issue 5: "q = 0 until the follower returns or an
    operator removes it from the fleet")."""

    LAYOUT: ClassVar[tuple[tuple[str, Kind], ...]] = (
        ("seq", "u64"),
        ("stamp", "f64"),
        ("follower", "id"),
        ("operator", "id"),
    )

    seq: int
    stamp: float
    follower: str
    operator: str

    def validate(self) -> None:
        _u64("seq", self.seq)
        _finite("stamp", self.stamp)
        validate_id(self.follower, "follower")
        validate_id(self.operator, "operator")


def _reader(payload: object, version: int = WIRE_VERSION) -> Reader:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError("not bytes")
    if len(payload) > MAX_PAYLOAD:
        raise DecodeError("oversized")
    r = Reader(payload)
    if r.u8() != version:
        raise DecodeError("unknown version")
    return r


def decode_q(payload: bytes) -> QMsg | None:
    return _decode(QMsg, payload)


def decode_estop(payload: bytes) -> EstopMsg | None:
    return _decode(EstopMsg, payload)


def decode_status(payload: bytes) -> StatusMsg | None:
    return _decode(StatusMsg, payload)


def decode_teleop(payload: bytes) -> TeleopMsg | None:
    return _decode(TeleopMsg, payload)


def decode_pose(payload: bytes) -> PoseMsg | None:
    return _decode(PoseMsg, payload)


def decode_detach(payload: bytes) -> DetachMsg | None:
    return _decode(DetachMsg, payload)


MESSAGES: tuple[type[_Message], ...] = (QMsg, EstopMsg, StatusMsg, TeleopMsg, PoseMsg, DetachMsg)
"""Every link message (the docs' table is checked against their layouts)."""


class DropCounter:
    """Per-key tallies of what a subscriber received, kept and dropped.

    Thread-safe: Zenoh callbacks run on Zenoh's threads while the control loop
    reads :meth:`snapshot`.
    """

    def __init__(self, key: str) -> None:
        self.key = key
        self._lock = threading.Lock()
        self.received = 0
        self.accepted = 0
        self.malformed = 0
        self.out_of_order = 0
        self.ignored = 0
        """Well-formed but not acted on by rule (an e-stop release inside a query
        answer: only an operator's own publication may release)."""
        self.errors = 0
        """Exceptions caught in our own callback code (should stay 0)."""
        self.repeats = 0
        """Exact copies of the latched q (the sender's re-send of its newest q,
        ``LinkConfig.q_resend_ms``): not counted as received, not in snapshot()."""

    def count(
        self,
        outcome: Literal["accepted", "malformed", "out_of_order", "ignored", "errors", "repeat"],
    ) -> None:
        """Tally one received sample and what became of it."""
        with self._lock:
            if outcome == "repeat":
                self.repeats += 1
                return
            self.received += 1
            setattr(self, outcome, getattr(self, outcome) + 1)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return {
                "received": self.received,
                "accepted": self.accepted,
                "malformed": self.malformed,
                "out_of_order": self.out_of_order,
                "ignored": self.ignored,
                "errors": self.errors,
            }
