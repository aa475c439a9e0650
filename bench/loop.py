"""Benchmark of the control daemon against the PyBullet plant (issue 5).

Real time: diffbot-sim --realtime in its own process (python-can-remote on 127.0.0.1),
the daemon in this process, for ``--seconds`` of wall time, once per sync mode. Prints the
cycle period's jitter against the nominal 10 ms, the latency from the receipt of the later
encoder frame to the send of the second torque frame (median, p99, max in ms) and the
daemon's CPU share (process CPU time / wall time: this process is only the daemon).

Lockstep: the closed-loop real-time factor of a five-lap run (simulated time / wall time),
plant and daemon as two processes over the remote bridge (as `make demo` runs them), and
both in one process over the python-can virtual bus.

    python bench/loop.py [--seconds 20] [--laps 5]

Targets (issue 5): latency p99 <= 1 ms, jitter p99 <= 0.5 ms, lockstep >= 30x real time.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from diffbot_hw.config import load_config, merge, parse_config  # noqa: E402
from diffbot_hw.daemon import Daemon  # noqa: E402
from tools.demo import free_port, start_sim, stop  # noqa: E402

CONFIG = ROOT / "config" / "robot-sim.toml"


def remote_overrides(port: int, **loop) -> dict:
    return {"bus": {"channel": f"ws://127.0.0.1:{port}/"}, "loop": loop, "telemetry": {"csv": ""}}


def realtime(seconds: float, sync: str, out: Path) -> None:
    port = free_port()
    sim = start_sim(port, "realtime", out / f"sim-realtime-{sync}.log")
    try:
        cfg = load_config(
            CONFIG,
            merge(
                remote_overrides(port, sync=sync, max_duration=seconds, feedback_timeout=0.05),
                {"path": {"laps": 100}},
            ),
        )
        daemon = Daemon(cfg)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        result = daemon.run()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    finally:
        stop(sim)
    loop = result.loop
    if loop is None or not loop.cycles:
        print(f"realtime sync={sync}: no cycles ran ({result.messages})")
        return
    s = loop.stats
    print(f"realtime, sync={sync}, {loop.cycles} cycles, stop: {result.reason.kind.value}")
    print("  " + s.jitter_summary().line("jitter  "))
    print("  " + s.latency_summary().line("latency "))
    print("  " + s.period_summary().line("period  "))
    print(f"  late cycles {s.late}; daemon CPU share {100 * cpu / wall:.1f} % of one core")


def lockstep_remote(laps: int, out: Path) -> None:
    port = free_port()
    sim = start_sim(port, "lockstep", out / "sim-lockstep.log")
    try:
        cfg = load_config(CONFIG, merge(remote_overrides(port), {"path": {"laps": laps}}))
        wall0 = time.perf_counter()
        result = Daemon(cfg).run()
        wall = time.perf_counter() - wall0
    finally:
        stop(sim)
    sim_t = result.reason.t if result.reason else 0.0
    print(
        f"lockstep, two processes over remote: {laps} laps, {sim_t:.1f} s simulated in "
        f"{wall:.1f} s wall (incl. start-up): real-time factor {sim_t / wall:.1f}x "
        f"({result.reason.kind.value if result.reason else result.messages})"
    )


def lockstep_virtual(laps: int) -> None:
    from sim.plant import Plant
    from sim.scenario import SimConfig

    channel = f"bench-{time.monotonic_ns()}"
    bus = can.Bus(interface="virtual", channel=channel)
    plant = Plant(SimConfig(), bus)
    plant.start()
    try:
        doc = {
            "bus": {"interface": "virtual", "channel": channel},
            "axes": {"left": {"node_id": 0}, "right": {"node_id": 1, "direction": -1}},
            "path": {"file": str(ROOT / "config/paths/figure_eight.json"), "laps": laps},
            "controller": {"accel_filter_tau": 0.03},
            "loop": {"feedback_timeout": 0.2, "startup_timeout": 10.0},
        }
        cfg = parse_config(doc)
        wall0 = time.perf_counter()
        result = Daemon(cfg).run()
        wall = time.perf_counter() - wall0
    finally:
        plant.stop()
        plant.close()
        bus.shutdown()
    sim_t = result.reason.t if result.reason else 0.0
    print(
        f"lockstep, one process over virtual:  {laps} laps, {sim_t:.1f} s simulated in "
        f"{wall:.1f} s wall (incl. start-up): real-time factor {sim_t / wall:.1f}x"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="real-time run length [s]")
    ap.add_argument("--laps", type=int, default=5, help="laps of the lockstep runs")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    out = ROOT / "out" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    print("targets: latency p99 <= 1 ms, jitter p99 <= 0.5 ms, lockstep >= 30x")
    for sync in ("feedback", "timer"):
        realtime(args.seconds, sync, out)
    lockstep_remote(args.laps, out)
    lockstep_virtual(args.laps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
