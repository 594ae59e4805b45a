"""Link and sim wire messages: layouts, zenoh-ext interop, defensive decoding."""

from __future__ import annotations

import dataclasses
import math
import struct

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st
from zenoh.ext import Float32, UInt8, UInt32, UInt64, z_deserialize, z_serialize

from agent.core import keys
from agent.link import wire
from agent.link.wire import DetachMsg, EstopMsg, Flags, PoseMsg, QMsg, StatusMsg, TeleopMsg
from drivers.codec import Reader, varint
from drivers.sim import wire as sim_wire
from drivers.sim.wire import ClockMsg, CmdVelMsg, SenseMsg

LINK_SAMPLES = [
    (QMsg("r1", 7, 12.5, 0.25), wire.decode_q),
    (QMsg("robot_07", 0, 0.0, 1.0), wire.decode_q),
    (EstopMsg(True, 3, 1.0, "alice@laptop"), wire.decode_estop),
    (EstopMsg(False, 2**64 - 1, -5.0, "op"), wire.decode_estop),
    (
        StatusMsg("r2", 9, 3.0, "follow", 1.0, 0.5, 1.2, -0.3, 0.4, -0.1, int(Flags.ESTOP)),
        wire.decode_status,
    ),
    (TeleopMsg(1, 2.0, -0.5, 1.5), wire.decode_teleop),
    (PoseMsg(4.0, -3.0, 2.0, math.pi), wire.decode_pose),
    (DetachMsg(2**40, 1.5, "f2", "alice@laptop"), wire.decode_detach),
]
SCAN = np.array([[1.0, 0.5], [-2.25, 3.0], [0.0, -0.125]])
SIM_SAMPLES = [
    (SenseMsg(5, 0.05), sim_wire.decode_sense),
    (
        SenseMsg(
            6,
            0.06,
            odom=(1.0, 2.0, 0.1, 0.5, -0.2),
            leader_pose=(10.0, -4.0, 3.0),
            detection=(1.5, -0.2, 0.9),
            scan=SCAN,
        ),
        sim_wire.decode_sense,
    ),
    (SenseMsg(7, 0.07, scan=np.zeros((0, 2))), sim_wire.decode_sense),
    (CmdVelMsg(6, 0.06, 0.3, -0.7), sim_wire.decode_cmd_vel),
    (ClockMsg(6, 0.06), sim_wire.decode_clock),
]
DECODERS = [
    wire.decode_q,
    wire.decode_estop,
    wire.decode_status,
    wire.decode_teleop,
    wire.decode_pose,
    wire.decode_detach,
    sim_wire.decode_sense,
    sim_wire.decode_cmd_vel,
    sim_wire.decode_clock,
]


@pytest.mark.parametrize(("msg", "decode"), LINK_SAMPLES + SIM_SAMPLES)
def test_round_trip(msg, decode):
    out = decode(msg.encode())
    assert out == msg
    if isinstance(msg, SenseMsg):
        if msg.scan is None:
            assert out.scan is None
        else:
            np.testing.assert_array_equal(out.scan, msg.scan)
            assert out.scan.dtype == np.float64 and out.scan.shape == msg.scan.shape


def test_q_layout_is_byte_exact_and_matches_zenoh_ext():
    b = QMsg("r1", 5, 1.5, 0.5, boot=77).encode()
    assert b == bytes([2, 2]) + b"r1" + struct.pack("<QQdd?", 77, 5, 1.5, 0.5, False)
    tup = (UInt8(2), "r1", UInt64(77), UInt64(5), 1.5, 0.5, False)
    assert b == z_serialize(tup).to_bytes()
    # a Rust/C peer's view: zenoh-ext deserialisation of the documented tuple
    tp = tuple[UInt8, str, UInt64, UInt64, float, float, bool]
    assert z_deserialize(tp, zenoh.ZBytes(b)) == (2, "r1", 77, 5, 1.5, 0.5, False)
    halt = QMsg("r1", 6, 1.6, 0.0, True, 9).encode()
    assert halt[-1] == 1 and wire.decode_q(halt) == QMsg("r1", 6, 1.6, 0.0, True, 9)
    assert wire.decode_q(halt[:-1]) is None  # a layout without the flag is refused
    # version 1 (no boot) is refused
    assert wire.decode_q(b"\x01\x02r1" + struct.pack("<dd?", 1.6, 0.0, True)[:-1]) is None
    assert wire.decode_q(bytes([1]) + halt[1:]) is None


