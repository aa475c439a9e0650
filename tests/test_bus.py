"""DriveBus: opening, routing, classification of foreign/bad frames, bus health, send failures."""

from __future__ import annotations

import itertools
import logging
import math
import socket
import struct
import threading
import time

import can
import pytest
from conftest import CODEC, wait_for

from diffbot_hw.bus import (
    BusConfig,
    BusEventKind,
    BusOpenError,
    DriveBus,
    open_bus,
    serve_remote,
)
from diffbot_hw.protocol import codec as C
from diffbot_hw.settings import ConfigError, from_table

Cmd = C.Cmd
NAN_PAIR = struct.pack("<ff", math.nan, 0.0)
_channels = itertools.count()


def _virtual_drive_bus(channel: str, events: list, **kwargs) -> DriveBus:
    """A DriveBus on a virtual channel whose events go to ``events``."""
    bus = can.Bus(interface="virtual", channel=channel)
    return DriveBus(bus, CODEC, on_event=events.append, **kwargs)


@pytest.fixture
def pair():
    """A started DriveBus and a raw peer bus on the same virtual channel."""
    channel, events = f"bus-{next(_channels)}", []
    drive_bus = _virtual_drive_bus(channel, events, event_log_size=8)
    peer = can.Bus(interface="virtual", channel=channel)
    drive_bus.start()
    yield drive_bus, peer, events
    drive_bus.close()
    peer.shutdown()


def std(fid, data=b"", **kw):
    return can.Message(arbitration_id=fid, is_extended_id=False, data=data, **kw)


def test_bus_config_is_the_config_section():
    cfg = from_table(
        BusConfig,
        {
            "interface": "socketcan",
            "channel": "can0",
            "bitrate": 1_000_000,
            "kwargs": {"receive_own_messages": False},
        },
        "bus",
    )
    assert cfg == BusConfig("socketcan", "can0", 1_000_000, {"receive_own_messages": False})
    with pytest.raises(ConfigError, match="'bus.bitrate' = -5"):
        from_table(BusConfig, {"bitrate": -5}, "bus")
    with pytest.raises(ConfigError, match="'bus.channel' = 3"):
        from_table(BusConfig, {"channel": 3}, "bus")
    with pytest.raises(ConfigError, match="'bus.interface'"):
        from_table(BusConfig, {"interface": "nosuch"}, "bus")


@pytest.mark.parametrize(
    "cfg,needle",
    [
        (BusConfig("nosuch", "x"), "Unknown interface"),
        (BusConfig("remote", "ws://127.0.0.1:9/"), "Connection refused"),
        (BusConfig("remote", "127.0.0.1:9"), "URL"),
    ],
)
def test_open_errors_name_interface_channel_and_cause(cfg, needle):
    with pytest.raises(BusOpenError) as info:
        open_bus(cfg)
    text = str(info.value)
    assert f"interface={cfg.interface!r}" in text and f"channel={cfg.channel!r}" in text
    assert needle in text


def test_routing_and_classification(pair):
    drive_bus, peer, events = pair
    got = []
    drive_bus.register(1, lambda d, t: got.append((d.kind, d.msg)))
    with pytest.raises(ValueError):
        drive_bus.register(1, lambda d, t: None)
    frames = [
        CODEC.encode(1, C.EncoderEstimates(1.0, 2.0)),  # routed
        CODEC.encode(2, C.EncoderEstimates(1.0, 2.0)),  # foreign node
        CODEC.encode(2, C.EncoderEstimates(3.0, 2.0)),  # foreign again (counted, logged once)
        std(1 << 5 | 0x1E, bytes(8)),  # unknown cmd of node 1 (routed as such)
        std(1 << 5 | 0x09, bytes(3)),  # short
        std(1 << 5 | 0x09, struct.pack("<ff", float("nan"), 0.0)),  # non-finite
        can.Message(arbitration_id=0x18FF0001, is_extended_id=True, data=bytes(8)),
        can.Message(
            arbitration_id=1 << 5 | 0x1C, is_extended_id=False, is_remote_frame=True, dlc=8
        ),  # another host's RTR
    ]
    for frame in frames:
        peer.send(frame)
    assert wait_for(lambda: drive_bus.counters()["frames"] == len(frames))
    counts = drive_bus.counters()
    assert counts["foreign_node"] == 2 and counts["unknown_cmd"] == 1
    assert counts["bad_dlc"] == 1 and counts["non_finite"] == 1
    assert counts["extended_id"] == 1 and counts["rtr"] == 1
    assert counts["routed"] == 5
    kinds = [k for k, _ in got]
    assert kinds == [
        C.FrameKind.OK,
        C.FrameKind.UNKNOWN_CMD,
        C.FrameKind.BAD_DLC,
        C.FrameKind.NON_FINITE,
        C.FrameKind.RTR,
    ]
    logged = [e.kind for e in events]
    assert logged.count(BusEventKind.FOREIGN_NODE) == 1
    assert BusEventKind.NON_FINITE in logged and BusEventKind.BAD_DLC in logged
    assert len(drive_bus.events()) <= 8
    drive_bus.unregister(1)
    peer.send(CODEC.encode(1, C.EncoderEstimates(1.0, 2.0)))
    assert wait_for(lambda: drive_bus.counters()["foreign_node"] == 3)


