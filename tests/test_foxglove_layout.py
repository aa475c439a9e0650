"""docs/foxglove-layout.json: what the generator makes, and only channels and fields that
a run's file holds."""

from __future__ import annotations

import json

from diffbot_hw import mcap_log
from diffbot_hw.telemetry import COLUMNS
from tools.foxglove_layout import LAYOUT, layout_json


def _panels(node):
    if isinstance(node, dict):
        if node.get("type") == "panel":
            yield node
        for value in node.values():
            yield from _panels(value)
    elif isinstance(node, list):
        for value in node:
            yield from _panels(value)


def test_committed_layout_is_the_generated_one() -> None:
    assert LAYOUT.read_text() == layout_json(), "run: python -m tools.foxglove_layout"


def test_layout_plots_fields_the_channels_carry() -> None:
    doc = json.loads(LAYOUT.read_text())
    panels = list(_panels(doc))
    kinds = [p["panelType"] for p in panels]
    assert kinds.count("ThreeDee") == 1 and kinds.count("Plot") == 4 and "Log" in kinds
    fields = {
        mcap_log.CYCLE: set(COLUMNS),
        mcap_log.CAN_RATE: set(mcap_log._rate_schema()["properties"]),
    }
    plotted = set()
    for p in panels:
        if p["panelType"] != "Plot":
            continue
        for s in p["config"]["paths"]:
            topic, _, name = s["value"].rpartition(".")
            assert topic in fields and name in fields[topic], s["value"]
            plotted.add(s["value"])
    for needed in ("f_left", "f_left_lo", "f_left_hi", "f_right", "f_right_hi", "v", "v_cmd"):
        assert f"{mcap_log.CYCLE}.{needed}" in plotted
    assert f"{mcap_log.CAN_RATE}.rx" in plotted and f"{mcap_log.CAN_RATE}.tx" in plotted
    three = next(p for p in panels if p["panelType"] == "ThreeDee")
    assert set(three["config"]["topics"]) <= set(mcap_log.TOPICS)