def test_every_layout_matches_zenoh_ext_serialize():
    u8 = UInt8(1)
    cases = [
        (EstopMsg(True, 3, 1.0, "op"), (u8, True, UInt64(3), 1.0, "op")),
        (
            StatusMsg("r2", 9, 3.0, "lead", 1.0, 0.5, 1.2, -0.3, 0.4, -0.1, 5),
            (u8, "r2", UInt64(9), 3.0, "lead", 1.0, 0.5, 1.2, -0.3, 0.4, -0.1, UInt32(5)),
        ),
        (TeleopMsg(1, 2.0, -0.5, 1.5), (u8, UInt64(1), 2.0, -0.5, 1.5)),
        (PoseMsg(4.0, -3.0, 2.0, 1.0), (u8, 4.0, -3.0, 2.0, 1.0)),
        (DetachMsg(9, 2.0, "f2", "op"), (u8, UInt64(9), 2.0, "f2", "op")),
        (CmdVelMsg(6, 0.06, 0.3, -0.7), (u8, UInt64(6), 0.06, 0.3, -0.7)),
        (ClockMsg(6, 0.06), (u8, UInt64(6), 0.06)),
    ]
    for msg, tup in cases:
        assert msg.encode() == z_serialize(tup).to_bytes(), msg
    sense = SIM_SAMPLES[1][0]
    pts = np.asarray(SCAN, dtype="<f4").tobytes()
    tup = (u8, UInt64(6), 0.06, UInt32(15), 1.0, 2.0, 0.1, 0.5, -0.2, 10.0, -4.0, 3.0)
    tup += (1.5, -0.2, 0.9, pts)
    assert sense.encode() == z_serialize(tup).to_bytes()
    # the scan bytes are float32 x, y interleaved
    assert [Float32(v) for v in struct.unpack("<6f", pts)] == [1.0, 0.5, -2.25, 3.0, 0.0, -0.125]


def test_varint_matches_leb128():
    assert varint(0) == b"\x00"
    assert varint(127) == b"\x7f"
    assert varint(128) == b"\x80\x01"
    assert varint(65536) == b"\x80\x80\x04"
    assert Reader(b"\x80\x80\x04")._varint() == 65536


@pytest.mark.parametrize(
    "bad",
    [
        QMsg("r1", 1, 0.0, 1.0000001),
        QMsg("r1", 1, 0.0, -0.0001),
        QMsg("r1", 1, math.nan, 0.5),
        QMsg("r/1", 1, 0.0, 0.5),
        QMsg("r1", -1, 0.0, 0.5),
        QMsg("r1", 1, 0.0, 0.5, boot=2**64),
        TeleopMsg(1, 0.0, math.inf, 0.0),
        StatusMsg("r", 1, 0.0, "Follow", 1, 1, 0, 0, 0, 0),
        StatusMsg("r", 1, 0.0, "follow", 1, 1, 0, 4.0, 0, 0),
        SenseMsg(1, 0.0, scan=np.array([[math.nan, 0.0]])),
        SenseMsg(1, 0.0, detection=(1.0, 0.0, 0.0)),
        CmdVelMsg(1, 0.0, math.nan, 0.0),
    ],
)
def test_encoders_refuse_what_decoders_would_drop(bad):
    with pytest.raises(ValueError):
        bad.encode()


