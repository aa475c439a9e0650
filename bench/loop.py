"""Benchmark of the control daemon against the PyBullet plant (issue 5).

Real time: diffbot-sim --realtime in its own process (python-can-remote on 127.0.0.1),
the daemon in this process (``[loop] clock = "wall"``, the robot's time base; the file's
"feedback" clock serves lockstep), for ``--seconds`` of wall time, once per sync mode. Prints the
cycle period's jitter against the nominal 10 ms, the latency from the receipt of the later
encoder frame to the send of the second torque frame (median, p99, max in ms) and the
daemon's CPU share (process CPU time / wall time: this process is only the daemon).

Lockstep, in one run side by side: the plant's physics alone (no bus), the closed loop
with plant and daemon in one process (through sim.link.PlantLink, as diffbot-experiment
runs, and over the python-can virtual bus with the plant in its own thread), and as two
processes over the remote bridge (as `make demo` runs them, ``clock = "feedback"``); with
``sync = "feedback"`` the daemon's cycles run in its bus reader thread; real-time factors
(simulated time / wall time, start-up excluded) and which bound each is against.

    python bench/loop.py [--seconds 20] [--lockstep-seconds 30] [--only lockstep|realtime]

Targets (issues 5, 14): latency p99 <= 0.5 ms, jitter p99 <= 0.5 ms; lockstep >= 35x in
one process (>= 0.6 of physics only) and >= 20x across two.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from diffbot_hw.config import load_config, merge  # noqa: E402
from diffbot_hw.daemon import Daemon  # noqa: E402
from tools.demo import free_port, start_sim, stop  # noqa: E402

CONFIG = ROOT / "config" / "robot-sim.toml"


def remote_overrides(port: int, **loop) -> dict:
    return {"bus": {"channel": f"ws://127.0.0.1:{port}/"}, "loop": loop, "telemetry": {"csv": ""}}


def realtime(seconds: float, sync: str, out: Path, priority: int = 0) -> None:
    port = free_port()
    sim = start_sim(port, "realtime", out / f"sim-realtime-{sync}.log")
    try:
        cfg = load_config(
            CONFIG,
            merge(
                remote_overrides(
                    port,
                    sync=sync,
                    clock="wall",
                    max_duration=seconds,
                    feedback_timeout=0.05,
                    priority=priority,
                ),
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


class _Cycles:
    """Daemon on_cycle hook: wall time of the first and the latest control cycle."""

    def __init__(self, other_pid: int | None = None) -> None:
        self.first: float | None = None
        self.last = 0.0
        self.n = 0
        self.t = 0.0
        self.t0 = 0.0
        self.other_pid = other_pid
        self.cpu0 = self.cpu1 = 0.0

    def _cpu(self) -> float:
        cpu = time.process_time()
        if self.other_pid is not None:
            cpu += _proc_cpu(self.other_pid)
        return cpu

    def __call__(self, t: float, _cmd: object, _travelled: float) -> None:
        now = time.perf_counter()
        if self.first is None:
            self.first = now
            self.t0 = t
            self.cpu0 = self._cpu()
        self.last = now
        self.n += 1
        self.t = t
        if self.n % 500 == 0:
            self.cpu1 = self._cpu()
            self.t1 = t

    def cpu_factor(self) -> float:
        """Simulated time over the CPU time both ends used for it (all threads, and the
        plant's process where it has its own): what the wall factor would be with a core
        to itself and no hand-off latency. Robust against other load on the machine."""
        if self.n < 501 or self.cpu1 <= self.cpu0:
            return float("nan")
        return (self.t1 - self.t0) / (self.cpu1 - self.cpu0)

    def factor(self) -> float:
        """Simulated time over wall time between the first and the last cycle (start-up and
        shutdown excluded: they are fixed costs, not a per-cycle rate)."""
        if self.first is None or self.n < 2:
            return float("nan")
        return self.t / (self.last - self.first)


def _proc_cpu(pid: int) -> float:
    """CPU seconds (user + system) of another process, from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def physics_only(seconds: float) -> tuple[float, float]:
    """The plant's cycle with no bus: 2 PyBullet steps with the drive model, the
    ground-truth snapshot, and a speed loop feeding the drives directly."""
    from diffbot_hw.protocol.enums import AxisState
    from sim.plant import Plant
    from sim.scenario import SimConfig

    plant = Plant(SimConfig(), None)
    ref, gain = (14.3, -17.5), 0.05  # motor rev/s (a 1 m/s arc), N m per rev/s
    try:
        for axis in plant.axes:
            axis.request_state(AxisState.CLOSED_LOOP_CONTROL, 0.0)
        n = round(seconds / plant.config.cycle)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            for axis, r in zip(plant.axes, ref, strict=True):
                axis.input_torque = gain * (r - axis.encoder().vel)
                axis.last_command_time = plant.time
            plant.cycle_lockstep()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        plant.close()
    return seconds / wall, seconds / cpu


def lockstep_remote(seconds: float, out: Path) -> _Cycles:
    """Plant in its own process (diffbot-sim --lockstep over python-can-remote), the daemon
    in this one, as `make demo` runs them."""
    port = free_port()
    sim = start_sim(port, "lockstep", out / "sim-lockstep.log")
    cycles = _Cycles(other_pid=sim.pid)
    try:
        over = merge(remote_overrides(port, max_duration=seconds), {"path": {"laps": 100}})
        cfg = load_config(CONFIG, over)
        result = Daemon(cfg, on_cycle=cycles).run()
    finally:
        stop(sim)
    if result.reason is None or cycles.n < 2:
        print(f"  two-process lockstep failed: {result.messages}")
    return cycles


def lockstep_in_process(seconds: float, transport: str) -> _Cycles:
    """Plant and daemon in this process, the setup-A scenario of diffbot-experiment (pose
    from the plant's truth; no telemetry file, as in the two-process run): ``virtual``,
    the plant in its own thread on a python-can virtual bus; ``link``, sim.link.PlantLink
    (the daemon's frames drive the plant, no plant thread; what diffbot-experiment runs)."""
    import tempfile

    from tools.experiments.scenarios import SCENARIOS, run_scenario

    cycles = _Cycles()
    with tempfile.TemporaryDirectory() as tmp:
        out = run_scenario(
            SCENARIOS["A"], Path(tmp), laps=100, duration=seconds, on_cycle=cycles,
            transport=transport, overrides={"telemetry": {"csv": ""}},
        )  # fmt: skip
    if out.exit_code != 0 or cycles.n < 2:
        print(f"  in-process lockstep ({transport}) failed: {out.reason}")
    return cycles


def lockstep_figures(seconds: float, out: Path) -> None:
    """In one run, side by side: physics alone, lockstep in one process, across two."""
    phys, phys_cpu = physics_only(seconds)
    link = lockstep_in_process(seconds, "link")
    virtual = lockstep_in_process(seconds, "virtual")
    remote = lockstep_remote(seconds, out)
    # Per 10 ms cycle: physics (measured here), controller ~50 us, and across processes
    # one python-can-remote round trip (~0.26 ms median, bench/bus_roundtrip.py).
    phys_us = 0.01 / phys_cpu * 1e6
    bridge_bound = 0.01 / ((phys_us + 50.0 + 260.0) * 1e-6)
    print(f"lockstep, {seconds:g} s simulated each (start-up excluded); wall | CPU factor:")
    print(
        f"  physics only (no bus)         {phys:6.1f}x | {phys_cpu:6.1f}x  ({phys_us:.0f} us of "
        "CPU a cycle): the bound of the others"
    )
    rows = (
        ("in process, plant link       ", link,
         "targets >= 35x and >= 0.6 of physics only; bound: physics only"),
        ("in process, virtual bus      ", virtual,
         "plant thread + python-can virtual bus; bound: physics only"),
        ("two processes, remote bridge ", remote,
         f"target >= 20x; bound: physics + controller + one bridge round trip"
         f" = {bridge_bound:.1f}x"),
    )  # fmt: skip
    for name, c, note in rows:
        print(
            f"  {name} {c.factor():6.1f}x | {c.cpu_factor():6.1f}x  = {c.factor() / phys:.2f} "
            f"| {c.cpu_factor() / phys_cpu:.2f} of physics only  ({note})"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="real-time run length [s]")
    ap.add_argument(
        "--lockstep-seconds", type=float, default=30.0, help="simulated s per lockstep run"
    )
    ap.add_argument("--only", choices=("realtime", "lockstep"), help="one half of the bench")
    ap.add_argument(
        "--priority", type=int, default=0,
        help="real time: SCHED_FIFO priority of the cycle thread, as [loop] priority on a "
        "robot (needs CAP_SYS_NICE; 0 = the default scheduler)",
    )  # fmt: skip
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    out = ROOT / "out" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    if args.only != "lockstep":
        print("real time, targets: latency p99 <= 0.5 ms, jitter p99 <= 0.5 ms")
        for sync in ("feedback", "timer"):
            realtime(args.seconds, sync, out, args.priority)
    if args.only != "realtime":
        lockstep_figures(args.lockstep_seconds, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
