"""A cheaper ``__init__`` for the frozen, slotted dataclasses built every control cycle.

A frozen dataclass's generated ``__init__`` stores each field with
``object.__setattr__(self, name, value)``: a look-up of ``__setattr__``, the generic
attribute machinery and the field's name resolved again, per field. The samples, states
and CANSimple messages of a cycle are built ~10 times a cycle, and those stores were a
measurable part of the daemon's per-cycle instructions (issue 14, bench/cycle_cpu.py
--callgrind). :func:`fast_init` replaces the ``__init__`` with one that calls each slot's
own descriptor directly, still ~0.9k instructions a field; the records built for every
frame or cycle with many fields (motor.AxisSample, the IMU's ImuRate/ImuAccel,
ImuReading, ImuSample, odometry.GyroOdometryState) are NamedTuples built by
:data:`tuple_new` instead, a fraction of that (bench/host_frames.py).
(Here in protocol, which imports nothing else of ours, so the codec's messages can use it
and sim keeps importing protocol alone.)

Nothing else changes: the same signature (positional and keyword, the same defaults), the
same frozen ``__setattr__``, ``__eq__``, ``__repr__``, ``__hash__`` and ``replace``. The
general ``__init__`` is kept as ``cls.__init__.general``; tests/test_frozen.py builds every
decorated class both ways and compares them, so the two cannot drift apart.
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

T = TypeVar("T")

#: Every class :func:`fast_init` rewrote (the test walks it).
DECORATED: list[type] = []

#: ``tuple_new(Record, (field, ...))``: a NamedTuple record from all its fields, in order,
#: without the class's generated ``__new__`` (its argument handling costs several times
#: the tuple). Only for the records built for every frame, where the caller passes every
#: field; anywhere else, call the class.
tuple_new = tuple.__new__


def fast_init(cls: type[T]) -> type[T]:
    """Class decorator (above ``@dataclass(frozen=True, slots=True)``): the same
    ``__init__``, storing through the slot descriptors. Refuses a class it cannot
    reproduce exactly (not frozen, no slots, ``__post_init__``, factories, init=False or
    keyword-only fields, InitVar), so a new field kind fails at import, not silently."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"fast_init: {cls.__name__} is not a frozen, slotted dataclass")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"fast_init: {cls.__name__} has __post_init__")
    fields = dataclasses.fields(cls)
    if len(fields) != sum(
        isinstance(v, dataclasses.Field) and v._field_type is dataclasses._FIELD  # type: ignore[attr-defined]
        for v in cls.__dataclass_fields__.values()  # type: ignore[attr-defined]
    ):
        raise TypeError(f"fast_init: {cls.__name__} has InitVar or other pseudo-fields")
    namespace: dict[str, object] = {}
    args = []
    body = []
    for i, f in enumerate(fields):
        if not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"fast_init: {cls.__name__}.{f.name}: unsupported field kind")
        if f.default is dataclasses.MISSING:
            args.append(f.name)
        else:
            namespace[f"_default_{i}"] = f.default
            args.append(f"{f.name}=_default_{i}")
        namespace[f"_set_{i}"] = getattr(cls, f.name).__set__  # the slot's member descriptor
        body.append(f"    _set_{i}(self, {f.name})")
    source = f"def __init__(self, {', '.join(args)}):\n" + "\n".join(body or ["    pass"]) + "\n"
    exec(source, namespace)  # noqa: S102 - generated from the class's own field names
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"  # type: ignore[attr-defined]
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__
    init.general = cls.__init__  # type: ignore[attr-defined]
    cls.__init__ = init  # type: ignore[misc]
    DECORATED.append(cls)
    return cls
