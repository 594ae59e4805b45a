"""drivers/registry.py: the YAML ``type`` -> driver class -> its ``config_type``."""

from __future__ import annotations

import dataclasses

import pytest

from agent.core import sections
from agent.core.schema import ConfigError
from drivers import registry
from drivers.base import Driver, MotorBoard, Sensor
from drivers.sim.driver import SimDriverConfig


def test_every_entry_is_a_driver_that_names_a_config_dataclass() -> None:
    for section in registry.sections():
        for kind in registry.types(section):
            cls = registry.driver_class(section, kind)
            assert issubclass(cls, Driver)
            assert issubclass(cls, MotorBoard if section == "motor" else Sensor)
            cfg_cls = registry.config_class(section, kind)
            assert dataclasses.is_dataclass(cfg_cls) and cfg_cls is cls.config_type
            if kind == registry.SIM_TYPE:
                assert cfg_cls is SimDriverConfig


def test_known_types() -> None:
    assert registry.types("motor") == ["arcos", "odrive", "sim", "ros2_twist"]
    assert registry.types("lidar") == ["rplidar", "ldlidar", "sim", "ros2_scan"]
    assert registry.types("camera") == ["ball", "sim", "ros2_image"]
    assert registry.types("pose") == ["sim"]
    assert registry.module_of("motor", "odrive") == "drivers.odrive.driver"
    with pytest.raises(KeyError):
        registry.driver_class("motor", "roomba")


def test_the_agent_keeps_no_table_of_its_own() -> None:
    assert not hasattr(sections, "REGISTRY")
    assert sections.driver_class("lidar", "rplidar") is registry.driver_class("lidar", "rplidar")


def test_load_driver_config_builds_the_named_config_class() -> None:
    cfg = sections.load_driver_config(
        "motor", {"type": "odrive", "channel": "can1"}, "drivers.motor"
    )
    assert type(cfg) is registry.config_class("motor", "odrive") and cfg.channel == "can1"


@pytest.mark.parametrize(
    ("section", "data", "path", "value"),
    [
        ("motor", {"type": "arcos", "port": ""}, "drivers.motor.port", ""),
        ("motor", {"type": "odrive", "left_node": 64}, "drivers.motor.left_node", 64),
        ("lidar", {"type": "rplidar", "max_gap_deg": 0.0}, "drivers.lidar.max_gap_deg", 0.0),
        (
            "camera",
            {"type": "ball", "detector": {"min_radius_px": 0}},
            "drivers.camera.detector.min_radius_px",
            0,
        ),
        ("camera", {"type": "sim", "prefix": "a b"}, "drivers.camera.prefix", "a b"),
    ],
)
def test_a_driver_config_error_is_located_by_its_field(section, data, path, value) -> None:
    """Drivers raise DriverConfigError(field, reason); the agent reports the full
    path and the offending value from the attributes (nothing parsed back)."""
    with pytest.raises(ConfigError) as info:
        sections.load_driver_config(section, data, f"drivers.{section}")
    assert info.value.path == path
    assert info.value.value == value
    field = path.rsplit(".", 1)[-1]
    assert info.value.reason and not info.value.reason.startswith(field)  # not "field: ..."
