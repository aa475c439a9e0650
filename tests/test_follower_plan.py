"""The follower with a speed plan and the traction window, closed loop on the rigid-body
plant (setup B's 150 N motors): the paper's request capped by the plan, and the fastest
request the planner allows. The plant's tyres never slip, so nothing but the controller
keeps the robot from beating the plan's time bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_speed_plan import hook, stadium

from controller.follower import PathFollower, RobotState, WheelLimits
from controller.params import (
    SETUP_A_SPEED,
    SETUP_B_SPEED,
    FollowerParams,
    GroundParams,
    SpeedProfile,
)
from controller.path import figure_eight
from controller.spatial import TABLE_I_INERTIA
from controller.speed_plan import MotorLimits, PlanParams, plan_for_follower, plan_speed
from sim.rigid_body import PlantParams, RigidBodyPlant

DT = 0.01


def _laps(speed: SpeedProfile, ground: GroundParams, laps: int = 2):
    path = figure_eight()
    params = FollowerParams(speed=speed, ground=ground)
    plan = plan_speed(path, TABLE_I_INERTIA, ground, MotorLimits(150.0, 5.0),
                      PlanParams(accel_cap=0.9 * params.a_max))  # fmt: skip
    plant = RigidBodyPlant(PlantParams(f_stall=150.0, rolling_coeff=0.01), heading=math.pi / 4)
    follower = PathFollower(path, params, TABLE_I_INERTIA, start_s=0.0, speed_plan=plan)
    s = plant.state
    out, err, t0, min_load = [], [], 0.0, math.inf
    while s.t < 40.0 * laps and len(out) < laps:
        (l1, h1), (l2, h2) = plant.motor_limits()
        cmd = follower.step(RobotState(s.t, s.x, s.y, s.heading, s.v, s.omega),
                            WheelLimits(l1, h1, l2, h2), DT)  # fmt: skip
        if cmd.laps != len(out):
            e = np.array(err)
            out.append((s.t - t0, float(np.sqrt(np.mean(e**2))), float(e.max())))
            t0, err = s.t, []
        min_load = min(min_load, cmd.load_left, cmd.load_right)
        s = plant.step(cmd.f_left, cmd.f_right, DT)
        err.append(path.nearest(s.x, s.y)[1])
    return out, plan, min_load


# Measured: laps 22.6 s, RMS 0.2-0.3 mm, max 0.7-0.9 mm (the paper's controller on the same
# plant: 21.1-21.3 s, RMS 14-17 mm, max 55-80 mm; tests/test_follower.py).
def test_setup_b_request_capped_by_the_plan_tracks_to_the_millimetre() -> None:
    laps, plan, min_load = _laps(SETUP_B_SPEED, GroundParams())
    assert len(laps) == 2
    for t, rms, mx in laps:
        assert abs(t - 22.0) <= 0.1 * 22.0
        assert rms <= 0.003 and mx <= 0.01, (t, rms, mx)
    assert plan.lap_time < 15.0  # the request, not the robot, is what makes it 22 s
    assert min_load > 0.0


# Measured: flying lap 13.86 s against a 13.88 s plan (mu 2.5), 14.84 s against 14.86 s
# (mu 0.8); RMS 0.4 mm, max 1.0-1.1 mm. The robot runs 2-3 mm/s above the plan, which it
# may: the plan carries the motor and traction margins, the follower's windows do not.
# (With the former 0.1 s speed preview it braked early into every turn: 14.22 / 15.47 s.)
@pytest.mark.parametrize("mu", [2.5, 0.8])
def test_fastest_request_drives_the_plan(mu: float) -> None:
    laps, plan, min_load = _laps(SpeedProfile(6.0, 0.0), GroundParams(mu=mu))
    assert len(laps) == 2
    flying = laps[1]
    assert 0.99 * plan.lap_time <= flying[0] <= 1.01 * plan.lap_time, (flying, plan.lap_time)
    for t, rms, mx in laps:
        assert rms <= 0.003 and mx <= 0.01, (t, rms, mx)
    assert min_load > 0.0


# Measured (setup A, 300 N): stadium two laps RMS 6.7 mm, max 22 mm; hook RMS 8.1 mm, max
# 29 mm. Without the plan: 18 / 67 mm on both.
@pytest.mark.parametrize("make", [stadium, hook], ids=["stadium-closed", "hook-open"])
def test_curvature_jumps_at_setup_a(make) -> None:
    path = make()
    params = FollowerParams(speed=SETUP_A_SPEED, speed_planner=True)
    plan = plan_for_follower(path, params, TABLE_I_INERTIA, MotorLimits(300.0, 5.0))
    p0 = path.at(0.0)
    plant = RigidBodyPlant(PlantParams(f_stall=300.0, rolling_coeff=0.01), x=p0.x, y=p0.y,
                           heading=p0.alpha)  # fmt: skip
    follower = PathFollower(path, params, TABLE_I_INERTIA, start_s=0.0, speed_plan=plan)
    follower.set_stop(2 * path.length if path.closed else path.length)
    s, err = plant.state, []
    while s.t < 60.0:
        (l1, h1), (l2, h2) = plant.motor_limits()
        cmd = follower.step(RobotState(s.t, s.x, s.y, s.heading, s.v, s.omega),
                            WheelLimits(l1, h1, l2, h2), DT)  # fmt: skip
        s = plant.step(cmd.f_left, cmd.f_right, DT)
        err.append(path.nearest(s.x, s.y)[1])
        if s.t > 5.0 and abs(s.v) < 0.003:
            break
    assert follower.travelled > (1.9 * path.length if path.closed else 0.95 * path.length)
    if not path.closed:
        # at rest at the end, within the daemon's default finish_distance (0.05 m): the
        # plan's crawl into the end must not halt the robot short of it (it did, 0.10 m)
        end = path.at(path.length)
        assert path.length - follower.travelled < 0.05
        assert math.hypot(s.x - end.x, s.y - end.y) < 0.05
    e = np.array(err)
    assert np.sqrt(np.mean(e**2)) <= 0.015 and e.max() <= 0.05
