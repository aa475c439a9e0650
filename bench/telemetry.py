"""What the MCAP log and the live Foxglove view cost the control cycle (issue 15).

Three modes side by side: off, the shipped telemetry (the CSV); on with the Foxglove log's
messages built in a writer *thread* of the daemon ([telemetry] writer = "thread"); on with
them built in a writer *process* of their own (writer = "process", the default). On: the
CSV, the MCAP file and the live server on 127.0.0.1 with one viewer subscribed to every
channel (the protocol-level client of the tests, in its own process as the Foxglove app
would be), so the server really sends.

1. Real time: diffbot-sim --realtime in its own process (python-can-remote on 127.0.0.1),
   the daemon in this process, ``--seconds`` of wall time per run, the modes alternated
   ``--repeat`` times. Per cycle the loop measures the latency from the later encoder
   frame's receipt to the second torque frame sent: the control cycle's critical path,
   which background threads lengthen through the GIL. Per cycle also, from the cycle's
   start to the second torque frame: the cycle thread's CPU time and its stall (wall less
   CPU: ready but not running, i.e. waiting for the GIL or, without ``--priority``, for a
   core). Printed: medians of the runs' median and p99 [ms] and the on/off ratios.
2. Lockstep, one process over the virtual bus: wall time and this process's CPU time per
   cycle of a ``--laps`` run (plant, daemon and every writer thread share the process; the
   writer process's CPU is its own), per mode.
3. The producer's side alone: the cost of one ``put`` per cycle (median ns).
4. The writer's work per cycle (a record and six frames, as on the bus: two encoder
   estimates and two torques per cycle, heartbeats, RTRs), done synchronously: what the
   MCAP log and the live view take from the CPU per cycle [us].

A real-time run that a loaded machine ends early (the plant's watchdog, feedback lost)
is repeated up to twice; such runs are reported, not averaged.

    python bench/telemetry.py [--seconds 10] [--repeat 2] [--laps 1] [--priority 50]

Target: on within 10 % of off (median and p99 of the real-time latency; lockstep wall).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from diffbot_hw.config import load_config, merge, parse_config  # noqa: E402
from diffbot_hw.daemon import Daemon  # noqa: E402
from diffbot_hw.loop import ControlLoop  # noqa: E402
from diffbot_hw.mcap_log import FoxgloveLog  # noqa: E402
from diffbot_hw.telemetry import COLUMNS, TelemetryWriter  # noqa: E402
from diffbot_hw.timing import CycleStats  # noqa: E402
from tools.demo import free_port, start_sim, stop  # noqa: E402

CONFIG = ROOT / "config" / "robot-sim.toml"


class Viewer:
    """One subscriber to every channel of a live server, in its own process (as the
    Foxglove app would be: its parsing must not compete with the daemon for the GIL)."""

    def __init__(self, port: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(ROOT / "tests" / "foxglove_client.py"), str(port)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self.count = 0

    def received(self) -> int:
        return self.count

    def close(self) -> None:
        try:
            out, _ = self.proc.communicate("", timeout=20)
            self.count = int(out.strip() or 0)
        except (subprocess.TimeoutExpired, ValueError):
            self.proc.kill()
            self.proc.wait()


MODES = ("off", "thread", "process")


def telemetry_section(mode: str, tmp: Path, tag: str) -> dict:
    section = {"csv": str(tmp / f"{tag}.csv")}
    if mode != "off":
        section.update(mcap=str(tmp / f"{tag}.mcap"), foxglove=free_port(), writer=mode)
    return section


PRIORITY = 0  # --priority: SCHED_FIFO of the daemon's cycle thread (0: the default)


class CycleProbe:
    """Per counted cycle, from its start in the cycle thread to its second torque frame
    sent: the wall time and that thread's CPU time. Their difference is time the thread
    was ready but not running: waiting for the interpreter lock (what the writer threads
    cost the cycle) or, without SCHED_FIFO, for a core (what other processes cost it).
    Instruments the class for the duration of a ``with`` (one daemon at a time)."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self._start = (math.nan, math.nan)

    def __enter__(self) -> CycleProbe:
        self._cycle, self._latency = ControlLoop._cycle, CycleStats.latency
        probe = self

        def cycle(loop, *args):
            probe._start = (time.monotonic(), time.thread_time())
            return probe._cycle(loop, *args)

        def latency(stats, seconds):  # right after the second torque frame went out
            wall, cpu = time.monotonic(), time.thread_time()
            probe.wall.append(wall - probe._start[0])
            probe.cpu.append(cpu - probe._start[1])
            return probe._latency(stats, seconds)

        ControlLoop._cycle, CycleStats.latency = cycle, latency
        return self

    def __exit__(self, *exc: object) -> None:
        ControlLoop._cycle, CycleStats.latency = self._cycle, self._latency

    def figures(self) -> dict[str, float]:
        wall, cpu = np.array(self.wall) * 1e3, np.array(self.cpu) * 1e3
        stall = wall - cpu
        if not wall.size:
            return dict.fromkeys(("cpu", "stall", "stall99"), math.nan)
        return {
            "cpu": float(np.median(cpu)),
            "stall": float(np.median(stall)),
            "stall99": float(np.percentile(stall, 99)),
        }


