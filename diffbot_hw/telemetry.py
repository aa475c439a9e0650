"""Per-cycle telemetry written off the control loop's hot path.

The loop hands each record (a tuple of floats/ints/strings in :data:`COLUMNS` order) to
:meth:`TelemetryWriter.put`, which only appends to a lock-free deque. A background thread
formats and writes the CSV, so disk latency never reaches the control cycle. Nothing is
dropped: :meth:`close` drains what is left and flushes before returning.
"""

from __future__ import annotations

import collections
import csv
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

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


class TelemetryWriter:
    """Background CSV writer for one record per control cycle.

    ``put`` is safe to call from the control thread at 1 kHz: ``deque.append`` is atomic
    under the GIL and allocates only the record the caller already built.
    """

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str] = COLUMNS,
        flush_interval: float = 0.2,
    ) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        self._queue: collections.deque[tuple] = collections.deque()
        self._wake = threading.Event()
        self._stop = False
        self._flush_interval = flush_interval
        self.records_written = 0
        self.error: BaseException | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO = self.path.open("w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        self._csv.writerow(self.columns)
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def put(self, record: tuple) -> None:
        """Queue one record (same length and order as ``columns``)."""
        self._queue.append(record)

    def _drain(self) -> None:
        queue = self._queue
        write = self._csv.writerow
        width = len(self.columns)
        while queue:
            record = queue.popleft()
            if len(record) != width:
                raise ValueError(
                    f"telemetry record has {len(record)} fields, the header has {width}"
                )
            write(record)
            self.records_written += 1

    def _run(self) -> None:
        # A failing write must not take the control loop down with it: keep the error
        # and raise it from close(), where the daemon reports it.
        try:
            while not self._stop:
                self._wake.wait(self._flush_interval)
                self._wake.clear()
                self._drain()
                self._file.flush()
        except Exception as exc:  # noqa: BLE001
            self.error = exc

    def close(self) -> None:
        """Stop the writer thread, write everything queued and close the file."""
        if self._file.closed:
            return
        self._stop = True
        self._wake.set()
        self._thread.join()
        try:
            if self.error is None:
                self._drain()
        finally:
            self._file.close()
        if self.error is not None:
            raise self.error

    def __enter__(self) -> TelemetryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
