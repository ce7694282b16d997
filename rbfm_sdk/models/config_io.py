"""Frozen config dataclasses ⇄ plain dicts (checkpoints and manifests store dicts).

Only JSON-able values are produced (ints, floats, strings, bools, lists, dicts), so the
same dict goes into ``torch.save`` (loadable with ``weights_only=True``) and into JSON.
Unknown or missing keys are errors that name the key and list the valid ones.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, TypeVar

from rbfm_sdk.errors import ConfigError

T = TypeVar("T")


def config_to_dict(obj: Any) -> dict[str, Any]:
    """A dataclass instance → nested dict (tuples become lists)."""
    return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def _to_plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return config_to_dict(value)
    if isinstance(value, tuple | list):
        return [_to_plain(v) for v in value]
    return value


def config_from_dict(cls: type[T], data: Any, source: str, *,
                     localns: dict[str, Any] | None = None) -> T:
    """Build ``cls`` from ``data``; errors name ``source`` and the key. ``localns``: names
    the field annotations refer to that ``cls``'s module does not import at run time."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping for {cls.__name__}, got {data!r}")
    hints = typing.get_type_hints(cls, localns=localns)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) {', '.join(unknown)} for {cls.__name__}; "
            f"valid: {', '.join(fields)}"
        )
    values = {}
    for name in fields:
        if name in data:
            values[name] = _from_plain(hints[name], data[name], f"{source}.{name}", localns)
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:  # ConfigError included: its text names the field
        raise ConfigError(f"{source}: {exc}") from exc


def _from_plain(hint: Any, value: Any, where: str,
                localns: dict[str, Any] | None = None) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):  # X | None: null, or the one other type
        inner = [a for a in args if a is not type(None)]
        if value is None and len(inner) < len(args):
            return None
        return _from_plain(inner[0], value, where, localns) if len(inner) == 1 else value
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):  # a hint is a class
        return config_from_dict(hint, value, where, localns=localns)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} = {value!r}: expected a list")
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]
            items = [args[0]] * len(value)
        elif len(args) != len(value):
            raise ConfigError(f"{where} = {value!r}: expected {len(args)} items")
        else:  # tuple[X, Y]
            items = list(args)
        return tuple(_from_plain(h, v, f"{where}[{i}]", localns)
                     for i, (h, v) in enumerate(zip(items, value, strict=True)))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} = {value!r}: expected a number")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
        return value
    if hint is bool and not isinstance(value, bool):
        raise ConfigError(f"{where} = {value!r}: expected true or false")
    if hint is str and not isinstance(value, str):
        raise ConfigError(f"{where} = {value!r}: expected a string")
    return value
