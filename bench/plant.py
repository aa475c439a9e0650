"""Real-time factors of the PyBullet plant (sim/plant.py).

1. physics only: the plant's cycle (2 x 5 ms PyBullet steps with the drive model, plus the
   ground-truth snapshot) with no bus;
2. lockstep over a python-can virtual bus, against a torque responder in another thread
   that answers each pair of encoder frames with two Set_Input_Torque frames: the trivial
   one matches frame ids and sends prebuilt frames; the decoding one decodes the encoder
   estimates and runs a proportional wheel-speed loop (a steady 1 m/s arc) as a daemon
   would.

Prints the real-time factor (simulated time / wall time) and the median and p99 of the
wall time per 10 ms control cycle. Usage: python bench/plant.py [simulated seconds]
"""

from __future__ import annotations

import statistics
import sys
import threading
import time

import can

from diffbot_hw.protocol.codec import (
    CanSimpleCodec,
    Cmd,
    SetAxisState,
    SetInputTorque,
    arbitration_id,
)
from diffbot_hw.protocol.enums import AxisState
from sim.host_thread import run_against_host
from sim.plant import Plant
from sim.scenario import SimConfig

# Wheel-speed references in motor rev/s (left forward 0.9 m/s, right forward 1.1 m/s:
# 0.9 / (2 pi 0.2) * 20 = 14.3 rev/s; the right motor turns the other way) and the gain.
REF = (14.3, -17.5)
GAIN = 0.05  # N m per rev/s


def _report(name: str, sim_seconds: float, per_cycle: list[float]) -> None:
    wall = sum(per_cycle)
    q = statistics.quantiles(per_cycle, n=100)
    print(
        f"{name:<34} real-time factor {sim_seconds / wall:6.1f}x   "
        f"cycle median {statistics.median(per_cycle) * 1e6:7.1f} us   p99 {q[98] * 1e6:7.1f} us"
    )


def physics_only(seconds: float) -> None:
    plant = Plant(SimConfig(), None)
    try:
        for axis in plant.axes:
            axis.request_state(AxisState.CLOSED_LOOP_CONTROL, 0.0)
            axis.params  # noqa: B018  (the watchdog is fed below)
        per_cycle = []
        for _ in range(round(seconds / plant.config.cycle)):
            t0 = time.perf_counter()
            for axis, ref in zip(plant.axes, REF, strict=True):
                vel = axis.encoder().vel
                axis.input_torque = GAIN * (ref - vel)
                axis.last_command_time = plant.time
            plant.cycle_lockstep()  # no bus: no feedback, no waiting
            per_cycle.append(time.perf_counter() - t0)
        _report("physics only (no bus)", seconds, per_cycle)
    finally:
        plant.close()


def lockstep(seconds: float, decode: bool, config: SimConfig | None = None) -> None:
    """decode=True: the responder decodes the encoder frames and runs the speed loop, as
    a daemon would; decode=False: it only matches frame ids and answers with prebuilt
    frames (forward/back every 0.5 s), the least a host can do per cycle."""
    codec = CanSimpleCodec()
    stamps: list[float] = []
    cfg = config or SimConfig()
    enc_ids = {arbitration_id(n, Cmd.GET_ENCODER_ESTIMATES): n for n in (0, 1)}
    prebuilt = [
        [codec.encode(0, SetInputTorque(s * 0.3)), codec.encode(1, SetInputTorque(-s * 0.3))]
        for s in (1.0, -1.0)
    ]

    def responder(host: can.BusABC, done: threading.Event) -> None:
        for node in (0, 1):
            host.send(codec.encode(node, SetAxisState(AxisState.CLOSED_LOOP_CONTROL)))
        vel: dict[int, float] = {}
        cycle = 0
        while not done.is_set():
            frame = host.recv(0.2)
            if frame is None:
                continue
            node = enc_ids.get(frame.arbitration_id)
            if node is None:
                continue
            if decode:
                msg = codec.decode(frame).msg
                vel[node] = msg.vel
                if len(vel) == 2:
                    for n in (0, 1):
                        host.send(codec.encode(n, SetInputTorque(GAIN * (REF[n] - vel[n]))))
                    vel.clear()
            else:
                vel[node] = 0.0
                if len(vel) == 2:
                    for out in prebuilt[(cycle // 50) % 2]:
                        host.send(out)
                    vel.clear()
                    cycle += 1

    # the first stamp is the run's start, each later one a cycle's end
    timeouts = run_against_host(
        cfg,
        seconds,
        responder,
        channel="bench-plant",
        on_cycle=lambda _t: stamps.append(time.perf_counter()),
        before_run=lambda: stamps.append(time.perf_counter()),
    )
    per_cycle = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    name = "lockstep, decoding host" if decode else "lockstep, trivial host"
    if not cfg.cone_friction:
        name += " (pyramid)"
    _report(name, seconds, per_cycle)
    if timeouts:
        print(f"  ({timeouts} lockstep timeouts)")


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    physics_only(seconds)
    lockstep(seconds, decode=False)
    lockstep(seconds, decode=True)
    # The friction pyramid instead of the exact cone (see SimConfig.cone_friction).
    lockstep(seconds, decode=False, config=SimConfig(cone_friction=False))


if __name__ == "__main__":
    main()
