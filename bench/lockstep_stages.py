"""Where a two-process lockstep cycle's wall time goes: per-stage stamps on both ends.

Runs diffbot-sim --lockstep (a child process; its bridge server's handler, the plant's
feed, physics and feedback send stamped) and the daemon in this process (its reader's
websocket reads, the cycle, the torque frames' send stamped), as bench/loop.py's
"two processes" rows do, then splits each cycle (daemon torque send to the next) into:

  to sim        daemon's corked torques out -> sim handler has the 1st torque frame
  sim rx        1st torque frame -> physics starts (2nd frame read, both fed)
  physics       the plant's substeps (PyBullet + drive model)
  sim tx        physics end -> the cycle's feedback sent (snapshot, IMU, encoders, cork)
  to daemon     feedback sent -> daemon's reader has the 1st feedback frame
  daemon rx     1st feedback frame -> cycle starts (the rest of the feedback read, routed)
  daemon cycle  cycle start -> both torque frames out (read, state, controller, write)

with medians and p99 [us], the websocket messages a cycle carries each way, and the CPU
time per cycle of each process. Stamps are time.perf_counter() (CLOCK_MONOTONIC, one
clock for both processes); each costs well under a microsecond.

    python bench/lockstep_stages.py [--seconds 20] [--spin-us 1000] [--repeats 1] [--ab]
                                    [--fine]

--ab runs each setting also with python-can-remote's own framing and TCP_CORK (the
bridge as it was before its batched writes); --fine adds "in:" rows, the summed time per
cycle of parts inside the stages.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import percentile  # noqa: E402

_STAMPS: list[tuple[str, float]] = []
_now = time.perf_counter


def _stamp(tag: str) -> None:
    _STAMPS.append((tag, _now()))


def _patch_recv(prefix: str) -> None:
    """Stamp every CAN frame python-can-remote's protocol reads (client or server end)."""
    from can_remote import protocol

    orig = protocol.RemoteProtocolBase.recv

    def recv(self, timeout=None):
        out = orig(self, timeout)
        if out is not None:
            _STAMPS.append((prefix + "rx", _now()))
        return out

    protocol.RemoteProtocolBase.recv = recv


def _patch_cork(tag: str) -> None:
    """Stamp the end of every corked block (the moment what it held leaves)."""
    import contextlib

    from diffbot_hw import bus

    orig = bus._cork

    @contextlib.contextmanager
    def cork(sock):
        with orig(sock):
            yield
        _STAMPS.append((tag, _now()))

    bus._cork = cork


def _patch_held(tag: str) -> None:
    """Stamp the end of every held block of the buffered websocket (one write)."""
    from diffbot_hw import bus

    cls = bus._buffered_websocket_class()
    orig = cls._write_held

    def write_held(self):
        orig(self)
        _STAMPS.append((tag, _now()))

    cls._write_held = write_held


def _wrap(cls, name, tag):
    """Stamp entry (tag<) and exit (tag>) of cls.name."""
    f = getattr(cls, name)

    def g(*a, **k):
        _STAMPS.append((tag + "<", _now()))
        try:
            return f(*a, **k)
        finally:
            _STAMPS.append((tag + ">", _now()))

    setattr(cls, name, g)


def _library_websocket(on: bool) -> None:
    """A/B: python-can-remote's own framing and TCP_CORK (on) or the buffered
    websocket's batched writes and XOR masking (off: as shipped)."""
    from diffbot_hw import bus

    cls = bus._buffered_websocket_class()
    saved = cls.__dict__.get("_ab_saved")
    if saved is None:
        saved = {k: cls.__dict__[k] for k in ("send_frame", "read_frame", "held")}
        cls._ab_saved = saved
    for k, f in saved.items():
        if on:
            if k in cls.__dict__:
                delattr(cls, k)
        else:
            setattr(cls, k, f)


def _dump(path: str) -> None:
    Path(path).write_text(json.dumps(_STAMPS))


