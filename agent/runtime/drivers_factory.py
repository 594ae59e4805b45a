"""From a robot config's ``drivers`` / ``link`` / ``telemetry`` sections to objects.

Each driver module defines a plain config dataclass; this registry maps the
``type`` key of a section to (module, config class, driver class), imported
lazily so a robot without a CAN bus never imports python-can.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from agent.core.schema import ConfigError, load_dataclass

# section -> type -> (module, config class name, driver class name)
REGISTRY: dict[str, dict[str, tuple[str, str, str]]] = {
    "motor": {
        "arcos": ("drivers.arcos.driver", "ArcosConfig", "ArcosMotorBoard"),
        "odrive": ("drivers.odrive.driver", "OdriveConfig", "OdriveMotorBoard"),
        "sim": ("drivers.sim.driver", "SimDriverConfig", "SimMotorBoard"),
    },
    "lidar": {
        "rplidar": ("drivers.rplidar.driver", "RplidarConfig", "RplidarSensor"),
        "sim": ("drivers.sim.driver", "SimDriverConfig", "SimLidar"),
    },
    "camera": {
        "ball": ("drivers.camera.driver", "BallCameraConfig", "BallCamera"),
        "sim": ("drivers.sim.driver", "SimDriverConfig", "SimCamera"),
    },
    "pose": {
        "sim": ("drivers.sim.driver", "SimDriverConfig", "SimPose"),
    },
}


def _load_class(module: str, name: str) -> Any:
    return getattr(importlib.import_module(module), name)


def load_driver_config(section: str, data: dict[str, Any], path: str) -> Any:
    """Validate one driver section; returns the driver's config dataclass."""
    if section not in REGISTRY:
        raise ConfigError(path, data, f"unknown driver section (known: {', '.join(REGISTRY)})")
    if not isinstance(data, dict):
        raise ConfigError(path, data, "must be a mapping with a 'type' key")
    kind = data.get("type")
    types = REGISTRY[section]
    if kind not in types:
        raise ConfigError(f"{path}.type", kind, f"must be one of {', '.join(types)}")
    module, cfg_name, _ = types[kind]
    cls = _load_class(module, cfg_name)
    body = {k: v for k, v in data.items() if k != "type"}
    try:
        return load_dataclass(cls, body, path)
    except ValueError as exc:  # a driver's validate() raises "field: reason"
        if isinstance(exc, ConfigError):
            raise
        msg = str(exc)
        fld, _, reason = msg.partition(": ")
        sub = f"{path}.{fld}" if reason else path
        raise ConfigError(sub, body.get(fld) if reason else body, reason or msg) from None


_SECTIONS = {
    "link": ("agent.link.link", "LinkConfig"),
    "telemetry": ("agent.telemetry.config", "TelemetryConfig"),
    "sim_faults": ("drivers.sim.faults", "SimFaultsConfig"),
}
"""Top-level sections with a schema of their own: section -> (module, class)."""


def validate_sections(cfg: Any) -> None:
    """Validate drivers/link/telemetry sections that have a known schema."""
    for section, data in cfg.drivers.items():
        module_known = (
            section in REGISTRY
            and isinstance(data, dict)
            and data.get("type") in (REGISTRY.get(section, {}))
        )
        if module_known:
            mod, _, _ = REGISTRY[section][data["type"]]
            try:
                importlib.import_module(mod)
            except ImportError:
                continue  # driver not installed in this build; the agent will refuse to start it
        load_driver_config(section, data, f"drivers.{section}")
    if cfg.sim_faults:
        hardware = [f"drivers.{k}" for k, v in cfg.drivers.items() if v.get("type") != "sim"]
        if hardware or not cfg.drivers:
            where = ", ".join(hardware) or "no drivers"
            raise ConfigError(
                "sim_faults", cfg.sim_faults, f"fault injection needs sim drivers ({where})"
            )
    for section, (mod, cls_name) in _SECTIONS.items():
        try:
            cls = _load_class(mod, cls_name)
        except (ImportError, AttributeError):
            continue
        data = getattr(cfg, section)
        try:
            load_dataclass(cls, data, section)
        except ValueError as exc:
            if isinstance(exc, ConfigError):
                raise
            fld, _, reason = str(exc).partition(": ")
            raise ConfigError(f"{section}.{fld}", data.get(fld), reason or str(exc)) from None


def build_section(cfg: Any, section: str) -> Any:
    """Instantiate the config dataclass of a section (``link``/``telemetry``/``sim_faults``)."""
    mod, cls_name = _SECTIONS[section]
    return load_dataclass(_load_class(mod, cls_name), getattr(cfg, section), section)


def driver_class(section: str, kind: str) -> Any:
    module, _, cls_name = REGISTRY[section][kind]
    return _load_class(module, cls_name)


def is_dataclass_instance(obj: Any) -> bool:
    return dataclasses.is_dataclass(obj) and not isinstance(obj, type)
