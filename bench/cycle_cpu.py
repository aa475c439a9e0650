"""Where the in-process lockstep cycle's CPU goes, stage by stage (issue 14).

The daemon's cycle runs in its bus reader thread, and with sim.link.PlantLink so does the
plant (the cycle's second torque frame steps the physics inside the send), so a profiler
in the main thread sees nothing and cProfile in the reader thread costs more than the
cycle itself. This bench wraps a fixed set of functions with thread CPU stamps
(``time.thread_time_ns``, ~0.25 us a call here) and charges each stage its *exclusive*
time (nested stages subtracted), so the rows add up to the reader thread's CPU per
control cycle; the rest of the thread (what no stage names) is the "other" row. CPU time,
not wall time: the figures hold on a shared, loaded machine (the load average is printed).

The stamps cost ~1 us per wrapped call (~25 a cycle): the ``total, stamped`` row against
``total, plain`` (the same run without stamps, the thread's CPU per cycle) shows it.
Physics alone (bench/loop.py's ``physics_only``: two PyBullet steps and the drive model a
cycle, no bus, no IMU) is printed beside it: the bound of the in-process lockstep.

    python bench/cycle_cpu.py [--seconds 10] [--repeats 3] [--scenario A]
    python bench/cycle_cpu.py --callgrind [--against DIR ...] [--scenario A]

``--callgrind``: instructions per control cycle instead (valgrind's callgrind, the same
on a loaded machine as on a quiet one: the figure to compare two trees by), counted
between the 20th and the 220th control cycle (callgrind dumps its counters when the
cycle hook calls two marker functions, math.lcm and math.perm) of this tree and of each
``--against`` tree (e.g. ``git archive main | tar -x -C /tmp/main``), run side by side;
physics alone (2 s of ``physics_only``) the same way. A run takes ~3 min of one core.

Counted from the first control cycle after the IMU's settle (the run's cycles, not its
start-up); per cycle = per control cycle (one plant cycle, two torque frames).
"""

from __future__ import annotations

import argparse
import functools
import logging
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

#: (stage name, "module:Class.method"): each charged its exclusive time. Plant side first.
STAGES = (
    ("plant: physics (PyBullet + drive model)", "sim.plant:Plant.step_physics"),
    ("plant: IMU emulator frames", "sim.imu:ImuEmulator.frames"),
    ("plant: drive feedback frames", "sim.drive:DriveAxis.feedback"),
    ("plant: command receive (decode, handle)", "sim.plant:Plant._receive"),
    ("plant: truth snapshot, cycle end", "sim.plant:Plant._end_cycle"),
    ("plant: contact probe (experiment)", "tools.experiments.contact:ContactProbe.__call__"),
    ("plant: feed, timers, rest", "sim.plant:Plant.feed"),
    ("link: send to plant, queue to host", "sim.link:PlantLink._from_host"),
    ("link: host recv", "sim.link:_HostBus.recv"),
    ("host: bus dispatch (counts, routing)", "diffbot_hw.bus:DriveBus.dispatch"),
    ("host: CANSimple decode", "diffbot_hw.protocol.codec:CanSimpleCodec.decode"),
    ("host: CANSimple encode", "diffbot_hw.protocol.codec:CanSimpleCodec.encode"),
    ("host: bus send (lock, listeners)", "diffbot_hw.bus:DriveBus.send"),
    ("host: IMU receive (J1939 decode, judge)", "diffbot_hw.imu:ImuNode.on_frame"),
    ("host: axis frame (judge, stamp)", "diffbot_hw.motor:Axis._on_frame"),
    ("host: axis read (sample)", "diffbot_hw.motor:Axis.read"),
    ("host: axis torque write", "diffbot_hw.motor:Axis.write_torque"),
    ("host: IMU reading (cycle inputs)", "diffbot_hw.imu:ImuNode.inputs"),
    ("host: GyroOdometry.update", "diffbot_hw.odometry:GyroOdometry.update"),
    ("host: controller (follower.step)", "controller.follower:PathFollower.step"),
    ("host: daemon cycle hook (clock, laps)", "diffbot_hw.daemon:Daemon._cycle_hook"),
    ("host: loop cycle (read, judge, state, rest)", "diffbot_hw.loop:ControlLoop._cycle"),
    ("host: cycle trigger, lock", "diffbot_hw.loop:ControlLoop._locked_cycle"),
)


