"""Driver parsers under a flood of garbage, against the fake devices (real bytes).

Each motor/sensor driver gets a fast stream of random bytes or frames interleaved
with the fake device's valid ones: ARCOS and RPLIDAR on pseudo-terminals, ODrive
on python-can's virtual bus. No exception may escape (the driver's thread stays
up), valid packets must still parse, the garbage must be counted, and nothing
the driver sends may move a wheel when the client asked for none. The byte-level
decoders the other test files do not fuzz yet are fuzzed here with hypothesis.
"""

from __future__ import annotations

import contextlib
import math
import random
import struct
import threading
import time

import can
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.arcos import protocol as ap
from drivers.arcos.driver import ArcosMotorBoard
from drivers.odrive import protocol as op
from drivers.odrive.driver import OdriveMotorBoard
from drivers.rplidar import protocol as rp
from drivers.rplidar.driver import RplidarSensor
from tests.fakes.fake_arcos import FakeArcos, fake_frame
from tests.fakes.fake_rplidar import FakeRplidar, RectRoom
from tests.fakes.fast_configs import arcos_fast_cfg, odrive_fast_cfg, rplidar_fast_cfg

FLOOD_S = 2.0

# ------------------------------------------------------------------ byte-level fuzzers


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_arcos_packet_decoders_raise_only_packet_error(data: bytes) -> None:
    """parse_sip / parse_sync2_reply / parse_frame / decode_int_arg on any bytes:
    a value or PacketError (what the driver catches), nothing else."""
    for decode in (ap.parse_sip, ap.parse_sync2_reply, ap.parse_frame, ap.decode_int_arg):
        with contextlib.suppress(ap.PacketError):
            decode(data)


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(sorted(ap.SIP_TYPES)), body=st.binary(max_size=120))
def test_arcos_sip_with_a_sip_type_and_random_body(kind: int, body: bytes) -> None:
    try:
        sip = ap.parse_sip(bytes([kind]) + body)
    except ap.PacketError:
        return
    for v in (sip.xpos, sip.ypos, sip.thpos, sip.battery):
        assert isinstance(v, int)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64))
def test_rplidar_reply_decoders_raise_only_value_error(data: bytes) -> None:
    for decode in (rp.parse_descriptor, rp.parse_info, rp.parse_health):
        with contextlib.suppress(ValueError):
            decode(data)
    buf = bytearray(data)
    for req in rp.decode_requests(buf):  # the fake device's side, drops bad checksums
        assert 0 <= req.cmd <= 0xFF


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=8))
def test_odrive_frame_decoders_raise_only_value_error(data: bytes) -> None:
    """The three the driver calls on received frames (it catches ValueError)."""
    for decode in (op.decode_heartbeat, op.decode_encoder_estimates, op.decode_vbus_voltage):
        with contextlib.suppress(ValueError):
            decode(data)


# ------------------------------------------------------------------ ARCOS on a pty


def arcos_garbage(rng: random.Random) -> bytes:
    """One burst: random bytes, false headers, frames with good checksums but
    unknown types or impossible SIP lengths, frames with bad checksums."""
    pick = rng.randrange(5)
    if pick == 0:
        return rng.randbytes(rng.randrange(1, 200))
    if pick == 1:
        return b"\xfa\xfb" + bytes([rng.randrange(256)]) + rng.randbytes(rng.randrange(0, 40))
    if pick == 2:  # a well-formed packet of a type the driver does not handle
        return fake_frame(bytes([rng.choice([0x20, 0x91, 0xC0])]) + rng.randbytes(10))
    if pick == 3:  # SIP type, good checksum, wrong length
        return fake_frame(bytes([rng.choice(sorted(ap.SIP_TYPES))]) + rng.randbytes(5))
    return fake_frame(rng.randbytes(rng.randrange(1, 60)), corrupt_checksum=True)


