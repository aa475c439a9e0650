"""sim.records.positional_builder against the dataclasses' own constructors."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sim.imu import ImuMeasurement
from sim.plant import GroundTruth
from sim.records import positional_builder


def _values(cls):
    return tuple(
        (0.1 * i, -0.2 * i) if "tuple" in str(f.type) else 1.5 * i - 2.0
        for i, f in enumerate(dataclasses.fields(cls))
    )


@pytest.mark.parametrize("cls", [GroundTruth, ImuMeasurement])
def test_builder_makes_what_the_constructor_makes(cls):
    values = _values(cls)
    built, real = positional_builder(cls)(*values), cls(*values)
    assert type(built) is cls
    assert built == real and hash(built) == hash(real) and repr(built) == repr(real)
    assert vars(built) == vars(real) and list(vars(built)) == list(vars(real))
    with pytest.raises(dataclasses.FrozenInstanceError):
        built.t = math.nan  # still frozen
    assert dataclasses.replace(built, t=9.0) == dataclasses.replace(real, t=9.0)


def test_builder_refuses_a_wrong_count_and_classes_it_cannot_build():
    with pytest.raises(ValueError):
        positional_builder(ImuMeasurement)(1.0, (0, 0, 0))

    @dataclasses.dataclass
    class Mutable:
        x: float

    @dataclasses.dataclass(frozen=True)
    class Checked:
        x: float

        def __post_init__(self) -> None:
            assert self.x > 0

    @dataclasses.dataclass(frozen=True, slots=True)
    class Slotted:
        x: float

    for cls in (Mutable, Checked, Slotted):
        with pytest.raises(TypeError):
            positional_builder(cls)
