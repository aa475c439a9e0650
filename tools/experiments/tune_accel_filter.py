"""Measure the follower's acceleration low-pass ``accel_filter_tau`` on the PyBullet plant.

``python -m tools.experiments.tune_accel_filter [--laps N] [--taus 0,0.01,0.03]
[--scenarios B,A] [--out DIR]`` runs each scenario of :mod:`tools.experiments.scenarios`
once per time constant (lockstep, true pose) with ``[controller] accel_filter_tau``
overridden, and prints per lap the lap time and the true cross-track RMS/max
(:mod:`tools.experiments.metrics`), plus the worst lap. The default of
:class:`controller.params.FollowerParams` and of the scenarios is chosen from this table
(issue 10, item 4; the figures are in docs/results.md).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from diffbot_hw.pathfile import load_path
from tools.experiments.metrics import lap_metrics, read_telemetry
from tools.experiments.scenarios import SCENARIOS, run_scenario


def measure(name: str, tau: float, laps: int, out: Path) -> tuple[list[dict], str]:
    sc = SCENARIOS[name]
    res = run_scenario(
        sc, out, laps=laps, overrides={"controller": {"accel_filter_tau": tau}}, transport="link"
    )
    per_lap, _, _ = lap_metrics(
        read_telemetry(res.csv), load_path(sc.path_file), res.reason.startswith("finished"), laps
    )
    return per_lap, res.reason.split(":")[0]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tune_accel_filter", description=__doc__)
    p.add_argument("--laps", type=int, default=2)
    p.add_argument("--taus", default="0,0.01,0.03")
    p.add_argument("--scenarios", default="B,A")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    taus = [float(v) for v in a.taus.split(",")]
    root = a.out or Path(tempfile.mkdtemp(prefix="tune_accel_filter-"))
    print("| scenario | tau [s] | lap | time [s] | RMS CTE [mm] | max CTE [mm] | saturation [%] |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in a.scenarios.split(","):
        for tau in taus:
            per_lap, end = measure(name, tau, a.laps, root / f"{name}-tau{tau:g}")
            for lap in per_lap:
                mark = "" if lap["complete"] else " (incomplete)"
                print(
                    f"| `{name}` | {tau:g} | {lap['lap']}{mark} | {lap['lap_time']:.2f} "
                    f"| {1000 * lap['rms_cte']:.1f} | {1000 * lap['max_cte']:.1f} "
                    f"| {100 * lap['saturation']:.1f} |"
                )
            worst = max(lap["rms_cte"] for lap in per_lap)
            wmax = max(lap["max_cte"] for lap in per_lap)
            print(
                f"<!-- {name} tau {tau:g}: worst-lap RMS {1000 * worst:.1f} mm, max "
                f"{1000 * wmax:.1f} mm, end {end} -->",
                flush=True,
            )
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
