"""The runtime's assembly in one process, on a loopback Zenoh session with sim
drivers and no bridge: what opens is closed in reverse, the motors are zeroed
first, a failure half-way through start-up closes what was opened, and close()
is one idempotent call."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from agent.runtime.runtime import AgentRuntime
from drivers.sim import driver as sim_driver
from tests.support import SIM_PEER_YAML, sim_peer_config

FOLLOWER_YAML = (
    """
robot: {id: f1, fleet: asm, role: follower, predecessor: leader, follower: f2}
loop: {rate_hz: 50.0, lockstep: false}
"""
    + SIM_PEER_YAML
    + """\
recorder: {enabled: false}
"""
)


def _cfg() -> object:
    return sim_peer_config(FOLLOWER_YAML)


@pytest.fixture
def calls(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Record every stop/close of the sim devices and the sim connection, in order."""
    seen: list[str] = []
    for cls_name, methods in (
        ("SimMotorBoard", ("stop", "close")),
        ("SimLidar", ("close",)),
        ("SimCamera", ("close",)),
        ("SimConnection", ("close",)),
    ):
        cls = getattr(sim_driver, cls_name)
        for m in methods:
            orig = getattr(cls, m)

            def wrapped(self: object, _orig=orig, _name=f"{cls_name}.{m}") -> None:
                seen.append(_name)
                _orig(self)

            monkeypatch.setattr(cls, m, wrapped)
    return seen


def test_runs_zero_without_sense_and_closes_in_reverse(tmp_path: Path, calls: list[str]) -> None:
    stats = tmp_path / "f1.json"
    stop = threading.Event()
    rt = AgentRuntime(_cfg(), str(stats), stop)  # type: ignore[arg-type]
    th = threading.Thread(target=rt.run)
    th.start()
    time.sleep(0.5)
    stop.set()
    th.join(5)
    assert not th.is_alive()
    rt.close()
    # motors zeroed before anything closes; drivers before the connection they use
    assert calls[0] == "SimMotorBoard.stop"
    closes = [c for c in calls if c.endswith(".close")]
    assert closes == [
        "SimMotorBoard.close",
        "SimCamera.close",
        "SimLidar.close",
        "SimConnection.close",
    ]
    assert rt.link.closed
    n = len(calls)
    rt.close()  # idempotent
    assert len(calls) == n
    s = json.loads(stats.read_text())
    assert s["ticks"] >= 5 and s["lockstep_misses"] == 0 and s["q_faults"] is None
    # no sense message ever came: every tick is zero (motor not connected, no scan)
    assert s["guard_zeroed"]["stale:motor"] == s["ticks"]
    assert any("lost predecessor" in e for e in s["events"])
    assert s["telemetry"] == {} and set(s["sense_counters"]) >= {"received", "accepted"}


def test_a_failed_start_closes_what_was_opened(
    monkeypatch: pytest.MonkeyPatch, calls: list[str]
) -> None:
    import agent.link.link as link_mod

    def broken(*_: object, **__: object) -> None:
        raise RuntimeError("link refused")

    monkeypatch.setattr(link_mod, "Link", broken)
    with pytest.raises(RuntimeError, match="link refused"):
        AgentRuntime(_cfg())  # type: ignore[arg-type]
    assert calls == [
        "SimMotorBoard.stop",  # the wheels first, then every device, then the connection
        "SimMotorBoard.close",
        "SimCamera.close",
        "SimLidar.close",
        "SimConnection.close",
    ]
