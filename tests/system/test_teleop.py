"""platoon-teleop in a pseudo-terminal, heard over a real Zenoh session."""

from __future__ import annotations

import json
import os
import pty
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml
import zenoh

from agent.link.teleop import apply_key
from agent.link.wire import decode_teleop
from sim_bridge.paths import CONFIGS
from tests.support import free_port, wait_until

REPO = Path(__file__).resolve().parents[2]


def test_keys_stay_inside_the_input_set() -> None:
    u = w = 0.0
    for _ in range(50):
        u, w, _ = apply_key("w", u, w, 0.05, 0.1, 0.5, 0.56)
    assert u == 0.5 and w == 0.0
    for _ in range(10):
        u, w, _ = apply_key("a", u, w, 0.05, 0.1, 0.5, 0.56)
    assert abs(u) / 0.5 + abs(w) / 0.56 <= 1 + 1e-12
    assert apply_key(" ", u, w, 0.05, 0.1, 0.5, 0.56)[:2] == (0.0, 0.0)
    assert apply_key("q", u, w, 0.05, 0.1, 0.5, 0.56) == (0.0, 0.0, True)


def test_teleop_publishes_keys_and_zero_on_quit(tmp_path) -> None:
    port = free_port()
    cfg = yaml.safe_load((CONFIGS / "study_a.yaml").read_text())
    cfg["robot"].update(id="leader", role="leader", predecessor=None, follower="f1", fleet="t")
    cfg["link"] = {"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"]}
    p = tmp_path / "leader.yaml"
    p.write_text(yaml.safe_dump(cfg))
    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps("peer"))
    zc.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    zc.insert_json5("scouting/multicast/enabled", "false")
    got: list = []
    lock = threading.Lock()
    session = zenoh.open(zc)
    try:

        def cb(sample: zenoh.Sample) -> None:
            msg = decode_teleop(sample.payload.to_bytes())
            with lock:
                got.append(msg)

        sub = session.declare_subscriber("platoon/t/leader/teleop", cb)
        master, slave = pty.openpty()
        proc = subprocess.Popen(
            [sys.executable, "-m", "agent.link.teleop", "--config", str(p)],
            stdin=slave,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            cwd=REPO,
        )
        os.close(slave)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            with lock:
                if got:
                    break
            time.sleep(0.05)
        os.write(master, b"www")

        def driving() -> bool:
            with lock:
                return any(m is not None and abs(m.u - 0.15) < 1e-9 for m in got)

        wait_until(driving, timeout=10.0)
        os.write(master, b"q")
        assert proc.wait(timeout=20) == 0

        def stopped() -> bool:  # the final zero (BLOCK) arrives, and is the last
            with lock:
                return got[-1] is not None and (got[-1].u, got[-1].omega) == (0.0, 0.0)

        wait_until(stopped, timeout=5.0)
        with lock:
            seqs = [m.seq for m in got if m is not None]
        assert seqs == sorted(seqs)
        os.close(master)
        sub.undeclare()
    finally:
        session.close()
