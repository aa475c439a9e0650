"""The host's frame path alone, in instructions per control cycle (issue 14).

One synthetic lockstep cycle as scenario A's host meets it, without physics or a
controller: the IMU's rate and acceleration frames, the two encoder estimates (and a
heartbeat of each axis every 10th cycle) through ``DriveBus.dispatch`` (CANSimple decode,
the IMU node's listener, the axes' receipt), two ``Axis.read`` and two
``Axis.write`` of a torque (encode, ``DriveBus.send`` to a bus that drops the frame),
and the plant's side of the shared codec: the two torque frames decoded, the next
encoder estimates encoded. Each part is counted on its own, so that a change to one
shows in its row.

    python bench/host_frames.py              # us per cycle (timeit, noisy under load)
    python bench/host_frames.py --callgrind [--against DIR ...]   # instructions

``--callgrind`` counts each part between marker calls (math.lcm) under valgrind's
callgrind, the same on a loaded machine as on a quiet one, for this tree and each
``--against`` tree (e.g. ``git archive main | tar -x -C /tmp/main``), side by side.
bench/cycle_cpu.py --callgrind gives the whole in-process lockstep cycle.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The parts, in the order they run a cycle (each counted between two markers).
PARTS = (
    "dispatch: IMU rate + accel",
    "dispatch: 2 encoders, 0.2 heartbeats",
    "read x2",
    "write torque x2",
    "plant: decode x2, encode x2.2",
)

#: Builds the rig and runs `cycles` cycles of each part, with a marker before each part's
#: loop and one at the end. Written against the public API only, so that an older tree
#: runs it unchanged.
_RIG = r"""
import math, random, sys, time
import can
from diffbot_hw.bus import DriveBus
from diffbot_hw.drive import WheelDrive
from diffbot_hw.imu import ImuNode, ImuParams
from diffbot_hw.motor import Axis
from diffbot_hw.protocol.codec import CanSimpleCodec, EncoderEstimates, Heartbeat, SetInputTorque
from diffbot_hw.protocol.enums import AxisState
from diffbot_hw.protocol.j1939_imu import ImuAccel, ImuCodec, ImuRate


class NullBus(can.BusABC):
    def __init__(self):
        self.channel_info = "null"
        super().__init__(channel="null")

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return None, False


now = [0.0]
codec = CanSimpleCodec()
bus = DriveBus(NullBus(), codec, clock=lambda: now[0])
left = Axis(bus, WheelDrive(node_id=0))
right = Axis(bus, WheelDrive(node_id=1, direction=-1))
for a in (left, right):
    a.expected_state = AxisState.CLOSED_LOOP_CONTROL
imu = ImuNode(ImuParams()).attach(bus)
plant_codec = CanSimpleCodec()
imu_codec = ImuCodec()
rng = random.Random(1)
CYCLES = int(sys.argv[1])


def frames(k):
    t = k * 0.01
    out = [
        imu_codec.encode(ImuRate(rng.gauss(0, 0.01), rng.gauss(0, 0.01), 0.3 + rng.gauss(0, 0.01))),
        imu_codec.encode(ImuAccel(0.1 + rng.gauss(0, 0.05), rng.gauss(0, 0.05), 9.81)),
        plant_codec.encode(0, EncoderEstimates(10.0 * t, 10.0 + rng.gauss(0, 0.1))),
        plant_codec.encode(1, EncoderEstimates(-10.0 * t, -10.0 + rng.gauss(0, 0.1))),
    ]
    if k % 10 == 0:
        for node in (0, 1):
            hb = Heartbeat(0, AxisState.CLOSED_LOOP_CONTROL, 0, False)
            out.append(plant_codec.encode(node, hb))
    return out


rx = [frames(k) for k in range(2 * CYCLES + 10)]
torques = [(0.3 + 0.001 * (k % 7), -0.2 - 0.001 * (k % 5)) for k in range(2 * CYCLES + 10)]
dispatch = bus.dispatch


