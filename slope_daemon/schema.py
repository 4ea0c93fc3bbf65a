"""Build frozen dataclasses from TOML tables, validating every key once.

A field's type hint says what the key accepts. Its metadata bounds it, one strategy for every key:

* a number (an int or float field, each item of a list of them) has a :class:`Range`, its physical range,
  given as ``field(metadata=between(lo, hi))`` (``lo <= value <= hi``) or ``field(metadata=magnitude(lo,
  hi))`` (``lo <= |value| <= hi``: a scale of either sign, never 0); a float is also finite (no NaN, no
  infinity);
* ``{"choices": (...)}`` holds for every type: a string, a number, each item of a list; any other value, of
  any type, is "not one of" them;
* ``{"nonempty": True}``: a string with more than white space, a list with an item.

:func:`numeric_fields` lists the numeric keys of a table with their range, so that a test can check that
none lacks one. Every failure is a :class:`~slope_daemon.errors.ConfigError` whose one-line message names
the source file and the dotted key, e.g. ``can0.toml: [speed] scale: expected a number, got 'fast'``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from slope_daemon.errors import ConfigError

T = TypeVar("T")

_MISSING = dataclasses.MISSING
_METADATA = {"range", "choices", "nonempty"}


@dataclass(frozen=True)
class Range:
    """The physical range of a numeric key: ``lo <= value <= hi``; with ``magnitude``, ``lo <= |value| <=
    hi`` (``lo > 0``: a scale that may flip a sign but is never 0)."""

    lo: float
    hi: float
    magnitude: bool = False

    def error(self, value: float) -> str | None:
        """What is wrong with ``value`` (None: inside the range)."""
        if self.magnitude:
            if value == 0:
                return "must not be 0"
            if abs(value) < self.lo:
                return f"{value!r} is below the minimum magnitude {self.lo}"
            if abs(value) > self.hi:
                return f"{value!r} is above the maximum magnitude {self.hi}"
            return None
        if value < self.lo:
            return f"{value!r} is below the minimum {self.lo}"
        if value > self.hi:
            return f"{value!r} is above the maximum {self.hi}"
        return None


def between(lo: float, hi: float, **extra: Any) -> dict[str, Any]:
    """Field metadata: the key's value lies in ``[lo, hi]`` (``extra``: other metadata, e.g. ``nonempty``)."""
    return {"range": Range(lo, hi), **extra}


def magnitude(lo: float, hi: float) -> dict[str, Any]:
    """Field metadata: the key's value is a scale of either sign with ``lo <= |value| <= hi``."""
    return {"range": Range(lo, hi, magnitude=True)}


def _type_name(tp: Any) -> str:
    if dataclasses.is_dataclass(tp):
        return "a table"
    if typing.get_origin(tp) is tuple:
        return "a list"
    return {bool: "true/false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


def _accepts_type(tp: Any, value: Any) -> bool:
    """Whether ``value`` has the TOML type that ``tp`` is read from (its range is checked later)."""
    if dataclasses.is_dataclass(tp):
        return isinstance(value, Mapping)
    if typing.get_origin(tp) is tuple:
        return isinstance(value, list)
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return tp is str and isinstance(value, str)


def _convert(value: Any, tp: Any, where: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        members = typing.get_args(tp)
        if value is None and type(None) in members:
            return None
        for member in members:  # the member of the value's own type reports its specific error
            if member is not type(None) and _accepts_type(member, value):
                return _convert(value, member, where, meta)
        names = " or ".join(_type_name(m) for m in members if m is not type(None))
        raise ConfigError(f"{where}: expected {names}, got {value!r}")
    if origin is tuple:
        (item_tp, _ellipsis) = typing.get_args(tp)
        if isinstance(value, str) and item_tp is str:
            value = [value]  # a single string where a list is allowed
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        items = tuple(_convert(v, item_tp, f"{where}[{i}]", meta) for i, v in enumerate(value))
        if meta.get("nonempty") and not items:
            raise ConfigError(f"{where}: must not be empty")
        return items
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return build(tp, value, where)
    if tp in (bool, int, float, str):
        choices = meta.get("choices")
        try:
            converted = _scalar(value, tp, where, meta)
        except ConfigError as exc:  # a key with choices names them, whatever is wrong with the value
            if choices is None:
                raise
            raise _not_one_of(value, where, choices) from exc
        if choices is not None and not _is_one_of(converted, choices):
            raise _not_one_of(converted, where, choices)
        return converted
    raise TypeError(f"unsupported config field type {tp!r}")  # a bug in a dataclass, not user input


def _scalar(value: Any, tp: Any, where: str, meta: Mapping[str, Any]) -> Any:
    """``value`` as a bool, int, float or str field, type- and range-checked (not yet against choices)."""
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return _bounded(value, where, meta)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be a finite number, got {value!r}")
        return _bounded(float(value), where, meta)
    if not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    if meta.get("nonempty") and not value.strip():
        raise ConfigError(f"{where}: must not be empty")
    return value


def _is_one_of(value: Any, choices: tuple[Any, ...]) -> bool:
    """1 and 1.0 are one number; true is not 1."""
    return any(value == c and isinstance(value, bool) is isinstance(c, bool) for c in choices)


def _not_one_of(value: Any, where: str, choices: tuple[Any, ...]) -> ConfigError:
    shown = ", ".join(format(c, "g") if isinstance(c, float) else str(c) for c in choices)
    return ConfigError(f"{where}: {value!r} is not one of {shown}")


def _bounded(value: int | float, where: str, meta: Mapping[str, Any]) -> int | float:
    rng: Range | None = meta.get("range")
    problem = rng.error(value) if rng is not None else None
    if problem is not None:
        raise ConfigError(f"{where}: {problem}")
    return value


def build(cls: type[T], table: Mapping[str, Any], where: str) -> T:
    """Instantiate dataclass ``cls`` from ``table``; ``where`` is the prefix of error messages."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    for f in fields.values():
        if not set(f.metadata) <= _METADATA:  # a bug in a dataclass (say, a bound not in a Range)
            extra = sorted(set(f.metadata) - _METADATA)
            raise TypeError(f"{cls.__name__}.{f.name}: unknown metadata {extra}")
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key_where = f"{where} {name}"
        if name in table:
            kwargs[name] = _convert(table[name], hints[name], key_where, f.metadata)
        elif f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError(f"{key_where}: missing required key")
    return cls(**kwargs)


def merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two TOML documents; ``top`` wins key by key, tables merge recursively."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def _numeric(tp: Any) -> bool:
    """Whether a field of type ``tp`` holds a number (also optional, in a union or as the items of a list)."""
    if tp in (int, float):
        return True
    return any(_numeric(arg) for arg in typing.get_args(tp) if arg is not type(None) and arg is not ...)


def numeric_fields(cls: type, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any, Any]]:
    """(key path, type, metadata) of every numeric key of dataclass ``cls``, nested tables included."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        for sub in (tp, *typing.get_args(tp)):
            if isinstance(sub, type) and dataclasses.is_dataclass(sub):
                yield from numeric_fields(sub, (*path, f.name))
        if _numeric(tp):
            yield (*path, f.name), tp, f.metadata