def test_extended_only_listeners_see_the_29_bit_frames_in_order():
    bus = _virtual_drive_bus(f"bus-{next(_channels)}", [])
    seen = []
    bus.add_frame_listener(lambda f, d, t: seen.append(("all", f.arbitration_id)))
    bus.add_frame_listener(
        lambda f, d, t: seen.append(("29-bit", f.arbitration_id, d.kind)), extended_only=True
    )
    bus.add_frame_listener(lambda f, d, t: seen.append(("all 2", f.arbitration_id)))
    ext = can.Message(arbitration_id=0x18FF0001, is_extended_id=True, data=bytes(8))
    try:
        bus.dispatch(CODEC.encode(1, C.EncoderEstimates(1.0, 2.0)), 0.0)
        bus.dispatch(ext, 0.0)
    finally:
        bus.close()
    assert seen == [
        ("all", 0x29),
        ("all 2", 0x29),
        ("all", 0x18FF0001),
        ("29-bit", 0x18FF0001, C.FrameKind.EXTENDED_ID),
        ("all 2", 0x18FF0001),
    ]


def test_event_log_is_bounded(pair):
    drive_bus, peer, events = pair
    for i in range(30):
        peer.send(std(1 << 5 | 0x09, bytes(i % 7)))
    assert wait_for(lambda: drive_bus.counters()["bad_dlc"] == 30)
    assert len(drive_bus.events()) == 8 and len(events) == 30


def test_error_frames_become_health_events(pair):
    drive_bus, peer, events = pair
    # <linux/can/error.h>: CRTL (0x4) with data[1] RX_PASSIVE (0x10); BUSOFF 0x40;
    # RESTARTED 0x100; ACK 0x20.
    peer.send(
        can.Message(
            arbitration_id=0x004, is_error_frame=True, data=bytes([0, 0x10, 0, 0, 0, 0, 0, 0])
        )
    )
    peer.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
    peer.send(can.Message(arbitration_id=0x100, is_error_frame=True, data=bytes(8)))
    peer.send(can.Message(arbitration_id=0x020, is_error_frame=True, data=bytes(8)))
    assert wait_for(lambda: drive_bus.counters()["error_frame"] == 4)
    counts = drive_bus.counters()
    assert counts["error_passive"] == 1 and counts["bus_off"] == 1
    assert counts["restarted"] == 1 and counts["no_ack"] == 1
    assert counts["routed"] == 0


def test_handler_and_callback_failures_do_not_stop_the_reader(pair):
    drive_bus, peer, events = pair

    def boom(decoded, t):
        raise RuntimeError("handler bug")

    drive_bus.register(1, boom)
    drive_bus.on_event = lambda e: (_ for _ in ()).throw(RuntimeError("callback bug"))
    peer.send(CODEC.encode(1, C.EncoderEstimates(1.0, 2.0)))
    assert wait_for(lambda: drive_bus.counters()["handler_failed"] == 1)
    got = []
    drive_bus.unregister(1)
    drive_bus.register(1, lambda d, t: got.append(d))
    peer.send(CODEC.encode(1, C.EncoderEstimates(1.0, 2.0)))
    assert wait_for(lambda: got)
    assert drive_bus.running
    assert any("handler bug" in e.detail for e in drive_bus.events())


