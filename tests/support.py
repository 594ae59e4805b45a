"""Small helpers shared by the tests that talk over loopback."""

from __future__ import annotations

import time
from collections.abc import Callable

import yaml

from agent.core.config import RobotConfig, robot_config_from_dict
from sim_bridge.backends.multiproc import free_port

__all__ = ["SIM_PEER_YAML", "free_port", "sim_peer_config", "wait_until"]

SIM_PEER_YAML = """\
link: {mode: peer, listen: ["tcp/127.0.0.1:PORT"], connect: [], multicast_scouting: false}
drivers:
  motor: {type: sim, connected_timeout_s: 1.0}
  lidar: {type: sim}
  camera: {type: sim}
telemetry: {enabled: false}
"""
"""A robot config's link, drivers and telemetry for one agent in one process: a
loopback Zenoh peer listening on ``PORT``, sim drivers, no telemetry."""


def sim_peer_config(text: str) -> RobotConfig:
    """The robot config YAML ``text`` with ``PORT`` replaced by a free port."""
    return robot_config_from_dict(yaml.safe_load(text.replace("PORT", str(free_port()))))


def wait_until(pred: Callable[[], object], timeout: float = 5.0) -> float:
    """Poll ``pred`` until truthy; return the seconds it took, fail on timeout."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(0.002)
    return time.monotonic() - t0
