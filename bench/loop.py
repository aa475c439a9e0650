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
(simulated time / wall time, start-up excluded) and CPU factors (simulated time / CPU
time of both ends: robust against the other load of a shared machine), the median and
p99 of a cycle's wall time, each interleaved --repeats times, the load average, and
which bound each figure is against.

    python bench/loop.py [--seconds 20] [--lockstep-seconds 30] [--repeats 3]
                         [--only lockstep|realtime] [--priority 50] [--spin-us N]
                         [--rt-spin-us N] [--rt-sim-spin-us N]

Real time also prints, per cycle from its start to the second torque frame, the cycle
thread's CPU time (what a cold core costs, robust against other load) and its stall (wall
less CPU: waiting for the GIL or a core). --rt-spin-us / --rt-sim-spin-us add runs with
the daemon's reader spin ([loop] spin_us) or the plant's bridge spin beside the plain one.

Targets (issues 5, 14): latency p99 <= 0.5 ms, jitter p99 <= 0.5 ms; lockstep >= 35x in
one process (>= 0.6 of physics only) and >= 20x across two.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "bench"))

from _common import percentile  # noqa: E402
from telemetry import CycleProbe  # noqa: E402  (bench/telemetry.py)

from diffbot_hw.config import load_config, merge  # noqa: E402
from diffbot_hw.daemon import Daemon  # noqa: E402
from tools.demo import free_port, sim_spin_us, start_sim, stop  # noqa: E402

CONFIG = ROOT / "config" / "robot-sim.toml"
CONTROLLER_US = 50.0  # the daemon's controller step a cycle (issue 14)
BRIDGE_US = 260.0  # one python-can-remote round trip, median (bench/bus_roundtrip.py)
# ... with both ends spinning 1000 us, less the work (bench/handoff.py --spins 1000: 36 us
# median at load 0.3, issue 14)
BRIDGE_SPIN_US = 40.0


def remote_overrides(port: int, spin_us: int = 0, **loop) -> dict:
    """robot-sim.toml on the bridge at `port`; no spin unless asked (a robot has none)."""
    bus = {"channel": f"ws://127.0.0.1:{port}/", "spin_us": spin_us}
    return {"bus": bus, "loop": loop, "telemetry": {"csv": ""}}


