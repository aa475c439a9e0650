"""``sync = "timer"``: the odometry steps on encoder pairs on the drives' time base
(ControlLoop._timer_odometry_input), not on the timer's. Checked against GyroOdometry's slip
flag on a robot driving straight whose drives publish every 10 ms while the 10 ms timer's
phase sits on their publishing instant (issue 14: the gyro was dropped as faulty in a
real-time timer run): differenced over the timer's period, as the loop did, the same data
flags slip in most cycles."""

from __future__ import annotations

import types

import numpy as np

from diffbot_hw.loop import ControlLoop, LoopOptions
from diffbot_hw.motor import Stamped
from diffbot_hw.odometry import GyroOdometry, GyroOdometryParams

PERIOD = 0.01
M_PER_TURN = 0.02  # [m] of wheel travel per motor turn


class _Axis:
    """The part of an Axis the trigger and the timer's odometry input use."""

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.bus = None  # no DriveBus: the loop's sends are not corked
        self.encoder: Stamped | None = None

    def receive(self, pos_turns: float, t: float) -> None:
        self.encoder = Stamped(types.SimpleNamespace(pos=pos_turns, vel=0.0), t)

    def turns_to_metres(self, turns: float) -> float:
        return turns * M_PER_TURN


def _run(on_pairs: bool, seconds: float = 6.0, speed: float = 1.0) -> tuple[int, float]:
    """(slip-flagged steps, travel [m]) of GyroOdometry driving straight at ``speed``
    [m/s] for ``seconds``: the left drive's frame received 0.1 ms after each 10 ms
    publish, the right's 50 us later; the timer's cycles 20 us before the left's receipt
    with 0.1 ms of jitter; gyro and accelerometer read the truth, 0 rad/s and 0 m/s^2."""
    rng = np.random.default_rng(3)
    left, right = _Axis(0), _Axis(1)
    loop = ControlLoop(left, right, types.SimpleNamespace(), 0.6, LoopOptions(sync="timer"))
    odo = GyroOdometry(GyroOdometryParams(track=0.6))
    frames = [
        (k * PERIOD + 0.1e-3 + 50e-6 * i, axis, speed * k * PERIOD / M_PER_TURN)
        for k in range(round(seconds / PERIOD) + 2)
        for i, axis in enumerate((left, right))
    ]
    prev = None
    slip = 0
    for k in range(1, round(seconds / PERIOD)):
        now = k * PERIOD + 0.1e-3 - 20e-6 + rng.normal(0.0, 1e-4)
        while frames and frames[0][0] <= now:  # the reader thread's receipts
            t, axis, pos = frames.pop(0)
            axis.receive(pos, t)
            loop._on_encoder(axis, axis.encoder)
        p_l = left.turns_to_metres(left.encoder.value.pos)
        p_r = right.turns_to_metres(right.encoder.value.pos)
        if on_pairs:
            dt, p_l, p_r = loop._timer_odometry_input(p_l, p_r)
            if dt is None:
                continue
        else:  # as before: the latest estimates over the timer's measured period
            dt = PERIOD if prev is None else now - prev
        prev = now
        slip += odo.update(p_l, p_r, dt, 0.0, 0.0, 0.0).slip
    return slip, odo.pose.x


def test_a_timer_on_the_feedback_phase_sees_no_slip_when_stepping_on_pairs() -> None:
    before, _ = _run(on_pairs=False)
    assert before > 100  # the reference: the false slip of issue 14
    slip, travel = _run(on_pairs=True)
    assert slip == 0
    assert abs(travel - 6.0) < 0.05  # every pair's travel counted once