def _q_fields(ver=2, sender=b"r1", seq=1, stamp=0.0, q=0.5, halt=0, boot=3):
    body = struct.pack("<QQddB", boot, seq, stamp, q, halt)
    return bytes([ver]) + varint(len(sender)) + sender + body


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        _q_fields(ver=1),
        _q_fields(ver=3),
        _q_fields(ver=0),
        _q_fields(q=math.nan),
        _q_fields(q=math.inf),
        _q_fields(q=1.5),
        _q_fields(q=-0.1),
        _q_fields(stamp=-math.inf),
        _q_fields(sender=b""),
        _q_fields(sender=b"a/b"),
        _q_fields(sender=b"a*"),
        _q_fields(sender=b"\xc3\x28"),
        _q_fields(halt=2),  # a bool is 0 or 1
        _q_fields(halt=1),  # a halt with q != 0
        _q_fields()[:-1],
        _q_fields() + b"\x00",
        # the length prefix that makes zenoh.ext.z_deserialize abort the process:
        b"\x01\xff\xff\xff\xff\xff\xff\xff\xff\x7f",
        b"\x01" + b"\xff" * 11,
        _q_fields(sender=b"x" * 600),
    ],
)
def test_decode_q_rejects(payload):
    assert wire.decode_q(payload) is None


def test_decode_estop_rejects_bad_bool_and_accepts_good():
    good = EstopMsg(True, 1, 0.0, "op").encode()
    assert wire.decode_estop(good) is not None
    assert wire.decode_estop(good[:1] + b"\x02" + good[2:]) is None


def test_decoders_refuse_oversized_payloads():
    assert wire.decode_status(b"\x01" + b"\x00" * wire.MAX_PAYLOAD) is None
    big = SenseMsg(1, 0.0, scan=np.zeros((sim_wire.MAX_SCAN_POINTS, 2))).encode()
    assert sim_wire.decode_sense(big) is not None
    assert len(big) <= sim_wire.MAX_SENSE_PAYLOAD
    too_many = bytearray(big[: -3 - 8 * sim_wire.MAX_SCAN_POINTS])
    too_many += varint(8 * (sim_wire.MAX_SCAN_POINTS + 1)) + bytes(
        8 * (sim_wire.MAX_SCAN_POINTS + 1)
    )
    assert sim_wire.decode_sense(bytes(too_many)) is None


def test_decode_sense_rejects_inconsistent_flags_and_odd_scan():
    base = SenseMsg(1, 0.5, detection=(1.0, 0.0, 1.0)).encode()
    flags_at = 1 + 8 + 8
    unknown = base[:flags_at] + struct.pack("<I", 1 << 9) + base[flags_at + 4 :]
    assert sim_wire.decode_sense(unknown) is None
    # scan bytes present without the SCAN flag
    no_flag = SenseMsg(1, 0.5).encode()[:-1] + varint(8) + bytes(8)
    assert sim_wire.decode_sense(no_flag) is None
    # 12 bytes of points: not a whole number of (x, y) float32 pairs
    odd = SenseMsg(1, 0.5, scan=np.zeros((0, 2))).encode()[:-1] + varint(12) + bytes(12)
    assert sim_wire.decode_sense(odd) is None
    nan_pt = SenseMsg(1, 0.5, scan=np.zeros((0, 2))).encode()[:-1] + varint(8)
    assert sim_wire.decode_sense(nan_pt + struct.pack("<ff", math.nan, 0.0)) is None


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_random_bytes_never_raise(payload):
    for decode in DECODERS:
        out = decode(payload)
        if out is not None:  # whatever passes must be a valid message
            out.validate()
            assert decode(out.encode()) == out


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(LINK_SAMPLES + SIM_SAMPLES), st.data())
def test_fuzz_truncation_and_mutation(sample, data):
    msg, decode = sample
    good = msg.encode()
    cut = data.draw(st.integers(0, len(good) - 1))
    assert decode(good[:cut]) is None
    assert decode(good + data.draw(st.binary(min_size=1, max_size=16))) is None
    wrong = data.draw(st.integers(0, 255).filter(lambda v: v != good[0]))
    assert decode(bytes([wrong]) + good[1:]) is None
    # flip one byte anywhere: either still a fully valid message, or None
    i = data.draw(st.integers(0, len(good) - 1))
    flipped = bytearray(good)
    flipped[i] ^= data.draw(st.integers(1, 255))
    out = decode(bytes(flipped))
    if out is not None:
        out.validate()


