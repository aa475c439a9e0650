"""The bridge's websocket work of one lockstep cycle, in CPU time: python-can-remote's own
framing with TCP_CORK around a cycle's frames, against the buffered websocket's batched
writes (one sendall per held block) and integer-XOR masking (diffbot_hw.bus).

One thread plays both ends over a loopback TCP pair (so no wake-up is measured, only the
work): the daemon's 2 torque frames out (masked, as a client sends), the plant's 2 reads,
its 4 feedback frames out, the daemon's 4 reads. Interleaved --repeats times; the thread's
CPU time per cycle (median of the repeats) per part and in all.

    python bench/ws_framing.py [--cycles 2000] [--repeats 6]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import can  # noqa: E402
from can_remote.protocol import RemoteProtocolBase  # noqa: E402
from can_remote.websocket import WebSocket  # noqa: E402
from lockstep_stages import _library_websocket  # noqa: E402

from diffbot_hw import bus as B  # noqa: E402

PARTS = ("daemon send 2", "plant read 2", "plant send 4", "daemon read 4")


class _Client:
    """What _holder looks at on python-can-remote's RemoteBus."""

    def __init__(self, protocol: RemoteProtocolBase, sock: socket.socket) -> None:
        self.remote_protocol = protocol
        self.socket = sock


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=6)
    args = ap.parse_args()
    with socket.socket() as ls:
        ls.bind(("127.0.0.1", 0))
        ls.listen(1)
        a = socket.create_connection(ls.getsockname())
        b, _ = ls.accept()
    for s in (a, b):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    client = WebSocket("ws://127.0.0.1/", "can.binary+json.v1", sock=a)
    client.mask = True  # a client masks what it sends (RFC 6455)
    server = WebSocket("ws://127.0.0.1/", "can.binary+json.v1", sock=b)
    B._buffer_websocket(client)
    B._buffer_websocket(server)
    pc, ps = RemoteProtocolBase(client), RemoteProtocolBase(server)
    bus = _Client(pc, a)
    torque = can.Message(arbitration_id=0x00C, data=bytes(range(8)), is_extended_id=False)
    feedback = can.Message(arbitration_id=0x009, data=bytes(range(8)), is_extended_id=False)
    th = time.thread_time
    results: dict[bool, list[list[float]]] = {False: [], True: []}
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    for _ in range(args.repeats):
        for library in (False, True):
            _library_websocket(library)
            hold_d = B._holder(bus)  # the client: held block, or TCP_CORK on its socket
            hold_p = (lambda: B._cork(b)) if library else server.held
            acc = [0.0] * 4
            for _ in range(args.cycles):
                t0 = th()
                with hold_d():
                    pc.send_msg(torque)
                    pc.send_msg(torque)
                t1 = th()
                ps.recv()
                ps.recv()
                t2 = th()
                with hold_p():
                    for _ in range(4):
                        ps.send_msg(feedback)
                t3 = th()
                for _ in range(4):
                    pc.recv()
                t4 = th()
                for i, d in enumerate((t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                    acc[i] += d
            results[library].append([x / args.cycles * 1e6 for x in acc])
    _library_websocket(False)
    for library in (True, False):
        cols = [statistics.median(c) for c in zip(*results[library], strict=True)]
        name = "library framing + TCP_CORK" if library else "batched writes, XOR masking"
        parts = "  ".join(f"{p} {c:5.1f}" for p, c in zip(PARTS, cols, strict=True))
        print(f"  {name:28s} {parts}  | {sum(cols):5.1f} us CPU a cycle")
    print(f"at end load average {os.getloadavg()[0]:.1f}")
    a.close()
    b.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
