"""Planning time of controller.speed_plan.plan_speed (computed once per loaded path).

Plans the default 30.5 m figure eight (setup B's 150 N motors, the PyBullet robot's
ground) repeatedly and prints median/p99 wall time, the flying-lap bound and, for the
ablation, the motor-only plan. Usage: ``python bench/speed_planner.py [--runs N]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from _common import percentile

from controller.params import GroundParams
from controller.path import figure_eight
from controller.spatial import TABLE_I_INERTIA
from controller.speed_plan import MotorLimits, PlanParams, plan_speed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--ds", type=float, default=PlanParams().ds)
    args = ap.parse_args()
    path = figure_eight()
    motor = MotorLimits(150.0, 5.0)
    cases = [
        ("ground mu 2.5", GroundParams(), PlanParams(ds=args.ds, accel_cap=1.8)),
        ("ground mu 0.8", GroundParams(mu=0.8), PlanParams(ds=args.ds, accel_cap=1.8)),
        ("no margins mu 2.5", GroundParams(traction_margin=1.0, motor_margin=1.0,
                                           min_wheel_load=0.0), PlanParams(ds=args.ds)),
        ("no margins mu 0.8", GroundParams(mu=0.8, traction_margin=1.0, motor_margin=1.0,
                                           min_wheel_load=0.0), PlanParams(ds=args.ds)),
        ("motor only", GroundParams(motor_margin=1.0), PlanParams(ds=args.ds, motor_only=True)),
    ]  # fmt: skip
    print(f"path {path.length:.2f} m, ds {args.ds} m, {args.runs} runs each")
    for name, ground, params in cases:
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            plan = plan_speed(path, TABLE_I_INERTIA, ground, motor, params)
            times.append(time.perf_counter() - t0)
        ms = [t * 1e3 for t in times]
        print(
            f"{name:<18} median {statistics.median(ms):7.1f} ms  p99 {percentile(ms, 99):7.1f} ms"
            f"  flying lap {plan.lap_time:6.2f} s  v {plan.v_plan.min():.2f}-"
            f"{plan.v_plan.max():.2f} m/s"
        )


if __name__ == "__main__":
    main()
