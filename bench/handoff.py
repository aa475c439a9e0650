"""The lockstep bridge's hand-offs alone: a ping-pong across two processes, with and
without the bridge's spin ([bus] spin_us, diffbot-sim --spin-us).

A child process hosts a BridgeHub (serve_hub, as diffbot-sim --interface remote does) and
an echo standing in for the plant: it takes two frames (a cycle's two torque commands),
burns ``--work-us`` of CPU in Python (the plant's physics) and answers with two frames (the
feedback), corked as the plant sends them. Without a spin the echo runs in its own thread
on the hub's local end (diffbot-sim's plant thread); with a sim spin in the client
handler's thread (BridgeHub.feed_local, as sim.link.HubFeed). This process is the
daemon: a DriveBus reader on the remote client (open_bus) answers each feedback pair
after burning ``--host-us`` (the controller; in the reader thread, as feedback-synced
cycles run). Per round trip: the
daemon's reader wake, the sim's handler wake, (no spin) handler -> echo thread.

Prints the round trip's median and p99 less the burnt work, per spin setting, and both
processes' CPU time per round trip (the spin's cost: a spinning end burns its core).

    python bench/handoff.py [--n 3000] [--spins 0,200,1000] [--work-us 300] [--host-us 100]
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import os
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import can  # noqa: E402
from _common import percentile  # noqa: E402

from diffbot_hw.bus import BusConfig, DriveBus, corked, open_bus, serve_hub  # noqa: E402


def _burn(us: float) -> None:
    end = time.perf_counter() + us * 1e-6
    while time.perf_counter() < end:
        pass


def _sim(port_q: mp.Queue, spin_us: int, work_us: float) -> None:
    handle, local = serve_hub(f"handoff-{os.getpid()}", spin_us=spin_us)
    port_q.put(handle.url)
    done = threading.Event()
    pending: list[can.Message] = []

    def echo(msg: can.Message) -> None:
        pending.append(msg)
        if len(pending) < 2:
            return
        pending.clear()
        if msg.arbitration_id == 0x7FF:
            done.set()
            return
        _burn(work_us)
        with corked(local):
            local.send(can.Message(arbitration_id=0x009, data=bytes(8), is_extended_id=False))
            local.send(can.Message(arbitration_id=0x029, data=bytes(8), is_extended_id=False))

    if spin_us:
        # as diffbot-sim with --spin-us (sim.link.HubFeed): the handler thread answers
        handle.hub.feed_local = echo
        done.wait()
    else:  # as diffbot-sim without: a plant thread on the local end's queue
        while not done.is_set():
            echo(local.recv(None))
    handle.stop(close_clients=False)


def run(
    n: int, spin_us: int, sim_spin_us: int, work_us: float, host_us: float
) -> tuple[float, float, float]:
    ctx = mp.get_context("spawn")
    q: mp.Queue = ctx.Queue()
    proc = ctx.Process(target=_sim, args=(q, sim_spin_us, work_us), daemon=True)
    proc.start()
    url = q.get(timeout=60)
    bus = DriveBus(open_bus(BusConfig(interface="remote", channel=url, spin_us=spin_us)))
    got = threading.Semaphore(0)
    times: list[float] = []
    t_sent = [0.0]
    seen = [0]

    def on_frame(_frame, _decoded, _t) -> None:
        seen[0] += 1
        if seen[0] % 2 == 0:
            times.append(time.perf_counter() - t_sent[0])
            _burn(host_us)
            got.release()

    bus.add_frame_listener(on_frame)
    cmd = [can.Message(arbitration_id=0x00C | (k << 5), data=bytes(8), is_extended_id=False)
           for k in (0, 1)]  # fmt: skip

    def send_pair() -> None:
        t_sent[0] = time.perf_counter()
        with corked(bus.bus):
            for m in cmd:
                bus.send(m)

    bus.start()
    # The reader answers: the next pair goes out from its thread, as the daemon's cycle
    # sends its torques from the reader; this thread only starts and waits.
    bus.add_frame_listener(lambda *_: seen[0] % 2 == 0 and len(times) < n and send_pair())
    cpu0 = time.process_time()
    send_pair()
    deadline = time.monotonic() + 120
    while len(times) < n and time.monotonic() < deadline:
        got.acquire(timeout=1.0)
    cpu = time.process_time() - cpu0
    bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    bus.close()
    proc.join(5)
    if proc.is_alive():
        proc.terminate()
    rt = sorted((x * 1e6 - work_us - host_us) for x in times[10:])
    return percentile(rt, 50), percentile(rt, 99), cpu / max(1, len(times)) * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=3000, help="round trips a setting")
    ap.add_argument(
        "--spins", default="0,200/0,1000/0,1000",
        help="spin_us settings, comma separated: N (both ends) or DAEMON/SIM",
    )  # fmt: skip
    ap.add_argument("--work-us", type=float, default=300.0, help="the plant's CPU a cycle")
    ap.add_argument("--host-us", type=float, default=100.0, help="the daemon's CPU a cycle")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the echo's frames are foreign to the bus
    print(
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; plant work "
        f"{args.work_us:g} us, daemon work {args.host_us:g} us a round trip"
    )
    for setting in args.spins.split(","):
        host, _, sim = setting.partition("/")
        spin, sim_spin = int(host), int(sim or host)
        med, p99, cpu = run(args.n, spin, sim_spin, args.work_us, args.host_us)
        print(
            f"  spin daemon {spin:5d} us, sim {sim_spin:5d} us: round trip less work median "
            f"{med:7.1f} us, p99 {p99:7.1f} us; daemon CPU {cpu:6.1f} us a round trip"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
