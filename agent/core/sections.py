"""From a robot config's ``drivers`` / ``link`` / ``telemetry`` sections to objects.

Which driver a section's ``type`` names, and its config dataclass, is the
drivers' own table (:mod:`drivers.registry`, each driver's ``config_type``);
it is imported lazily so a robot without a CAN bus never imports python-can.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from agent.core.schema import ConfigError, load_dataclass
from drivers import registry
from drivers.base import DriverConfigError
from drivers.extras import extra_hint


def _load_class(module: str, name: str) -> Any:
    return getattr(importlib.import_module(module), name)


def load_driver_config(section: str, data: dict[str, Any], path: str) -> Any:
    """Validate one driver section; returns the driver's config dataclass."""
    if section not in registry.REGISTRY:
        known = ", ".join(registry.sections())
        raise ConfigError(path, data, f"unknown driver section (known: {known})")
    if not isinstance(data, dict):
        raise ConfigError(path, data, "must be a mapping with a 'type' key")
    kind = data.get("type")
    types = registry.types(section)
    if kind not in types:
        raise ConfigError(f"{path}.type", kind, f"must be one of {', '.join(types)}")
    cls = registry.config_class(section, kind)
    body = {k: v for k, v in data.items() if k != "type"}
    try:
        return load_dataclass(cls, body, path)
    except DriverConfigError as exc:  # raised outside validate() (load_dataclass locates those)
        top = exc.field.split(".")[0].split("[")[0]
        raise ConfigError(f"{path}.{exc.field}", body.get(top), exc.reason) from None


_SECTIONS = {
    "link": ("agent.link.link", "LinkConfig"),
    "telemetry": ("agent.telemetry.config", "TelemetryConfig"),
    "recorder": ("agent.replay.config", "RecorderConfig"),
    "sim_faults": ("drivers.sim.faults", "SimFaultsConfig"),
}
"""Top-level sections with a schema of their own: section -> (module, class)."""


def validate_sections(cfg: Any) -> None:
    """Validate drivers/link/telemetry sections that have a known schema."""
    for section, data in cfg.drivers.items():
        module_known = (
            section in registry.REGISTRY
            and isinstance(data, dict)
            and data.get("type") in registry.REGISTRY[section]
        )
        if module_known:
            try:
                registry.driver_class(section, data["type"])
            except ImportError as exc:
                hint = extra_hint(exc)  # its library is an extra that is not installed
                if hint is None:
                    raise
                raise ConfigError(f"drivers.{section}.type", data["type"], hint) from None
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
        except DriverConfigError as exc:  # raised outside validate() (load_dataclass locates those)
            top = exc.field.split(".")[0].split("[")[0]
            raise ConfigError(f"{section}.{exc.field}", data.get(top), exc.reason) from None


def build_section(cfg: Any, section: str) -> Any:
    """Instantiate the config dataclass of a section (``link``/``telemetry``/``sim_faults``)."""
    mod, cls_name = _SECTIONS[section]
    return load_dataclass(_load_class(mod, cls_name), getattr(cfg, section), section)


def driver_class(section: str, kind: str) -> Any:
    return registry.driver_class(section, kind)


def is_dataclass_instance(obj: Any) -> bool:
    return dataclasses.is_dataclass(obj) and not isinstance(obj, type)
