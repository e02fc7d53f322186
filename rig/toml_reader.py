"""Typed reading of TOML tables into validated frozen dataclasses, with one-line errors naming the key.

Shared by the protocol files (:mod:`rig.protocol.spec`) and the bench config (:mod:`rig.bench_config`).
Dataclass ``__post_init__`` checks raise :class:`FieldError` (the field and what was expected);
:meth:`TableReader.build` turns it into a :class:`ProtocolError` that also names the file and the
table path::

    force_scale.toml: trials[1].force_n: expected a number > 0, got -2

>>> t = TableReader("bench.toml", "limits.", {"max_force_n": "high"}, ["max_force_n"])
>>> t.number("max_force_n")
Traceback (most recent call last):
...
rig.toml_reader.ProtocolError: bench.toml: limits.max_force_n: expected a number, got 'high'
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import fields
from enum import StrEnum
from typing import Any

from rig.errors import UserError

__all__ = [
    "FieldError",
    "ProtocolError",
    "TableReader",
    "check_non_negative",
    "check_positive",
    "field_names",
    "parse_enum",
    "read_flat",
]

_MISSING: Any = object()


class FieldError(ValueError):
    """A dataclass field has a bad value; the loader prefixes the file and the table path."""

    def __init__(self, key: str, expected: str, got: Any = _MISSING):
        self.key, self.expected, self.got = key, expected, got
        tail = " (missing)" if got is _MISSING else f", got {got!r}"
        super().__init__(f"{key}: expected {expected}{tail}")


class ProtocolError(UserError, ValueError):
    """A protocol (or bench config) file is invalid: names the file, the key and what was expected."""

    def __init__(self, source: str, key: str, expected: str, got: Any = _MISSING):
        self.source, self.key, self.expected, self.got = source, key, expected, got
        tail = " (missing)" if got is _MISSING else f", got {got!r}"
        super().__init__(f"{source}: {key}: expected {expected}{tail}")


def check_positive(owner: str, **values: float) -> None:
    """Raise :class:`FieldError` ``<owner><name>`` for the first value that is not a finite number > 0."""
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise FieldError(f"{owner}{name}", "a number > 0", value)


def check_non_negative(owner: str, **values: float) -> None:
    """Raise :class:`FieldError` ``<owner><name>`` for the first value that is not a finite number >= 0."""
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise FieldError(f"{owner}{name}", "a number >= 0", value)


def parse_enum(owner: str, name: str, kind: type[StrEnum], value: Any) -> Any:
    """``kind(value)``, or a :class:`FieldError` ``<owner><name>`` listing the allowed values."""
    try:
        return kind(value)
    except ValueError:
        raise FieldError(f"{owner}{name}", f"one of {[m.value for m in kind]}", value) from None


class TableReader:
    """Typed access to one TOML table with errors naming the file and the dotted key.

    :param source: file name for messages; ``prefix``: the table's path (``"trials[2]."``).
    :param allowed: keys this table may have; any other key is an error listing the allowed ones.
    """

    def __init__(self, source: str, prefix: str, data: Any, allowed: Sequence[str]):
        self.source, self.prefix = source, prefix
        if not isinstance(data, Mapping):
            raise ProtocolError(source, prefix.rstrip(".") or "<top>", "a table", data)
        self.data = data
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            raise ProtocolError(
                source, f"{prefix}{unknown[0]}", f"one of the known keys {sorted(allowed)}", unknown[0]
            )

    def error(self, key: str, expected: str, got: Any = _MISSING) -> ProtocolError:
        return ProtocolError(self.source, f"{self.prefix}{key}", expected, got)

    def has(self, key: str) -> bool:
        return key in self.data

    def number(self, key: str, default: Any = _MISSING) -> float:
        value = self.data.get(key, default)
        if value is _MISSING:
            raise self.error(key, "a number")
        if value is None:
            return value
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise self.error(key, "a number", value)
        return float(value)

    def integer(self, key: str, default: Any = _MISSING) -> int:
        value = self.data.get(key, default)
        if value is _MISSING or isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, "an integer", value)
        return value

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            raise self.error(key, "true or false", value)
        return value

    def string(self, key: str, default: Any = _MISSING, *, choices: Sequence[str] | None = None) -> str:
        value = self.data.get(key, default)
        if not isinstance(value, str):
            raise self.error(key, "a string" if choices is None else f"one of {list(choices)}", value)
        if choices is not None and value not in choices:
            raise self.error(key, f"one of {list(choices)}", value)
        return value

    def numbers(self, key: str, n: int, default: Any = _MISSING, *, what: str = "") -> tuple[float, ...]:
        value = self.data.get(key, default)
        expected = f"an array of {n} numbers{' ' + what if what else ''}"
        if (
            not isinstance(value, list | tuple)
            or len(value) != n
            or any(
                isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) for v in value
            )
        ):
            raise self.error(key, expected, value)
        return tuple(float(v) for v in value)

    def table(self, key: str, allowed: Sequence[str], *, prefix: str | None = None) -> TableReader:
        return TableReader(self.source, prefix or f"{self.prefix}{key}.", self.data.get(key, {}), allowed)

    def build(self, cls: type, values: dict[str, Any]) -> Any:
        """``cls(**values)``, turning its :class:`FieldError` into a :class:`ProtocolError` at this path."""
        try:
            return cls(**values)
        except FieldError as exc:
            raise ProtocolError(
                self.source, f"{self.prefix}{exc.key.rsplit('.', 1)[-1]}", exc.expected, exc.got
            ) from None


def field_names(cls: type) -> list[str]:
    """The field names of dataclass ``cls``: the keys its TOML table may have."""
    return [f.name for f in fields(cls)]


def read_flat(t: TableReader, cls: type) -> dict[str, Any]:
    """Read every key of ``t`` as the field of flat dataclass ``cls`` it names, with the type of its default."""
    out: dict[str, Any] = {}
    defaults = {f.name: f.default for f in fields(cls)}
    for name in t.data:
        default = defaults[name]
        if isinstance(default, bool):
            out[name] = t.boolean(name)
        elif isinstance(default, StrEnum):
            out[name] = t.string(name, choices=[m.value for m in type(default)])
        elif isinstance(default, str):
            out[name] = t.string(name)
        else:
            out[name] = t.number(name)
    return out
