"""The telemetry writer keeps every record and its order."""

from __future__ import annotations

import csv
import threading

import pytest

from diffbot_hw.telemetry import COLUMNS, TelemetryWriter


def test_every_record_written_in_order_from_another_thread(tmp_path) -> None:
    path = tmp_path / "sub" / "run.csv"
    writer = TelemetryWriter(path, columns=("i", "x"), flush_interval=0.001)

    def produce() -> None:
        for i in range(5000):
            writer.put((i, i * 0.5))

    t = threading.Thread(target=produce)
    t.start()
    t.join()
    writer.close()
    rows = list(csv.reader(path.open()))
    assert rows[0] == ["i", "x"]
    assert [int(r[0]) for r in rows[1:]] == list(range(5000))
    assert float(rows[-1][1]) == 4999 * 0.5
    assert writer.records_written == 5000


def test_wrong_width_is_an_error_not_a_silent_shift(tmp_path) -> None:
    writer = TelemetryWriter(tmp_path / "x.csv", columns=("a", "b"), flush_interval=10)
    writer.put((1,))
    with pytest.raises(ValueError, match="1 fields, the header has 2"):
        writer.close()


def test_default_columns_are_unique_and_include_the_issue_fields() -> None:
    assert len(set(COLUMNS)) == len(COLUMNS)
    for name in ("t", "cross_track_error", "tau_env", "fx_env", "latency", "f_left_lo"):
        assert name in COLUMNS