_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(seq=st.integers(0, 2**64 - 1), stamp=_FLOAT, q=_FLOAT)
def test_fuzz_q_fields(seq, stamp, q):
    out = wire.decode_q(_q_fields(seq=seq, stamp=stamp, q=q))
    ok = math.isfinite(stamp) and math.isfinite(q) and 0.0 <= q <= 1.0
    assert (out is not None) == ok
    if ok:
        assert (out.seq, out.stamp, out.q) == (seq, stamp, q)


@settings(max_examples=200, deadline=None)
@given(vals=st.lists(_FLOAT, min_size=4, max_size=4))
def test_fuzz_float_fields_of_fixed_messages(vals):
    stamp, a, b, c = vals
    tele = wire.decode_teleop(b"\x01" + struct.pack("<Q", 1) + struct.pack("<ddd", stamp, a, b))
    finite = all(math.isfinite(v) for v in (stamp, a, b))
    assert (tele is not None) == (finite and abs(a) <= 5.0 and abs(b) <= 10.0)
    pose = wire.decode_pose(b"\x01" + struct.pack("<dddd", stamp, a, b, c))
    if pose is not None:
        assert all(math.isfinite(v) for v in vals)
    cmd = sim_wire.decode_cmd_vel(b"\x01" + struct.pack("<Qddd", 3, stamp, a, b))
    assert (cmd is not None) == (finite and abs(a) <= 10.0 and abs(b) <= 20.0)


_F32 = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=100, deadline=None)
@given(pts=st.lists(st.tuples(_F32, _F32), max_size=20))
def test_fuzz_scan_points(pts):
    raw = np.asarray(pts, dtype="<f4").reshape(-1, 2).tobytes() if pts else b""
    payload = SenseMsg(2, 1.0, scan=np.zeros((0, 2))).encode()[:-1] + varint(len(raw)) + raw
    out = sim_wire.decode_sense(payload)
    arr = np.frombuffer(raw, dtype="<f4").reshape(-1, 2)
    ok = bool(np.all(np.isfinite(arr)) and np.all(np.abs(arr) <= sim_wire.MAX_RANGE_M))
    assert (out is not None) == ok
    if ok:
        np.testing.assert_array_equal(out.scan, arr.astype(np.float64))


def test_drop_counter_tallies():
    c = wire.DropCounter("k")
    for outcome in ("accepted", "malformed", "malformed", "out_of_order"):
        c.count(outcome)
    assert c.snapshot() == {
        "received": 4,
        "accepted": 1,
        "malformed": 2,
        "out_of_order": 1,
        "ignored": 0,
        "errors": 0,
    }


def test_keys_layout_and_validation():
    k = keys.FleetKeys("f1")
    assert k.q("r1") == "platoon/f1/r1/q"
    assert k.alive("r1") == "platoon/f1/r1/alive"
    assert k.status("r1") == "platoon/f1/r1/status"
    assert k.teleop("r1") == "platoon/f1/r1/teleop"
    assert k.pose_ext("r1") == "platoon/f1/r1/pose_ext"
    assert k.estop() == "platoon/f1/estop"
    assert keys.FleetKeys("f1", "lab/x").q("r") == "lab/x/f1/r/q"
    for bad in ["", "a/b", "a*", "$*", "a#", "a?", "a b", "é", "x" * 65]:
        with pytest.raises(ValueError):
            k.q(bad)
        with pytest.raises(ValueError):
            keys.FleetKeys(bad)
    with pytest.raises(ValueError, match="prefix"):
        keys.FleetKeys("f", "a//b")
    sk = sim_wire.SimKeys("f1")
    assert sk.sense("r1") == "sim/f1/r1/sense"
    assert sk.cmd_vel("r1") == "sim/f1/r1/cmd_vel"
    assert sk.clock() == "sim/f1/clock"
    with pytest.raises(ValueError):
        sk.sense("r*")


# -- docs/link.md's layout table against the encoders ----------------------------

