"""The raw CAN log keeps every frame in both directions, in time order, on the run's time
base and with the real channel name, in any format python-can writes."""

from __future__ import annotations

import threading

import can
import pytest
from can.io import logger as can_logger

from diffbot_hw.canlog import (
    CanLogWriter,
    SettableClock,
    check_log_path,
    log_channel,
    log_formats,
)
from diffbot_hw.protocol.codec import CanSimpleCodec, EncoderEstimates, SetInputTorque
from diffbot_hw.settings import ConfigError

CODEC = CanSimpleCodec()
# Formats python-can can also read back (.txt is print-only, .db reads via SqliteReader).
READABLE = [".log", ".asc", ".blf", ".csv", ".trc", ".db", ".log.gz", ".asc.gz", ".csv.gz"]


def test_every_python_can_writer_suffix_is_accepted_and_others_refused():
    formats = log_formats()
    for suffix in can_logger.MESSAGE_WRITERS:
        if suffix == ".mf4" and ".mf4" not in formats:
            continue  # needs asammdf, which is not installed here: refused (checked below)
        assert suffix in formats
        check_log_path(f"runs/x{suffix}")
    assert ".log.gz" in formats and ".blf.gz" not in formats
    for bad in ("x.pcap", "x", "x.blf.gz", "x.a.log.gz", "x.logx"):
        with pytest.raises(ConfigError, match=r"config key 'telemetry.can_log' = "):
            check_log_path(bad)
    with pytest.raises(ConfigError, match=r"'record.file' = 'y.pcap': unknown CAN log format"):
        check_log_path("y.pcap", key="record.file")
    check_log_path("")  # no log


def test_mf4_without_asammdf_is_refused_with_the_reason():
    if ".mf4" in log_formats():
        pytest.skip("asammdf installed: .mf4 is writable")
    with pytest.raises(ConfigError, match="asammdf"):
        check_log_path("x.mf4")


def test_unknown_format_is_refused_before_any_file(tmp_path) -> None:
    with pytest.raises(ValueError, match="unknown CAN log format '.pcap'"):
        CanLogWriter(tmp_path / "sub" / "x.pcap")
    assert not (tmp_path / "sub").exists()


@pytest.mark.parametrize("suffix", READABLE)
def test_frames_round_trip_through_python_can_readers(tmp_path, suffix) -> None:
    path = tmp_path / f"run{suffix}"
    clock = SettableClock()
    log = CanLogWriter(path, flush_interval=0.001, clock=clock, channel="can1")
    sent = []
    for i in range(200):
        clock.set(0.01 * i)  # simulated time: one 10 ms step per pair
        rx = CODEC.encode(i % 2, EncoderEstimates(float(i), -float(i)))
        rx.timestamp = 1.7e9 + i * 0.0007  # the bus's wall-clock stamp: not the time base
        log.on_rx(rx, CODEC.decode(rx), 0.0)
        tx = CODEC.encode(i % 2, SetInputTorque(0.5 * i))
        log.on_tx(tx)
        sent += [rx, tx]
    if suffix != ".trc":  # python-can's TRC writer drops remote frames (logs a warning)
        rtr = CODEC.request(1, 0x1C)
        log.on_tx(rtr)
        sent.append(rtr)
    log.close()
    back = list(can.LogReader(str(path)))
    assert len(back) == len(sent) == log.frames
    for a, b in zip(sent, back, strict=True):
        assert (a.arbitration_id, a.is_remote_frame) == (b.arbitration_id, b.is_remote_frame)
        if not a.is_remote_frame:
            assert bytes(a.data) == bytes(b.data)
    # Stamped with the simulated clock; readers of relative formats start at their first.
    stamps = [m.timestamp for m in back]
    offset = stamps[0]
    assert stamps[2] - offset == pytest.approx(0.01, abs=1e-5)
    assert stamps[399] - offset == pytest.approx(1.99, abs=1e-5)
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
    if suffix not in (".csv", ".csv.gz", ".db"):  # no direction column in these
        assert [m.is_rx for m in back[:4]] == [True, False, True, False]


def test_candump_log_names_the_real_channel(tmp_path) -> None:
    path = tmp_path / "run.log"
    log = CanLogWriter(path, flush_interval=0.001, channel="sim-bus")
    frame = CODEC.encode(0, EncoderEstimates(1.0, 2.0))
    frame.channel = None  # as python-can-remote delivers them
    log.on_rx(frame, CODEC.decode(frame), 0.0)
    log.on_tx(CODEC.encode(0, SetInputTorque(0.1)))
    log.close()
    lines = path.read_text().splitlines()
    assert len(lines) == 2 and all(" sim-bus " in line for line in lines)
    assert "vcan0" not in path.read_text()


def test_channel_for_numbered_formats():
    assert log_channel("can1", "x.blf") == 1 and log_channel("can1", "x.asc.gz") == 1
    assert log_channel("sim-42-1234", "x.blf") is None  # no small number: writer default
    assert log_channel("sim-42-1234", "x.log") == "sim-42-1234"
    assert log_channel(None, "x.log") is None


def test_two_threads_write_in_time_order(tmp_path) -> None:
    """Receive and send listeners run on different threads; the file is still monotonic."""
    path = tmp_path / "run.log"
    log = CanLogWriter(path, flush_interval=0.001, channel="can0")
    frame = CODEC.encode(0, EncoderEstimates(0.0, 0.0))
    decoded = CODEC.decode(frame)
    tx = CODEC.encode(0, SetInputTorque(0.0))
    n = 3000

    def rx_side():
        for _ in range(n):
            log.on_rx(frame, decoded, 0.0)

    def tx_side():
        for _ in range(n):
            log.on_tx(tx)

    threads = [threading.Thread(target=rx_side), threading.Thread(target=tx_side)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    log.close()
    stamps = [m.timestamp for m in can.LogReader(str(path))]
    assert len(stamps) == 2 * n
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))


def test_a_clock_that_steps_back_never_makes_the_log_go_back(tmp_path) -> None:
    path = tmp_path / "run.log"
    times = iter([5.0, 6.0, 5.5, 7.0])
    log = CanLogWriter(path, flush_interval=0.001, clock=lambda: next(times))
    for _ in range(4):
        log.on_tx(CODEC.encode(0, SetInputTorque(0.0)))
    log.close()
    assert [m.timestamp for m in can.LogReader(str(path))] == [5.0, 6.0, 6.0, 7.0]


def test_feedback_clock_counts_one_nodes_encoder_frames():
    from diffbot_hw.canlog import FeedbackClock
    from diffbot_hw.protocol.codec import Cmd, Heartbeat

    clock = FeedbackClock(0.01)
    assert clock() == 0.0
    frames = [
        CODEC.encode(3, Heartbeat(0, 1, 0, True)),  # not an encoder frame: no tick
        CODEC.encode(3, EncoderEstimates(0.0, 0.0)),  # first heard: node 3 keeps time, t=0
        CODEC.encode(4, EncoderEstimates(0.0, 0.0)),  # another node: no tick
        CODEC.request(3, Cmd.GET_ENCODER_ESTIMATES),  # an RTR for it: no tick
        CODEC.encode(3, EncoderEstimates(0.0, 0.0)),
        CODEC.encode(3, EncoderEstimates(0.0, 0.0)),
    ]
    seen = []
    for frame in frames:
        clock.on_rx(frame, CODEC.decode(frame), 0.0)
        seen.append(clock())
    assert seen == pytest.approx([0.0, 0.0, 0.0, 0.0, 0.01, 0.02])
    assert clock.node_id == 3
    with pytest.raises(ValueError):
        FeedbackClock(0.0)
