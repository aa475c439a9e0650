"""diffbot_hw.bus.serve_hub: python-can-remote clients and a local end share one channel as
they would through serve_remote and a virtual bus (every frame reaches every other end, in
order, stamped), and a client that leaves does not stop the local end."""

from __future__ import annotations

import time
import uuid

import can
import pytest

from diffbot_hw.bus import HUB_INTERFACE, corked, serve_hub


def _frame(i: int) -> can.Message:
    return can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytes([i, 0, 7]))


def _recv_n(bus: can.BusABC, n: int, timeout: float = 5.0) -> list[can.Message]:
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        msg = bus.recv(0.1)
        if msg is not None:
            out.append(msg)
    return out


def _ids(frames):
    return [(f.arbitration_id, bytes(f.data)) for f in frames]


@pytest.fixture
def hub():
    handle, local = serve_hub(f"hub-{uuid.uuid4().hex[:8]}")
    clients: list[can.BusABC] = []

    def connect() -> can.BusABC:
        bus = can.Bus(interface="remote", channel=handle.url)
        clients.append(bus)
        return bus

    try:
        yield handle, local, connect
    finally:
        for bus in clients:
            try:
                bus.shutdown()
            except Exception:
                pass
        handle.stop()
        local.shutdown()


def _wait_bound(handle, n: int) -> None:
    """Until n clients' sender threads have started (frames then go out directly)."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        ports = [getattr(c, "bus", None) for c in list(handle.server.clients)]
        if sum(getattr(p, "_proto", None) is not None for p in ports) >= n:
            return
        time.sleep(0.01)
    raise AssertionError("clients not bound")


def test_frames_reach_every_other_end_in_order(hub):
    handle, local, connect = hub
    a, b = connect(), connect()
    sent = [_frame(i) for i in range(20)]
    # queued before the clients' senders run, and sent directly after: one order
    for f in sent[:10]:
        local.send(f)
    _wait_bound(handle, 2)
    for f in sent[10:]:
        local.send(f)
    want = _ids(sent)
    t0 = time.time()
    got_a, got_b = _recv_n(a, 20), _recv_n(b, 20)
    assert _ids(got_a) == want and _ids(got_b) == want
    assert all(abs(f.timestamp - t0) < 10.0 for f in got_a)  # stamped when sent
    # a client's frame reaches the local end and the other client, not itself
    a.send(_frame(42))
    assert _ids(_recv_n(local, 1)) == _ids([_frame(42)])
    assert _ids(_recv_n(b, 1)) == _ids([_frame(42)])
    assert a.recv(0.3) is None


def test_corked_batch_arrives_whole(hub):
    handle, local, connect = hub
    a = connect()
    _wait_bound(handle, 1)
    with corked(local):
        for i in range(5):
            local.send(_frame(i))
    assert _ids(_recv_n(a, 5)) == _ids([_frame(i) for i in range(5)])
    with corked(a):  # the client's end: python-can-remote's socket
        a.send(_frame(8))
        a.send(_frame(9))
    assert _ids(_recv_n(local, 2)) == _ids([_frame(8), _frame(9)])


def test_a_client_that_leaves_does_not_stop_the_local_end(hub):
    handle, local, connect = hub
    a, b = connect(), connect()
    _wait_bound(handle, 2)
    a.shutdown()
    for i in range(50):  # a's websocket is gone: sending on must not raise
        local.send(_frame(i % 8))
    assert len(_recv_n(b, 50)) == 50


def test_the_hub_interface_needs_a_served_channel():
    import can.interfaces

    assert can.interfaces.BACKENDS[HUB_INTERFACE][1] == "HubPort"
    with pytest.raises(can.CanInitializationError):
        can.Bus(interface=HUB_INTERFACE, channel="no-such-hub", ignore_config=True)


def test_the_daemons_remote_client_reads_whole_batches_in_order(hub):
    """open_bus's remote client (buffered reads) gets every frame of corked batches, in
    order, also when a batch ends mid-frame in the buffer."""
    from diffbot_hw.bus import BusConfig, open_bus

    handle, local, _connect = hub
    client = open_bus(BusConfig(interface="remote", channel=handle.url))
    try:
        assert type(client.remote_protocol._ws).__name__ == "_BufferedWebSocket"
        _wait_bound(handle, 1)
        sent = [_frame(i % 200) for i in range(300)]
        for k in range(0, 300, 30):
            with corked(local):
                for f in sent[k : k + 30]:
                    local.send(f)
        assert _ids(_recv_n(client, 300)) == _ids(sent)
        assert client.recv(0.2) is None
        client.send(_frame(3))
        assert _ids(_recv_n(local, 1)) == _ids([_frame(3)])
    finally:
        client.shutdown()
