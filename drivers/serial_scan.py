"""What the two LiDAR drivers (RPLIDAR, LDRobot) share at run time: the serial
port's I/O thread (wait and reopen while the port is lost, read, drop the port on
a read error), publishing a full rotation as a :class:`~drivers.base.Scan` (or
counting it incomplete when a gap is too wide), the scan counters and ``latest()``.

A subclass opens the port in :meth:`_open` and starts the thread with
:meth:`_start_io`; its :meth:`_run` calls :meth:`_io_loop` with what to do with
the bytes read and how to reopen a lost port."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import ClassVar, Generic, Protocol, TypeVar

import numpy as np
import serial

from drivers.base import Clock, Rays, Scan, Sensor
from drivers.rplidar.protocol import ScanNode, largest_gap_deg


class SerialScanConfig(Protocol):
    """The config fields the shared I/O thread reads."""

    port: str
    reopen_period_s: float
    max_gap_deg: float

    def validate(self) -> None: ...


C = TypeVar("C", bound=SerialScanConfig)


class SerialScanSensor(Sensor[Scan], Generic[C]):
    """A rotating range sensor on a serial port; see the module docstring.

    Subclasses set ``_log`` (their module's logger, so records keep its name) and
    ``_close_fail_log`` (the debug message when closing a dropped port fails), and
    implement :meth:`_who` (the device and port, as the logs name them),
    :meth:`_points` and :meth:`_run`.
    """

    _log: ClassVar[logging.Logger]
    _close_fail_log: ClassVar[str]

    def __init__(self, cfg: C, clock: Clock) -> None:
        cfg.validate()
        self.cfg = cfg
        self._clock = clock
        self._ser: serial.Serial | None = None
        self._lock = threading.Lock()
        self._latest: Scan | None = None
        self._thread: threading.Thread | None = None
        self._stop_evt = threading.Event()
        self.scans_completed = 0
        self.scans_incomplete = 0
        self.restarts = 0
        self.error: str = ""

    # ---------------------------------------------------------------- subclass parts
    def _who(self) -> str:
        raise NotImplementedError

    def _points(self, rotation: list[ScanNode]) -> np.ndarray:
        raise NotImplementedError

    def _rays(self, rotation: list[ScanNode]) -> Rays | None:
        """The raw sweep for observers (default: none)."""
        return None

    def _run(self) -> None:
        raise NotImplementedError

    def _port_dropped(self) -> None:
        """Called by :meth:`_drop_port` once the port is forgotten, before it is closed."""

    def _shutdown_device(self) -> None:
        """Release the device once the I/O thread has stopped (default: close the port)."""
        self._drop_port()

    # ---------------------------------------------------------------- I/O thread
    def _start_io(self, name: str) -> None:
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _io_loop(
        self, on_data: Callable[[bytes, float, float], float], reopen: Callable[[], None]
    ) -> None:
        """Until stopped: read and hand the bytes to ``on_data(data, now, last)``, which
        returns the new ``last`` (the time of the last useful data); while the port is
        lost, wait ``reopen_period_s`` and call ``reopen()`` (``last`` restarts then)."""
        last = time.monotonic()
        while not self._stop_evt.is_set():
            ser = self._ser
            if ser is None:
                if self._stop_evt.wait(self.cfg.reopen_period_s):
                    return
                reopen()
                last = time.monotonic()
                continue
            data = self._read(ser)
            if data is not None:
                last = on_data(data, time.monotonic(), last)

    def _read(self, ser: serial.Serial) -> bytes | None:
        """What the port has (at least one byte, or a timeout's nothing); None when
        the read failed: then the port is dropped (unless stopping) and ``error`` set."""
        try:
            data: bytes = ser.read(max(1, ser.in_waiting))
        except (serial.SerialException, OSError) as e:
            if not self._stop_evt.is_set():
                self.error = f"read failed: {e}"
                self._log.error("%s: %s; will reopen", self._who(), self.error)
                self._drop_port()
            return None
        return data

    def _publish(self, rotation: list[ScanNode]) -> None:
        """A full rotation as the latest scan, or counted incomplete (a gap too wide)."""
        if largest_gap_deg(rotation) > self.cfg.max_gap_deg:
            with self._lock:  # read with the scan by latest_counted()
                self.scans_incomplete += 1
            return
        # Stamped as the rotation completes; its first node is ~1/rate older.
        scan = Scan(self._clock(), self._points(rotation), self._rays(rotation))
        with self._lock:
            self._latest = scan
            self.scans_completed += 1

    def _drop_port(self) -> None:
        ser, self._ser = self._ser, None
        self._port_dropped()
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError) as e:
                self._log.debug(self._close_fail_log, e)

    # ---------------------------------------------------------------- interface
    def latest(self) -> Scan | None:
        with self._lock:
            return self._latest

    def latest_counted(self) -> tuple[Scan | None, int, int]:
        """The newest scan with ``scans_completed`` and ``scans_incomplete`` as of
        it, read together: the rotations between two such reads are counted
        exactly, however rarely the caller polls (``drivers.rplidar.probe``)."""
        with self._lock:
            return self._latest, self.scans_completed, self.scans_incomplete

    def _shutdown(self) -> None:
        self._stop_evt.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._shutdown_device()
