"""Closed-loop demo of the controller alone on the rigid-body plant (no bus, no PyBullet).

Reproduces the paper's Section IV experiment without PyBullet: the figure-eight, setup A
or B, the inertia estimate corrupted by the lap schedule of IV.A, five laps by default.
Prints a progress line and a per-lap summary, writes ``telemetry.csv`` (the daemon's
column set, :data:`diffbot_hw.telemetry.COLUMNS`) and ``demo.png`` into ``--out``.

    python -m tools.rigid_demo [--setup A|B] [--laps N] [--out DIR] [--rule robust|paper]
                         [--no-env] [--no-feasibility] [--no-corruption]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from controller.follower import PathFollower, RobotState, WheelLimits
from controller.params import SETUP_A_SPEED, SETUP_B_SPEED, FollowerParams
from controller.path import figure_eight
from controller.spatial import TABLE_I_INERTIA, corrupted
from diffbot_hw.telemetry import COLUMNS, TelemetryWriter
from diffbot_hw.torque_model import TorqueModel
from sim.rigid_body import PlantParams, RigidBodyPlant

DT = 0.01
SETUPS = {
    # stall force [N], speed profile, the paper's lap time [s]
    "A": (300.0, SETUP_A_SPEED, 29.0),
    "B": (150.0, SETUP_B_SPEED, 22.0),
}


@dataclass
class LapStats:
    lap: int
    time: float
    rms: float
    max: float
    saturated: float


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="python -m tools.rigid_demo", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--setup", choices=sorted(SETUPS), default="A")
    ap.add_argument("--laps", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("out/rigid_demo"))
    ap.add_argument("--rule", choices=["robust", "paper"], default="robust")
    ap.add_argument("--no-env", action="store_true", help="no environmental-force estimate")
    ap.add_argument(
        "--no-feasibility", action="store_true", help="plain per-wheel saturation (Fig. 8)"
    )
    ap.add_argument("--no-corruption", action="store_true", help="true inertia estimate")
    ap.add_argument("--rolling", type=float, default=0.01, help="plant rolling coefficient")
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args(argv)
    if args.laps < 1:
        ap.error("--laps must be >= 1")
    return args


def run(args: argparse.Namespace) -> tuple[list[LapStats], dict[str, list[float]], bool]:
    stall, speed, lap_nominal = SETUPS[args.setup]
    path = figure_eight()
    plant = RigidBodyPlant(
        PlantParams(f_stall=stall, v_max=5.0, rolling_coeff=args.rolling), heading=math.pi / 4
    )
    motor = TorqueModel(stall_force=stall, no_load_speed=5.0)
    params = FollowerParams(
        speed=speed,
        feasibility_rule=args.rule,
        estimate_environment=not args.no_env,
        feasibility=not args.no_feasibility,
    )
    schedule = not args.no_corruption
    # the estimate is corrupted per lap (IV.A); the wheel loads of the traction window are
    # the physical robot's
    follower = PathFollower(
        path, params, corrupted(0) if schedule else TABLE_I_INERTIA, load_inertia=TABLE_I_INERTIA
    )
    t_max = 2.0 * lap_nominal * args.laps
    series: dict[str, list[float]] = {
        k: [] for k in ("t", "x", "y", "err", "fl", "fr", "fl_lo", "fl_hi", "fr_lo", "fr_hi")
    }
    laps: list[LapStats] = []
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    y1 = params.y_left
    s = plant.state
    lap_start, sq, mx, n, n_sat, done = 0.0, 0.0, 0.0, 0, 0, 0
    next_progress = 0.0
    with TelemetryWriter(out / "telemetry.csv") as tel:
        while s.t < t_max and done < args.laps:
            v1, v2 = s.v - s.omega * y1, s.v + s.omega * y1
            (l1, h1), (l2, h2) = motor.window(v1), motor.window(v2)
            state = RobotState(s.t, s.x, s.y, s.heading, s.v, s.omega)
            cmd = follower.step(state, WheelLimits(l1, h1, l2, h2), DT)
            if cmd.laps != done:
                laps.append(LapStats(done + 1, s.t - lap_start, math.sqrt(sq / n), mx, n_sat / n))
                done, lap_start, sq, mx, n, n_sat = cmd.laps, s.t, 0.0, 0.0, 0, 0
                if schedule:
                    follower.set_inertia(corrupted(done))
                if done >= args.laps:
                    break
            err = path.nearest(s.x, s.y)[1]
            sat_l = cmd.f_left in (l1, h1)
            sat_r = cmd.f_right in (l2, h2)
            n += 1
            n_sat += sat_l or sat_r
            sq += err * err
            mx = max(mx, err)
            # by name: columns this plant has no value for (IMU, plan, ...) are NaN
            record = dict(
                t=s.t, x=s.x, y=s.y, heading=s.heading, v=s.v, omega=s.omega,
                target_x=cmd.target_x, target_y=cmd.target_y,
                target_heading=cmd.target_heading, target_s=cmd.s, v_cmd=cmd.v_cmd,
                cross_track_error=err, heading_error=cmd.heading_error,
                f_left=cmd.f_left, f_right=cmd.f_right, f_left_lo=l1, f_left_hi=h1,
                f_right_lo=l2, f_right_hi=h2, tau_env=cmd.tau_env, fx_env=cmd.fx_env,
                feasibility=cmd.case.value, sat_left=int(sat_l), sat_right=int(sat_r),
                lap=cmd.laps, period=DT, latency=0.0, true_x=s.x, true_y=s.y,
                true_heading=s.heading,
            )  # fmt: skip
            tel.put(tuple(record.get(c, math.nan) for c in COLUMNS))
            for k, val in zip(
                series, (s.t, s.x, s.y, err, cmd.f_left, cmd.f_right, l1, h1, l2, h2), strict=True
            ):
                series[k].append(val)
            if s.t >= next_progress:
                print(
                    f"\r  t {s.t:6.1f} s  lap {done + 1}/{args.laps}  v {s.v:4.2f} m/s"
                    f"  cross-track {1000 * err:6.1f} mm",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )
                next_progress += 1.0
            s = plant.step(cmd.f_left, cmd.f_right, DT)
    print(file=sys.stderr)
    return laps, series, done >= args.laps


def plot(series: dict[str, list[float]], out: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = figure_eight()
    n = 600
    ref = [path.at(path.length * i / n) for i in range(n + 1)]
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    a = ax[0, 0]
    a.plot([p.x for p in ref], [p.y for p in ref], color="tab:orange", lw=3, label="reference")
    a.plot(series["x"], series["y"], color="k", lw=0.8, label="driven ({B})")
    a.set_aspect("equal")
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    a.legend(loc="upper right")
    fig.suptitle(title)
    a = ax[0, 1]
    a.plot(series["t"], [1000 * e for e in series["err"]], lw=0.8)
    a.set_xlabel("t [s]")
    a.set_ylabel("cross-track error [mm]")
    for a, side, name in ((ax[1, 0], "fl", "left"), (ax[1, 1], "fr", "right")):
        t = series["t"]
        a.plot(t, series[side + "_hi"], color="tab:red", lw=0.8, label="limits")
        a.plot(t, series[side + "_lo"], color="tab:red", lw=0.8)
        a.plot(t, series[side], color="tab:blue", lw=0.6, label="command")
        a.set_xlabel("t [s]")
        a.set_ylabel(f"{name} wheel force [N]")
        a.legend(loc="lower right")
    fig.tight_layout()
    png = out / "demo.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    stall, speed, lap_nominal = SETUPS[args.setup]
    label = (
        f"setup {args.setup}: stall {stall:.0f} N, v_cl = {speed.base:g} + "
        f"{speed.amplitude:g} cos t, rule {args.rule}"
        + (", no env estimate" if args.no_env else "")
        + (", no feasibility" if args.no_feasibility else "")
        + ("" if args.no_corruption else ", inertia corrupted per IV.A")
    )
    print(f"diffbot demo — rigid-body plant, {label}, {args.laps} laps")
    wall = time.perf_counter()
    laps, series, finished = run(args)
    wall = time.perf_counter() - wall
    print(f"{'lap':>3} {'time [s]':>9} {'RMS [mm]':>9} {'max [mm]':>9} {'saturated':>10}")
    for lap in laps:
        print(
            f"{lap.lap:3d} {lap.time:9.2f} {1000 * lap.rms:9.1f} {1000 * lap.max:9.1f}"
            f" {100 * lap.saturated:9.1f}%"
        )
    print(f"(paper: lap time about {lap_nominal:.0f} s; simulated {series['t'][-1]:.1f} s "
          f"in {wall:.1f} s wall)")  # fmt: skip
    print(f"telemetry: {args.out / 'telemetry.csv'}")
    if not args.no_plot:
        print(f"plot:      {plot(series, args.out, label)}")
    if not finished:
        print(f"did not finish {args.laps} laps within {2 * lap_nominal * args.laps:.0f} s")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
