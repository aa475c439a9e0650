"""Typed, validated construction of dataclasses from TOML tables.

Every config key a user can write maps to a dataclass field. Constraints live in the field's
metadata (``min``, ``max``, ``choices``, ``gt``), so a section is declared once and the error
for a bad value always names the key, the value and what is allowed::

    config key 'axis.left.node_id' = 70: must be at most 63

A section's dataclass is also the runtime object: its ``__post_init__`` calls
:func:`check_fields`, so an object built in code meets the same constraints as one read
from a file (there is no second, mirrored "options" class).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or table that cannot be used; the message names the key."""


def spec(
    default: Any = dataclasses.MISSING,
    *,
    doc: str = "",
    min: float | None = None,  # noqa: A002 - reads naturally at the call site
    max: float | None = None,  # noqa: A002
    gt: float | None = None,
    choices: tuple | None = None,
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with validation metadata for :func:`from_table`."""
    meta = {"doc": doc, "min": min, "max": max, "gt": gt, "choices": choices}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _describe_type(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if typing.get_origin(tp) in (dict, Mapping):
        return "a table"
    if typing.get_origin(tp) in (tuple, list):
        return "an array"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against annotation ``tp``; ints are accepted where floats are."""
    if dataclasses.is_dataclass(tp):  # a nested table, or one entry of an array of tables
        return value if isinstance(value, tp) else from_table(tp, value, key)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as exc:
                errors.append(exc)
        allowed = " or ".join(_describe_type(a) for a in args if a is not type(None))
        raise ConfigError(f"config key '{key}' = {value!r}: must be {allowed}")
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key '{key}' = {value!r}: must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key '{key}' = {value!r}: must be an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config key '{key}' = {value!r}: must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"config key '{key}' = {value!r}: must be finite")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key '{key}' = {value!r}: must be a string")
        return value
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key '{key}' = {value!r}: must be a table")
        return dict(value)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config key '{key}' = {value!r}: must be an array")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"config key '{key}' = {value!r}: must have {len(args)} entries")
        return tuple(
            _coerce(v, a, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    return value


def _check_limits(value: Any, meta: Mapping[str, Any], key: str) -> None:
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        allowed = ", ".join(repr(c) for c in choices)
        raise ConfigError(f"config key '{key}' = {value!r}: must be one of {allowed}")
    if value is None or not isinstance(value, int | float):
        return
    if meta.get("min") is not None and value < meta["min"]:
        raise ConfigError(f"config key '{key}' = {value!r}: must be at least {meta['min']}")
    if meta.get("max") is not None and value > meta["max"]:
        raise ConfigError(f"config key '{key}' = {value!r}: must be at most {meta['max']}")
    if meta.get("gt") is not None and value <= meta["gt"]:
        raise ConfigError(f"config key '{key}' = {value!r}: must be greater than {meta['gt']}")


def check_fields(obj: Any) -> None:
    """Validate every field of dataclass instance ``obj`` against its annotation and
    :func:`spec` metadata; raises ValueError naming the field (for ``__post_init__``)."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        try:
            _coerce(value, hints[f.name], f.name)
            _check_limits(value, f.metadata, f.name)
        except ConfigError as exc:
            raise ValueError(f"{type(obj).__name__}: {exc}") from None


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def from_table(
    cls: type[T], table: Mapping[str, Any] | None, prefix: str, also_allowed: tuple[str, ...] = ()
) -> T:
    """Build dataclass ``cls`` from a TOML table, validating every key.

    Unknown keys, wrong types and out-of-range values raise :class:`ConfigError` naming
    ``prefix.key``. Nested dataclass fields take nested tables. ``ValueError`` raised by
    the dataclass's own ``__post_init__`` is re-raised as :class:`ConfigError` naming the
    section. ``also_allowed``: keys the section takes that the caller has already moved
    elsewhere (listed among the allowed ones when a key is unknown).
    """
    table = {} if table is None else table
    if not isinstance(table, Mapping):
        raise ConfigError(f"config section '{prefix}' must be a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(
            f"config section '{prefix}': unknown key(s) {', '.join(unknown)}; "
            f"allowed: {', '.join(sorted({*fields, *also_allowed}))}"
        )
    kwargs: dict[str, Any] = {}
    for name, field in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in table:
            if (
                field.default is dataclasses.MISSING
                and field.default_factory is dataclasses.MISSING
            ):
                raise ConfigError(f"config key '{key}' is required")
            continue
        kwargs[name] = field_value(cls, name, table[name], key)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"config section '{prefix}': {exc}") from exc


def field_value(cls: type, name: str, value: Any, key: str) -> Any:
    """``value`` checked and coerced for field ``name`` of dataclass ``cls`` (annotation
    and :func:`spec` limits); a :class:`ConfigError` names ``key``. For a table whose
    keys are some of a dataclass's fields, e.g. a section that sets a few top-level
    options of a larger config."""
    field = next((f for f in dataclasses.fields(cls) if f.name == name), None)
    if field is None:
        raise ConfigError(f"config key '{key}' is unknown")
    value = _coerce(value, _hints(cls)[name], key)
    _check_limits(value, field.metadata, key)
    return value


def describe(cls: type) -> list[tuple[str, str, str]]:
    """(key, default, doc) for each field of ``cls``: the reference table in the README."""
    rows = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = repr(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = repr(f.default_factory())
        else:
            default = "(required)"
        rows.append((f.name, default, f.metadata.get("doc", "")))
    return rows