def test_send_failures_counted_never_raised():
    channel, events = f"bus-{next(_channels)}", []
    drive_bus = _virtual_drive_bus(channel, events, send_timeout=0.001)
    # A listener that never reads and holds one frame: the second send finds it full.
    stuck = can.Bus(interface="virtual", channel=channel, rx_queue_size=1)
    try:
        assert drive_bus.send_msg(1, C.SetInputTorque(0.1))
        assert not drive_bus.send_msg(1, C.SetInputTorque(0.2))
        counts = drive_bus.counters()
        assert counts["tx_sent"] == 1 and counts["tx_failed"] == 1
        assert counts["tx_buffer_full"] == 1
        assert events[-1].kind is BusEventKind.TX_BUFFER_FULL and events[-1].node_id == 1
        # A shut-down interface: CanOperationError that is not a full buffer.
        drive_bus.bus.shutdown()
        assert not drive_bus.send_msg(1, C.SetInputTorque(0.3))
        assert drive_bus.counters()["send_failed"] == 1
        assert not drive_bus.send_msg(1, object())  # not encodable: counted too
        assert drive_bus.counters()["send_failed"] == 2
    finally:
        drive_bus.close()
        stuck.shutdown()


class _FlakyBus(can.BusABC):
    """recv raises a few times, then delivers one frame: the reader must survive."""

    def __init__(self):
        self.calls = 0
        self.frame = CODEC.encode(1, C.Heartbeat(0, 1, 0, False))
        super().__init__(channel="flaky")

    def send(self, msg, timeout=None):
        raise OSError("link down")

    def _recv_internal(self, timeout):
        self.calls += 1
        if self.calls <= 3:
            raise can.CanOperationError("link down")
        if self.calls == 4:
            return self.frame, False
        time.sleep(timeout or 0)
        return None, False


def test_receive_failures_are_reported_and_survived():
    events = []
    drive_bus = DriveBus(_FlakyBus(), CODEC, on_event=events.append)
    got = threading.Event()
    drive_bus.register(1, lambda d, t: got.set())
    with drive_bus:
        assert got.wait(3.0)
        assert drive_bus.counters()["receive_failed"] == 3
        assert [e.kind for e in events].count(BusEventKind.RECEIVE_FAILED) == 1
        assert not drive_bus.send(CODEC.encode(1, C.Estop()))
        assert drive_bus.counters()["send_failed"] == 1


def test_remote_server_in_process_round_trip():
    """python-can-remote over 127.0.0.1 within one process (cross-process: test_remote.py)."""
    channel = f"bus-{next(_channels)}"
    handle = serve_remote(channel)
    try:
        assert handle.url.startswith("ws://127.0.0.1:")
        plant_side = can.Bus(interface="virtual", channel=channel)
        with DriveBus.open(BusConfig("remote", handle.url), codec=CODEC) as drive_bus:
            got = []
            drive_bus.register(7, lambda d, t: got.append(d.msg))
            assert drive_bus.send_msg(7, C.SetInputTorque(0.75))
            frame = plant_side.recv(2.0)
            assert CODEC.decode(frame).msg == C.SetInputTorque(0.75)
            # The remote client ignores filters: frames of other nodes arrive and are
            # filtered by node id here.
            plant_side.send(CODEC.encode(8, C.EncoderEstimates(0.0, 0.0)))
            plant_side.send(CODEC.encode(7, C.EncoderEstimates(1.0, -1.0)))
            assert wait_for(lambda: got)
            assert got == [C.EncoderEstimates(1.0, -1.0)]
            assert wait_for(lambda: drive_bus.counters()["foreign_node"] == 1)
        plant_side.shutdown()
    finally:
        handle.stop()


def test_remote_server_refuses_non_loopback():
    with pytest.raises(ValueError):
        serve_remote("x", host="0.0.0.0")


# ---- SocketCAN: runs where the kernel has it, skips with the reason where it has not -------


def _socketcan_unavailable() -> str | None:
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return "this Python has no AF_CAN"
    try:
        s = socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"kernel has no SocketCAN (PF_CAN socket: {exc})"
    try:
        s.bind(("vcan0",))
    except OSError as exc:
        return f"no vcan0 interface ({exc}); create with: ip link add vcan0 type vcan"
    finally:
        s.close()
    return None


_NO_SOCKETCAN = _socketcan_unavailable()


