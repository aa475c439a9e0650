"""Timer-driven odometry (``sync = "timer"``): each wheel's latest encoder estimate carried
to the cycle's time (timing.position_at), checked against GyroOdometry's slip flag on a
robot driving straight, sampled by a timer whose phase sits on a drive's publishing
instant (issue 14: the gyro dropped as faulty in a real-time timer run)."""

from __future__ import annotations

import numpy as np

from diffbot_hw.odometry import GyroOdometry, GyroOdometryParams
from diffbot_hw.timing import position_at


def test_position_at_carries_the_estimate_with_its_own_speed() -> None:
    assert abs(position_at(2.0, 1.5, received=10.0, now=10.004) - 2.006) < 1e-12
    assert position_at(2.0, -1.5, received=10.0, now=10.0) == 2.0


def _timer_run(carry: bool, seconds: float = 6.0, speed: float = 1.0) -> int:
    """Slip-flagged cycles of GyroOdometry on a straight run at ``speed`` [m/s]. The drives
    publish every 10 ms on their own phases (left at 0, right 3 ms later) and each frame
    is stamped on receipt 0.1 ms later with 20 us of jitter; a 10 ms timer with 0.1 ms of
    jitter samples them, its phase 20 us before the left's frames. The gyro and the
    accelerometer read the truth: 0 rad/s and 0 m/s^2."""
    rng = np.random.default_rng(3)
    period = 0.01
    odo = GyroOdometry(GyroOdometryParams(track=0.6))
    prev = None
    slip = 0
    for k in range(1, round(seconds / period)):
        now = k * period + 0.1e-3 - 20e-6 + rng.normal(0.0, 1e-4)
        positions = []
        for phase in (0.0, 3e-3):
            n = int(np.floor((now - phase - 0.1e-3) / period))  # frames received by now
            sent = n * period + phase
            stamp = sent + 0.1e-3 + rng.normal(0.0, 20e-6)
            x = speed * sent
            positions.append(position_at(x, speed, stamp, now) if carry else x)
        dt = period if prev is None else now - prev
        prev = now
        slip += odo.update(*positions, dt, 0.0, 0.0, 0.0).slip
    return slip


def test_a_timer_phase_on_the_feedback_is_no_slip_once_carried_to_the_cycle() -> None:
    assert _timer_run(carry=False) > 100  # as the loop did: the false slip of issue 14
    assert _timer_run(carry=True) == 0
