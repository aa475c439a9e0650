"""Per-cycle timing statistics of the control loop.

Samples go into flat float arrays (amortised growth, no object per cycle); statistics are
computed on demand. ``period`` is the time between consecutive cycle starts, ``jitter``
its deviation from the nominal period, ``latency`` the time from the receipt of the later of the two
encoder frames to the send of the second torque frame.
"""

from __future__ import annotations

import dataclasses
import math
from array import array

import numpy as np


@dataclasses.dataclass(frozen=True)
class Summary:
    """Median, p99 and max of one quantity, in milliseconds."""

    n: int
    median_ms: float
    p99_ms: float
    max_ms: float

    def line(self, name: str) -> str:
        return (
            f"{name}: median {self.median_ms:.3f} ms, p99 {self.p99_ms:.3f} ms, "
            f"max {self.max_ms:.3f} ms (n={self.n})"
        )


def summarize(samples_s: np.ndarray) -> Summary:
    """Summary of ``samples_s`` (seconds); NaN samples (not measured) are skipped."""
    x = np.asarray(samples_s, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Summary(0, float("nan"), float("nan"), float("nan"))
    ms = x * 1e3
    return Summary(
        int(ms.size), float(np.median(ms)), float(np.percentile(ms, 99)), float(ms.max())
    )


class CycleStats:
    """Period, jitter and latency of every cycle of a run, plus late-cycle counters."""

    def __init__(self, nominal_period: float, capacity: int = 1 << 20) -> None:
        if nominal_period <= 0:
            raise ValueError(f"nominal period must be positive, got {nominal_period}")
        self.nominal_period = nominal_period
        self.capacity = capacity
        self._period = array("d")
        self._latency = array("d")
        self._last_start: float | None = None
        self.cycles = 0
        #: Cycles whose period exceeded 1.5 nominal periods (a missed deadline).
        self.late = 0

    def start(self, t: float) -> float:
        """Record a cycle start at monotonic time ``t``; returns the measured period (or NaN)."""
        last = self._last_start
        period = math.nan if last is None else t - last
        self._last_start = t
        self.cycles = cycles = self.cycles + 1
        if period > 1.5 * self.nominal_period:  # (NaN compares False)
            self.late += 1
        if cycles <= self.capacity:  # one sample per start: len(self._period) < capacity
            self._period.append(period)
        return period

    def latency(self, seconds: float) -> None:
        """Record the latency [s] of a cycle's write."""
        if len(self._latency) < self.capacity:
            self._latency.append(seconds)

    def period_summary(self) -> Summary:
        return summarize(np.frombuffer(self._period, dtype=float))

    def jitter_summary(self) -> Summary:
        p = np.frombuffer(self._period, dtype=float)
        return summarize(np.abs(p - self.nominal_period))

    def latency_summary(self) -> Summary:
        return summarize(np.frombuffer(self._latency, dtype=float))