def sim_child(out: str, argv: list[str]) -> int:
    """diffbot-sim with the plant's stages stamped."""
    import atexit

    from sim import plant as P

    _patch_recv("s_")
    _patch_cork("s_tx")
    _patch_held("s_tx")
    _library_websocket(os.environ.get("STAGES_LIBRARY_WS") == "1")
    step = P.Plant.step_physics
    end = P.Plant._end_cycle

    def step_physics(self):
        _STAMPS.append(("s_phys", _now()))
        step(self)

    def end_cycle(self):
        _STAMPS.append(("s_phys_end", _now()))
        end(self)

    P.Plant.step_physics = step_physics
    if os.environ.get("STAGES_FINE"):
        from sim import drive as D
        from sim import imu as I

        wrap = _wrap
        wrap(P.Plant, "_snapshot", "s_snap")
        wrap(P.Plant, "_timers", "s_timers")
        wrap(I.ImuEmulator, "frames", "s_imu")
        wrap(D.DriveAxis, "feedback", "s_fb")
        wrap(P.Plant, "_send", "s_send")
        wrap(P.Plant, "_receive", "s_recvh")
    P.Plant._end_cycle = end_cycle
    atexit.register(_dump, out)
    from sim.cli import main

    try:
        return main(argv)
    finally:
        _dump(out)


