"""`python -m tools.rigid_demo`: the controller on the rigid-body plant, one lap at setup A.

The demo builds its own follower (the per-lap corrupted estimate of IV.A, the traction
window on the physical robot's loads) and writes telemetry by column name; a telemetry
column added elsewhere or a follower built on the corrupted loads (which stalled it at
the start) must not break it.
"""

from __future__ import annotations

import csv

from diffbot_hw.telemetry import COLUMNS
from tools.rigid_demo import parse_args, run


def test_one_lap_at_setup_a_is_driven_and_recorded(tmp_path):
    args = parse_args(["--laps", "1", "--no-plot", "--out", str(tmp_path)])
    tmp_path.mkdir(exist_ok=True)
    laps, series, finished = run(args)
    assert finished and len(laps) == 1
    # the paper's setup A: a lap of about 29 s; millimetres of error on a plant without slip
    assert 25.0 < laps[0].time < 40.0
    assert laps[0].rms < 0.005 and laps[0].max < 0.02
    with open(tmp_path / "telemetry.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    assert tuple(reader.fieldnames) == COLUMNS
    assert len(rows) == len(series["t"])
    assert float(rows[-1]["target_s"]) > 0.0 and rows[-1]["true_x"] == rows[-1]["x"]