_DOC_SAMPLES = {
    "QMsg": QMsg("r1", 5, 1.5, 0.0, True, 77),
    "EstopMsg": EstopMsg(True, 3, 1.25, "alice"),
    "StatusMsg": StatusMsg("r2", 9, 3.0, "follow", 0.9, 0.5, 1.2, -0.3, 0.4, -0.1, 5),
    "TeleopMsg": TeleopMsg(11, 2.0, -0.5, 1.5),
    "PoseMsg": PoseMsg(4.0, -3.0, 2.0, 1.0),
    "DetachMsg": DetachMsg(13, 2.5, "f2", "bob"),
    "SenseMsg": SIM_SAMPLES[1][0],
    "CmdVelMsg": CmdVelMsg(6, 0.06, 0.3, -0.7),
    "ClockMsg": ClockMsg(17, 0.17),
}
_VERSIONS = {"QMsg": QMsg.VERSION}


def _doc_layouts() -> dict[str, list[tuple[str, str]]]:
    """Rows of the "Message layouts" table: message -> [(type, name), ...]; a name
    without a type takes the previous field's type (``f64 odom_x, odom_y``)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "link.md").read_text()
    section = text.split("## Message layouts", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, list[tuple[str, str]]] = {}
    for line in section.splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or not cells[0].endswith("Msg"):
            continue
        fields, kind = [], None
        for item in cells[1].split(","):
            words = item.split()
            if len(words) == 2:
                kind = words[0]
            fields.append((kind, words[-1]))
        rows[cells[0]] = fields
    return rows


def test_documented_layouts_match_the_encoders():
    """Walk each encoded sample with its documented field list: every field's type
    reads, its value equals the message's attribute of that name (where the message
    has one), and nothing is left over. Fails when a field is added, dropped,
    renamed, retyped or reordered on one side only (e.g. QMsg's halt and boot)."""
    layouts = _doc_layouts()
    assert sorted(layouts) == sorted(_DOC_SAMPLES)  # every message documented, no other
    read = {
        "u8": Reader.u8,
        "u32": Reader.u32,
        "u64": Reader.u64,
        "f64": Reader.f64,
        "bool": Reader.boolean,
        "str": lambda r: r.string(10_000),
        "bytes": lambda r: r.raw(1 << 20),
    }
    for name, msg in _DOC_SAMPLES.items():
        r = Reader(msg.encode())
        for kind, field in layouts[name]:
            assert kind in read, (name, kind)
            value = read[kind](r)
            if field == "ver":
                assert value == _VERSIONS.get(name, 1), name
            elif hasattr(msg, field) and not isinstance(getattr(msg, field), np.ndarray):
                assert value == getattr(msg, field), (name, field, value)
        r.end()


def test_wire_module_doc_gives_the_same_layouts_as_docs_link_md():
    """agent/link/wire.py's layout table said QMsg had five fields (no halt)."""
    import re

    rows: dict[str, str] = {}
    current = None
    for line in (wire.__doc__ or "").split("Layouts", 1)[1].splitlines():
        m = re.match(r"^(\w+Msg)\s+(.*)$", line)
        if m:
            current = m.group(1)
            rows[current] = m.group(2)
        elif current and line.startswith(" " * 11) and line.strip():
            rows[current] += " " + line.strip()
        elif line.startswith("="):
            current = None
    docs = _doc_layouts()
    assert rows, "no layout table in agent/link/wire.py"
    for name, text in rows.items():
        fields = []
        for item in text.split(","):
            kind, field = item.split()
            fields.append((re.sub(r"(<=|=)\d+$", "", kind), re.sub(r"=\d+$", "", field)))
        assert fields == docs[name], name


def test_every_link_message_declares_its_layout_once_and_the_docs_row_is_it():
    """One generic encoder/decoder serves every link message from its LAYOUT; the
    docs/link.md row of each is exactly ``doc_fields()`` of that layout."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "link.md").read_text()
    for cls in wire.MESSAGES:
        row = f"| `{cls.__name__}` | `{cls.doc_fields()}` |"
        assert row in text, row
        names = [n for n, _ in cls.LAYOUT]
        fields = [f.name for f in dataclasses.fields(cls)]
        assert sorted(names) == sorted(fields) and len(set(names)) == len(names), cls
