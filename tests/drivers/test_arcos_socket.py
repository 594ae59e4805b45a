"""ARCOS over TCP (issue 14): ``drivers.motor.port: socket://host:port`` reaches a
robot behind a serial-to-network adapter or MobileSim. The fake robot stays on its
pty; a relay in the test plays the adapter (TCP on one side, the pty on the other)."""

from __future__ import annotations

import select
import socket
import threading
from collections.abc import Iterator

import pytest
import serial

from drivers.arcos import protocol as ap
from drivers.arcos.driver import ArcosMotorBoard
from tests.fakes.fake_arcos import FakeArcos
from tests.fakes.fast_configs import arcos_fast_cfg


@pytest.fixture
def tcp_robot() -> Iterator[tuple[FakeArcos, int]]:
    """A fake robot reachable at 127.0.0.1:<port> through a byte relay."""
    with FakeArcos() as fake:
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        srv.settimeout(5.0)
        stop = threading.Event()

        def relay() -> None:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            tty = serial.Serial(fake.path, 9600, timeout=0)  # raw mode, as an adapter's UART
            try:
                while not stop.is_set():
                    ready, _, _ = select.select([conn, tty.fileno()], [], [], 0.05)
                    if conn in ready:
                        data = conn.recv(4096)
                        if not data:
                            return
                        tty.write(data)
                    if tty.fileno() in ready:
                        data = tty.read(4096)
                        if data:
                            conn.sendall(data)
            except OSError:
                return
            finally:
                conn.close()
                tty.close()

        th = threading.Thread(target=relay, daemon=True)
        th.start()
        try:
            yield fake, srv.getsockname()[1]
        finally:
            stop.set()
            srv.close()
            th.join(timeout=5.0)


def test_socket_url_connects_and_drives(tcp_robot: tuple[FakeArcos, int]) -> None:
    fake, port = tcp_robot
    cfg = arcos_fast_cfg(f"socket://127.0.0.1:{port}")
    cfg.validate()
    board = ArcosMotorBoard(cfg)
    board.start()
    try:
        assert board.wait_connected(5.0), board.status()
        board.command(0.1, 0.0)
        assert fake.wait_for(lambda: bool(fake.frames(ap.Cmd.VEL)), timeout=3.0)
    finally:
        board.close()
