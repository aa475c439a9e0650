"""``[loop] clock = "feedback"``: ages in simulated time, a wall-clock liveness limit.

The clock on its own (a fake wall clock), the config rule, and the daemon against the
lockstep plant in process: a plant stalled for longer than the feedback timeout ends a
wall-clock run but not a feedback-clock one, whose telemetry is that of a run without
the stall; a plant that stops sending ends the run through the liveness limit with zero
torque, then IDLE.
"""

from __future__ import annotations

import time

import pytest
from daemon_fixtures import PlantBusTap, run_in_process, when_driving

from diffbot_hw.clock import FeedbackClock
from diffbot_hw.config import ConfigError
from diffbot_hw.loop import LoopOptions, StopKind
from diffbot_hw.protocol.codec import Cmd, Decoded, FrameKind
from sim.plant import GroundTruth, Plant
from sim.scenario import SimConfig

ENC = int(Cmd.GET_ENCODER_ESTIMATES)
HB = int(Cmd.HEARTBEAT)


class FakeWall:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def frame(node: int, cmd: int = ENC) -> Decoded:
    return Decoded(FrameKind.OK, node, cmd, None)


def test_advances_one_period_per_complete_pair():
    wall = FakeWall()
    clock = FeedbackClock(0.01, (0, 1), liveness=2.0, wall=wall)
    assert clock() == 0.0
    clock.on_frame(None, frame(0), 0.0)
    clock.on_frame(None, frame(0), 0.0)  # the same axis twice is still half a pair
    clock.on_frame(None, frame(0, HB), 0.0)  # heartbeats do not count
    clock.on_frame(None, frame(5), 0.0)  # nor another node's encoder frames
    assert clock() == 0.0
    wall.t += 1.5  # wall time within the liveness limit does not count
    clock.on_frame(None, frame(1), 0.0)
    assert clock() == pytest.approx(0.01)
    for _ in range(99):
        clock.on_frame(None, frame(1), 0.0)
        clock.on_frame(None, frame(0), 0.0)
    assert clock.pairs == 100
    assert clock() == pytest.approx(1.0)


def test_runs_at_wall_rate_after_the_liveness_limit_and_stays_monotonic():
    wall = FakeWall()
    clock = FeedbackClock(0.01, (0, 1), liveness=2.0, wall=wall)
    clock.on_frame(None, frame(0), 0.0)
    clock.on_frame(None, frame(1), 0.0)
    wall.t += 2.0
    assert clock() == pytest.approx(0.01)
    wall.t += 0.5  # 0.5 s beyond the limit: time runs on
    assert clock() == pytest.approx(0.51)
    before = clock()
    clock.on_frame(None, frame(0), 0.0)
    clock.on_frame(None, frame(1), 0.0)  # the plant came back: one more period
    assert clock() == pytest.approx(before + 0.01)
    assert clock() >= before


def test_feedback_clock_needs_feedback_sync():
    with pytest.raises(ValueError, match="sync"):
        LoopOptions(sync="timer", clock="feedback")
    with pytest.raises(ValueError, match="clock"):
        LoopOptions(clock="simulated")


def test_config_error_names_the_key(tmp_path):
    from daemon_fixtures import daemon_config

    with pytest.raises(ConfigError, match="loop"):
        daemon_config("x", tmp_path / "t.csv", loop={"sync": "timer", "clock": "feedback"})


# ---- against the plant --------------------------------------------------------------------

STALL_AT = 0.5  # [s] simulated, after the loop began driving
STALL = 0.6  # [s] of wall time: 3x the file's feedback_timeout (0.2 s)
DURATION = 1.5  # [s] simulated


def _stall(plant: Plant, gt: GroundTruth) -> None:
    time.sleep(STALL)  # the plant's thread: an overloaded machine


#: [s of wall time] the plant's wait for a cycle's commands before it holds the last ones:
#: the runs compared here must stay in lockstep on a loaded machine, where an answer can
#: take longer than the default 50 ms (which then steps the plant on wall time)
LOCKSTEP_TIMEOUT = 1.0


def _run(tmp, clock: str, hook=None, **loop):
    return run_in_process(
        tmp,
        sim=SimConfig(lockstep_timeout=LOCKSTEP_TIMEOUT),
        sections={"loop": {"clock": clock, "max_duration": DURATION, **loop}},
        plant_hook=hook,
        run_timeout=60.0,
    )


@pytest.fixture(scope="module")
def unstalled(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("unstalled"), "feedback")


def test_a_stall_ends_a_wall_clock_run(tmp_path):
    out = _run(tmp_path, "wall", when_driving(STALL_AT, _stall))
    assert out.result.reason is not None
    assert out.result.reason.kind is StopKind.FEEDBACK_LOST, out.result.reason


def test_a_stall_does_not_change_a_feedback_clock_run(tmp_path, unstalled):
    out = _run(tmp_path, "feedback", when_driving(STALL_AT, _stall))
    assert out.result.reason is not None
    assert out.result.reason.kind is StopKind.DURATION, out.result.reason
    assert unstalled.result.reason.kind is StopKind.DURATION, unstalled.result.reason
    assert len(out.rows) == len(unstalled.rows) >= DURATION / out.period
    skip = {"period", "latency"}  # measured, not simulated
    for i, (a, b) in enumerate(zip(out.rows, unstalled.rows, strict=True)):
        diff = {k: (a[k], b[k]) for k in a if k not in skip and a[k] != b[k]}
        assert not diff, (i, diff)


def test_a_dead_plant_ends_a_feedback_clock_run_through_the_liveness_limit(tmp_path):
    cut_at: list[float] = []

    def cut_node_1(plant: Plant, gt: GroundTruth) -> None:
        tap = plant.bus
        assert isinstance(tap, PlantBusTap)
        tap.cut(1, gt.t)  # node 1 falls silent: no more complete encoder pairs
        cut_at.append(time.monotonic())

    out = _run(
        tmp_path, "feedback", when_driving(STALL_AT, cut_node_1), liveness_timeout=0.5,
        max_duration=30.0,
    )  # fmt: skip
    reason = out.result.reason
    assert reason is not None and reason.kind is StopKind.FEEDBACK_LOST, reason
    assert "encoder" in reason.detail or "heartbeat" in reason.detail, reason.detail
    assert cut_at
    for node in (0, 1):
        t_zero, t_idle = out.trace.stop_sequence(node)
        # the trace's send times are wall time: the stop waited for the liveness limit
        assert t_zero - cut_at[0] >= 0.5 - 0.05
        assert t_zero <= t_idle
