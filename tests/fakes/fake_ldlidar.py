"""A fake LDRobot LD06 / LD19 / STL-27L on a pseudo-terminal, speaking the real packets.

It streams from the moment it exists (the real device has no commands): 47-byte
packets of 12 points each, ``sample_hz`` points per second at ``rotation_hz``,
ranges ray-cast to the walls of a :class:`~tests.fakes.fake_rplidar.RectRoom`,
angles growing clockwise. Test controls: ``corrupt_rate`` (a random byte
inserted into that fraction of packets), :meth:`inject_garbage`, ``flip_rate``
(one bit flipped inside that fraction of packets, so the CRC must catch it),
``mute`` (the stream stops: a cut data wire) and :meth:`unplug` (the pty's
master closes: reads fail, as for a pulled USB adapter).
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import select
import threading
import time

from drivers.ldlidar import protocol as proto
from tests.fakes.fake_rplidar import RectRoom, open_raw_pty


class FakeLdlidar:
    def __init__(
        self,
        room: RectRoom,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        rotation_hz: float = 10.0,
        sample_hz: float = 4500.0,
        device_max_range_m: float = 12.0,
        corrupt_rate: float = 0.0,
        flip_rate: float = 0.0,
        seed: int = 1,
    ) -> None:
        self.room = room
        self.pose = pose
        self.rotation_hz = rotation_hz
        self.sample_hz = sample_hz
        self.device_max_range_m = device_max_range_m
        self.corrupt_rate = corrupt_rate
        self.flip_rate = flip_rate
        self.mute = False
        self._rng = random.Random(seed)
        self.packets_sent = 0
        self.corrupted_packets = 0
        self._index = 0  # next point of the endless sweep
        self._pending = bytearray()
        self._master, self._slave, self.port = open_raw_pty()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="fake-ldlidar", daemon=True)
        self._thread.start()

    @property
    def points_per_rotation(self) -> float:
        return self.sample_hz / self.rotation_hz

    def true_point(self, index: int) -> tuple[float, float]:
        """(clockwise angle deg, distance mm) of point ``index`` of the sweep."""
        step = 360.0 / self.points_per_rotation
        angle_cw = ((index + 0.5) * step) % 360.0
        x, y, yaw = self.pose
        rng = self.room.range_from(x, y, yaw - math.radians(angle_cw))
        return angle_cw, (rng * 1000.0 if rng <= self.device_max_range_m else 0.0)

    def packet(self) -> bytes:
        pts = [self.true_point(self._index + i) for i in range(proto.POINTS_PER_PACKET)]
        self._index += proto.POINTS_PER_PACKET
        dists = [round(d) for _, d in pts]
        inten = [200 if d > 0 else 0 for d in dists]
        speed = round(self.rotation_hz * 360.0)
        stamp = int(time.monotonic() * 1000) % 30000
        return proto.encode_packet(speed, pts[0][0], pts[-1][0], dists, inten, stamp)

    def inject_garbage(self, data: bytes) -> None:
        with self._lock:
            self._pending += data

    def unplug(self) -> None:
        self.close()

    def _run(self) -> None:
        credit = 0.0
        last = time.monotonic()
        while not self._stop.is_set():
            try:
                select.select([self._master], [], [], 0.005)
                with contextlib.suppress(BlockingIOError):
                    os.read(self._master, 4096)  # the host never talks; drain anyway
            except (OSError, ValueError):
                return
            now = time.monotonic()
            credit += (now - last) * self.sample_hz / proto.POINTS_PER_PACKET
            last = now
            out = bytearray()
            with self._lock:
                out += self._pending
                self._pending.clear()
                if self.mute:
                    credit = 0.0
                n = int(credit)
                credit -= n
                for _ in range(n):
                    pkt = bytearray(self.packet())
                    self.packets_sent += 1
                    if self.corrupt_rate and self._rng.random() < self.corrupt_rate:
                        pkt.insert(self._rng.randrange(len(pkt) + 1), self._rng.randrange(256))
                        self.corrupted_packets += 1
                    elif self.flip_rate and self._rng.random() < self.flip_rate:
                        pos = self._rng.randrange(2, len(pkt))
                        pkt[pos] ^= 1 << self._rng.randrange(8)
                        self.corrupted_packets += 1
                    out += pkt
            if out:
                with contextlib.suppress(OSError):
                    os.write(self._master, bytes(out))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._closed:
            return
        self._closed = True
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
