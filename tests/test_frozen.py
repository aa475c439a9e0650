"""fast_init (diffbot_hw.protocol.frozen): each decorated class builds the same object as
the dataclass's own __init__, with the same signature, and stays frozen."""

import copy
import dataclasses
import inspect
import itertools
import pickle

import pytest

import diffbot_hw.imu  # noqa: F401 - the modules whose classes are decorated
import diffbot_hw.odometry  # noqa: F401
import diffbot_hw.protocol.codec  # noqa: F401
import sim.drive_control  # noqa: F401
import sim.imu  # noqa: F401
import sim.plant  # noqa: F401
from diffbot_hw.protocol.frozen import DECORATED, fast_init

# every class built each control cycle (issue 14); a removed decorator fails here
EXPECTED = {
    "Heartbeat", "GetError", "EncoderEstimates", "SetInputVel", "SetInputTorque",
    "BusVoltageCurrent", "Torques", "Pose", "GroundTruth", "ControlOutput", "ImuMeasurement",
}  # fmt: skip
# (GyroOdometryState and ImuCycle are NamedTuples built by tuple_new, like AxisSample)


def _general(cls, *args, **kwargs):
    obj = object.__new__(cls)
    cls.__init__.general(obj, *args, **kwargs)
    return obj


def _fields_of(obj):
    return [getattr(obj, f.name) for f in dataclasses.fields(obj)]


def test_the_per_cycle_classes_are_decorated():
    assert {c.__name__ for c in DECORATED} >= EXPECTED


@pytest.mark.parametrize("cls", DECORATED, ids=lambda c: c.__name__)
def test_same_object_as_the_general_init(cls):
    fields = dataclasses.fields(cls)
    counter = itertools.count(1)
    # distinct values per field, so a swapped pair of stores shows
    values = [object() if i % 2 else next(counter) * 1.5 for i in range(len(fields))]
    fast, general = cls(*values), _general(cls, *values)
    assert _fields_of(fast) == values == _fields_of(general)
    assert fast == general and repr(fast) == repr(general)
    kw = {f.name: v for f, v in zip(fields, values, strict=True)}
    assert _fields_of(cls(**kw)) == values
    # defaults: only the required fields given
    required = [f for f in fields if f.default is dataclasses.MISSING]
    req = values[: len(required)]
    assert _fields_of(cls(*req)) == _fields_of(_general(cls, *req))
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(fast, fields[0].name, 0)
    plain = cls(*range(len(fields)))  # picklable values: copies (e.g. to a sweep worker)
    assert pickle.loads(pickle.dumps(plain)) == plain == copy.copy(plain)


@pytest.mark.parametrize("cls", DECORATED, ids=lambda c: c.__name__)
def test_same_signature(cls):
    fast = inspect.signature(cls.__init__)
    general = inspect.signature(cls.__init__.general)
    assert [(p.name, p.kind, p.default) for p in fast.parameters.values()] == [
        (p.name, p.kind, p.default) for p in general.parameters.values()
    ]
    n = len(dataclasses.fields(cls))
    with pytest.raises(TypeError):
        cls(*range(n + 1))


def test_refuses_what_it_cannot_reproduce():
    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        a: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Post:
        a: int

        def __post_init__(self):
            pass

    @dataclasses.dataclass(frozen=True, slots=True)
    class Factory:
        a: list = dataclasses.field(default_factory=list)

    @dataclasses.dataclass(frozen=True, slots=True)
    class KwOnly:
        a: int = dataclasses.field(kw_only=True)

    for cls in (NoSlots, Post, Factory, KwOnly):
        with pytest.raises(TypeError):
            fast_init(cls)
