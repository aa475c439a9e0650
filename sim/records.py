"""Cheap construction of the frozen dataclasses the plant builds every control cycle.

A frozen dataclass's generated ``__init__`` sets each field with ``object.__setattr__``
(it must get past the frozen ``__setattr__``): ~1.4k instructions a field on CPython
3.11, ~19k for the 13-field GroundTruth of every cycle, half of the truth snapshot's
Python cost. `positional_builder` makes the same object, its fields written straight
into its ``__dict__`` (~10k, callgrind; for a 5-field record it gains little:
materialising the instance ``__dict__`` costs about what it saves). Only for plain
frozen dataclasses whose fields are all set by ``__init__`` and that have no
``__post_init__`` (nothing the generated ``__init__`` would run is skipped);
tests/test_sim_records.py checks the result against the class's own constructor.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["positional_builder"]

T = TypeVar("T")


def positional_builder(cls: type[T]) -> Callable[..., T]:
    """A function f with f(*values) equal to cls(*values) (all fields, in order)."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"{cls.__name__} is not a frozen dataclass")
    if hasattr(cls, "__slots__") or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: slots or __post_init__ need the real __init__")
    fields = dataclasses.fields(cls)
    if not all(f.init for f in fields):
        raise TypeError(f"{cls.__name__} has fields its __init__ does not take")
    names = tuple(f.name for f in fields)
    new = object.__new__

    def build(*values: Any) -> T:
        obj = new(cls)
        obj.__dict__.update(zip(names, values, strict=True))  # ValueError on a wrong count
        return obj

    build.__name__ = f"build_{cls.__name__}"
    return build