def _pin_process(pid: int, cpus: set[int]) -> None:
    """Every thread of process `pid` onto `cpus` (sched_setaffinity takes one thread)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            os.sched_setaffinity(int(task.name), cpus)


def realtime(
    seconds: float,
    sync: str,
    out: Path,
    priority: int = 0,
    spin_us: int = 0,
    sim_spin_us: int = 0,
    pinned: bool = False,
    rehearse: bool = False,
) -> None:
    """One real-time run; `spin_us`: [loop] spin_us (the reader polls around each pair's
    due time, sync = feedback only); `sim_spin_us`: diffbot-sim --spin-us (the bridge's
    handler polls that long after each read: more than a period keeps it polling, so the
    daemon's torque send need not wake a blocked thread, a cost a robot's SocketCAN
    send does not have); `pinned`: the daemon on the last core ([loop] cpus), the plant's
    threads on the others, as a robot computer keeps its control core to itself;
    `rehearse`: [loop] rehearse (with `spin_us`)."""
    port = free_port()
    sim = start_sim(port, "realtime", out / f"sim-realtime-{sync}.log", spin_us=sim_spin_us)
    ncpu = os.cpu_count() or 1
    cpus = [ncpu - 1] if pinned and ncpu > 1 else []
    if cpus:
        _pin_process(sim.pid, set(range(ncpu - 1)))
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
                    cpus=cpus,
                ),
                {
                    "path": {"laps": 100},
                    "loop": {"spin_us": spin_us if sync == "feedback" else 0, "rehearse": rehearse},
                },
            ),
        )
        daemon = Daemon(cfg)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        with CycleProbe() as probe:
            result = daemon.run()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    finally:
        stop(sim)
    loop = result.loop
    if loop is None or not loop.cycles:
        print(f"realtime sync={sync}: no cycles ran ({result.messages})")
        return
    s = loop.stats
    spin = f", [loop] spin_us = {spin_us}" if spin_us and sync == "feedback" else ""
    spin += f", diffbot-sim --spin-us {sim_spin_us}" if sim_spin_us else ""
    spin += f", daemon on cpu {cpus[0]}, plant on the others" if cpus else ""
    spin += ", [loop] rehearse" if rehearse else ""
    print(f"realtime, sync={sync}{spin}, {loop.cycles} cycles, stop: {result.reason.kind.value}")
    print("  " + s.jitter_summary().line("jitter  "))
    print("  " + s.latency_summary().line("latency "))
    print("  " + s.period_summary().line("period  "))
    if probe.cpu:
        # CPU time is what a cold core costs, robust against other load; the stall is
        # time the cycle thread was ready but not running (GIL, or a core it waited for)
        c = [x * 1e3 for x in probe.cpu]
        st = [(w - x) * 1e3 for w, x in zip(probe.wall, probe.cpu, strict=True)]
        print(
            f"  cycle start -> 2nd torque: thread CPU median {statistics.median(c):.3f} ms, "
            f"p99 {percentile(c, 99):.3f} ms; stall median {statistics.median(st):.3f} ms, "
            f"p99 {percentile(st, 99):.3f} ms"
        )
    if rehearse:
        print(
            f"  rehearsals {loop.rehearsals}, {loop.rehearsals_late} still running when their "
            "pair was due (that pair waited, unseen by the latency from its dispatch)"
        )
    print(f"  late cycles {s.late}; daemon CPU share {100 * cpu / wall:.1f} % of one core")


class _Cycles:
    """Daemon on_cycle hook: wall time of the first and the latest control cycle, every
    cycle's wall interval, and the CPU time (this process, and the plant's where it has
    its own) between cycle 0 and the latest multiple of 500."""

    def __init__(self, other_pid: int | None = None) -> None:
        self.first: float | None = None
        self.last = 0.0
        self.n = 0
        self.t = 0.0
        self.t0 = 0.0
        self.t1 = 0.0
        self.other_pid = other_pid
        self.cpu0 = self.cpu1 = 0.0
        self.intervals: list[float] = []  # wall seconds between consecutive cycles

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
        else:
            self.intervals.append(now - self.last)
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


class _Physics:
    """physics_only's figures, shaped like _Cycles' (factor, cpu_factor, intervals)."""

    def __init__(self, seconds: float, wall: float, cpu: float, intervals: list[float]):
        self.seconds, self.wall, self.cpu, self.intervals = seconds, wall, cpu, intervals

    def factor(self) -> float:
        return self.seconds / self.wall

    def cpu_factor(self) -> float:
        return self.seconds / self.cpu


def physics_only(seconds: float) -> _Physics:
    """The plant's cycle with no bus: 2 PyBullet steps with the drive model, the
    ground-truth snapshot, and a speed loop feeding the drives directly."""
    from diffbot_hw.protocol.enums import AxisState
    from sim.plant import Plant
    from sim.scenario import SimConfig

    plant = Plant(SimConfig(), None)
    ref, gain = (14.3, -17.5), 0.05  # motor rev/s (a 1 m/s arc), N m per rev/s
    intervals = []
    try:
        for axis in plant.axes:
            axis.request_state(AxisState.CLOSED_LOOP_CONTROL, 0.0)
        n = round(seconds / plant.config.cycle)
        t0, c0 = time.perf_counter(), time.process_time()
        last = t0
        for _ in range(n):
            for axis, r in zip(plant.axes, ref, strict=True):
                axis.input_torque = gain * (r - axis.encoder().vel)
                axis.last_command_time = plant.time
            plant.cycle_lockstep()
            now = time.perf_counter()
            intervals.append(now - last)
            last = now
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        plant.close()
    return _Physics(seconds, wall, cpu, intervals)


def lockstep_remote(seconds: float, out: Path, spin_us: int = 0) -> _Cycles:
    """Plant in its own process (diffbot-sim --lockstep over python-can-remote), the daemon
    in this one, as `make demo` runs them; both ends' bridge reads spinning `spin_us`."""
    port = free_port()
    sim = start_sim(port, "lockstep", out / "sim-lockstep.log", spin_us=spin_us)
    cycles = _Cycles(other_pid=sim.pid)
    try:
        over = merge(remote_overrides(port, spin_us, max_duration=seconds), {"path": {"laps": 100}})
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


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _per_cycle(intervals: list[float]) -> str:
    if not intervals:
        return "no cycles"
    us = [x * 1e6 for x in intervals]
    m = statistics.median(us)
    # 10 ms over the median cycle: the rate the loop runs at when nothing else takes the
    # core (a shared machine's preemptions land in the p99, and in the wall factor)
    return f"cycle wall median {m:5.0f} us (= {1e4 / m:5.1f}x), p99 {percentile(us, 99):6.0f} us"


