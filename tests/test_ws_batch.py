"""The buffered websocket's own send and read paths (diffbot_hw.bus._BufferedWebSocket)
against python-can-remote's WebSocket: the same bytes on the wire, the same frames read,
and ``held()`` writing a block's frames once, in the order they were sent."""

from __future__ import annotations

import random
import socket
import threading

import pytest

pytest.importorskip("can_remote")

from can_remote.websocket import BINARY, TEXT, WebSocket  # noqa: E402

from diffbot_hw.bus import _buffer_websocket  # noqa: E402


def _pair():
    """Two connected loopback TCP sockets (client, server)."""
    with socket.socket() as ls:
        ls.bind(("127.0.0.1", 0))
        ls.listen(1)
        a = socket.create_connection(ls.getsockname())
        b, _ = ls.accept()
    return a, b


class _Capture:
    """A socket stand-in that records what is written to it."""

    def __init__(self) -> None:
        self.writes: list[bytes] = []

    def sendall(self, data) -> None:
        self.writes.append(bytes(data))

    def gettimeout(self):
        return None


def _ws(sock, mask: bool, buffered: bool) -> WebSocket:
    ws = WebSocket("ws://127.0.0.1/", "can.binary+json.v1", sock=sock)
    ws.mask = mask
    if buffered:
        _buffer_websocket(ws)
        assert type(ws).__name__ == "_BufferedWebSocket"
    return ws


@pytest.mark.parametrize("mask", [True, False])
def test_send_frame_writes_python_can_remotes_bytes(mask, monkeypatch):
    """Same mask key drawn, same bytes: compare against the library's own send_frame."""
    payloads = [bytes(random.Random(n).randbytes(n)) for n in range(0, 140, 3)]
    ref_sock, our_sock = _Capture(), _Capture()
    ref, ours = _ws(ref_sock, mask, False), _ws(our_sock, mask, True)
    for data in payloads:
        for opcode in (BINARY, TEXT):
            # the library draws its key byte by byte, ours as one 32-bit number: feed
            # both the same four bytes
            key = random.getrandbits(32).to_bytes(4, "big")
            ours_key = int.from_bytes(key)
            for ws in (ref, ours):
                it = iter(key)  # long frames: ours falls back to the library's framing
                monkeypatch.setattr(random, "getrandbits", lambda k, it=it: next(it))
                monkeypatch.setattr("diffbot_hw.bus._randbits", lambda k, v=ours_key: v)
                ws.send_frame(opcode, bytearray(data))
                monkeypatch.undo()
    assert our_sock.writes == ref_sock.writes
    assert len(ref_sock.writes) == 2 * len(payloads)


@pytest.mark.parametrize("mask", [True, False])
def test_read_frame_reads_what_the_library_sent(mask):
    """Frames of every short length (and a few long ones), masked or not, several to a
    read, come out of the buffered reader as the library's own reader gives them."""
    a, b = _pair()
    try:
        sender = _ws(a, mask, False)
        reader = _ws(b, not mask, True)
        payloads = [bytearray(random.Random(n).randbytes(n % 300)) for n in range(400)]
        out = []

        def send():
            for p in payloads:
                sender.send_frame(BINARY, p)

        t = threading.Thread(target=send)
        t.start()
        for _ in payloads:
            opcode, data = reader.read_frame()
            assert opcode == BINARY
            assert type(data) is bytearray
            out.append(data)
        t.join(5)
        assert out == payloads
    finally:
        a.close()
        b.close()


def test_held_writes_the_block_once_in_send_order():
    sock = _Capture()
    ws = _ws(sock, True, True)
    frames = [bytearray([i]) * 24 for i in range(4)]
    with ws.held():
        ws.send_frame(BINARY, frames[0])
        # another thread's frame inside the block joins it, in call order (as TCP_CORK)
        t = threading.Thread(target=ws.send_frame, args=(BINARY, frames[1]))
        t.start()
        t.join(5)
        with ws.held():  # nested: the outer block writes
            ws.send_frame(BINARY, frames[2])
        assert sock.writes == []
    ws.send_frame(BINARY, frames[3])
    assert len(sock.writes) == 2
    # unmask what was written: the first write holds frames 0-2, whole and in order
    a, b = _pair()
    try:
        a.sendall(b"".join(sock.writes))
        reader = _ws(b, False, True)
        assert [reader.read_frame()[1] for _ in range(4)] == frames
    finally:
        a.close()
        b.close()


def test_a_failed_held_write_closes_the_link():
    class Broken(_Capture):
        def sendall(self, data):
            raise BrokenPipeError("peer gone")

    ws = _ws(Broken(), True, True)
    with ws.held():
        ws.send_frame(BINARY, bytearray(8))
    assert ws.closed  # DriveBus reports the next send as "remote link closed"


def _hub_exchange(spin_us: int, rounds: int = 30):
    """A real-time-like exchange over serve_hub: the local end sends a corked batch (the
    plant's feedback), the client answers after a pause longer than the handler's spin
    (so the handler blocked), the local end reads the answer, and the next batch follows
    after another such pause. Returns the handler's
    websocket and the answers received, in order."""
    import time
    import uuid

    import can

    from diffbot_hw.bus import BusConfig, corked, open_bus, serve_hub

    handle, local = serve_hub(f"wake-{uuid.uuid4().hex[:8]}", spin_us=spin_us)
    client = open_bus(BusConfig(interface="remote", channel=handle.url))
    try:
        deadline = time.monotonic() + 5.0
        ws = None
        while ws is None and time.monotonic() < deadline:  # bound once it has sent once
            local.send(can.Message(arbitration_id=0x7F0, data=b"", is_extended_id=False))
            client.recv(0.1)
            ports = handle.hub._ports
            if ports and ports[0]._proto is not None:
                ws = ports[0]._proto._ws
        assert ws is not None
        while client.recv(0.05) is not None:
            pass
        answers = []
        for i in range(rounds):
            time.sleep(0.004)  # the rest of the period: the handler's spin runs out
            with corked(local):
                for k in range(2):
                    local.send(can.Message(arbitration_id=0x009 + k, data=bytes([i, k])))
            got = [client.recv(2.0) for _ in range(2)]
            assert [bytes(m.data) for m in got] == [bytes([i, 0]), bytes([i, 1])]
            time.sleep(0.004)  # the host's compute, longer than the handler's spin
            client.send(can.Message(arbitration_id=0x00C, data=bytes([i])))
            answer = local.recv(2.0)
            assert answer is not None
            answers.append(bytes(answer.data))
        return ws, answers
    finally:
        client.shutdown()
        handle.stop()
        local.shutdown()


def test_the_plants_feedback_wakes_a_blocked_handler_to_spin():
    ws, answers = _hub_exchange(spin_us=1000)
    assert answers == [bytes([i]) for i in range(30)]
    assert ws._wake is not None
    # the handler blocked after each answer (its spin of 1 ms ran out, halving) and the
    # next feedback woke it to spin: most rounds (a loaded machine may miss some)
    assert ws.wakes >= 10, ws.wakes


def test_without_a_spin_the_handler_has_no_wake():
    ws, answers = _hub_exchange(spin_us=0, rounds=5)
    assert answers == [bytes([i]) for i in range(5)]
    assert ws._wake is None and ws.wakes == 0
