"""Bus and codec figures: receive throughput, round-trip latency, codec cost per frame.

    .venv/bin/python bench/bus_roundtrip.py [--rounds 2000] [--flood 20000]

One line per bus (virtual in-process; remote = python-can-remote on 127.0.0.1 with the
echoing peer in a second process, as daemon and plant run during development):
  frames/s    rate at which DriveBus receives, decodes and routes a burst of encoder frames
  round trip  SetInputTorque sent → the peer's EncoderEstimates answer routed to the
              handler (median, p99 in ms), one exchange at a time
and the codec's encode/decode cost per frame (median, p99 in µs over batches).
"""

from __future__ import annotations

import argparse
import os
import select
import statistics
import subprocess
import sys
import threading
import time

import can
from _common import percentile

from diffbot_hw.bus import BusConfig, DriveBus, serve_remote
from diffbot_hw.protocol import codec as C
from sim.worker import Worker

NODE = 1


class Echo(Worker):
    """Plant side: answers SetInputTorque with EncoderEstimates(torque, 0); Estop → burst."""

    def __init__(self, bus: can.BusABC, flood: int) -> None:
        self.bus = bus
        self.flood = flood
        self.codec = C.CanSimpleCodec()
        super().__init__()

    def _run(self) -> None:
        codec = self.codec
        while not self._stop.is_set():
            frame = self.bus.recv(0.05)
            if frame is None:
                continue
            d = codec.decode(frame)
            if d.kind is not C.FrameKind.OK:
                continue
            if isinstance(d.msg, C.SetInputTorque):
                self.bus.send(codec.encode(d.node_id, C.EncoderEstimates(d.msg.torque, 0.0)))
            elif isinstance(d.msg, C.Estop):
                burst = codec.encode(d.node_id, C.EncoderEstimates(0.0, 0.0))
                for _ in range(self.flood):
                    self.bus.send(burst, timeout=1.0)


def measure(name: str, drive_bus: DriveBus, rounds: int, flood: int) -> str:
    got = threading.Event()
    last: list[float] = [0.0]
    received = [0]

    def handler(decoded: C.Decoded, t: float) -> None:
        if decoded.kind is C.FrameKind.OK and type(decoded.msg) is C.EncoderEstimates:
            received[0] += 1
            last[0] = t
            got.set()

    drive_bus.register(NODE, handler)
    # warm up (the remote server opens its bus lazily)
    for _ in range(20):
        got.clear()
        drive_bus.send_msg(NODE, C.SetInputTorque(0.0))
        got.wait(2.0)
    rtts = []
    for i in range(rounds):
        got.clear()
        t0 = time.monotonic()
        drive_bus.send_msg(NODE, C.SetInputTorque(float(i)))
        if not got.wait(2.0):
            raise RuntimeError(f"{name}: no answer in round {i}")
        rtts.append((last[0] - t0) * 1e3)
    time.sleep(0.1)
    received[0] = 0
    t0 = time.monotonic()
    drive_bus.send_msg(NODE, C.Estop())
    deadline = t0 + 60.0
    while received[0] < flood and time.monotonic() < deadline:
        time.sleep(0.001)
    n = received[0]
    fps = n / (last[0] - t0) if n else 0.0
    drive_bus.unregister(NODE)
    lost = "" if n == flood else f" (received {n}/{flood})"
    return (
        f"bus {name:8s} frames/s {fps:9.0f}{lost}   round trip ms median "
        f"{statistics.median(rtts):.3f} p99 {percentile(rtts, 99):.3f}  "
        f"(n={rounds})"
    )


def codec_cost(batches: int = 200, per_batch: int = 500) -> list[str]:
    codec = C.CanSimpleCodec()
    lines = []
    cases = [
        C.EncoderEstimates(12.5, -3.25),
        C.SetInputTorque(1.5),
        C.Heartbeat(0, 8, 0, False),
    ]
    for msg in cases:
        frame = codec.encode(3, msg)
        enc, dec = [], []
        for _ in range(batches):
            t0 = time.perf_counter()
            for _ in range(per_batch):
                codec.encode(3, msg)
            t1 = time.perf_counter()
            for _ in range(per_batch):
                codec.decode(frame)
            t2 = time.perf_counter()
            enc.append((t1 - t0) / per_batch * 1e6)
            dec.append((t2 - t1) / per_batch * 1e6)
        lines.append(
            f"codec {type(msg).__name__:17s} encode us median {statistics.median(enc):.2f} "
            f"p99 {percentile(enc, 99):.2f}   decode us median {statistics.median(dec):.2f} "
            f"p99 {percentile(dec, 99):.2f}"
        )
    # The whole receive path without the interface: decode, route, Axis feedback update.
    from diffbot_hw.motor import Axis, AxisConfig

    drive_bus = DriveBus(can.Bus(interface="virtual", channel=f"bench-dispatch-{os.getpid()}"))
    Axis(drive_bus, AxisConfig(node_id=3))
    frame = codec.encode(3, C.EncoderEstimates(12.5, -3.25))
    per = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(per_batch):
            drive_bus.dispatch(frame)
        per.append((time.perf_counter() - t0) / per_batch * 1e6)
    drive_bus.close()
    lines.append(
        f"rx path EncoderEstimates→Axis  us median {statistics.median(per):.2f} "
        f"p99 {percentile(per, 99):.2f}  (decode + route + feedback swap, no interface)"
    )
    return lines


def serve_echo(channel: str, flood: int) -> None:
    """Subprocess: loopback remote server plus the echo peer on its virtual channel."""
    handle = serve_remote(channel)
    bus = can.Bus(interface="virtual", channel=channel)
    echo = Echo(bus, flood).start()
    print(handle.url, flush=True)
    sys.stdin.read()
    echo.stop()
    handle.stop()
    bus.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=2000)
    parser.add_argument("--flood", type=int, default=20000)
    parser.add_argument("--serve-echo", metavar="CHANNEL", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve_echo:
        serve_echo(args.serve_echo, args.flood)
        return

    for line in codec_cost():
        print(line, flush=True)

    channel = f"bench-{os.getpid()}"
    peer = can.Bus(interface="virtual", channel=channel)
    echo = Echo(peer, args.flood).start()
    with DriveBus(can.Bus(interface="virtual", channel=channel), name="virtual") as drive_bus:
        print(measure("virtual", drive_bus, args.rounds, args.flood), flush=True)
    echo.stop()
    peer.shutdown()

    proc = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--serve-echo",
            f"bench-remote-{os.getpid()}",
            "--flood",
            str(args.flood),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        if not select.select([proc.stdout], [], [], 20.0)[0]:
            raise RuntimeError("echo server did not start")
        url = proc.stdout.readline().strip()
        with DriveBus.open(BusConfig("remote", url)) as drive_bus:
            print(measure("remote", drive_bus, args.rounds, args.flood), flush=True)
    finally:
        proc.stdin.close()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()


if __name__ == "__main__":
    main()