def test_arcos_driver_survives_a_garbage_flood_and_never_moves() -> None:
    rng = random.Random(5)
    with FakeArcos() as fake:
        board = ArcosMotorBoard(arcos_fast_cfg(fake.path))
        try:
            board.start()
            assert board.wait_connected(3.0), board.status()
            board.command(0.0, 0.0)
            sips0 = board.stats.sips
            t0 = time.monotonic()
            bursts = 0
            disconnected = 0
            while time.monotonic() - t0 < FLOOD_S:
                fake.inject(arcos_garbage(rng))
                bursts += 1
                if bursts % 50 == 0:
                    board.command(0.0, 0.0)  # the guard keeps calling with zero
                    disconnected += not board.status().connected
                time.sleep(0.0005)
            elapsed = time.monotonic() - t0
            rs = board.receiver_stats
            sips = board.stats.sips - sips0
            print(
                f"\n[measured] ARCOS: {bursts} garbage bursts in {elapsed:.1f} s; "
                f"{sips} SIPs parsed (fake sends 10/s), receiver {rs}, bad SIPs "
                f"{board.stats.bad_sips}"
            )
            assert board.status().connected and disconnected == 0
            assert board.stats.faults == 0
            assert sips >= 0.5 * elapsed / 0.1, sips  # valid SIPs still parse
            assert rs.garbage_bytes > 1000 and rs.bad_checksum > 10
            assert board.stats.bad_sips > 0  # SIP type, good checksum, wrong length
            odo = board.odometry()
            assert odo is not None and all(math.isfinite(v) for v in (odo.x, odo.y, odo.theta))
        finally:
            board.close()
        motion = [f.arg for f in fake.frames() if f.name in ("VEL", "RVEL", "VEL2")]
        assert motion and set(motion) <= {0, None}, motion


# ------------------------------------------------------------------ RPLIDAR on a pty


def _largest_point_gap_deg(points: np.ndarray) -> float:
    """Widest empty sector of a scan's points as seen from the sensor (every beam
    returns inside the closed test room, so this is the rotation's node gap)."""
    if len(points) < 2:
        return 360.0
    a = np.sort(np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 360.0)
    return float(max(np.max(np.diff(a)), a[0] + 360.0 - a[-1]))


def _collect(sensor: RplidarSensor, seconds: float) -> list:
    scans, seen = [], sensor.latest()
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        cur = sensor.latest()
        if cur is not seen:
            scans.append(cur)
            seen = cur
        time.sleep(0.005)
    return scans


def test_rplidar_driver_survives_heavy_corruption_and_garbage_bursts() -> None:
    """15 % of the bytes corrupted: full rotations still come, all points true.
    A flood of garbage on top: the driver publishes no partial rotation (a
    sector without points would read as free space), counts them, and full
    scans come back once the flood ends."""
    room = RectRoom(-1.0, -0.5, 3.0, 2.0)
    fake = FakeRplidar(room, (0.0, 0.0, 0.0), rotation_hz=10.0, corrupt_rate=0.15, seed=3)
    cfg = rplidar_fast_cfg(fake, min_range=0.15, max_range=6.0)
    sensor = RplidarSensor(cfg)
    stop = threading.Event()
    rng = random.Random(9)

    def bursts() -> None:
        while not stop.wait(0.003):
            # random bytes, and runs that look like scan-node starts (start bit set)
            junk = rng.randbytes(rng.randrange(1, 120))
            if rng.random() < 0.3:
                junk = bytes([0x01 | 0x3E, 0x01]) * rng.randrange(1, 20)
            fake._send(junk)

    def check(scans: list) -> list[float]:
        good_share = []
        for scan in scans:
            pts = scan.points
            assert np.all(np.isfinite(pts))
            r = np.hypot(pts[:, 0], pts[:, 1])
            assert np.all((r >= 0.15 - 1e-9) & (r <= 6.0 + 1e-9))
            assert _largest_point_gap_deg(pts) <= cfg.max_gap_deg + 1.5
            err = np.array([room.wall_distance(x, y) for x, y in pts])
            good_share.append(float(np.mean(err < 0.01)) if len(pts) else 0.0)
        return good_share

    try:
        sensor.start()
        end = time.monotonic() + 3.0
        while sensor.scans_completed < 2 and time.monotonic() < end:
            time.sleep(0.01)
        assert sensor.scans_completed >= 2
        corrupted = _collect(sensor, FLOOD_S)  # corruption alone
        assert len(corrupted) >= 0.3 * FLOOD_S * 10, len(corrupted)  # fake: 10 rotations/s
        assert np.median(check(corrupted)) > 0.5  # most points are still true walls
        incomplete0 = sensor.scans_incomplete
        thread = threading.Thread(target=bursts, daemon=True)
        thread.start()
        flooded = _collect(sensor, FLOOD_S)
        stop.set()
        thread.join(timeout=2)
        check(flooded)  # whatever got through is a whole rotation
        dropped = sensor.scans_incomplete - incomplete0
        assert dropped > 0
        assert sensor.parser.bytes_skipped > 1000
        after = _collect(sensor, 1.0)
        assert len(after) >= 2, len(after)
        check(after)
        print(
            f"\n[measured] RPLIDAR: {len(corrupted)} scans in {FLOOD_S:.0f} s with 15 % "
            f"corruption; under the garbage flood {len(flooded)} whole scans published and "
            f"{dropped} partial rotations dropped; {len(after)} in the second after; "
            f"parser skipped {sensor.parser.bytes_skipped} bytes"
        )
    finally:
        stop.set()
        sensor.close()
        fake.close()


