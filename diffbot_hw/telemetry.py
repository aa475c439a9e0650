"""Per-cycle telemetry written off the control loop's hot path.

The loop hands each record (a tuple of floats/ints/strings in :data:`COLUMNS` order) to
:meth:`TelemetryWriter.put`; a background thread formats and writes the CSV, so disk
latency never reaches the control cycle. Nothing is dropped: ``close`` drains what is left
and flushes before returning.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

from diffbot_hw.background import BackgroundWriter

#: Column names of the daemon's telemetry CSV, SI units (m, rad, s, N, m/s, rad/s).
COLUMNS: tuple[str, ...] = (
    "t",
    "x",
    "y",
    "heading",
    "v",
    "omega",
    "target_x",
    "target_y",
    "target_heading",
    "target_s",
    "v_cmd",
    "cross_track_error",
    "heading_error",
    "f_left",
    "f_right",
    "f_left_lo",
    "f_left_hi",
    "f_right_lo",
    "f_right_hi",
    "tau_env",
    "fx_env",
    "feasibility",
    "sat_left",
    "sat_right",
    "lap",
    "period",
    "latency",
    "true_x",
    "true_y",
    "true_heading",
)


class TelemetryWriter(BackgroundWriter):
    """Background CSV writer for one record per control cycle.

    ``put`` is safe to call from the control thread at 1 kHz: it only appends the record
    the caller already built (see :mod:`diffbot_hw.background`). ``transform``, if given,
    completes each record in the writer thread (derived columns that cost time).
    """

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str] = COLUMNS,
        flush_interval: float = 0.2,
        transform: Callable[[tuple], tuple] | None = None,
    ) -> None:
        super().__init__("telemetry", flush_interval)
        self.transform = transform
        self.path = Path(path)
        self.columns = tuple(columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO = self.path.open("w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        self._csv.writerow(self.columns)
        self.start()

    @property
    def records_written(self) -> int:
        return self.written

    def write(self, record: tuple) -> None:
        if self.transform is not None:
            record = self.transform(record)
        if len(record) != len(self.columns):
            raise ValueError(
                f"telemetry record has {len(record)} fields, the header has {len(self.columns)}"
            )
        self._csv.writerow(record)

    def flush_sink(self) -> None:
        self._file.flush()

    def close_sink(self) -> None:
        self._file.close()
