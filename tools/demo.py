"""The main job on the simulated plant (``make demo``).

Starts ``diffbot-sim`` headless in lockstep, hosting a python-can-remote bridge on
127.0.0.1, and ``diffbotd`` with ``config/robot-sim.toml`` as a second process on that
bridge, exactly as the daemon would run against the robot. The robot follows the
figure-eight with setup A for two laps (``--laps``) and stops; the daemon shows its
progress, then this prints a per-lap summary (lap time, RMS and max cross-track error of
the daemon's own pose -- its belief -- and of the plant's true pose, saturation share) and
writes the telemetry (CSV, and ``run.mcap`` to open in Foxglove) and
a plot of the driven path. The truth comes from the plant's process: ``diffbot-sim --truth``
writes it per cycle at simulated time, and it is merged with the daemon's telemetry by time
(:func:`tools.runs.merge_truth`); the daemon never sees it. ``--foxglove[=PORT]`` also
serves the daemon's live view.

    python -m tools.demo [--laps N] [--duration S] [--out DIR] [--realtime] [--no-plot]
                         [--port N] [--foxglove[=PORT]]

In lockstep two runs give the same telemetry (every column but the wall-clock ``period``
and ``latency``): DESIGN.md "Lockstep contract", tests/test_lockstep_determinism.py.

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

from diffbot_hw.pathfile import load_path
from tools.runs import format_laps, lap_summary, merge_truth, plot_run, read_telemetry

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "robot-sim.toml"
PATH_FILE = ROOT / "config" / "paths" / "figure_eight.json"
PAPER_LAP_A = 29.0  # [s], Section IV.B
#: [s of wall time] the plant's wait for a cycle's commands: as long as the daemon's own
#: liveness limit (robot-sim.toml [loop] liveness_timeout), so that a host stalled by load
#: for less than that changes neither process's trajectory (clock = "feedback").
LOCKSTEP_TIMEOUT = 3.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sim_spin_us(config: Path = CONFIG) -> int:
    """The ``[bus] spin_us`` of the daemon's config: the plant's bridge spins as long on
    its side of a lockstep run (both processes wait on the other's answer)."""
    from diffbot_hw.config import load_config

    return load_config(config).bus.spin_us


def start_sim(
    port: int, mode: str, log_file: Path, truth: Path | None = None, spin_us: int = 0
) -> subprocess.Popen:
    """diffbot-sim as a child process (writing its ground truth to ``truth``; the bridge's
    handlers spinning `spin_us` on reads); returns once it says it is ready."""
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
            # The liveness limit of a lockstep cycle's wait: generous, so that a loaded
            # machine does not make the plant hold a command (determinism).
            "--lockstep-timeout",
            str(LOCKSTEP_TIMEOUT),
            *(["--spin-us", str(spin_us)] if spin_us else []),
            *([] if truth is None else ["--truth", str(truth)]),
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


def drive(
    out: Path,
    laps: int,
    mode: str = "lockstep",
    duration: float | None = None,
    port: int | None = None,
    foxglove: int | None = None,
    spin_us: int | None = None,
) -> tuple[Path, int, float]:
    """diffbot-sim and diffbotd as two processes over the bridge on 127.0.0.1:`port` (a
    free one by default); the daemon writes ``telemetry.csv`` and ``run.mcap`` in `out`,
    the plant ``truth.csv``
    (and serves a live Foxglove view on `foxglove`). spin_us: both ends' bridge spin in
    lockstep (default: the config's ``[bus] spin_us``). Returns the telemetry CSV, the
    daemon's exit status and the wall seconds the daemon ran."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "telemetry.csv"
    mcap_path = out / "run.mcap"
    port = free_port() if port is None else port
    spin = (sim_spin_us() if spin_us is None else spin_us) if mode == "lockstep" else 0
    sim = start_sim(port, mode, out / "sim.log", out / "truth.csv", spin_us=spin)
    extra = [] if duration is None else ["--duration", str(duration)]
    if foxglove is not None:
        extra += ["--foxglove", str(foxglove)]
    wall = time.perf_counter()
    try:
        daemon = subprocess.run(
            [
                sys.executable, "-m", "diffbot_hw.daemon",
                "--config", str(CONFIG),
                "--channel", f"ws://127.0.0.1:{port}/",
                *(["--spin-us", str(spin)] if spin_us is not None else []),
                "--laps", str(laps),
                "--csv", str(csv_path),
                "--mcap", str(mcap_path),
                "--progress",
                *extra,
            ],
            cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
    finally:
        wall = time.perf_counter() - wall
        with contextlib.suppress(Exception):
            stop(sim)
    return csv_path, daemon.returncode, wall


def settle_offset(config: Path = CONFIG) -> float:
    """[s] the plant's simulated time leads the daemon's control time by: the cycles of the
    IMU's settle (standstill for the gyro bias, before control time starts)."""
    from diffbot_hw.config import load_config

    cfg = load_config(config)
    if cfg.imu is None:
        return 0.0
    return round(cfg.imu.settle * cfg.loop.rate_hz) / cfg.loop.rate_hz


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.split("\n")[0])
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--duration", type=float, default=None, help="stop after S simulated s")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "demo")
    ap.add_argument("--realtime", action="store_true", help="plant paced by the wall clock")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument(
        "--port",
        type=int,
        help="TCP port of the plant's python-can-remote server on 127.0.0.1 (default: a free one)",
    )
    ap.add_argument(
        "--foxglove", nargs="?", type=int, const=8765, metavar="PORT",
        help="the daemon also serves a live Foxglove view on 127.0.0.1 (default 8765)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.port is not None and not 1 <= args.port <= 65535:
        ap.error(f"--port must be 1..65535, got {args.port}")
    mode = "realtime" if args.realtime else "lockstep"
    where = f"port {args.port}" if args.port is not None else "a free port"
    print(
        f"diffbot demo: diffbot-sim ({mode}, headless) and diffbotd as two processes over "
        f"ws://127.0.0.1/ ({where}); figure-eight, setup A, {args.laps} laps"
    )
    csv_path, returncode, wall = drive(
        args.out, args.laps, mode, args.duration, args.port, args.foxglove
    )
    if not csv_path.exists():
        print(f"no telemetry written; diffbotd exited {returncode}")
        return returncode or 1
    tel = read_telemetry(csv_path)
    truth_csv = args.out / "truth.csv"
    matched = merge_truth(tel, truth_csv, settle_offset()) if truth_csv.exists() else 0
    path = load_path(PATH_FILE)
    laps = lap_summary(tel, path)
    print()
    print(format_laps(laps))
    sim_time = float(tel["t"][-1]) if tel["t"].size else 0.0
    print(
        f"(paper, setup A: lap about {PAPER_LAP_A:.0f} s; {sim_time:.1f} s simulated in "
        f"{wall:.1f} s wall)\n"
        "belief: the daemon's cross-track error of its own odometry pose (all a robot has);\n"
        f"truth:  the plant's true pose ({truth_csv.name}, {matched} of {tel['t'].size} cycles "
        "matched by simulated time), the number a user cares about"
    )
    if not args.no_plot:
        png = plot_run(tel, path, args.out / "demo.png", "diffbotd on the PyBullet plant, setup A")
        print(f"plot:      {png}")
    print(f"telemetry: {csv_path}\nsim log:   {args.out / 'sim.log'}")
    mcap_path = args.out / "run.mcap"
    if mcap_path.exists():
        print(f"foxglove:  {mcap_path} (open in Foxglove with docs/foxglove-layout.json)")
    if returncode != 0:
        print(f"diffbotd exited {returncode}")
    return returncode


if __name__ == "__main__":
    sys.exit(main())