@pytest.mark.socketcan
@pytest.mark.skipif(_NO_SOCKETCAN is not None, reason=str(_NO_SOCKETCAN))
def test_socketcan_vcan0_round_trip():
    with DriveBus.open(BusConfig("socketcan", "vcan0"), codec=CODEC) as drive_bus:
        peer = can.Bus(interface="socketcan", channel="vcan0")
        try:
            got = []
            drive_bus.register(9, lambda d, t: got.append(d.msg))
            peer.send(CODEC.encode(9, C.Heartbeat(0, 8, 0, False)))
            assert wait_for(lambda: got)
            assert got[0] == C.Heartbeat(0, 8, 0, False)
            assert drive_bus.send_msg(9, C.SetInputTorque(0.5))
            frame = peer.recv(1.0)
            assert CODEC.decode(frame).msg == C.SetInputTorque(0.5)
        finally:
            peer.shutdown()


@pytest.mark.skipif(_NO_SOCKETCAN is None, reason="SocketCAN present: the open error is moot")
def test_socketcan_open_error_is_clear_without_kernel_support():
    with pytest.raises(BusOpenError) as info:
        open_bus(BusConfig("socketcan", "vcan0"))
    assert "interface='socketcan' channel='vcan0'" in str(info.value)


def test_a_burst_of_foreign_garbage_logs_a_bounded_number_of_lines(caplog):
    """7,000 bad frames from nodes nobody drives, over 3.6 s: every one counted, a few log
    lines (an example and a count per interval), no fault on the driven axis."""
    from diffbot_hw.motor import Axis, AxisConfig

    now = [100.0]
    bus = can.Bus(interface="virtual", channel=f"burst-{time.monotonic_ns()}")
    drive_bus = DriveBus(bus, CODEC, name="burst", clock=lambda: now[0], log_interval=1.0)
    axis = Axis(drive_bus, AxisConfig(node_id=1))
    caplog.set_level(logging.WARNING, logger="diffbot_hw.bus")
    n = 7000
    try:
        for k in range(n):
            now[0] = 100.0 + 3.6 * k / n
            node = 2 + k % 60  # foreign nodes only (1 is driven)
            if k % 2:
                frame = std(node << 5 | Cmd.GET_ENCODER_ESTIMATES, b"\x00\x00")  # short
            else:
                frame = std(node << 5 | Cmd.GET_ENCODER_ESTIMATES, NAN_PAIR)
            drive_bus.dispatch(frame)
        drive_bus.close()
        counts = drive_bus.counters()
        assert counts["bad_dlc"] + counts["non_finite"] == n
        lines = [r for r in caplog.records if r.name == "diffbot_hw.bus"]
        # Two kinds, four 1 s intervals each: an example and a count per interval.
        assert 2 <= len(lines) <= 2 * 2 * 4, [r.getMessage() for r in lines]
        more = sum(
            int(r.getMessage().split(" more ")[0].rsplit(" ", 1)[-1])
            for r in lines
            if " more " in r.getMessage()
        )
        examples = sum(1 for r in lines if " more " not in r.getMessage())
        assert more + examples == n  # every frame accounted for in the log's counts
        assert axis.fault is None
    finally:
        bus.shutdown()


def test_error_frames_report_each_class_and_controller_state(pair):
    # <linux/can/error.h>: class bits in the id (0x040 bus-off, 0x020 no ACK, 0x004
    # controller), controller status in data[1] (0x10 RX passive, 0x01 RX overflow).
    drive_bus, peer, events = pair
    frame = can.Message(
        arbitration_id=0x040 | 0x020 | 0x004,
        is_error_frame=True,
        is_extended_id=False,
        data=bytes([0, 0x10 | 0x01, 0, 0, 0, 0, 0, 0]),
    )
    peer.send(frame)
    assert wait_for(lambda: any(e.kind == BusEventKind.RX_OVERFLOW for e in events))
    kinds = [e.kind for e in events]
    assert kinds == [
        BusEventKind.ERROR_FRAME,
        BusEventKind.BUS_OFF,
        BusEventKind.NO_ACK,
        BusEventKind.ERROR_PASSIVE,
        BusEventKind.RX_OVERFLOW,
    ]
    # without the controller class bit, data[1] is not a controller status
    events.clear()
    peer.send(can.Message(arbitration_id=0x100, is_error_frame=True, data=bytes([0, 0x10])))
    assert wait_for(lambda: BusEventKind.RESTARTED in [e.kind for e in events])
    assert [e.kind for e in events] == [BusEventKind.ERROR_FRAME, BusEventKind.RESTARTED]