class _Stamps:
    """Exclusive thread-CPU time per stage, in the thread that calls the wrapped functions."""

    def __init__(self) -> None:
        self.total: dict[str, int] = {}
        self.calls: dict[str, int] = {}
        self._stack: list[int] = []  # per open stage: CPU time of its nested stages
        self.nested: dict[str, int] = {}  # stamped calls made inside each stage
        self.on = False

    def wrap(self, name: str, fn):
        clock = time.thread_time_ns
        stack = self._stack
        self.total[name] = 0
        self.calls[name] = 0
        self.nested[name] = 0
        names = self._names = getattr(self, "_names", [])

        @functools.wraps(fn)
        def stamped(*args, **kwargs):
            if not self.on:
                return fn(*args, **kwargs)
            if names:
                self.nested[names[-1]] += 1
            names.append(name)
            stack.append(0)
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = clock() - t0
                nested = stack.pop()
                names.pop()
                self.total[name] += dt - nested
                self.calls[name] += 1
                if stack:
                    stack[-1] += dt

        return stamped

    def reset(self) -> None:
        for k in self.total:
            self.total[k] = 0
            self.calls[k] = 0
        for k in self.nested:
            self.nested[k] = 0

    def calibrate(self, n: int = 20000) -> tuple[float, float]:
        """(ns a wrapped call adds to its own stage, ns it adds to the enclosing stage):
        a stamped empty function inside a stamped loop against the loop alone."""
        probe = _Stamps()
        leaf = probe.wrap("leaf", lambda: None)
        plain_leaf = lambda: None  # noqa: E731

        def loop(fn):
            for _ in range(n):
                fn()

        outer = probe.wrap("outer", loop)
        probe.on = True
        best = None
        for _ in range(5):
            probe.reset()
            outer(plain_leaf)
            base = probe.total["outer"]
            probe.reset()
            outer(leaf)
            own = probe.total["leaf"] / n
            parent = (probe.total["outer"] - base) / n
            if best is None or own + parent < sum(best):
                best = (own, parent)
        probe.on = False
        return best


def _install(stamps: _Stamps) -> list:
    """Wrap every stage's function; returns what to restore."""
    import importlib

    undo = []
    for name, where in STAGES:
        mod_name, attr = where.split(":")
        cls_name, meth = attr.split(".")
        cls = getattr(importlib.import_module(mod_name), cls_name)
        fn = cls.__dict__[meth]
        if meth == "_cycle_hook":
            # a factory: stamp the hook it returns
            def factory(self, *a, _fn=fn, _name=name, **k):
                return stamps.wrap(_name, _fn(self, *a, **k))

            stamps.total[name] = stamps.calls[name] = 0
            setattr(cls, meth, factory)
        else:
            setattr(cls, meth, stamps.wrap(name, fn))
        undo.append((cls, meth, fn))
    return undo


class _Counter:
    """on_cycle hook (runs in the reader thread): its CPU time from the first cycle on."""

    def __init__(self, stamps: _Stamps | None) -> None:
        self.stamps = stamps
        self.n = 0
        self.cpu0 = self.cpu1 = 0
        self.proc0 = self.proc1 = 0.0
        self.wall0 = self.wall1 = 0.0
        self._thread = None

    def __call__(self, *_a) -> None:
        now = time.thread_time_ns()
        me = threading.get_ident()
        if me != self._thread:
            # the first cycle may run in the thread that armed the drives (the hand-over):
            # count from the first in the reader thread
            self._thread = me
            self.n = 0
        if self.n == 0:
            self.cpu0, self.proc0, self.wall0 = now, time.process_time(), time.perf_counter()
            if self.stamps is not None:
                self.stamps.reset()
                self.stamps.on = True
        self.n += 1
        self.cpu1, self.proc1, self.wall1 = now, time.process_time(), time.perf_counter()

    @property
    def cycles(self) -> int:
        return self.n - 1

    def us(self) -> float:
        return (self.cpu1 - self.cpu0) / 1e3 / max(1, self.cycles)

    def proc_us(self) -> float:
        return (self.proc1 - self.proc0) * 1e6 / max(1, self.cycles)

    def wall_factor(self) -> float:
        return 0.01 * self.cycles / max(1e-9, self.wall1 - self.wall0)


