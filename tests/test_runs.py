"""Per-lap summaries from a telemetry file built by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.path import figure_eight
from diffbot_hw.telemetry import COLUMNS, TelemetryWriter
from tools.runs import format_laps, lap_summary, plot_run, read_telemetry


@pytest.fixture(scope="module")
def path():
    return figure_eight()


def write_run(tmp_path, path, offsets, with_truth: bool):
    """Two laps at 1 m/s along the path, the pose pushed sideways by offsets(t) [m]."""
    dt = 0.01
    n_lap = int(round(path.length / dt))  # one metre per second
    writer = TelemetryWriter(tmp_path / "run.csv")
    rows = []
    for i in range(2 * n_lap + 50):
        t = i * dt
        travelled = min(t, 2 * path.length - 1e-9)
        lap, s = divmod(travelled, path.length)
        pt = path.at(s)
        e = offsets(t)
        x, y = pt.x - e * pt.dy, pt.y + e * pt.dx  # left normal of the tangent
        rec = {c: 0.0 for c in COLUMNS}
        rec.update(
            t=t, x=x, y=y, heading=pt.alpha, v=1.0, target_x=pt.x, target_y=pt.y,
            target_heading=pt.alpha, target_s=s, cross_track_error=abs(e),
            heading_error=0.01, f_left_lo=-300.0, f_left_hi=300.0, f_right_lo=-300.0,
            f_right_hi=300.0, feasibility="INSIDE", lap=int(lap),
            sat_left=1 if (i % 10 == 0 and lap == 1) else 0,
            true_x=x if with_truth else math.nan, true_y=y if with_truth else math.nan,
            true_heading=pt.alpha if with_truth else math.nan,
        )  # fmt: skip
        writer.put(tuple(rec[c] for c in COLUMNS))
        rows.append(rec)
    writer.close()
    return tmp_path / "run.csv", n_lap


def test_lap_times_errors_and_saturation(tmp_path, path) -> None:
    csv_path, n_lap = write_run(tmp_path, path, lambda t: 0.02 * math.sin(t), with_truth=True)
    tel = read_telemetry(csv_path)
    laps = lap_summary(tel, path)
    assert [lap.lap for lap in laps] == [1, 2]
    assert laps[0].time == pytest.approx(path.length, abs=0.011)
    # Independent reference: the offsets themselves over each lap's samples.
    t = np.arange(2 * n_lap + 50) * 0.01
    e = np.abs(0.02 * np.sin(t))
    lap0 = np.floor(np.minimum(t, 2 * path.length - 1e-9) / path.length) == 0
    assert laps[0].rms == pytest.approx(np.sqrt(np.mean(e[lap0] ** 2)), rel=1e-9)
    assert laps[0].max == pytest.approx(e[lap0].max(), rel=1e-9)
    # The true pose equals the daemon's here, so the recomputed error matches the column
    # up to the table interpolation of at(s) that placed the points (<= 1.33e-4 m, see
    # controller/path.py): nearest() measures to the exact curve.
    assert laps[0].true_rms == pytest.approx(laps[0].rms, abs=1.4e-4)
    assert laps[0].saturated == 0.0
    assert laps[1].saturated == pytest.approx(0.1, abs=0.01)
    assert math.degrees(laps[1].heading_rms) == pytest.approx(math.degrees(0.01))
    assert all(lap.complete for lap in laps)
    assert "true RMS" in format_laps(laps)
    png = plot_run(tel, path, tmp_path / "run.png", "test")
    assert png.stat().st_size > 10_000


def test_without_truth_the_columns_are_left_out(tmp_path, path) -> None:
    csv_path, _ = write_run(tmp_path, path, lambda t: 0.0, with_truth=False)
    laps = lap_summary(read_telemetry(csv_path), path)
    assert math.isnan(laps[0].true_rms)
    assert "true RMS" not in format_laps(laps)
