"""A bounded reader and writer for the Zenoh serialisation format (zenoh-ext).

Why hand-written: our wire messages are tuples in the zenoh-ext format
(https://github.com/eclipse-zenoh/roadmap/blob/main/rfcs/ALL/Serialization.md),
so a Rust node reads them with ``z_deserialize::<(u8, String, u64, f64, f64)>``
and a C node with zenoh-c's ``ze_deserializer_*`` calls. But the Python
binding's ``zenoh.ext.z_deserialize`` is unfit for untrusted input: measured
with eclipse-zenoh 1.10.2, a ``bytes`` field whose length prefix says 2**63
*aborts the whole process* (Rust ``memory allocation ... failed``, not an
exception), and trailing garbage after a complete tuple is silently accepted.
One hostile packet must not kill a robot, so this module decodes with every
length checked against the bytes actually present. The tests check that our
encoder's output is byte-identical to ``zenoh.ext.z_serialize``.

Format facts used here (the RFC, checked against ``z_serialize``):

- fixed-width integers and IEEE-754 floats: little-endian, no padding;
- ``bool``: one byte, 0 or 1 (anything else is an error);
- ``str`` / ``bytes``: LEB128 varint byte length, then the bytes (str: UTF-8);
- tuples: the fields concatenated, no count and no framing.
"""

from __future__ import annotations

import math
import struct

_U8 = struct.Struct("<B")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")

MAX_VARINT_BYTES = 10
"""A u64 needs at most 10 LEB128 bytes; more is malformed."""


class DecodeError(ValueError):
    """A payload that does not match the expected layout (never leaves a decoder)."""


def varint(n: int) -> bytes:
    """LEB128-encode a non-negative integer (zenoh-ext length prefix)."""
    if n < 0:
        raise ValueError("varint: negative")
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


class Writer:
    """Appends zenoh-ext fields to a buffer; ``bytes()`` gives the payload."""

    __slots__ = ("_buf",)

    def __init__(self) -> None:
        self._buf = bytearray()

    def u8(self, v: int) -> Writer:
        self._buf += _U8.pack(v)
        return self

    def u32(self, v: int) -> Writer:
        self._buf += _U32.pack(v)
        return self

    def u64(self, v: int) -> Writer:
        self._buf += _U64.pack(v)
        return self

    def f32(self, v: float) -> Writer:
        self._buf += _F32.pack(v)
        return self

    def f64(self, v: float) -> Writer:
        self._buf += _F64.pack(v)
        return self

    def boolean(self, v: bool) -> Writer:
        self._buf.append(1 if v else 0)
        return self

    def raw(self, v: bytes) -> Writer:
        """A ``bytes`` field: varint length then the bytes."""
        self._buf += varint(len(v))
        self._buf += v
        return self

    def string(self, v: str) -> Writer:
        return self.raw(v.encode("utf-8"))

    def __bytes__(self) -> bytes:
        return bytes(self._buf)


class Reader:
    """Reads zenoh-ext fields from a payload; every read is bounds-checked.

    Raises :class:`DecodeError` (only) on any mismatch; callers convert it to
    ``None``. :meth:`end` insists the payload was consumed exactly.
    """

    __slots__ = ("_buf", "_pos")

    def __init__(self, payload: bytes | bytearray | memoryview) -> None:
        self._buf = memoryview(bytes(payload))
        self._pos = 0

    def _take(self, n: int) -> memoryview:
        if n < 0 or self._pos + n > len(self._buf):
            raise DecodeError("truncated")
        view = self._buf[self._pos : self._pos + n]
        self._pos += n
        return view

    def u8(self) -> int:
        return _U8.unpack(self._take(1))[0]

    def u32(self) -> int:
        return _U32.unpack(self._take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self._take(8))[0]

    def f32(self) -> float:
        return _F32.unpack(self._take(4))[0]

    def f64(self) -> float:
        return _F64.unpack(self._take(8))[0]

    def finite_f64(self) -> float:
        v = self.f64()
        if not math.isfinite(v):
            raise DecodeError("non-finite float")
        return v

    def boolean(self) -> bool:
        b = self.u8()
        if b > 1:
            raise DecodeError("bool not 0/1")
        return b == 1

    def _varint(self) -> int:
        n = 0
        for i in range(MAX_VARINT_BYTES):
            byte = self.u8()
            n |= (byte & 0x7F) << (7 * i)
            if not byte & 0x80:
                return n
        raise DecodeError("varint too long")

    def raw(self, max_len: int) -> bytes:
        """A ``bytes`` field of at most ``max_len`` bytes (checked before copying)."""
        n = self._varint()
        if n > max_len:
            raise DecodeError("field too long")
        return bytes(self._take(n))

    def string(self, max_len: int) -> str:
        try:
            return self.raw(max_len).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DecodeError("invalid utf-8") from exc

    def end(self) -> None:
        if self._pos != len(self._buf):
            raise DecodeError("trailing bytes")
