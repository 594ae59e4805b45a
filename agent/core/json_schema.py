"""JSON Schema (draft 2020-12) of a config dataclass, for editors that validate YAML.

Generated from the same dataclasses and type rules the strict loader
(:func:`agent.core.schema.convert`) applies, so a file the schema accepts has the
right keys and types; ranges and cross-field rules stay the loader's
(``validate()``), reported in one line at load time. ``platoon-agent --schema``
prints the robot config's, ``platoon-sim --schema`` the scenario's.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Literal, get_args, get_origin, get_type_hints

from agent.core.schema import INT_LIMIT, _is_optional

__all__ = ["dump", "json_schema"]

DIALECT = "https://json-schema.org/draft/2020-12/schema"


_SCALARS: dict[Any, dict[str, Any]] = {
    bool: {"type": "boolean"},
    int: {"type": "integer", "minimum": -INT_LIMIT, "exclusiveMaximum": INT_LIMIT},
    float: {"type": "number"},
    str: {"type": "string"},
    Any: {},
}


def _type(tp: Any, defs: dict[str, Any]) -> dict[str, Any]:
    optional, tp = _is_optional(tp)
    if optional:
        return {"anyOf": [_type(tp, defs), {"type": "null"}]}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if tp.__name__ not in defs:
            defs[tp.__name__] = {}  # recursion guard
            defs[tp.__name__] = _object(tp, defs)
        return {"$ref": f"#/$defs/{tp.__name__}"}
    origin = get_origin(tp)
    if origin is Literal:
        return {"enum": list(get_args(tp))}
    if origin in (list, tuple, dict):
        return _container(tp, origin, defs)
    if tp in _SCALARS:
        return dict(_SCALARS[tp])
    raise TypeError(f"no JSON Schema for {tp!r}")


def _container(tp: Any, origin: Any, defs: dict[str, Any]) -> dict[str, Any]:
    args = get_args(tp)
    if origin is dict:
        _, vt = args or (str, Any)
        return {"type": "object", "additionalProperties": _type(vt, defs)}
    if origin is tuple and args and args[-1] is not Ellipsis:
        items = [_type(a, defs) for a in args]
        return {"type": "array", "prefixItems": items, "minItems": len(items),
                "maxItems": len(items)}  # fmt: skip
    return {"type": "array", "items": _type(args[0] if args else Any, defs)}


def _default(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    return value


def _object(cls: type, defs: dict[str, Any]) -> dict[str, Any]:
    hints = get_type_hints(cls)
    props: dict[str, Any] = {}
    required = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        prop = _type(hints[f.name], defs)
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            required.append(f.name)
            default = dataclasses.MISSING
        if default is not dataclasses.MISSING:
            try:
                json.dumps(_default(default), allow_nan=False)
                prop = {**prop, "default": _default(default)}
            except (TypeError, ValueError):
                pass  # inf and friends: no JSON literal
        props[f.name] = prop
    out: dict[str, Any] = {
        "type": "object",
        "title": cls.__name__,
        "properties": props,
        "additionalProperties": False,
    }
    doc = (cls.__doc__ or "").strip().split("\n\n")[0]
    if doc and not doc.startswith(f"{cls.__name__}("):
        out["description"] = " ".join(doc.split())
    if required:
        out["required"] = required
    return out


def json_schema(cls: type, title: str) -> dict[str, Any]:
    """The JSON Schema of the dataclass ``cls`` (its nested dataclasses as ``$defs``)."""
    defs: dict[str, Any] = {}
    root = _object(cls, defs)
    return {"$schema": DIALECT, **root, "title": title, "$defs": defs}


def dump(cls: type, title: str) -> str:
    return json.dumps(json_schema(cls, title), indent=2)
