"""The Foxglove layout for a diffbot run (``docs/foxglove-layout.json``), built with the
SDK's own layout model (``foxglove.layouts``) from the channel names of
:mod:`diffbot_hw.mcap_log` and the record fields of :data:`diffbot_hw.telemetry.FIELDS`.

    python -m tools.foxglove_layout [--out docs/foxglove-layout.json]

Panels: the 3-D view (path, target, robot footprint following ``base_link``, the plant's
true pose), each wheel's force against its motor window (eq. 33), the target's speed
against the speed it asks for, the CAN rate in each direction, and the log.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from diffbot_hw import mcap_log
from diffbot_hw.telemetry import COLUMNS

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove-layout.json"


def series(topic: str, name: str, label: str, color: str, style: str = "solid") -> fl.PlotSeries:
    if topic == mcap_log.CYCLE and name not in COLUMNS:
        raise ValueError(f"{name!r} is not a field of the per-cycle record")
    return fl.PlotSeries(
        value=f"{topic}.{name}",
        label=label,
        color=color,
        line_style=style,
        timestamp_method="receiveTime",
    )


def plot(title: str, *paths: fl.PlotSeries) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=list(paths)))


def wheel(side: str) -> fl.PlotPanel:
    c = mcap_log.CYCLE
    return plot(
        f"{side} wheel force [N] and its window",
        series(c, f"f_{side}", "force", "#1f77b4"),
        series(c, f"f_{side}_lo", "window lo (eq. 33)", "#d62728", "dashed"),
        series(c, f"f_{side}_hi", "window hi (eq. 33)", "#d62728", "dashed"),
    )


def layout() -> fl.Layout:
    scene = fl.ThreeDeePanel(
        title="path, target and robot",
        config=fl.ThreeDeeConfig(
            follow_tf=mcap_log.WORLD,
            topics={
                mcap_log.SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                mcap_log.TRUTH: fl.BaseRendererPoseTopicSettings(
                    visible=True, type="arrow", color="#2ca02c"
                ),
            },
        ),
    )
    c = mcap_log.CYCLE
    speed = plot(
        "speed [m/s]",
        series(c, "v", "v_B (wheels)", "#1f77b4"),
        series(c, "v_cmd", "target speed (eqs. 9-12)", "#ff7f0e", "dashed"),
    )
    rate = plot(
        "CAN frames per second",
        series(mcap_log.CAN_RATE, "rx", "received", "#1f77b4"),
        series(mcap_log.CAN_RATE, "tx", "sent", "#ff7f0e"),
    )
    logs = fl.LogPanel(title="log", config=fl.LogConfig(topic_to_render=mcap_log.LOG))
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(content=wheel("left")),
            fl.SplitItem(content=wheel("right")),
            fl.SplitItem(content=speed),
            fl.SplitItem(content=rate),
        ],
    )
    left = fl.SplitContainer(
        direction="column",
        items=[fl.SplitItem(proportion=3, content=scene), fl.SplitItem(content=logs)],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=1, content=left), fl.SplitItem(content=right)],
        )
    )


def layout_json() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.foxglove_layout", description=__doc__)
    ap.add_argument("--out", type=Path, default=LAYOUT)
    args = ap.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(layout_json())
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