def run(first, part):
    for k in range(first, first + CYCLES):
        now[0] = k * 0.01
        if part == 0:
            f = rx[k]
            dispatch(f[0])
            dispatch(f[1])
        elif part == 1:
            for f in rx[k][2:]:
                dispatch(f)
        elif part == 2:
            left.read(now[0])
            right.read(now[0])
        elif part == 3:
            s_l, s_r = samples
            f_l, f_r = torques[k]
            left.write(f_l, s_l)
            right.write(f_r, s_r)
        else:
            for f in sent:
                plant_codec.decode(f)
            plant_codec.encode(0, EncoderEstimates(10.0 * k, 10.0))
            plant_codec.encode(1, EncoderEstimates(-10.0 * k, -10.0))
            if k % 5 == 0:
                plant_codec.encode(0, Heartbeat(0, 8, 0, False))


# warm up every path, then the measured loops
for k in range(10):
    now[0] = k * 0.01
    for f in rx[k]:
        dispatch(f)
samples = (left.read(0.1), right.read(0.1))
sent = [codec.encode(0, SetInputTorque(0.25)), codec.encode(1, SetInputTorque(-0.25))]
for part in range(2, 5):
    run(10, part)
assert left.fault is None and right.fault is None and imu.sample.bad_frames == 0, (
    left.fault, right.fault, imu.sample)
timed = TIMED
for part in range(5):
    first = 10 + CYCLES * (part < 2)
    if timed:
        t0 = time.perf_counter()
        run(first, part)
        print("part", part, (time.perf_counter() - t0) / CYCLES * 1e6)
    else:
        math.lcm(1, 1)
        run(first, part)
math.lcm(1, 1)
"""


def _code(timed: bool) -> str:
    return _RIG.replace("TIMED", repr(timed))


def timed(cycles: int) -> None:
    out = subprocess.run(
        [sys.executable, "-c", _code(True), str(cycles)],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    for line, name in zip(out.splitlines(), PARTS, strict=True):
        print(f"  {name:34s} {float(line.split()[2]):7.2f} us/cycle")


def callgrind(trees: list[Path], cycles: int) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="host-frames-"))
    jobs = []
    for i, tree in enumerate(trees):
        out = tmp / f"cg{i}.out"
        cmd = ["valgrind", "--tool=callgrind", "--dump-before=math_lcm",
               f"--callgrind-out-file={out}", sys.executable, "-c", _code(False),
               str(cycles)]  # fmt: skip
        env = dict(os.environ, PYTHONPATH=str(tree))
        proc = subprocess.Popen(cmd, cwd=tree, env=env, stderr=subprocess.DEVNULL)
        jobs.append((tree, out, proc))
    rows = []
    for tree, out, proc in jobs:
        proc.wait()
        counts = []
        for part in range(2, 2 + len(PARTS)):
            text = Path(f"{out}.{part}").read_text()
            summary = [ln for ln in text.splitlines() if ln.startswith("summary:")]
            counts.append(int(summary[0].split()[1]) / cycles)
        rows.append((tree, counts))
    print(f"instructions per cycle ({cycles} cycles a part)")
    header = "".join(f"{str(t)[-22:]:>24s}" for t, _ in rows)
    print(f"  {'part':34s}{header}")
    for i, name in enumerate(PARTS):
        cells = "".join(f"{c[i] / 1e3:21.1f} k  " for _, c in rows)
        print(f"  {name:34s}{cells}")
    totals = "".join(f"{sum(c) / 1e3:21.1f} k  " for _, c in rows)
    print(f"  {'total':34s}{totals}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--callgrind", action="store_true", help="instructions instead of time")
    ap.add_argument("--against", type=Path, nargs="*", default=[], metavar="DIR")
    args = ap.parse_args()
    if args.callgrind:
        callgrind([ROOT, *(p.resolve() for p in args.against)], args.cycles)
    else:
        timed(args.cycles)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