def run_link(seconds: float, scenario: str, stamps: _Stamps | None) -> _Counter:
    from tools.experiments.scenarios import SCENARIOS, run_scenario

    counter = _Counter(stamps)
    with tempfile.TemporaryDirectory() as tmp:
        out = run_scenario(
            SCENARIOS[scenario], Path(tmp), laps=100, duration=seconds, on_cycle=counter,
            transport="link", overrides={"telemetry": {"csv": ""}},
        )  # fmt: skip
    if stamps is not None:
        stamps.on = False
    if out.exit_code != 0 or counter.cycles < 1:
        print(f"  run failed: {out.reason}")
    return counter


#: Runs a scenario in lockstep under callgrind, calling the markers at cycles N0 and N1
#: (in the reader thread); only tools.experiments' run_scenario of the tree is used, so an
#: older tree without this bench measures the same way.
_MARKED_RUN = """
import logging, math, sys, tempfile
from pathlib import Path
logging.basicConfig(level=logging.ERROR)
from tools.experiments.scenarios import SCENARIOS, run_scenario
n = [0]
def hook(*_a):
    n[0] += 1
    if n[0] == {n0}:
        math.lcm(1, 1)
    elif n[0] == {n1}:
        math.perm(1, 1)
with tempfile.TemporaryDirectory() as tmp:
    out = run_scenario(SCENARIOS[{scenario!r}], Path(tmp), laps=100, duration={seconds},
                       on_cycle=hook, transport="link", overrides={{"telemetry": {{"csv": ""}}}})
print("cycles", n[0], out.exit_code)
"""

_MARKED_PHYSICS = """
import math
from diffbot_hw.protocol.enums import AxisState
from sim.plant import Plant
from sim.scenario import SimConfig
plant = Plant(SimConfig(), None)
for axis in plant.axes:
    axis.request_state(AxisState.CLOSED_LOOP_CONTROL, 0.0)
for i in range({n1} + 1):
    if i == {n0}:
        math.lcm(1, 1)
    elif i == {n1}:
        math.perm(1, 1)
    for axis, r in zip(plant.axes, (14.3, -17.5)):
        axis.input_torque = 0.05 * (r - axis.encoder().vel)
        axis.last_command_time = plant.time
    plant.cycle_lockstep()
plant.close()
"""