def realtime(seconds: float, mode: str, tmp: Path, tag: str) -> tuple[dict, int, str]:
    port = free_port()
    sim = start_sim(port, "realtime", tmp / f"sim-{tag}.log")
    viewer = None
    try:
        tele = telemetry_section(mode, tmp, tag)
        on = mode != "off"
        over = {
            "bus": {"channel": f"ws://127.0.0.1:{port}/"},
            # the robot's wall clock: the file's "feedback" clock (lockstep) would count
            # latency in whole periods
            "loop": {
                "max_duration": seconds,
                "feedback_timeout": 0.2,
                "clock": "wall",
                "priority": PRIORITY,
            },
            "path": {"laps": 100},
            "telemetry": tele,
        }
        cfg = load_config(CONFIG, merge(over, {}))
        if on:
            viewer = Viewer(tele["foxglove"])
        with CycleProbe() as probe:
            result = Daemon(cfg).run()
    finally:
        stop(sim)
    if viewer is not None:
        viewer.close()
    got = viewer.received() if viewer is not None else 0
    loop = result.loop
    if loop is None or not loop.cycles:
        return {}, 0, f"no cycles ({result.messages})"
    s = loop.stats.latency_summary()
    note = f"{loop.cycles} cycles" + (f", viewer got {got} messages" if on else "")
    return {"median": s.median_ms, "p99": s.p99_ms, **probe.figures()}, loop.cycles, note


FIGURES = ("median", "p99", "cpu", "stall", "stall99")


def realtime_retry(seconds: float, mode: str, tmp: Path, tag: str) -> tuple[dict, str]:
    for attempt in range(3):
        fig, cycles, note = realtime(seconds, mode, tmp, f"{tag}-{attempt}")
        if cycles >= 0.8 * seconds * 100:
            return fig, note
        print(f"  ({tag}: ended early after {cycles} cycles, {note}; again)")
    return dict.fromkeys(FIGURES, math.nan), "no complete run"


def writer_cost(tmp: Path, n: int = 3000) -> float:
    record = tuple(0.5 if c != "feasibility" else "INTERSECTION" for c in COLUMNS)
    frame = can.Message(arbitration_id=0x009, is_extended_id=False, data=bytes(8))
    fox = FoxgloveLog(tmp / "writer.mcap", flush_interval=1e6)
    t0 = time.thread_time()
    for i in range(n):
        t = i * 0.01
        fox.write(("cycle", (t, *record[1:])))
        for _ in range(4):
            fox.write(("rx", t, frame))
        for _ in range(2):
            fox.write(("tx", t, frame))
    cost = (time.thread_time() - t0) / n
    fox.close()
    return cost


def lockstep(laps: int, mode: str, tmp: Path, tag: str) -> tuple[float, float, int, str]:
    from sim.plant import Plant
    from sim.scenario import SimConfig

    channel = f"bench-tel-{time.monotonic_ns()}"
    bus = can.Bus(interface="virtual", channel=channel)
    plant = Plant(SimConfig(), bus)
    plant.start()
    viewer = None
    try:
        tele = telemetry_section(mode, tmp, tag)
        tele["time_base"] = "sim"
        doc = {
            "bus": {"interface": "virtual", "channel": channel},
            "axes": {"left": {"node_id": 0}, "right": {"node_id": 1, "direction": -1}},
            "path": {"file": str(ROOT / "config/paths/figure_eight.json"), "laps": laps},
            "controller": {"accel_filter_tau": 0.03},
            "loop": {"feedback_timeout": 0.2, "startup_timeout": 10.0},
            "telemetry": tele,
        }
        cfg = parse_config(doc)
        if mode != "off":
            viewer = Viewer(tele["foxglove"])
        wall0, cpu0 = time.perf_counter(), time.process_time()
        result = Daemon(cfg).run()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    finally:
        plant.stop()
        plant.close()
        bus.shutdown()
        if viewer is not None:
            viewer.close()
    lat = ""
    if result.loop is not None and result.loop.cycles:
        s = result.loop.stats.latency_summary()
        lat = f"latency median {s.median_ms:.3f} ms, p99 {s.p99_ms:.3f} ms"
    n = max(1, result.cycles)
    return wall / n, cpu / n, result.cycles, lat


