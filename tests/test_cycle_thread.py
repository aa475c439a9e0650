"""With ``sync = "feedback"`` the cycles run in the bus reader thread, and the per-thread
real-time settings (scheduling, affinity) are applied to that thread too."""

from __future__ import annotations

import os

from daemon_fixtures import run_in_process

from diffbot_hw.loop import StopKind


def test_cycles_run_in_the_reader_thread_with_its_affinity(tmp_path):
    cpu = sorted(os.sched_getaffinity(0))[0]
    out = run_in_process(
        tmp_path,
        # simulated ages: the thread is judged here, not a reaction in wall time (the cycles
        # pinned to one CPU of a loaded machine ran late against a wall clock)
        sections={"loop": {"max_duration": 0.3, "cpus": [cpu], "clock": "feedback"}},
        run_timeout=60.0,
    )
    assert out.result.reason is not None
    assert out.result.reason.kind is StopKind.DURATION, out.result.reason
    threads = {r.threadName for r in out.logs.records if "cycle thread" in r.getMessage()}
    lines = [line for line in out.logs.lines() if "cycle thread" in line]
    assert any("CPU affinity: applied" in line for line in lines), out.logs.lines()
    # once, in the bus's reader thread (DriveBus names it "can-rx <bus>")
    assert len(lines) == 1, lines
    assert len(threads) == 1 and next(iter(threads)).startswith("can-rx"), threads