def callgrind(trees: list[Path], scenario: str) -> int:
    """Instructions per control cycle of each tree (see the module doc)."""
    import shutil
    import subprocess

    if shutil.which("valgrind") is None:
        print("valgrind not found")
        return 2
    n0, n1 = 20, 220
    jobs = []
    tmp = Path(tempfile.mkdtemp(prefix="cycle-ir-"))
    runs = [(tree, "lockstep", _MARKED_RUN.format(n0=n0, n1=n1, scenario=scenario,
                                                  seconds=(n1 + 20) / 100))
            for tree in trees]  # fmt: skip
    runs.append((trees[0], "physics", _MARKED_PHYSICS.format(n0=n0, n1=n1)))
    for i, (tree, kind, code) in enumerate(runs):
        out = tmp / f"cg{i}.out"
        cmd = ["valgrind", "--tool=callgrind", "--dump-before=math_lcm", "--dump-before=math_perm",
               f"--callgrind-out-file={out}", sys.executable, "-c", code]  # fmt: skip
        env = dict(os.environ, PYTHONPATH=str(tree))
        jobs.append((tree, kind, out, subprocess.Popen(
            cmd, cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
        )))  # fmt: skip
    print(f"callgrind, scenario {scenario}: instructions per control cycle, cycles {n0}-{n1} "
          f"(load average {_load()})")  # fmt: skip
    base = None
    for tree, kind, out, proc in jobs:
        stdout, _ = proc.communicate()
        part = Path(f"{out}.2")
        summary = [ln for ln in part.read_text().splitlines() if ln.startswith("summary:")]
        if proc.returncode != 0 or not summary:
            print(f"  {kind} {tree}: failed ({stdout.strip()})")
            continue
        ir = int(summary[0].split()[1]) / (n1 - n0)
        if kind == "lockstep":
            base = ir if base is None else base
            rel = f"  (= {ir / base:.3f} x the first row)" if base != ir else ""
        else:
            rel = "  (physics only: the bound)"
        print(f"  {kind:9s} {ir / 1e6:7.3f} M  {tree}{rel}")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated s a run")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved runs of each kind")
    ap.add_argument("--scenario", default="A", help="tools.experiments scenario")
    ap.add_argument("--callgrind", action="store_true", help="instructions per cycle instead")
    ap.add_argument("--against", type=Path, nargs="*", default=[], metavar="DIR",
                    help="--callgrind: other trees to count beside this one")  # fmt: skip
    args = ap.parse_args()
    if args.callgrind:
        return callgrind([ROOT, *(p.resolve() for p in args.against)], args.scenario)
    logging.basicConfig(level=logging.WARNING)
    from loop import physics_only

    print(f"{os.cpu_count()} cores, load average at start {_load()}; scenario {args.scenario}, "
          f"{args.seconds:g} s simulated a run, {args.repeats} repeats (medians)")  # fmt: skip
    stamps = _Stamps()
    own, parent = stamps.calibrate()
    print(f"a stamp costs {own:.0f} ns in its own stage, {parent:.0f} ns in the enclosing one: "
          "subtracted from every row below (call counts x cost)")  # fmt: skip
    phys, plain, stamped, walls = [], [], [], []
    per_stage: dict[str, list[float]] = {name: [] for name, _ in STAGES}
    calls: dict[str, float] = {}
    for _ in range(max(1, args.repeats)):
        p = physics_only(args.seconds)
        phys.append(p.cpu / (args.seconds / 0.01) * 1e6)
        c = run_link(args.seconds, args.scenario, None)
        plain.append(c.us())
        walls.append(c.wall_factor())
        undo = _install(stamps)
        try:
            s = run_link(args.seconds, args.scenario, stamps)
        finally:
            for cls, meth, fn in undo:
                setattr(cls, meth, fn)
        n = max(1, s.cycles)
        for name, _ in STAGES:
            ns = stamps.total[name] - own * stamps.calls[name] - parent * stamps.nested[name]
            per_stage[name].append(ns / 1e3 / n)
            calls[name] = stamps.calls[name] / n
        # every stamped call costs own + parent somewhere (the top-level ones' parent share
        # lands in "other")
        stamped.append(s.us() - (own + parent) * sum(stamps.calls.values()) / 1e3 / n)
    med = statistics.median
    print(f"{'stage':46s} {'us/cycle':>9s} {'calls/cycle':>12s}")
    named = 0.0
    for name, _ in STAGES:
        us = med(per_stage[name])
        named += us
        print(f"  {name:44s} {us:9.1f} {calls[name]:12.2f}")
    total = med(stamped)
    print(f"  {'other (reader thread, no stage)':44s} {total - named:9.1f}")
    print(f"  {'total, stamped less the stamps':44s} {total:9.1f}")
    print(f"  {'total, plain (no stamps)':44s} {med(plain):9.1f}   "
          f"[{min(plain):.0f}-{max(plain):.0f}]")  # fmt: skip
    print(f"  {'physics only (bench/loop.py)':44s} {med(phys):9.1f}   "
          f"[{min(phys):.0f}-{max(phys):.0f}]")  # fmt: skip
    print(f"  plain run's CPU factor {1e4 / med(plain):.1f}x (reader thread), wall factor "
          f"{med(walls):.1f}x [{min(walls):.1f}-{max(walls):.1f}]; physics only "
          f"{1e4 / med(phys):.1f}x CPU; load average at end {_load()}")  # fmt: skip
    return 0


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    sys.exit(main())
