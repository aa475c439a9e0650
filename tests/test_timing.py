"""Cycle statistics against hand-built sample sets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diffbot_hw.realtime import RealtimeRequest, apply, release
from diffbot_hw.timing import CycleStats, summarize


def test_period_jitter_and_late_cycles() -> None:
    stats = CycleStats(nominal_period=0.01)
    starts = np.cumsum([0.0] + [0.01] * 98 + [0.02])  # one late cycle at the end
    for t in starts:
        stats.start(float(t))
    assert stats.cycles == 100
    assert stats.late == 1
    period = stats.period_summary()
    assert period.n == 99  # the first cycle has no period
    assert period.median_ms == pytest.approx(10.0)
    assert period.max_ms == pytest.approx(20.0)
    assert stats.jitter_summary().max_ms == pytest.approx(10.0)
    assert stats.jitter_summary().median_ms == pytest.approx(0.0, abs=1e-9)


def test_latency_percentiles_match_numpy() -> None:
    rng = np.random.default_rng(1)
    lat = rng.exponential(2e-4, 1000)
    stats = CycleStats(0.01)
    for x in lat:
        stats.latency(float(x))
    s = stats.latency_summary()
    assert s.p99_ms == pytest.approx(np.percentile(lat, 99) * 1e3)
    assert s.median_ms == pytest.approx(np.median(lat) * 1e3)


def test_empty_summary_is_nan_not_an_error() -> None:
    s = summarize(np.array([]))
    assert s.n == 0 and math.isnan(s.median_ms)


def test_capacity_bounds_memory() -> None:
    stats = CycleStats(0.01, capacity=10)
    for i in range(100):
        stats.start(i * 0.01)
        stats.latency(1e-4)
    assert stats.period_summary().n == 9 and stats.latency_summary().n == 10
    assert stats.cycles == 100


def test_realtime_refusals_are_reported_not_raised() -> None:
    # Priority 99 on a CPU set that cannot exist: must report, never raise.
    req = RealtimeRequest(priority=0, cpus=(10_000,), lock_memory=False, freeze_gc=True)
    report = apply(req)
    try:
        names = {name: ok for name, ok, _ in report.items}
        assert names["CPU affinity"] is False
        assert names["gc"] is True
        assert not report.all_applied
        assert any("NOT applied" in line for line in report.lines())
    finally:
        release(req)


def test_release_gives_the_thread_its_scheduling_and_cpus_back() -> None:
    """A process that runs daemons one after another must not keep the first one's
    SCHED_FIFO and pinning (its later children would inherit them)."""
    import os

    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    cpus = os.sched_getaffinity(0)
    req = RealtimeRequest(priority=10, cpus=(min(cpus),), lock_memory=False, freeze_gc=False)
    report = apply(req)
    try:
        applied = {name: ok for name, ok, _ in report.items}
        if not applied.get("SCHED_FIFO"):
            pytest.skip("SCHED_FIFO refused here (no CAP_SYS_NICE)")
        assert os.sched_getscheduler(0) == os.SCHED_FIFO
        assert os.sched_getaffinity(0) == {min(cpus)}
    finally:
        release(req, report)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    assert os.sched_getaffinity(0) == cpus