def lockstep_figures(seconds: float, out: Path, repeats: int = 3, spin_us: int = 0) -> None:
    """In one run, side by side and interleaved `repeats` times: physics alone, lockstep
    in one process (plant link, virtual bus), across two processes. Wall and CPU factors
    (median of the repeats, with their range), each cycle's wall time (median, p99 over
    all repeats), the ratio to physics only, and the bound each figure is against. With
    `spin_us` the two-process run is made twice, without and with the bridge's spin."""
    runs: dict[str, list] = {k: [] for k in ("phys", "link", "virtual", "remote", "spin")}
    print(f"lockstep, {seconds:g} s simulated a run, {repeats} repeats; at start {_load()}")
    for _ in range(repeats):
        runs["phys"].append(physics_only(seconds))
        runs["link"].append(lockstep_in_process(seconds, "link"))
        runs["virtual"].append(lockstep_in_process(seconds, "virtual"))
        runs["remote"].append(lockstep_remote(seconds, out))
        if spin_us:
            runs["spin"].append(lockstep_remote(seconds, out, spin_us))

    def med(key: str, what: str) -> tuple[float, float, float]:
        xs = [getattr(r, what)() for r in runs[key]]
        xs = [x for x in xs if math.isfinite(x)] or [math.nan]
        return statistics.median(xs), min(xs), max(xs)

    phys_wall, phys_cpu = med("phys", "factor")[0], med("phys", "cpu_factor")[0]
    phys_us = 0.01 / phys_cpu * 1e6
    # Per 10 ms cycle: physics (measured here), the controller ~50 us, and across processes
    # one python-can-remote round trip (~0.26 ms median, bench/bus_roundtrip.py).
    in_bound = 0.01 / ((phys_us + CONTROLLER_US) * 1e-6)
    bridge_bound = 0.01 / ((phys_us + CONTROLLER_US + BRIDGE_US) * 1e-6)
    spin_bound = 0.01 / ((phys_us + CONTROLLER_US + BRIDGE_SPIN_US) * 1e-6)
    print(
        f"bounds a 10 ms cycle: physics {phys_us:.0f} us of CPU measured here (issue 14: "
        f"~175 us), controller ~{CONTROLLER_US:.0f} us, one bridge round trip "
        f"~{BRIDGE_US:.0f} us (two processes only)"
    )
    print("real-time factor: wall median [min-max] | CPU median; per-cycle wall; of physics")
    rows = (
        ("physics only (no bus)        ", "phys",
         f"{phys_us:.0f} us CPU a cycle: the bound of the rows below"),
        ("in process, plant link       ", "link",
         f"target >= 35x and >= 0.6 of physics only; bound: physics + controller = "
         f"{in_bound:.0f}x"),
        ("in process, virtual bus      ", "virtual",
         f"plant thread + python-can virtual bus; bound: physics + controller = "
         f"{in_bound:.0f}x"),
        ("two processes, remote bridge ", "remote",
         f"target >= 20x; bound: physics + controller + one bridge round trip = "
         f"{bridge_bound:.1f}x"),
        (f"two processes, spin {spin_us:5d} us", "spin",
         f"target >= 20x; both ends busy-polling the bridge's socket before blocking ([bus] "
         f"spin_us, diffbot-sim --spin-us): no wake-up from a halted idle core; bound: "
         f"physics + controller + one spinning round trip (~{BRIDGE_SPIN_US:.0f} us) = "
         f"{spin_bound:.0f}x; where the rest goes: bench/lockstep_stages.py"),
    )  # fmt: skip
    for name, key, note in rows:
        if not runs[key]:
            continue
        (w, w_lo, w_hi), (c, _, _) = med(key, "factor"), med(key, "cpu_factor")
        intervals = [x for r in runs[key] for x in r.intervals]
        ratio = "" if key == "phys" else f" = {w / phys_wall:.2f} | {c / phys_cpu:.2f} of physics"
        print(
            f"  {name} {w:6.1f}x [{w_lo:5.1f}-{w_hi:5.1f}] | {c:6.1f}x  "
            f"{_per_cycle(intervals)}{ratio}\n      ({note})"
        )
    print(f"at end {_load()}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="real-time run length [s]")
    ap.add_argument(
        "--lockstep-seconds", type=float, default=30.0, help="simulated s per lockstep run"
    )
    ap.add_argument("--only", choices=("realtime", "lockstep"), help="one half of the bench")
    ap.add_argument(
        "--repeats", type=int, default=3, help="lockstep: interleaved repeats of each run"
    )
    ap.add_argument(
        "--priority", type=int, default=0,
        help="real time: SCHED_FIFO priority of the cycle thread, as [loop] priority on a "
        "robot (needs CAP_SYS_NICE; 0 = the default scheduler)",
    )  # fmt: skip
    ap.add_argument(
        "--spin-us", type=int, default=None, metavar="N",
        help="lockstep: also run two processes with the bridge spinning N us (default: "
        "[bus] spin_us of config/robot-sim.toml; 0 = no such run)",
    )  # fmt: skip
    ap.add_argument(
        "--rt-spin-us", type=int, default=0, metavar="N",
        help="real time: also run sync = feedback with [loop] spin_us = N (the reader polls "
        "from N us before each encoder pair is due), interleaved with the run without",
    )  # fmt: skip
    ap.add_argument(
        "--rt-sim-spin-us", type=int, default=0, metavar="N",
        help="real time: also run sync = feedback with diffbot-sim --spin-us N (N > 10000: "
        "the plant's bridge handler never blocks), interleaved",
    )  # fmt: skip
    ap.add_argument(
        "--rt-pinned", action="store_true",
        help="real time: also run sync = feedback with the daemon pinned to the last core "
        "([loop] cpus) and diffbot-sim to the others, interleaved",
    )  # fmt: skip
    ap.add_argument(
        "--rt-rehearse", action="store_true",
        help="real time: also run sync = feedback with [loop] rehearse and spin_us = "
        "--rt-spin-us (default 1000), interleaved",
    )  # fmt: skip
    ap.add_argument(
        "--rt-repeats", type=int, default=1, help="real time: interleaved repeats of each run"
    )
    args = ap.parse_args()
    spin = sim_spin_us(CONFIG) if args.spin_us is None else args.spin_us
    logging.basicConfig(level=logging.WARNING)
    out = ROOT / "out" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    if args.only != "lockstep":
        print("real time, targets: latency p99 <= 0.5 ms, jitter p99 <= 0.5 ms")
        for _ in range(max(1, args.rt_repeats)):
            for sync in ("feedback", "timer"):
                realtime(args.seconds, sync, out, args.priority)
                if sync != "feedback":
                    continue
                if args.rt_spin_us:
                    realtime(args.seconds, sync, out, args.priority, args.rt_spin_us)
                if args.rt_sim_spin_us:
                    realtime(args.seconds, sync, out, args.priority, 0, args.rt_sim_spin_us)
                if args.rt_pinned:
                    realtime(args.seconds, sync, out, args.priority, pinned=True)
                if args.rt_rehearse:
                    spin = args.rt_spin_us or 1000
                    realtime(args.seconds, sync, out, args.priority, spin, rehearse=True)
    if args.only != "realtime":
        lockstep_figures(args.lockstep_seconds, out, max(1, args.repeats), spin)
    return 0


if __name__ == "__main__":
    sys.exit(main())
