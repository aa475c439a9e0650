"""The main job on the simulated plant (``make demo``).

Starts ``diffbot-sim`` headless in lockstep, hosting a python-can-remote bridge on
127.0.0.1, and ``diffbotd`` with ``config/robot-sim.toml`` as a second process on that
bridge, exactly as the daemon would run against the robot. The robot follows the
figure-eight with setup A for two laps (``--laps``) and stops; the daemon shows its
progress, then this prints a per-lap summary (lap time, RMS and max cross-track error,
saturation share) and writes the telemetry (CSV, and ``run.mcap`` to open in Foxglove) and
a plot of the driven path. ``--foxglove[=PORT]`` also serves the daemon's live view.

    python -m tools.demo [--laps N] [--out DIR] [--realtime] [--foxglove[=PORT]]

Exit status: the daemon's (0 when the laps were driven and both drives ended in IDLE).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from controller.path import load_path
from tools.runs import format_laps, lap_summary, plot_run, read_telemetry

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "robot-sim.toml"
PATH_FILE = ROOT / "config" / "paths" / "figure_eight.json"
PAPER_LAP_A = 29.0  # [s], Section IV.B


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_sim(port: int, mode: str, log_file: Path) -> subprocess.Popen:
    """diffbot-sim as a child process; returns once it says it is ready."""
    log = log_file.open("w")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim.cli",
            "--interface",
            "remote",
            "--port",
            str(port),
            f"--{mode}",
        ],
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
        cwd=ROOT,
    )
    deadline = time.monotonic() + 60.0
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "ready" in line:
            return proc
        if not line and proc.poll() is not None:
            break
    stop(proc)
    raise RuntimeError(f"diffbot-sim did not come up; see {log_file}")


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> int | None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.split("\n")[0])
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "demo")
    ap.add_argument("--realtime", action="store_true", help="plant paced by the wall clock")
    ap.add_argument(
        "--foxglove", nargs="?", type=int, const=8765, metavar="PORT",
        help="the daemon also serves a live Foxglove view on 127.0.0.1 (default 8765)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / "telemetry.csv"
    mcap_path = args.out / "run.mcap"
    port = free_port()
    mode = "realtime" if args.realtime else "lockstep"
    print(
        f"diffbot demo: diffbot-sim ({mode}, headless) and diffbotd as two processes over "
        f"ws://127.0.0.1:{port}/; figure-eight, setup A, {args.laps} laps"
    )
    sim = start_sim(port, mode, args.out / "sim.log")
    wall = time.perf_counter()
    try:
        daemon = subprocess.run(
            [
                sys.executable, "-m", "diffbot_hw.daemon",
                "--config", str(CONFIG),
                "--channel", f"ws://127.0.0.1:{port}/",
                "--laps", str(args.laps),
                "--csv", str(csv_path),
                "--mcap", str(mcap_path),
                *(["--foxglove", str(args.foxglove)] if args.foxglove is not None else []),
                "--progress",
            ],
            cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
    finally:
        wall = time.perf_counter() - wall
        with contextlib.suppress(Exception):
            stop(sim)
    if not csv_path.exists():
        print(f"no telemetry written; diffbotd exited {daemon.returncode}")
        return daemon.returncode or 1
    tel = read_telemetry(csv_path)
    path = load_path(PATH_FILE)
    laps = lap_summary(tel, path)
    print()
    print(format_laps(laps))
    sim_time = float(tel["t"][-1]) if tel["t"].size else 0.0
    print(
        f"(paper, setup A: lap about {PAPER_LAP_A:.0f} s; {sim_time:.1f} s simulated in "
        f"{wall:.1f} s wall; the cross-track error is of the daemon's odometry pose: the "
        "plant's truth stays in its own process)"
    )
    png = plot_run(tel, path, args.out / "demo.png", "diffbotd on the PyBullet plant, setup A")
    print(f"telemetry: {csv_path}\nplot:      {png}\nsim log:   {args.out / 'sim.log'}")
    if mcap_path.exists():
        print(f"foxglove:  {mcap_path} (open in Foxglove with docs/foxglove-layout.json)")
    if daemon.returncode != 0:
        print(f"diffbotd exited {daemon.returncode}")
    return daemon.returncode


if __name__ == "__main__":
    sys.exit(main())