# ------------------------------------------------------------------ ODrive on a virtual CAN bus


def test_odrive_driver_survives_a_frame_flood_and_never_moves(odrive_bus) -> None:
    channel, fake = odrive_bus()
    assert fake is not None
    cfg = odrive_fast_cfg(channel)
    board = OdriveMotorBoard(cfg)
    hostile = can.Bus(interface="virtual", channel=channel)
    ours = {cfg.left_node, cfg.right_node}
    rng = random.Random(11)
    nan8 = struct.pack("<ff", math.nan, 0.0)
    inf8 = struct.pack("<ff", 0.0, math.inf)
    try:
        board.start()
        board.command(0.0, 0.0)
        odo0 = board.odometry()
        sent = targeted = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < FLOOD_S:
            # random standard frames for other nodes (another device on the bus) ...
            node = rng.choice([n for n in range(0x40) if n not in ours])
            cmd = rng.randrange(0x20)
            data = rng.randbytes(rng.randrange(9))
            hostile.send(
                can.Message(
                    arbitration_id=op.arbitration_id(node, cmd), data=data, is_extended_id=False
                )
            )
            # ... extended, remote and error frames anywhere ...
            if sent % 3 == 0:
                hostile.send(
                    can.Message(
                        arbitration_id=rng.randrange(1 << 29),
                        data=rng.randbytes(8),
                        is_extended_id=True,
                    )
                )
                hostile.send(
                    can.Message(
                        arbitration_id=op.arbitration_id(0, 1),
                        is_remote_frame=True,
                        is_extended_id=False,
                    )
                )
                hostile.send(
                    can.Message(is_error_frame=True, arbitration_id=0, is_extended_id=False)
                )
            # ... and malformed frames for OUR nodes: short heartbeats/estimates/vbus,
            # non-finite estimates
            n = rng.choice(sorted(ours))
            bad = rng.choice(
                [
                    (op.Cmd.HEARTBEAT, rng.randbytes(rng.randrange(5))),
                    (op.Cmd.GET_ENCODER_ESTIMATES, rng.randbytes(rng.randrange(8))),
                    (op.Cmd.GET_ENCODER_ESTIMATES, nan8),
                    (op.Cmd.GET_ENCODER_ESTIMATES, inf8),
                    (op.Cmd.GET_VBUS_VOLTAGE, rng.randbytes(rng.randrange(4))),
                ]
            )
            hostile.send(
                can.Message(
                    arbitration_id=op.arbitration_id(n, bad[0]), data=bad[1], is_extended_id=False
                )
            )
            sent += 1
            targeted += 1
            if sent % 100 == 0:
                board.command(0.0, 0.0)
                time.sleep(0.001)
        elapsed = time.monotonic() - t0
        time.sleep(0.1)
        st_ = board.status()
        odo = board.odometry()
        print(
            f"\n[measured] ODrive: {sent * 2 + sent // 3 * 3} frames in {elapsed:.1f} s, "
            f"{targeted} malformed for our nodes; driver dropped {board.frames_dropped}"
        )
        assert st_.connected and not board.latched, st_
        assert board.frames_dropped >= 0.5 * targeted, (board.frames_dropped, targeted)
        # valid estimates from the fake still arrive: odometry stays finite at rest
        assert odo is not None and (odo0 is None or odo.stamp > odo0.stamp)
        assert all(math.isfinite(v) for v in (odo.x, odo.y, odo.theta, odo.u, odo.omega))
        assert abs(odo.x) < 1e-6 and abs(odo.y) < 1e-6 and abs(odo.theta) < 1e-6, odo
    finally:
        board.close()
        hostile.shutdown()
    vels = [op.decode_set_input_vel(f.data)[0] for f in fake.frames_for(cmd=op.Cmd.SET_INPUT_VEL)]
    assert vels and set(vels) == {0.0}, sorted(set(vels))[:5]
