"""Load nested dataclasses from YAML mappings, strictly.

Why not a schema library: the rules we need are few (types, unknown keys are
errors, a path in every message, a ``validate()`` hook per section) and the
error text must be one precise line, so a hundred lines here beat a dependency.

Every error is a :class:`ConfigError` carrying the field path (``a.b[2].c``),
the offending value and the reason; the CLI prints it as one line.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from typing import Any, Literal, get_args, get_origin, get_type_hints

from drivers.base import DriverConfigError


class ConfigError(ValueError):
    """A configuration problem, located by file and field path."""

    def __init__(self, path: str, value: Any, reason: str, file: str = "") -> None:
        self.path = path
        self.value = value
        self.reason = reason
        self.file = file
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = f"{self.file}: " if self.file else ""
        field = self.path or "<root>"
        shown = repr(self.value)
        if len(shown) > 80:  # a 400-digit number or a long string: the line stays short
            shown = f"{shown[:60]}... ({len(shown)} characters)"
        reason = " ".join(self.reason.splitlines())  # a driver's multi-line message stays one line
        return f"{where}{field} = {shown}: {reason}"

    def in_file(self, file: str) -> ConfigError:
        return ConfigError(self.path, self.value, self.reason, file)


INT_LIMIT = 2**63
"""Integers of a config fit in 64 bits (a 400-digit one is a typo or an attack)."""


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _is_optional(tp: Any) -> tuple[bool, Any]:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return True, args[0]
    return False, tp


def convert(tp: Any, value: Any, path: str) -> Any:
    """Convert a YAML value to type ``tp`` or raise :class:`ConfigError`."""
    optional, inner = _is_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(path, value, "a value is required")
    tp = inner
    origin = get_origin(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return load_dataclass(tp, value, path)
    if origin is Literal:
        return _convert_literal(tp, value, path)
    if origin in (list, tuple):
        return _convert_sequence(tp, origin, value, path)
    if origin is dict:
        return _convert_mapping(tp, value, path)
    for scalar, check in _SCALARS:
        if tp is scalar:
            return check(value, path)
    if tp is Any:
        return value
    raise ConfigError(path, value, f"unsupported field type {tp!r}")  # pragma: no cover


def _convert_literal(tp: Any, value: Any, path: str) -> Any:
    choices = get_args(tp)
    if value not in choices:
        raise ConfigError(path, value, f"must be one of {', '.join(map(str, choices))}")
    return value


def _convert_sequence(tp: Any, origin: Any, value: Any, path: str) -> list[Any] | tuple[Any, ...]:
    """``list[T]``, ``tuple[T, ...]`` or a fixed-length ``tuple[A, B]``."""
    if not isinstance(value, list | tuple):
        raise ConfigError(path, value, "must be a list")
    args = get_args(tp)
    if origin is tuple and args and args[-1] is not Ellipsis:
        if len(value) != len(args):
            raise ConfigError(path, value, f"must have exactly {len(args)} items")
        return tuple(
            convert(a, v, _join(path, i)) for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    item = args[0] if args else Any
    out = [convert(item, v, _join(path, i)) for i, v in enumerate(value)]
    return tuple(out) if origin is tuple else out


def _convert_mapping(tp: Any, value: Any, path: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(path, value, "must be a mapping")
    _, vt = get_args(tp) or (str, Any)
    return {str(k): convert(vt, v, _join(path, str(k))) for k, v in value.items()}


def _convert_bool(value: Any, path: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(path, value, "must be true or false")
    return value


def _convert_int(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(path, value, "must be an integer")
    if not -INT_LIMIT <= value < INT_LIMIT:
        raise ConfigError(path, value, "must be an integer in [-2**63, 2**63)")
    return value


def _convert_float(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(path, value, "must be a number")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise ConfigError(path, value, "must be finite")
    return number


def _convert_str(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(path, value, "must be a string")
    return value


_SCALARS: tuple[tuple[type, Callable[[Any, str], Any]], ...] = (
    (bool, _convert_bool),
    (int, _convert_int),
    (float, _convert_float),
    (str, _convert_str),
)
"""The scalar field types and their checks (matched by identity, in this order)."""


def load_dataclass(cls: type, data: Any, path: str = "") -> Any:
    """Build ``cls`` from a mapping; unknown keys and wrong types are errors.

    After construction, a ``validate()`` method on the dataclass (if any) is
    called; it raises ``ConfigError`` with a path relative to this section,
    which is re-rooted here.
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, data, "must be a mapping")
    obj = cls(**_field_values(cls, data, path))
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ValueError as exc:
            located = _as_config_error(exc, data)
            sub = located.path
            full = f"{path}.{sub}" if path and sub and not sub.startswith("[") else f"{path}{sub}"
            raise ConfigError(full if sub else path, located.value, located.reason) from None
    return obj


def _field_values(cls: type, data: dict[Any, Any], path: str) -> dict[str, Any]:
    """The converted keyword arguments of ``cls`` from ``data``: no unknown key, none missing."""
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(_join(path, str(key)), data[key], f"unknown key (known: {known})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = convert(hints[name], data[name], _join(path, name))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(_join(path, name), None, "missing required field")
    return kwargs


def _as_config_error(exc: ValueError, data: dict[Any, Any]) -> ConfigError:
    """A section's ``validate()`` error as a ConfigError with a path relative to the section."""
    if isinstance(exc, DriverConfigError):
        # drivers/ cannot import us: its error names the field; locate it here.
        top = exc.field.split(".")[0].split("[")[0]
        return ConfigError(exc.field, data.get(top), exc.reason)
    if not isinstance(exc, ConfigError):
        # The world (sim_bridge) still says "field: reason"; locate it here.
        fld, _, reason = str(exc).partition(": ")
        value = data.get(fld.split(".")[0].split("[")[0]) if reason else data
        return ConfigError(fld if reason else "", value, reason or str(exc))
    return exc


def to_dict(obj: Any) -> Any:
    """Inverse of :func:`load_dataclass` (for dumping the effective config)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, list | tuple):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def require(cond: bool, path: str, value: Any, reason: str) -> None:
    """Raise ``ConfigError(path, value, reason)`` unless ``cond``."""
    if not cond:
        raise ConfigError(path, value, reason)
