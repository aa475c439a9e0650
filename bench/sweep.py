"""Sweep throughput on 1 and on 2 local Dask workers, side by side (issue 14).

The same grid (config/sweeps/ci.toml's four runs, each cut to ``--duration`` simulated
seconds, repeated with ``--repeat`` seeds so that each worker gets several) is run on a
LocalCluster with one worker, then with two; prints runs/min of each (cluster start-up
excluded: from the first submission to the last result) and their ratio.

    python bench/sweep.py [--duration 6] [--repeat 2]

Target (issue 14): 2 workers >= 1.7 x the throughput of 1 on a 2-core machine. The
bound: the machine's cores; other load on them lowers the ratio.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.experiments.sweep import load_grid, run_sweep  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=6.0, help="simulated s per run")
    ap.add_argument("--repeat", type=int, default=2, help="copies of the grid (seeds)")
    args = ap.parse_args()
    base = load_grid(ROOT / "config" / "sweeps" / "ci.toml", quick=True)
    runs = tuple(
        replace(s, duration=args.duration, seed=k) for k in range(args.repeat) for s in base.runs
    )
    grid = replace(base, runs=runs)
    print(
        f"{len(runs)} runs of {args.duration:g} s simulated each; {os.cpu_count()} cores; "
        f"load average {os.getloadavg()[0]:.1f} before"
    )
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            summary = run_sweep(grid, Path(tmp), workers=workers, progress=False)
        wall = summary.task_wall
        rates[workers] = summary.done / wall * 60.0
        print(
            f"  {workers} worker(s): {summary.done} ok, {summary.failed} failed in "
            f"{wall:.1f} s: {rates[workers]:.1f} runs/min"
        )
    ratio = rates[2] / rates[1] if rates[1] else float("nan")
    print(
        f"2 workers / 1 worker: {ratio:.2f}x (target >= 1.7x; bound: 2 cores, load average "
        f"{os.getloadavg()[0]:.1f} after)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
