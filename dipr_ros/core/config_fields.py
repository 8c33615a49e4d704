"""The fields of a typed configuration: a setting declared with its range, choices and doc, and a
dataclass built from a nested dict with every value checked against its field (unknown keys,
types, ranges, choices: ConfigError naming the key and what is expected)."""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import field

from .errors import ConfigError

INT64_MAX = 2**63 - 1  # integers go to numpy / torch as int64: none may be larger


def setting(default, *, lo=None, hi=None, lo_open=False, choices=None, doc="", resolution=False):
    """A dataclass field with range / choice metadata checked by `from_dict`. `resolution`: a
    length (m) at the data's resolution (a voxel, a radius, a match distance), scaled with the
    data (dipr_ros.core.data_scale); lengths of the motion or the sensor (ranges) are not."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "doc": doc, "resolution": resolution}
    if isinstance(default, list):
        return field(default_factory=lambda d=default: list(d), metadata=meta)
    return field(default=default, metadata=meta)


def field_default(f: dataclasses.Field):
    """The default value of a dataclass field (a fresh one for lists)."""
    return f.default if f.default_factory is dataclasses.MISSING else f.default_factory()


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_value(key: str, value, f: dataclasses.Field, typ):
    meta = f.metadata
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
    elif typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
    elif typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
    elif typ is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        value = list(value)
    if meta.get("choices") and value not in meta["choices"]:
        raise ConfigError(f"{key}: {value!r} is not one of {list(meta['choices'])}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if typ is int and hi is None:
        hi = INT64_MAX
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        op = ">" if meta.get("lo_open") else ">="
        raise ConfigError(
            f"{key}: {value!r} is out of range, expected {op} {lo}"
            + (f" and <= {hi}" if hi is not None else "")
        )
    if hi is not None and value > hi:
        raise ConfigError(f"{key}: {value!r} is out of range, expected <= {hi}")
    return value


T = typing.TypeVar("T")


def from_dict(cls: type[T], data: dict, prefix: str = "") -> T:
    """Build dataclass `cls` from a nested dict; unknown keys and bad values raise ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError(_not_a_section(cls, data, prefix))
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"unknown key '{prefix}{unknown[0]}'; known keys: {sorted(fields)}")
    kwargs = {}
    for name, value in data.items():
        f, typ = fields[name], hints[name]
        key = prefix + name
        if dataclasses.is_dataclass(typ):
            kwargs[name] = from_dict(typ, value, key + ".")
        else:
            kwargs[name] = _check_value(key, value, f, typ)
    return cls(**kwargs)


def _not_a_section(cls: type, value, prefix: str) -> str:
    """What to say when section `cls` at `prefix` is given a value instead of a mapping: its keys,
    and the valid values of the ones that take a choice (`--set matcher=learnd` meant
    `matcher.name=learned`)."""
    where = prefix.rstrip(".") or "config"
    keys, choices = [], []
    for f in dataclasses.fields(cls):
        keys.append(f"{prefix}{f.name}")
        if f.metadata.get("choices"):
            choices.append(f"{prefix}{f.name} is one of {list(f.metadata['choices'])}")
    hint = f" ({'; '.join(choices)})" if choices else ""
    return (
        f"{where}: is a section, not a value (got {type(value).__name__} {value!r}): set one of its "
        f"keys, {', '.join(keys)}{hint}"
    )
