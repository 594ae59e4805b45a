"""Which driver class a robot YAML's ``drivers.<section>.type`` names.

Why here and not in the agent: the table is a fact about the drivers (which
ones exist, what each is for), so it lives with them; each driver class names
its own config dataclass (``config_type``), so the table needs only the class.

Entries are ``"module:Class"`` strings, imported on first use, so a robot
without a CAN bus never imports python-can, nor a simulated one OpenCV. A
driver whose module cannot be imported raises ``ImportError`` from
:func:`driver_class` (the agent skips validating it and refuses to start it).
"""

from __future__ import annotations

import importlib
from typing import Any

from drivers.base import Driver

REGISTRY: dict[str, dict[str, str]] = {
    "motor": {
        "arcos": "drivers.arcos.driver:ArcosMotorBoard",
        "odrive": "drivers.odrive.driver:OdriveMotorBoard",
        "sim": "drivers.sim.driver:SimMotorBoard",
        "ros2_twist": "drivers.ros2.driver:Ros2TwistMotor",
    },
    "lidar": {
        "rplidar": "drivers.rplidar.driver:RplidarSensor",
        "ldlidar": "drivers.ldlidar.driver:LdlidarSensor",
        "sim": "drivers.sim.driver:SimLidar",
        "ros2_scan": "drivers.ros2.driver:Ros2ScanSensor",
    },
    "camera": {
        "ball": "drivers.camera.driver:BallCamera",
        "sim": "drivers.sim.driver:SimCamera",
        "ros2_image": "drivers.ros2.image:Ros2ImageCamera",
    },
    "pose": {
        "sim": "drivers.sim.driver:SimPose",
    },
}
"""section -> YAML ``type`` -> ``"module:Class"`` of the driver."""

SIM_TYPE = "sim"
"""The ``type`` of the drivers that are views of the sim bridge's connection:
built from a :class:`~drivers.sim.driver.SimConnection`, not from their config."""


def sections() -> list[str]:
    """The driver sections a robot YAML may have."""
    return list(REGISTRY)


def types(section: str) -> list[str]:
    """The ``type`` values known for ``section`` (KeyError for an unknown section)."""
    return list(REGISTRY[section])


def module_of(section: str, kind: str) -> str:
    """The module that holds the driver (KeyError if unknown)."""
    return REGISTRY[section][kind].partition(":")[0]


def driver_class(section: str, kind: str) -> type[Driver]:
    """The driver class for ``drivers.<section>.type = kind``.

    KeyError for an unknown section or type; ImportError when its module (or
    a library it needs) is not installed.
    """
    module, _, name = REGISTRY[section][kind].partition(":")
    cls = getattr(importlib.import_module(module), name)
    if not (isinstance(cls, type) and issubclass(cls, Driver)):  # a typo in the table
        raise TypeError(f"{module}:{name} is not a Driver")
    return cls


def config_class(section: str, kind: str) -> type[Any]:
    """The config dataclass the driver names (its ``config_type``)."""
    cls = driver_class(section, kind)
    if cls.config_type is None:
        raise TypeError(f"{cls.__name__} names no config_type")
    return cls.config_type