def put_cost(tmp: Path, n: int = 20000) -> tuple[float, float]:
    record = tuple(0.5 if c != "feasibility" else "INTERSECTION" for c in COLUMNS)
    out = []
    for on in (False, True):
        csv = TelemetryWriter(tmp / f"put-{on}.csv")
        fox = FoxgloveLog(tmp / f"put-{on}.mcap", live_port=0) if on else None
        csv.forward = fox.put if fox is not None else None
        times = np.empty(n)
        clock = time.perf_counter_ns
        for i in range(n):
            t0 = clock()
            csv.put(record)
            times[i] = clock() - t0
            if i % 100 == 0:
                time.sleep(0.001)  # let the writers drain, as between real cycles
        csv.close()
        if fox is not None:
            fox.close()
        out.append(float(np.median(times)))
    return out[0], out[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real-time run length [s]")
    ap.add_argument("--repeat", type=int, default=2, help="off/on pairs of real-time runs")
    ap.add_argument("--laps", type=int, default=1, help="laps of the lockstep runs")
    ap.add_argument(
        "--priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the real-time runs' cycle thread (needs CAP_SYS_NICE): "
        "other processes then cannot preempt it, so what is left of the on/off difference "
        "is this process's own (the writers' share of the GIL)",
    )
    args = ap.parse_args()
    global PRIORITY
    PRIORITY = args.priority
    logging.basicConfig(level=logging.WARNING)
    print(f"load average {os.getloadavg()[0]:.2f}, cycle thread priority {PRIORITY or 'default'}")
    print("target: control-cycle cost with MCAP + live view within 10 % of off")
    with tempfile.TemporaryDirectory(prefix="bench-telemetry-") as d:
        tmp = Path(d)
        rows: dict[str, list[dict]] = {m: [] for m in MODES}
        for k in range(args.repeat):
            for mode in MODES:
                fig, note = realtime_retry(args.seconds, mode, tmp, f"rt-{mode}-{k}")
                rows[mode].append(fig)
                print(
                    f"real time, {mode:7s} #{k + 1}: latency median {fig['median']:.3f} ms, "
                    f"p99 {fig['p99']:.3f} ms; cycle start to 2nd torque: CPU median "
                    f"{fig['cpu']:.3f} ms, stall median {fig['stall']:.3f} ms, p99 "
                    f"{fig['stall99']:.3f} ms ({note}; load {os.getloadavg()[0]:.2f})"
                )
        # Medians over the runs that completed (a loaded machine may have cut some short).
        med = {m: {f: float(np.nanmedian([r[f] for r in rows[m]])) for f in FIGURES} for m in rows}
        off = med["off"]
        print(f"real time, medians of {args.repeat} runs [ms] (ratio to off):")
        for f, what in (
            ("median", "latency median"),
            ("p99", "latency p99"),
            ("cpu", "cycle CPU median"),
            ("stall", "cycle stall median"),
            ("stall99", "cycle stall p99"),
        ):
            cells = "  ".join(
                f"{m} {med[m][f]:.3f}" + (f" (x{med[m][f] / off[f]:.2f})" if m != "off" else "")
                for m in MODES
            )
            print(f"  {what:19s} {cells}")
        lockstep(args.laps, "off", tmp, "ls-warm-up")  # one-time costs (caches, imports)
        runs: dict[str, list[tuple]] = {m: [] for m in MODES}
        for k in range(args.repeat):
            for m in MODES:
                runs[m].append(lockstep(args.laps, m, tmp, f"ls-{m}-{k}"))
        print(
            f"lockstep, one process, {args.laps} lap(s), medians of {args.repeat} runs; per "
            "cycle (ratio to off):"
        )
        ls = {m: (np.median([r[0] for r in runs[m]]), np.median([r[1] for r in runs[m]]))
              for m in MODES}  # fmt: skip
        w_off, c_off = ls["off"]
        for m in MODES:
            w, c = ls[m]
            n, lat = runs[m][-1][2], runs[m][-1][3]
            print(
                f"  {m:7s} wall {1e3 * w:.3f} ms (x{w / w_off:.3f}), this process's CPU "
                f"{1e3 * c:.3f} ms (x{c / c_off:.3f}), {n} cycles; last run's {lat}"
            )
        p_off, p_on = put_cost(tmp)
        print(f"put per cycle: {p_off:.0f} ns off, {p_on:.0f} ns on (median)")
        w = writer_cost(tmp)
        print(
            f"MCAP writer's work per cycle (record + 6 frames): {1e6 * w:.0f} us CPU, "
            f"{100 * w / 0.01:.1f} % of a 10 ms period"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
