# ruff: noqa: E501 (the result tables in the docstring are wider than a line)
"""Grid search of the pure-pursuit baseline's gains on the rigid-body plant.

``python -m tools.experiments.tune_pure_pursuit`` runs one lap of the figure-eight for
each grid point and each of setup A and B (Table I: stall force 300 / 150 N, v_B,cl =
1 + 0.5 cos t / 1.5 + 0.5 cos t) on :class:`sim.rigid_body.RigidBodyPlant` (rolling
resistance 0.01, no model error: the baseline uses no inertia model), and prints a table
sorted by the score

    score = mean over A, B of RMS cross-track [m] + 0.01 * mean lap-time excess [s]

where the excess is the lap time above the nominal (the path length over the mean
commanded speed), so a controller cannot win by crawling. A run whose cross-track error
exceeds 0.5 m or that does not finish the lap within twice the nominal is disqualified.
The winner goes into :class:`controller.pure_pursuit.PurePursuitParams`' defaults.

Result of this grid (48 points, ~8 min on 2 shared cores), best 15 and worst 4 rows::

                kp             ki lookahead_time    score  A: lap   rms   max  B: lap   rms   max
              2400           1500            0.6    0.021    31.1 0.014  0.05    20.6 0.021  0.06
              2400              0            0.6    0.022    31.1 0.013  0.05    20.6 0.021  0.08
              4800              0            0.6    0.022    31.1 0.014  0.05    20.6 0.020  0.05
              4800           1500            0.6    0.022    31.1 0.015  0.05    20.6 0.020  0.06
              4800           6000            0.6    0.022    31.1 0.015  0.05    20.6 0.021  0.06
              2400           6000            0.6    0.023    31.1 0.015  0.05    20.6 0.021  0.06
              1200           6000            0.6    0.023    31.1 0.016  0.05    20.6 0.022  0.06
              4800          24000            0.6    0.023    31.1 0.016  0.05    20.6 0.022  0.06
              2400          24000            0.6    0.023    31.1 0.016  0.05    20.6 0.022  0.06
              1200          24000            0.6    0.023    31.1 0.016  0.05    20.6 0.022  0.06
              1200           1500            0.6    0.024    31.1 0.013  0.05    20.6 0.025  0.11
               600          24000            0.6    0.024    31.1 0.016  0.05    20.6 0.022  0.06
               600           6000            0.6    0.024    31.1 0.016  0.05    20.6 0.023  0.06
              2400              0              1    0.025    31.1 0.017  0.05    20.6 0.025  0.08
              1200              0            0.6    0.026    31.2 0.011  0.04    20.7 0.030  0.15
    ...
              2400           1500            0.3      inf    31.1 0.002  0.01    20.1 0.053  0.51
              2400           6000            0.3      inf    31.1 0.002  0.01    20.3 0.064  0.50
              4800              0            0.3      inf    31.2 0.002  0.01    20.2 0.060  0.50
              4800           1500            0.3      inf    31.1 0.002  0.01    20.3 0.064  0.50

An earlier grid (kp 300-2400, lookahead_time 0.6-1.5 s) found the same best point at its
smallest lookahead; ``kp = 300`` disqualified itself (B spins away, > 0.5 m).

``--plant pybullet`` runs the same laps over the bus (daemon with ``kind =
"pure_pursuit"`` + PyBullet plant in lockstep, ~35 s wall a grid point). Its first grid
(kp 300-2400, ki 0/1500/6000, lookahead_time 0.6/1/1.5) disqualified every point on
setup B (rows with lookahead_time 0.6; scores are ``inf`` there, the old ranking)::

                kp             ki lookahead_time    score  A: lap   rms   max  B: lap   rms   max
               300              0            0.6      inf    41.0 0.111  0.37    40.6 2.114  9.23
               300           1500            0.6      inf    61.0 20.240 28.59    40.6 1.311  3.22
               300           6000            0.6      inf    38.1 0.074  0.32    40.6 0.421  1.46
               600              0            0.6      inf    32.4 0.014  0.04    40.6 0.532  1.35
               600           1500            0.6      inf    32.6 0.014  0.05    40.6 0.885  2.67
               600           6000            0.6      inf    32.5 0.016  0.05    40.6 0.579  1.88
              1200              0            0.6      inf    32.4 0.010  0.04    40.6 0.370  1.39
              1200           1500            0.6      inf    32.5 0.012  0.05    40.6 6.352 19.41
              1200           6000            0.6      inf    32.5 0.015  0.05    40.6 0.607  2.33
              2400              0            0.6      inf    32.4 0.012  0.05    40.6 0.426  1.03
              2400           1500            0.6      inf    32.5 0.013  0.05    40.6 0.390  1.06
              2400           6000            0.6      inf    32.5 0.015  0.05    40.6 0.339  0.93

and its second (columns as printed; DQ = disqualified, ranked by the plain score), before
the baseline had rotate-to-heading (a robot thrown off the path with the lookahead point
behind it drove away: the 10-40 m rows)::

                kp             ki lookahead_time  max_lookahead    score DQ  A: lap   rms   max  B: lap   rms   max
               300              0            1.5            0.9    0.188 DQ    32.7 0.088  0.31    27.4 0.194  0.62
               150            500            1.5            1.5    0.691 DQ    61.0 0.711  2.22    40.6 0.163  0.42
               300            500            1.5            0.9    0.885 DQ    33.0 0.047  0.14    40.6 1.493  3.19
               300            500            1.5            1.5    1.727 DQ    32.8 0.065  0.16    40.6 3.162 12.14
               150              0            1.5            1.5    1.830 DQ    51.2 0.939  2.76    40.6 2.310  3.63
               150              0            1.5            0.9    3.612 DQ    61.0 0.951  2.69    40.6 5.765 18.26
               450            500            1.5            0.9    7.175 DQ    32.7 0.029  0.08    40.6 14.096 33.12
               450              0            1.5            0.9    7.311 DQ    32.2 0.033  0.08    40.6 14.369 33.52
               150            500            1.5            0.9    8.028 DQ    61.0 15.254 34.36    40.6 0.293  0.60
               450              0            1.5            1.5    9.594 DQ    31.9 0.065  0.15    40.6 18.906 40.37
               300              0            1.5            1.5    9.813 DQ    32.0 0.109  0.29    40.6 19.298 40.94
               450            500            1.5            1.5   10.193 DQ    32.5 0.054  0.15    40.6 20.109 42.04

The second grid again with rotate-to-heading (the defaults' code)::

                kp             ki lookahead_time  max_lookahead    score DQ  A: lap   rms   max  B: lap   rms   max
               300              0            1.5            1.5    0.203 DQ    32.0 0.109  0.29    30.5 0.180  0.52
               450            500            1.5            0.9    0.252 DQ    32.7 0.029  0.08    40.6 0.249  0.77
               450              0            1.5            1.5    0.254 DQ    31.9 0.065  0.15    39.6 0.236  0.52
               450              0            1.5            0.9    0.267 DQ    32.2 0.033  0.08    40.6 0.279  0.78
               300            500            1.5            1.5    0.303 DQ    32.8 0.065  0.16    40.6 0.315  0.91
               450            500            1.5            1.5    0.311 DQ    32.5 0.054  0.15    40.6 0.344  0.85
               300              0            1.5            0.9    0.332 DQ    32.7 0.088  0.31    40.6 0.349  0.83
               300            500            1.5            0.9    0.409 DQ    33.0 0.047  0.14    40.6 0.541  1.08
               150            500            1.5            0.9    0.487 DQ    19.7 0.273  0.72    40.6 0.497  0.90
               150            500            1.5            1.5    0.502 DQ    61.0 0.380  1.05    25.0 0.272  0.64
               150              0            1.5            0.9    0.674 DQ    61.0 0.363  0.68    40.6 0.477  0.79
               150              0            1.5            1.5    0.756 DQ    61.0 0.430  1.13    40.6 0.573  1.29
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

from controller.follower import RobotState, WheelLimits
from controller.params import SETUP_A_SPEED, SETUP_B_SPEED
from controller.pure_pursuit import PurePursuitFollower, PurePursuitParams
from diffbot_hw.pathfile import load_path
from sim.rigid_body import PlantParams, RigidBodyPlant
from tools.experiments.scenarios import FIGURE_EIGHT

DT = 0.01
SETUPS = {"A": (300.0, SETUP_A_SPEED), "B": (150.0, SETUP_B_SPEED)}
GRID = {
    "kp": (600.0, 1200.0, 2400.0, 4800.0),
    "ki": (0.0, 1500.0, 6000.0, 24000.0),
    "lookahead_time": (0.3, 0.6, 1.0),
}


@dataclass
class LapResult:
    lap_time: float
    rms: float
    max: float
    finished: bool


def run_lap(params: PurePursuitParams, setup: str, rolling: float = 0.01) -> LapResult:
    """One lap of the figure-eight on the rigid-body plant with the true motor."""
    stall, speed = SETUPS[setup]
    path = load_path(FIGURE_EIGHT)
    start = path.at(0.0)
    plant = RigidBodyPlant(
        PlantParams(f_stall=stall, v_max=5.0, rolling_coeff=rolling),
        x=start.x,
        y=start.y,
        heading=start.alpha,
    )
    follower = PurePursuitFollower(path, replace(params, speed=speed))
    nominal = path.length / speed.base
    sq, worst, n, t = 0.0, 0.0, 0, 0.0
    while t < 2.0 * nominal:
        st = plant.state
        (lo1, hi1), (lo2, hi2) = plant.motor_limits()
        cmd = follower.step(
            RobotState(st.t, st.x, st.y, st.heading, st.v, st.omega),
            WheelLimits(lo1, hi1, lo2, hi2),
            DT,
        )
        if cmd.laps >= 1:
            return LapResult(t, math.sqrt(sq / max(n, 1)), worst, True)
        sq += cmd.position_error**2
        worst = max(worst, cmd.position_error)
        n += 1
        if worst > 0.5:
            break
        plant.step(cmd.f_left, cmd.f_right, DT)
        t = plant.state.t
    return LapResult(t, math.sqrt(sq / max(n, 1)), worst, False)


PYBULLET_GRID = {
    "kp": (150.0, 300.0, 450.0),
    "ki": (0.0, 500.0),
    "lookahead_time": (1.5,),
    "max_lookahead": (0.9, 1.5),
}


def run_lap_pybullet(values: dict[str, float], setup: str, work: Path) -> LapResult:
    """One lap over the bus: daemon (kind = "pure_pursuit") + PyBullet plant in lockstep."""
    from tools.experiments.metrics import lap_metrics, read_telemetry
    from tools.experiments.scenarios import Scenario, run_scenario

    sc = Scenario("tune", "tuning", setup, kind="pure_pursuit", controller=dict(values))
    path = load_path(FIGURE_EIGHT)
    nominal = path.length / SETUPS[setup][1].base
    res = run_scenario(sc, work, laps=1, duration=2.0 * nominal)
    tel = read_telemetry(res.csv)
    finished = res.reason.startswith("finished")
    laps, _, _ = lap_metrics(tel, path, finished, 1)
    lap = laps[0]
    return LapResult(lap["lap_time"], lap["rms_cte"], lap["max_cte"], finished)


def qualified(results: dict[str, LapResult]) -> bool:
    return all(r.finished and r.max <= 0.5 for r in results.values())


def score(results: dict[str, LapResult], path_length: float) -> float:
    excess = [max(0.0, r.lap_time - path_length / SETUPS[k][1].base) for k, r in results.items()]
    rms = [r.rms for r in results.values()]
    return sum(rms) / len(rms) + 0.01 * sum(excess) / len(excess)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--top", type=int, default=15, help="rows of the table to print")
    ap.add_argument(
        "--plant", choices=("rigid_body", "pybullet"), default="rigid_body",
        help="rigid_body: sim.rigid_body in-process; pybullet: the daemon over the bus",
    )  # fmt: skip
    args = ap.parse_args(argv)
    length = load_path(FIGURE_EIGHT).length
    rows = []
    grid = GRID if args.plant == "rigid_body" else PYBULLET_GRID
    keys = list(grid)
    combos = list(itertools.product(*grid.values()))
    work = Path(tempfile.mkdtemp(prefix="diffbot-tune-"))
    for i, values in enumerate(combos, 1):
        named = dict(zip(keys, values, strict=True))
        if args.plant == "rigid_body":
            params = PurePursuitParams(**named)
            res = {k: run_lap(params, k) for k in SETUPS}
        else:
            res = {k: run_lap_pybullet(named, k, work / k) for k in SETUPS}
        rows.append((not qualified(res), score(res, length), values, res))
        print(f"\r{i}/{len(combos)}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    rows.sort(key=lambda r: (r[0], r[1]))
    print(" ".join(f"{k:>14}" for k in keys), "   score DQ  A: lap   rms   max  B: lap   rms   max")
    for dq, sc, values, res in rows[: args.top]:
        a, b = res["A"], res["B"]
        print(
            " ".join(f"{v:14g}" for v in values),
            f"{sc:8.3f} {'DQ' if dq else '  '}  {a.lap_time:6.1f} {a.rms:5.3f} {a.max:5.2f}"
            f"  {b.lap_time:6.1f} {b.rms:5.3f} {b.max:5.2f}",
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
