"""The sim bridge in-process: its subscriptions drop what they cannot decode."""

from __future__ import annotations

import json
import time

import zenoh

from sim_bridge.backends.bridge import Bridge, bridge_zenoh_config
from sim_bridge.paths import SCENARIOS
from sim_bridge.scenario import load_scenario
from tests.support import free_port, wait_until


def peer(port: int) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("peer"))
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def test_malformed_commands_and_q_are_counted_and_dropped() -> None:
    ls = load_scenario(SCENARIOS / "short.yaml")
    port = free_port()
    router = zenoh.open(bridge_zenoh_config(f"tcp/127.0.0.1:{port}"))
    other = peer(port)
    bridge = None
    try:
        bridge = Bridge(ls, router)
        # routed: each key has the bridge's subscriber (not a fixed sleep); BLOCK,
        # so no junk is dropped on the way and every one must be counted
        pubs = {}
        for key in ("sim/sim/leader/cmd_vel", "platoon/sim/f1/q", "sim/sim/nobody/cmd_vel"):
            pubs[key] = other.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )
            wait_until(lambda p=pubs[key]: p.matching_status.matching, 5.0)
        junk = [b"", b"\x00", b"\xff" * 64, b"\x01" + b"\x00" * 3]
        for payload in junk:
            pubs["sim/sim/leader/cmd_vel"].put(payload)
            pubs["platoon/sim/f1/q"].put(payload)
        pubs["sim/sim/nobody/cmd_vel"].put(b"\x01" * 33)
        for pub in pubs.values():
            pub.undeclare()
        deadline = time.monotonic() + 5
        while bridge.malformed < len(junk) + 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert bridge.malformed >= len(junk) + 1
        assert bridge._cmd == {}  # nothing latched as a command
        assert float(bridge.q_latest[0]) == 0.0  # nor as a q
    finally:
        if bridge is not None:
            bridge.close()
        other.close()
        router.close()
