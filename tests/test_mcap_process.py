"""FoxgloveProcessLog writes, from a child process, the same MCAP file FoxgloveLog writes in
a thread: the same messages per channel at the same log times, byte for byte (read back
with the `mcap` package's reader), and its start-up errors reach the caller."""

from __future__ import annotations

import logging
import time

import can
import pytest
from test_mcap_log import _record, read_back

from diffbot_hw.mcap_log import FoxgloveLog, Scene
from diffbot_hw.mcap_process import FoxgloveProcessLog


def _feed(log) -> None:
    log.set_scene(0.0, Scene(path=((0.0, 0.0), (1.0, 0.5), (2.0, 0.0)), closed=False))
    for i in range(120):
        t = i * 0.01
        for node in (0, 1):
            frame = can.Message(
                arbitration_id=node << 5 | 0x09, is_extended_id=False,
                data=bytes((i + node + k) & 0xFF for k in range(8)), channel="vcan0",
            )  # fmt: skip
            log.frame("rx", t, frame)
            log.frame("tx", t + 0.001, frame)
        log.put(_record(i, truth=i % 3 != 0))
        if i == 60:
            log.log_line(t, logging.WARNING, "half way", "test")
        if i % 25 == 0:
            log.kick()


def test_the_process_writer_writes_the_thread_writers_file(tmp_path) -> None:
    for kind, name in ((FoxgloveLog, "thread.mcap"), (FoxgloveProcessLog, "process.mcap")):
        log = kind(tmp_path / name, flush_interval=0.01)
        _feed(log)
        log.close()
        assert log.dropped == 0
    channels_t, thread = read_back(tmp_path / "thread.mcap")
    channels_p, process = read_back(tmp_path / "process.mcap")
    assert channels_p == channels_t
    assert set(process) == set(thread)
    assert len(thread["/cycle"]) == 120 and len(thread["/can/rx"]) == 240
    for topic in thread:
        got = [(m.log_time, m.data) for m in process[topic]]
        assert got == [(m.log_time, m.data) for m in thread[topic]], topic


def test_the_process_writer_counts_what_it_logged(tmp_path) -> None:
    log = FoxgloveProcessLog(tmp_path / "run.mcap")
    _feed(log)
    log.close()
    _, messages = read_back(tmp_path / "run.mcap")
    assert log.counts == {topic: len(m) for topic, m in messages.items()}


def test_a_start_up_error_of_the_child_is_raised_in_the_caller(tmp_path) -> None:
    (tmp_path / "afile").write_text("")
    with pytest.raises(OSError):
        FoxgloveProcessLog(tmp_path / "afile" / "run.mcap")  # its directory is a file
    with pytest.raises(ValueError, match=r"\.mcap"):
        FoxgloveProcessLog(tmp_path / "run.log")  # refused before any child starts


def test_a_late_viewer_of_the_process_writer_gets_the_path_the_file_has_it_once(tmp_path):
    from foxglove_client import FoxgloveClient

    from diffbot_hw import mcap_log

    log = FoxgloveProcessLog(tmp_path / "late.mcap", live_port=0, flush_interval=0.005)
    client = None
    i = 0
    try:
        log.set_scene(0.0, Scene(path=((0.0, 0.0), (2.0, 1.0)), closed=False))
        log.put(_record(0))
        client = FoxgloveClient(log.port)
        client.wait_for_channels([mcap_log.SCENE])
        client.subscribe([mcap_log.SCENE])
        client.start()
        for i in range(1, 250):  # until the viewer has the path (a few cycles at most)
            if any(b"footprint" in d for _, d in client.received(mcap_log.SCENE)):
                break
            log.put(_record(i))
            log.kick()
            time.sleep(0.02)
        assert any(b"footprint" in d for _, d in client.received(mcap_log.SCENE))
    finally:
        if client is not None:
            client.close()
        log.close()
    _, messages = read_back(tmp_path / "late.mcap")
    in_file = [m.data for m in messages[mcap_log.SCENE]]
    assert sum(b"footprint" in d for d in in_file) == 1
    assert len(in_file) == log.counts[mcap_log.SCENE] == i + 1
