"""What the MCAP log and the live Foxglove view cost the control cycle (issue 15).

Off: the shipped telemetry (the CSV). On: the CSV, the MCAP file and the live server on
127.0.0.1 with one viewer subscribed to every channel (the protocol-level client of the
tests, in its own process as the Foxglove app would be), so the server really sends.

1. Real time: diffbot-sim --realtime in its own process (python-can-remote on 127.0.0.1),
   the daemon in this process, ``--seconds`` of wall time per run, off and on alternated
   ``--repeat`` times. Per cycle the loop measures the latency from the later encoder
   frame's receipt to the second torque frame sent: the control cycle's critical path,
   which background threads lengthen through the GIL. Printed: median and p99 [ms] and
   the on/off ratios.
2. Lockstep, one process over the virtual bus: wall time per cycle of a ``--laps`` run
   (plant, daemon and every writer thread share the process), off and on.
3. The producer's side alone: the cost of one ``put`` per cycle (median ns).
4. The writer thread's work per cycle (a record and six frames, as on the bus: two
   encoder estimates and two torques per cycle, heartbeats, RTRs), done synchronously:
   what the MCAP log and the live view take from the CPU per cycle [us].

A real-time run that a loaded machine ends early (the plant's watchdog, feedback lost)
is repeated up to twice; such runs are reported, not averaged.

    python bench/telemetry.py [--seconds 10] [--repeat 2] [--laps 1]

Target: on within 10 % of off (median and p99 of the real-time latency).
"""

from __future__ import annotations

import argparse
import logging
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
from diffbot_hw.mcap_log import FoxgloveLog  # noqa: E402
from diffbot_hw.telemetry import COLUMNS, TelemetryWriter  # noqa: E402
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


def telemetry_section(on: bool, tmp: Path, tag: str) -> dict:
    section = {"csv": str(tmp / f"{tag}.csv")}
    if on:
        section.update(mcap=str(tmp / f"{tag}.mcap"), foxglove=free_port())
    return section


def realtime(seconds: float, on: bool, tmp: Path, tag: str) -> tuple[float, float, int, str]:
    port = free_port()
    sim = start_sim(port, "realtime", tmp / f"sim-{tag}.log")
    viewer = None
    try:
        tele = telemetry_section(on, tmp, tag)
        over = {
            "bus": {"channel": f"ws://127.0.0.1:{port}/"},
            # the robot's wall clock: the file's "feedback" clock (lockstep) would count
            # latency in whole periods
            "loop": {"max_duration": seconds, "feedback_timeout": 0.2, "clock": "wall"},
            "path": {"laps": 100},
            "telemetry": tele,
        }
        cfg = load_config(CONFIG, merge(over, {}))
        if on:
            viewer = Viewer(tele["foxglove"])
        result = Daemon(cfg).run()
    finally:
        stop(sim)
    if viewer is not None:
        viewer.close()
    got = viewer.received() if viewer is not None else 0
    loop = result.loop
    if loop is None or not loop.cycles:
        return float("nan"), float("nan"), 0, f"no cycles ({result.messages})"
    s = loop.stats.latency_summary()
    note = f"{loop.cycles} cycles" + (f", viewer got {got} messages" if on else "")
    return s.median_ms, s.p99_ms, loop.cycles, note


def realtime_retry(seconds: float, on: bool, tmp: Path, tag: str):
    for attempt in range(3):
        med, p99, cycles, note = realtime(seconds, on, tmp, f"{tag}-{attempt}")
        if cycles >= 0.8 * seconds * 100:
            return med, p99, note
        print(f"  ({tag}: ended early after {cycles} cycles, {note}; again)")
    return float("nan"), float("nan"), "no complete run"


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


def lockstep(laps: int, on: bool, tmp: Path, tag: str) -> tuple[float, int, str]:
    from sim.plant import Plant
    from sim.scenario import SimConfig

    channel = f"bench-tel-{time.monotonic_ns()}"
    bus = can.Bus(interface="virtual", channel=channel)
    plant = Plant(SimConfig(), bus)
    plant.start()
    viewer = None
    try:
        tele = telemetry_section(on, tmp, tag)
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
        if on:
            viewer = Viewer(tele["foxglove"])
        wall0 = time.perf_counter()
        result = Daemon(cfg).run()
        wall = time.perf_counter() - wall0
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
    return wall / max(1, result.cycles), result.cycles, lat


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
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    print("target: control-cycle cost with MCAP + live view within 10 % of off")
    with tempfile.TemporaryDirectory(prefix="bench-telemetry-") as d:
        tmp = Path(d)
        rows: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
        for k in range(args.repeat):
            for on in (False, True):
                tag = f"rt-{'on' if on else 'off'}-{k}"
                med, p99, note = realtime_retry(args.seconds, on, tmp, tag)
                rows[on].append((med, p99))
                print(
                    f"real time, {'on ' if on else 'off'} #{k + 1}: latency median {med:.3f} ms, "
                    f"p99 {p99:.3f} ms ({note})"
                )
        off = np.array(rows[False])
        on_ = np.array(rows[True])
        # Medians over the runs that completed (a loaded machine may have cut some short).
        med_off, med_on = np.nanmedian(off[:, 0]), np.nanmedian(on_[:, 0])
        p99_off, p99_on = np.nanmedian(off[:, 1]), np.nanmedian(on_[:, 1])
        print(
            f"real time: latency median {med_off:.3f} -> {med_on:.3f} ms "
            f"(ratio {med_on / med_off:.3f}), p99 {p99_off:.3f} -> {p99_on:.3f} ms "
            f"(ratio {p99_on / p99_off:.3f})"
        )
        w_off, n_off, lat_off = lockstep(args.laps, False, tmp, "ls-off")
        w_on, n_on, lat_on = lockstep(args.laps, True, tmp, "ls-on")
        print(
            f"lockstep, one process: {1e3 * w_off:.3f} ms wall per cycle off ({n_off} cycles), "
            f"{1e3 * w_on:.3f} ms on ({n_on} cycles): ratio {w_on / w_off:.3f}"
        )
        print(f"  lockstep off: {lat_off}\n  lockstep on:  {lat_on}")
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
