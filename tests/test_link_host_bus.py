"""sim.link's host end: recv gives the plant's frames in order, with or without filters
(BusABC.recv then goes through _recv_internal: the same queue get), None when none came."""

from __future__ import annotations

import queue
import types

import can

from sim.link import _HostBus


def _host_bus() -> tuple[_HostBus, queue.SimpleQueue]:
    link = types.SimpleNamespace(_to_host=queue.SimpleQueue())
    return _HostBus(link, "test"), link._to_host  # type: ignore[arg-type]


def test_recv_in_order_then_none_with_and_without_filters():
    frames = [
        can.Message(arbitration_id=i, is_extended_id=False, data=bytes([i])) for i in (1, 2, 3)
    ]
    for filters in (None, [{"can_id": 2, "can_mask": 0x7FF, "extended": False}]):
        bus, q = _host_bus()
        bus.set_filters(filters)
        for f in frames:
            q.put(f)
        # (BusABC.recv with filters reads on only while its timeout lasts)
        got = [
            bus.recv(0.0 if filters is None else 1.0) for _ in range(3 if filters is None else 1)
        ]
        assert got == (frames if filters is None else [frames[1]])
        assert bus.recv(0.0) is None and bus.recv(0.001) is None
        q.put(frames[1])
        assert bus.recv(None) is frames[1]
        bus.shutdown()
