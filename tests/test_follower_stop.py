"""The follower comes to rest where it is told to (end of an open path, end of the laps)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from controller.follower import PathFollower, RobotState, WheelLimits
from controller.params import FollowerParams
from controller.path import figure_eight
from diffbot_hw.pathfile import load_path
from sim.rigid_body import PlantParams, RigidBodyPlant

ROOT = Path(__file__).resolve().parents[1]


def run_to_rest(
    path, stop_at: float, decel: float, t_max: float
) -> tuple[RigidBodyPlant, PathFollower, float]:
    start = path.at(0.0)
    plant = RigidBodyPlant(PlantParams(), start.x, start.y, start.alpha, 0.0, 0.0)
    follower = PathFollower(path, FollowerParams(), start_s=0.0)
    follower.set_stop(stop_at, decel)
    state = plant.step(0.0, 0.0, 0.0)
    max_v_near_end = 0.0
    t = 0.0
    while t < t_max:
        (l1, h1), (l2, h2) = plant.motor_limits()
        cmd = follower.step(
            RobotState(t, state.x, state.y, state.heading, state.v, state.omega),
            WheelLimits(l1, h1, l2, h2),
            0.01,
        )
        state = plant.step(cmd.f_left, cmd.f_right, 0.01)
        t += 0.01
        if stop_at - follower.travelled < 0.5:
            max_v_near_end = max(max_v_near_end, abs(state.v))
        if follower.travelled > stop_at - 0.05 and abs(state.v) < 0.01:
            break
    return plant, follower, max_v_near_end


def test_closed_path_stops_at_the_start_after_one_lap() -> None:
    path = figure_eight()
    plant, follower, v_end = run_to_rest(path, path.length, decel=0.5, t_max=60.0)
    state = plant.step(0.0, 0.0, 0.0)
    assert abs(state.v) < 0.01 and abs(state.omega) < 0.05
    assert follower.laps == 1 or follower.travelled > path.length - 0.05
    # Back at the start point (the origin), within the stop tolerance along the path.
    assert math.hypot(state.x, state.y) < 0.05  # measured 0.015 m
    # Half a metre before the end it is already slow (the cap there is 0.46 m/s,
    # plus the lag of the eq. (14) speed loop).
    assert v_end < 0.8  # measured 0.60


def test_open_path_stops_before_its_end_and_stays() -> None:
    path = load_path(ROOT / "config" / "paths" / "example_open.toml")
    plant, follower, _ = run_to_rest(path, path.length, decel=0.5, t_max=60.0)
    state = plant.step(0.0, 0.0, 0.0)
    end = path.at(path.length)
    assert abs(state.v) < 0.01
    assert math.hypot(state.x - end.x, state.y - end.y) < 0.05  # measured 0.007 m


def test_set_stop_validates() -> None:
    follower = PathFollower(figure_eight())
    with pytest.raises(ValueError, match="finite"):
        follower.set_stop(float("nan"))
    with pytest.raises(ValueError, match="> 0"):
        follower.set_stop(10.0, decel=0.0)


def test_absurd_target_speed_costs_one_step_not_a_hang() -> None:
    path = figure_eight()
    follower = PathFollower(path, FollowerParams(), start_s=0.0)
    limits = WheelLimits(-300.0, 300.0, -300.0, 300.0)
    follower.step(RobotState(0.0, 0.0, 0.0, math.pi / 4, 0.0, 0.0), limits, 0.01)
    # A corrupt encoder frame can read 1e30 m/s; the target then jumps by laps at once.
    follower.step(RobotState(0.01, 0.0, 0.0, math.pi / 4, 1e30, 0.0), limits, 0.01)
    cmd = follower.step(RobotState(0.02, 0.0, 0.0, math.pi / 4, 1e30, 0.0), limits, 0.01)
    assert follower.laps > 10**20
    assert 0.0 <= cmd.s < path.length
    assert math.isfinite(cmd.f_left) and math.isfinite(cmd.f_right)
