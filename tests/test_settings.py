"""Config validation: every bad key or value is named in the error."""

from __future__ import annotations

import dataclasses

import pytest

from diffbot_hw.settings import ConfigError, describe, from_table, spec


@dataclasses.dataclass(frozen=True)
class Inner:
    gain: float = spec(1.0, gt=0.0, doc="a gain")


@dataclasses.dataclass(frozen=True)
class Section:
    node_id: int = spec(doc="drive node id", min=0, max=63)
    mode: str = spec("feedback", choices=("feedback", "timer"))
    enabled: bool = spec(True)
    limit: float | None = spec(None, min=0.0)
    inner: Inner = spec(default_factory=Inner)
    pair: tuple[float, float] = spec((0.0, 1.0))

    def __post_init__(self) -> None:
        if self.pair[0] > self.pair[1]:
            raise ValueError("pair must be increasing")


def test_valid_table_builds_with_defaults_and_int_to_float() -> None:
    s = from_table(Section, {"node_id": 3, "limit": 2, "inner": {"gain": 4}}, "axis.left")
    assert s.node_id == 3
    assert s.limit == 2.0 and isinstance(s.limit, float)
    assert s.inner.gain == 4.0
    assert s.mode == "feedback" and s.enabled is True


@pytest.mark.parametrize(
    ("table", "fragment"),
    [
        ({}, "'axis.left.node_id' is required"),
        ({"node_id": 64}, "'axis.left.node_id' = 64: must be at most 63"),
        ({"node_id": -1}, "must be at least 0"),
        ({"node_id": 1.5}, "'axis.left.node_id' = 1.5: must be an integer"),
        ({"node_id": True}, "must be an integer"),
        ({"node_id": 1, "mode": "fast"}, "'axis.left.mode' = 'fast': must be one of"),
        ({"node_id": 1, "enabled": 1}, "must be true or false"),
        ({"node_id": 1, "limit": "x"}, "'axis.left.limit' = 'x'"),
        ({"node_id": 1, "limit": float("nan")}, "'axis.left.limit'"),
        ({"node_id": 1, "inner": {"gain": 0}}, "'axis.left.inner.gain' = 0.0: must be greater"),
        ({"node_id": 1, "inner": {"gian": 1}}, "unknown key(s) gian; allowed: gain"),
        ({"node_id": 1, "spare": 1}, "unknown key(s) spare"),
        ({"node_id": 1, "pair": [2.0, 1.0]}, "section 'axis.left': pair must be increasing"),
        ({"node_id": 1, "pair": [1.0]}, "must have 2 entries"),
    ],
)
def test_bad_values_name_key_value_and_rule(table: dict, fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        from_table(Section, table, "axis.left")
    assert fragment in str(info.value)


def test_section_must_be_a_table() -> None:
    with pytest.raises(ConfigError, match="section 'bus' must be a table"):
        from_table(Inner, 5, "bus")  # type: ignore[arg-type]


def test_describe_lists_every_field() -> None:
    rows = describe(Section)
    assert [r[0] for r in rows] == [f.name for f in dataclasses.fields(Section)]
    assert rows[0][1] == "(required)" and rows[0][2] == "drive node id"
