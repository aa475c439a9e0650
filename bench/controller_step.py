"""Median and p99 wall time of PathFollower.step and of the UKF alone.

Runs the follower in closed loop on the rigid-body plant (setup A, corrupted inertia) so
the timed calls see realistic states, feasibility cases and UKF inputs; only the
controller calls are timed. ``--window motor`` times the paper's motor-only window,
``--plan`` adds a speed plan (controller.speed_plan) to the follower.
Usage: ``python bench/controller_step.py [--cycles N] [--window ground|motor] [--plan]``.
"""

from __future__ import annotations

import argparse
import gc
import math
import time

from _common import report

from controller.follower import PathFollower, RobotState, WheelLimits
from controller.params import WHEEL_WINDOWS, FollowerParams
from controller.path import figure_eight
from controller.spatial import TABLE_I_INERTIA, corrupted
from controller.speed_plan import MotorLimits, PlanParams, plan_speed
from controller.ukf import EnvironmentUKF
from sim.rigid_body import PlantParams, RigidBodyPlant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--window", choices=WHEEL_WINDOWS, default="ground")
    ap.add_argument("--plan", action="store_true")
    args = ap.parse_args()

    path = figure_eight()
    plant_params = PlantParams(rolling_coeff=0.01)
    plant = RigidBodyPlant(plant_params, heading=math.pi / 4)
    params = FollowerParams(wheel_window=args.window)
    plan = None
    if args.plan:
        motor = MotorLimits(plant_params.f_stall, plant_params.v_max)
        plan = plan_speed(path, TABLE_I_INERTIA, params.ground, motor, PlanParams(accel_cap=1.8))
    follower = PathFollower(
        path, params, corrupted(0), speed_plan=plan, load_inertia=TABLE_I_INERTIA
    )
    dt = 0.01
    step_t: list[float] = []
    ukf_inputs = []
    gc.disable()
    try:
        st = plant.state
        for _ in range(args.cycles):
            (l1, h1), (l2, h2) = plant.motor_limits()
            rs = RobotState(st.t, st.x, st.y, st.heading, st.v, st.omega)
            lim = WheelLimits(l1, h1, l2, h2)
            t0 = time.perf_counter()
            cmd = follower.step(rs, lim, dt)
            step_t.append(time.perf_counter() - t0)
            ukf_inputs.append((st.omega, st.v, cmd.f_left, cmd.f_right))
            st = plant.step(cmd.f_left, cmd.f_right, dt)

        ukf = EnvironmentUKF()
        ukf_t: list[float] = []
        inertia = TABLE_I_INERTIA
        for w, v, f1, f2 in ukf_inputs:
            t0 = time.perf_counter()
            ukf.step(0.01 * w, 0.01 * v, -0.3 * f1 + 0.3 * f2, f1 + f2, 0.0, inertia)
            ukf_t.append(time.perf_counter() - t0)
    finally:
        gc.enable()
    report("PathFollower.step", step_t[10:])
    report("EnvironmentUKF.step", ukf_t[10:])


if __name__ == "__main__":
    main()
