"""diffbot-experiment: the paper's experiments (Section IV), the baseline, and a results page.

    diffbot-experiment list
    diffbot-experiment run SCENARIO --out DIR [--laps N] [--duration S] [--pose truth|odometry]
                       [--imu-seed N] [--no-mcap]
    diffbot-experiment figures DIR
    diffbot-experiment report [--laps N] [--quick] [--work DIR] [--results FILE] [--reuse]
                              [--settle S]
    diffbot-experiment sweep --grid FILE.toml --out DIR [--scheduler ADDRESS] [--workers N]
                             [--quick] [--resume] [--keep-runs]
    diffbot-experiment sweep-figure DIR [--x PARAM] [--y PARAM] [--metric COLUMN]
                                    [--where KEY=VALUE] [--out PNG]

``run`` drives the daemon against the PyBullet plant in lockstep over a virtual bus
(:mod:`tools.experiments.scenarios`) and writes ``telemetry.csv``, ``run.mcap`` (for
Foxglove, simulated time; not with ``--no-mcap``), ``config.json`` and ``summary.json``
(per lap: lap time, RMS/max cross-track error from the plant's truth and from the daemon's
pose, RMS heading error, saturation share) into DIR, with a progress bar on stderr.
``--imu-seed`` seeds the plant's emulated IMU (its noise and bias walk, sim.imu.ImuConfig
``seed``; default 0, as in diffbot-sim's ``[imu]``): with ``--pose odometry`` the true
error depends on it, so one seed is one sample.
``figures`` draws Figs. 3-7 of one run, or the paper's Figs. 3-8 plus the baseline
comparison from a report directory. ``report`` runs the whole set
(:data:`tools.experiments.report.REPORT_SET`) and writes ``docs/results.md`` with the
figures in ``docs/figures``; ``--quick`` is one lap per scenario. ``sweep`` runs every
combination of a grid file's parameters as one Dask task each (a LocalCluster on
127.0.0.1 with a worker process per core, or the cluster at ``--scheduler``), appends one
row per run to ``DIR/results.csv`` and draws ``DIR/robustness.png``
(:mod:`tools.experiments.sweep`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from tools.experiments.scenarios import ROOT, SCENARIOS, Scenario, run_scenario


def _progress(sc: Scenario, laps: int, duration: float, stream=sys.stderr):
    from diffbot_hw.daemon import Progress
    from diffbot_hw.pathfile import load_path

    length = load_path(sc.path_file).length
    total = length * laps
    if duration > 0:
        total = min(total, duration * sc.speed_profile[0])
    return Progress(total, laps, stream=stream)


def run_one(
    name: str, out: Path, laps: int, duration: float = 0.0, pose: str = "truth",
    progress: bool = True, mcap: bool = False, settle: float | None = None,
    imu_seed: int | None = None,
) -> dict:  # fmt: skip
    """Run one scenario and write its summary; returns the summary. ``settle`` [s], when
    given, replaces the scenario's [imu] settle (the standstill before the run);
    ``imu_seed``: the plant's IMU seed (None: the plant's default)."""
    from tools.experiments.report import summarize
    from tools.experiments.scenarios import sim_config

    sc = SCENARIOS[name]
    if settle is not None and sc.imu is not None:
        sc = replace(sc, imu={**sc.imu, "settle": settle})
    bar = _progress(sc, laps, duration) if progress else None
    print(f"{name}: {sc.title} [{sc.controller_label}]", file=sys.stderr)
    pose = sc.pose or pose
    plant = None
    if imu_seed is not None:
        plant = sim_config(sc)
        plant = replace(plant, imu=replace(plant.imu, seed=imu_seed))
    res = run_scenario(
        sc, out, laps=laps, duration=duration, pose=pose, on_cycle=bar, mcap=mcap, plant=plant
    )
    if bar is not None:
        bar.done()
    summary = summarize(sc, res, laps, duration)
    ov = summary["overall"]
    print(
        f"{name}: {res.reason or 'no reason'}; {res.cycles} cycles in {res.wall:.1f} s wall; "
        f"pose {pose}; saturation {100 * ov['saturation']:.1f} %",
        file=sys.stderr,
    )
    for lap in summary["laps"]:
        print(
            f"{name}: lap {lap['lap']}: cross-track truth RMS {lap['rms_cte']:.4f} m, max "
            f"{lap['max_cte']:.4f} m | belief (the daemon's pose) RMS "
            f"{lap['rms_cte_daemon']:.4f} m, max {lap['max_cte_daemon']:.4f} m",
            file=sys.stderr,
        )
    return summary


def _cmd_run(args: argparse.Namespace) -> int:
    summary = run_one(
        args.scenario, args.out, args.laps, args.duration, args.pose, mcap=not args.no_mcap,
        imu_seed=args.imu_seed,
    )  # fmt: skip
    if not args.no_mcap:
        print(f"{args.scenario}: Foxglove file {args.out / 'run.mcap'}", file=sys.stderr)
    print(json.dumps({"laps": summary["laps"], "overall": summary["overall"]}, indent=1))
    return 0 if summary["exit_code"] == 0 else 1


def _cmd_figures(args: argparse.Namespace) -> int:
    from tools.experiments.figures import report_figures, run_figures

    d: Path = args.dir
    if (d / "telemetry.csv").exists():
        files = run_figures(d)
    elif d.is_dir():
        files = report_figures(d, args.out or d)
    else:
        print(f"diffbot-experiment: {d} is neither a run nor a report directory", file=sys.stderr)
        return 2
    for f in files:
        print(f)
    return 0 if files else 1


def _cmd_report(args: argparse.Namespace) -> int:
    from tools.experiments.figures import report_figures
    from tools.experiments.report import REPORT_SET, write_results

    laps = 1 if args.quick else args.laps
    names = args.only or list(REPORT_SET)
    work: Path = args.work
    sums = {}
    for name in names:
        done = work / name / "summary.json"
        if args.reuse and done.exists():
            sums[name] = json.loads(done.read_text())
            continue
        sums[name] = run_one(
            name, work / name, laps, args.duration, progress=not args.no_progress,
            settle=args.settle,
        )  # fmt: skip
    wall = time.perf_counter()
    figs = report_figures(work, args.figures)
    wall = time.perf_counter() - wall
    file = write_results(sums, figs, args.results, laps, args.quick, wall)
    print(file)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from tools.experiments.sweep import (
        GridError,
        load_grid,
        read_results,
        robustness_map,
        run_sweep,
    )

    try:
        grid = load_grid(args.grid, quick=args.quick)
        summary = run_sweep(
            grid,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            resume=args.resume,
            keep_runs=args.keep_runs,
            progress=not args.no_progress,
        )
    except GridError as exc:
        print(f"diffbot-experiment: {exc}", file=sys.stderr)
        return 2
    rate = summary.done / summary.wall * 60 if summary.wall > 0 else 0.0
    print(
        f"sweep: {summary.done} ok, {summary.failed} failed, {summary.skipped} skipped, "
        f"{summary.wall:.1f} s wall on {summary.workers} worker(s) ({rate:.1f} runs/min); "
        f"table {summary.table}",
        file=sys.stderr,
    )
    fig = robustness_map(read_results(summary.table), args.out / "robustness.png")
    if fig is not None:
        print(fig)
    return 0 if summary.failed == 0 else 1


def _cmd_sweep_figure(args: argparse.Namespace) -> int:
    from tools.experiments.sweep import read_results, robustness_map

    table = args.dir / "results.csv"
    if not table.exists():
        print(f"diffbot-experiment: no {table}", file=sys.stderr)
        return 2
    out = args.out or args.dir / f"robustness_{args.x}_{args.y}_{args.metric}.png"
    where = {}
    for item in args.where:
        key, _, value = item.partition("=")
        try:
            where[key] = float(value)
        except ValueError:
            print(f"diffbot-experiment: --where {item!r}: want KEY=NUMBER", file=sys.stderr)
            return 2
    fig = robustness_map(read_results(table), out, args.x, args.y, args.metric, where)
    print(fig)
    return 0 if fig else 1


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="diffbot-experiment",
        description="The paper's experiments over the bus: run, figures, report.",
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="list the scenarios")
    r = sub.add_parser("run", help="run one scenario")
    r.add_argument("scenario", choices=sorted(SCENARIOS))
    r.add_argument("--out", type=Path, required=True, help="output directory")
    r.add_argument("--laps", type=int, default=5)
    r.add_argument(
        "--duration", type=float, default=0.0, help="stop after S s of simulated time (0: none)"
    )
    r.add_argument("--pose", choices=("truth", "odometry"), default="truth")
    r.add_argument(
        "--imu-seed", type=int, default=None, metavar="N", help="seed of the plant's IMU (0)"
    )
    r.add_argument("--no-mcap", action="store_true", help="no run.mcap beside the CSV")
    f = sub.add_parser("figures", help="figures from a run or a report directory")
    f.add_argument("dir", type=Path)
    f.add_argument("--out", type=Path, help="where the report figures go (default: DIR)")
    rep = sub.add_parser("report", help="run the set and write docs/results.md")
    rep.add_argument("--laps", type=int, default=5)
    rep.add_argument("--quick", action="store_true", help="one lap per scenario")
    rep.add_argument("--duration", type=float, default=0.0, help=argparse.SUPPRESS)
    rep.add_argument(
        "--settle", type=float, help="[s] of [imu] settle for every scenario (default: its own)"
    )
    rep.add_argument("--only", nargs="+", choices=sorted(SCENARIOS), help="a subset")
    rep.add_argument("--work", type=Path, default=ROOT / "out" / "experiments")
    rep.add_argument("--figures", type=Path, default=ROOT / "docs" / "figures")
    rep.add_argument("--results", type=Path, default=ROOT / "docs" / "results.md")
    rep.add_argument("--no-progress", action="store_true")
    rep.add_argument(
        "--reuse", action="store_true", help="keep runs whose summary.json exists (re-render)"
    )
    sw = sub.add_parser("sweep", help="a parameter grid as Dask tasks, one row per run")
    sw.add_argument("--grid", type=Path, required=True, help="grid TOML (config/sweeps/)")
    sw.add_argument("--out", type=Path, required=True, help="directory of results.csv")
    sw.add_argument("--scheduler", help="address of a running Dask scheduler (tcp://HOST:PORT)")
    sw.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    sw.add_argument("--quick", action="store_true", help="the grid's [sweep.quick] settings")
    sw.add_argument("--resume", action="store_true", help="skip runs already in the table")
    sw.add_argument("--keep-runs", action="store_true", help="keep telemetry in DIR/runs/ID")
    sw.add_argument("--no-progress", action="store_true")
    sf = sub.add_parser("sweep-figure", help="robustness map from a sweep's results.csv")
    sf.add_argument("dir", type=Path)
    sf.add_argument("--x", default="inertia_factor")
    sf.add_argument("--y", default="stall_force")
    sf.add_argument("--metric", default="worst_rms_cte")
    sf.add_argument("--out", type=Path)
    sf.add_argument(
        "--where", action="append", default=[], metavar="KEY=VALUE", help="only these rows"
    )
    args = p.parse_args(argv)
    if getattr(args, "workers", None) is not None and args.workers < 1:
        p.error("--workers must be >= 1")
    if getattr(args, "laps", 1) < 1:
        p.error("--laps must be >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s %(levelname)s: %(message)s")
    if args.cmd == "list":
        for name, sc in SCENARIOS.items():
            print(f"{name:18s} {sc.controller_label:18s} {sc.title}")
        return 0
    if args.cmd == "run":
        return _cmd_run(args)
    if args.cmd == "figures":
        return _cmd_figures(args)
    if args.cmd == "sweep":
        return _cmd_sweep(args)
    if args.cmd == "sweep-figure":
        return _cmd_sweep_figure(args)
    return _cmd_report(args)


if __name__ == "__main__":
    sys.exit(main())