def _proc_cpu(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


STAGES = (
    ("to sim", "d_tx", "s_rx"),
    ("sim rx", "s_rx", "s_phys"),
    ("physics", "s_phys", "s_phys_end"),
    ("sim tx", "s_phys_end", "s_tx"),
    ("to daemon", "s_tx", "d_rx"),
    ("daemon rx", "d_rx", "d_cycle"),
    ("daemon cycle", "d_cycle", "d_tx"),
)


def split(stamps: list[tuple[str, float]]) -> tuple[dict[str, list[float]], dict[str, list[int]]]:
    """Per cycle (from one daemon torque send to the next): each stage's duration [us]
    (first stamp of its start tag to the first stamp of its end tag after it), the whole
    cycle, and how many frames each side read."""
    stamps.sort(key=lambda x: x[1])
    cuts = [i for i, (tag, _) in enumerate(stamps) if tag == "d_tx"]
    stages: dict[str, list[float]] = {name: [] for name, _, _ in STAGES}
    stages["cycle"] = []
    counts: dict[str, list[int]] = {"s_rx": [], "d_rx": []}
    for a, b in zip(cuts, cuts[1:], strict=False):
        seg = stamps[a : b + 1]
        first: dict[str, float] = {}
        n = {"s_rx": 0, "d_rx": 0}
        for tag, t in seg[1:]:
            first.setdefault(tag, t)
            if tag in n:
                n[tag] += 1
        tags = [tag for tag, _ in seg[1:]]
        if tags.count("s_phys_end") != 1 or tags.count("d_cycle") != 1:
            continue  # start-up, or the IMU settle's cycles (their torques go uncorked)
        # the stages in order: each from where the previous one ended
        t_prev = seg[0][1]
        ok = True
        row = []
        for name, _start, end in STAGES:
            t_end = first.get(end) if end != "d_tx" else seg[-1][1]
            if t_end is None or t_end < t_prev:
                ok = False
                break
            row.append((name, (t_end - t_prev) * 1e6))
            t_prev = t_end
        if not ok:
            continue
        for name, us in row:
            stages[name].append(us)
        stages["cycle"].append((seg[-1][1] - seg[0][1]) * 1e6)
        for k in n:
            counts[k].append(n[k])
        open_: dict[str, float] = {}
        sums: dict[str, float] = {}
        for tag, t in seg[1:]:
            if tag.endswith("<"):
                open_[tag[:-1]] = t
            elif tag.endswith(">") and tag[:-1] in open_:
                base = tag[:-1]
                sums[base] = sums.get(base, 0.0) + (t - open_.pop(base)) * 1e6
        for base, us in sums.items():
            stages.setdefault("  in: " + base, []).append(us)
    return stages, counts


def measure(
    seconds: float, spin_us: int, out: Path, library_ws: bool = False, fine: bool = False
) -> None:
    from diffbot_hw import loop as L
    from diffbot_hw.config import load_config, merge
    from diffbot_hw.daemon import Daemon
    from tools.demo import LOCKSTEP_TIMEOUT, free_port, stop

    _STAMPS.clear()
    port = free_port()
    sim_out = out / f"stages-sim-{os.getpid()}.json"
    log = (out / "stages-sim.log").open("w")
    argv = ["--interface", "remote", "--port", str(port), "--lockstep",
            "--lockstep-timeout", str(LOCKSTEP_TIMEOUT)]  # fmt: skip
    if spin_us:
        argv += ["--spin-us", str(spin_us)]
    cmd = [sys.executable, __file__, "--sim-child", str(sim_out), "--", *argv]
    _library_websocket(library_ws)
    os.environ["STAGES_LIBRARY_WS"] = "1" if library_ws else "0"
    os.environ["STAGES_FINE"] = "1" if fine else ""
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE, stderr=log, text=True, cwd=ROOT,
    )  # fmt: skip
    assert proc.stdout is not None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "ready" in line:
            break
        if not line and proc.poll() is not None:
            raise RuntimeError("sim did not start; see out/bench/stages-sim.log")
    locked = L.ControlLoop._locked_cycle

    def locked_cycle(self):
        _STAMPS.append(("d_cycle", _now()))
        locked(self)
        _STAMPS.append(("d_cycle_end", _now()))

    L.ControlLoop._locked_cycle = locked_cycle
    if fine:
        from diffbot_hw import imu as I
        from diffbot_hw import motor as M

        _wrap(M.Axis, "_on_frame", "d_axis")
        _wrap(I.ImuNode, "receive", "d_imu")
        _wrap(L.ControlLoop, "_record", "d_record")
    cpu = {}

    n_cycles = [0]

    def on_cycle(t, _cmd, _trav):
        # CPU clocks sampled rarely: on this VM one process_time() call costs ~0.4 ms
        n_cycles[0] += 1
        if n_cycles[0] % 250:
            return
        if "d0" not in cpu:
            cpu["d0"], cpu["s0"], cpu["t0"] = time.process_time(), _proc_cpu(proc.pid), t
        cpu["d1"], cpu["s1"], cpu["t1"] = time.process_time(), _proc_cpu(proc.pid), t

    try:
        bus = {"channel": f"ws://127.0.0.1:{port}/", "spin_us": spin_us}
        over = {"bus": bus, "loop": {"max_duration": seconds}, "telemetry": {"csv": ""},
                "path": {"laps": 100}}  # fmt: skip
        cfg = load_config(ROOT / "config" / "robot-sim.toml", merge(over, {}))
        wall0 = time.perf_counter()
        result = Daemon(cfg, on_cycle=on_cycle).run()
        wall = time.perf_counter() - wall0
        print(f"  daemon stop: {result.reason}")
    finally:
        L.ControlLoop._locked_cycle = locked
        stop(proc)
    stamps = list(_STAMPS) + [tuple(x) for x in json.loads(sim_out.read_text())]
    sim_out.unlink()
    stages, counts = split(stamps)
    n = len(stages["cycle"])
    sim_cycles = (cpu["t1"] - cpu["t0"]) / 0.01
    what = "library framing + TCP_CORK" if library_ws else "batched writes"
    print(
        f"spin {spin_us} us, {what}: {n} cycles stamped, {seconds:g} s simulated in "
        f"{wall:.1f} s wall; "
        f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    for name in [s[0] for s in STAGES] + ["cycle"] + sorted(k for k in stages if k.startswith(" ")):
        xs = stages[name]
        if xs:
            print(
                f"  {name:13s} median {statistics.median(xs):7.1f} us  p99 "
                f"{percentile(xs, 99):7.1f} us  mean {statistics.fmean(xs):7.1f} us"
            )
    for k, label in (("s_rx", "daemon -> sim"), ("d_rx", "sim -> daemon")):
        xs = counts[k]
        if xs:
            print(f"  websocket messages {label}: median {statistics.median(xs):.0f}, "
                  f"mean {statistics.fmean(xs):.2f} a cycle")  # fmt: skip
    if sim_cycles > 0:
        print(
            f"  CPU a cycle: daemon {(cpu['d1'] - cpu['d0']) / sim_cycles * 1e6:.0f} us, "
            f"sim {(cpu['s1'] - cpu['s0']) / sim_cycles * 1e6:.0f} us"
        )


def main() -> int:
    if "--sim-child" in sys.argv:
        i = sys.argv.index("--sim-child")
        out = sys.argv[i + 1]
        rest = sys.argv[sys.argv.index("--") + 1 :]
        logging.basicConfig(level=logging.WARNING)
        return sim_child(out, rest)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated s a run")
    ap.add_argument("--spin-us", default="1000", help="comma separated spin_us settings")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument(
        "--ab", action="store_true",
        help="also run each setting with python-can-remote's own framing and TCP_CORK",
    )  # fmt: skip
    ap.add_argument(
        "--fine", action="store_true",
        help="also stamp parts: the daemon's IMU and axis frame handling, the plant's "
        "snapshot, timers, IMU frames, axis feedback, send and receive",
    )  # fmt: skip
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    out = ROOT / "out" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    _patch_recv("d_")
    _patch_cork("d_tx")
    _patch_held("d_tx")
    for _ in range(args.repeats):
        for spin in args.spin_us.split(","):
            for library_ws in (False, True) if args.ab else (False,):
                measure(args.seconds, int(spin), out, library_ws, args.fine)
    return 0


if __name__ == "__main__":
    sys.exit(main())
