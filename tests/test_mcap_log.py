"""The MCAP telemetry writer, read back with the `mcap` package's own reader.

Records and frames are fed from other threads the way the loop and the bus reader do; the
file must hold every one of them, on the documented channels with their schemas, at the
times the caller gave. The pose on /tf is decoded from the protobuf wire format by hand
(a reader independent of the SDK that encoded it).
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time

import can
import pytest
from mcap.reader import make_reader

from diffbot_hw import mcap_log
from diffbot_hw.mcap_log import FoxgloveLog, Scene, record_schema
from diffbot_hw.telemetry import COLUMNS, FIELDS


def _record(i: int, truth: bool = True) -> tuple:
    """A record in COLUMNS order with recognisable values for cycle i."""
    values = []
    for f in FIELDS:
        if f.name == "t":
            values.append(round(i * 0.01, 6))
        elif f.kind == "string":
            values.append("INTERSECTION")
        elif f.kind in ("boolean", "integer"):
            values.append(i % 2)
        elif f.name.startswith("true_") and not truth:
            values.append(math.nan)
        elif f.name == "heading":
            values.append(0.001 * i)
        else:
            values.append(float(i) + 0.25)
    return tuple(values)


def read_back(path) -> tuple[dict, dict[str, list]]:
    """(topic -> (message encoding, schema name, schema encoding), topic -> messages)."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        channels = {
            c.topic: (
                c.message_encoding,
                summary.schemas[c.schema_id].name,
                summary.schemas[c.schema_id].encoding,
            )
            for c in summary.channels.values()
        }
        messages: dict[str, list] = {t: [] for t in channels}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            messages[channel.topic].append(message)
    return channels, messages


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def protobuf_fields(buf: bytes) -> dict[int, list]:
    """Field number -> values of one protobuf message (wire types 0, 1, 2, 5)."""
    out: dict[int, list] = {}
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value = struct.unpack_from("<d", buf, i)[0]
            i += 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value = buf[i : i + n]
            i += n
        elif wire == 5:
            value = struct.unpack_from("<f", buf, i)[0]
            i += 4
        else:
            raise ValueError(f"wire type {wire}")
        out.setdefault(number, []).append(value)
    return out


def tf_pose(data: bytes) -> tuple[str, str, float, float, float]:
    """parent, child, x, y, yaw of a foxglove.FrameTransform (fields 2, 3, 4, 5)."""
    f = protobuf_fields(data)
    trans = protobuf_fields(f[4][0])
    rot = protobuf_fields(f[5][0])
    x = trans.get(1, [0.0])[0]
    y = trans.get(2, [0.0])[0]
    qz, qw = rot.get(3, [0.0])[0], rot.get(4, [0.0])[0]
    return f[2][0].decode(), f[3][0].decode(), x, y, 2 * math.atan2(qz, qw)


def test_file_holds_every_message_on_its_channel_with_the_callers_times(tmp_path) -> None:
    path = tmp_path / "run.mcap"
    clock = {"t": 0.0}
    log = FoxgloveLog(
        path,
        rx_clock=lambda: clock["t"],
        tx_clock=lambda: clock["t"],
        origin=100.0,
        flush_interval=0.001,
    )
    log.set_scene(0.0, Scene(path=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), closed=True))
    n_cycles, n_rx = 400, 800

    def bus_reader() -> None:
        for k in range(n_rx):
            frame = can.Message(arbitration_id=(k % 2) << 5 | 0x09, data=bytes(8), dlc=8)
            log.on_rx(frame, None, 0.0)

    reader = threading.Thread(target=bus_reader)
    reader.start()
    for i in range(n_cycles):
        clock["t"] = 100.0 + i * 0.01
        log.put(_record(i, truth=i % 4 != 0))
        log.on_tx(can.Message(arbitration_id=0x0E, data=struct.pack("<f", i), dlc=4))
    reader.join()
    log.log_line(104.0, 30, "something to note", "diffbotd")
    log.close()

    channels, messages = read_back(path)
    assert channels[mcap_log.TF] == ("protobuf", "foxglove.FrameTransform", "protobuf")
    assert channels[mcap_log.SCENE] == ("protobuf", "foxglove.SceneUpdate", "protobuf")
    assert channels[mcap_log.TRUTH] == ("protobuf", "foxglove.PoseInFrame", "protobuf")
    assert channels[mcap_log.LOG] == ("protobuf", "foxglove.Log", "protobuf")
    assert channels[mcap_log.CYCLE] == ("json", "diffbot.Cycle", "jsonschema")
    assert channels[mcap_log.CAN_RX] == ("json", "diffbot.CanFrame", "jsonschema")
    assert channels[mcap_log.CAN_TX] == ("json", "diffbot.CanFrame", "jsonschema")
    assert channels[mcap_log.CAN_RATE] == ("json", "diffbot.CanRate", "jsonschema")

    counts = {t: len(m) for t, m in messages.items()}
    assert counts[mcap_log.CYCLE] == n_cycles
    assert counts[mcap_log.TF] == n_cycles
    assert counts[mcap_log.SCENE] == n_cycles + 1  # the path once, the target per cycle
    assert counts[mcap_log.TRUTH] == n_cycles - n_cycles // 4  # cycles with a true pose
    assert counts[mcap_log.CAN_RX] == n_rx
    assert counts[mcap_log.CAN_TX] == n_cycles
    assert counts[mcap_log.LOG] == 1
    assert log.counts == counts

    for topic in (mcap_log.CYCLE, mcap_log.TF, mcap_log.CAN_TX):
        times = [m.log_time for m in messages[topic]]
        assert all(b >= a for a, b in zip(times, times[1:], strict=False)), topic
    # The caller's times: origin + the record's t, to the nanosecond.
    cycle_times = [m.log_time for m in messages[mcap_log.CYCLE]]
    assert cycle_times == [round((100.0 + round(i * 0.01, 6)) * 1e9) for i in range(n_cycles)]
    assert [m.log_time for m in messages[mcap_log.CAN_TX]] == [
        round((100.0 + i * 0.01) * 1e9) for i in range(n_cycles)
    ]

    for i in (0, 1, 399):
        rec = json.loads(messages[mcap_log.CYCLE][i].data)
        assert list(rec) == list(COLUMNS)
        assert rec["f_left"] == float(i) + 0.25
        assert rec["sat_left"] is bool(i % 2)
        assert rec["feasibility"] == "INTERSECTION"
        assert (rec["true_x"] is None) == (i % 4 == 0)  # NaN is null in JSON
        parent, child, x, y, yaw = tf_pose(messages[mcap_log.TF][i].data)
        assert (parent, child) == ("world", "base_link")
        assert x == pytest.approx(rec["x"]) and y == pytest.approx(rec["y"])
        assert yaw == pytest.approx(rec["heading"], abs=1e-12)
    tx = json.loads(messages[mcap_log.CAN_TX][7].data)
    assert tx["id"] == 0x0E and tx["dlc"] == 4 and bytes(tx["data"]) == struct.pack("<f", 7)


def test_can_rate_counts_frames_per_window_of_run_time(tmp_path) -> None:
    path = tmp_path / "rate.mcap"
    log = FoxgloveLog(path, flush_interval=10)
    frame = can.Message(arbitration_id=0x09, data=bytes(8))
    for i in range(400):  # 4 s: per 10 ms two frames received, one sent
        t = 1.0 + i * 0.01
        log.frame("rx", t, frame)
        log.frame("rx", t + 0.005, frame)
        log.frame("tx", t + 0.001, frame)
    log.close()
    _, messages = read_back(path)
    rates = [json.loads(m.data) for m in messages[mcap_log.CAN_RATE]]
    # 40 windows of 0.1 s; the last one is still open when the run ends.
    assert len(rates) == 39
    assert [r["rx"] for r in rates] == pytest.approx([200.0] * 39)
    assert [r["tx"] for r in rates] == pytest.approx([100.0] * 39)
    ends = [m.log_time for m in messages[mcap_log.CAN_RATE]]
    assert ends[0] == round(1.1e9) and ends[-1] == round(4.9e9)


def test_record_schema_follows_the_record_description() -> None:
    schema = record_schema()
    assert list(schema["properties"]) == list(COLUMNS)
    assert schema["required"] == ["t"]  # a field added later is optional in older files
    assert schema["additionalProperties"] is True
    assert schema["properties"]["feasibility"]["type"] == "string"
    assert schema["properties"]["sat_left"]["type"] == "boolean"
    assert "N" in schema["properties"]["f_left_lo"]["description"]
    extended = record_schema((*COLUMNS, "f_left_traction_lo"))
    assert extended["properties"]["f_left_traction_lo"]["type"] == ["number", "null"]


def test_a_record_of_the_wrong_width_is_an_error(tmp_path) -> None:
    log = FoxgloveLog(tmp_path / "x.mcap", flush_interval=10)
    log.put((0.0, 1.0))
    with pytest.raises(ValueError, match="2 fields, the schema has"):
        log.close()


def test_file_name_must_end_in_mcap(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"\.mcap"):
        FoxgloveLog(tmp_path / "run.log")


def test_live_only_queue_is_bounded_and_counts_what_it_dropped() -> None:
    log = FoxgloveLog(live_port=0, live_queue=50, flush_interval=10)
    try:
        assert log.port and log.port > 0
        for i in range(300):
            log.put(_record(i))
        assert len(log._queue) == 50
    finally:
        log.close()
    assert log.dropped == 250
    assert log.counts[mcap_log.CYCLE] == 50


def test_a_viewer_that_subscribes_late_still_gets_the_path(tmp_path) -> None:
    """... live, while the file holds the static scene once (the resend is the viewer's)."""
    from foxglove_client import FoxgloveClient

    path = tmp_path / "late.mcap"
    log = FoxgloveLog(path, live_port=0, flush_interval=0.005)
    client = None
    try:
        log.set_scene(0.0, Scene(path=((0.0, 0.0), (2.0, 1.0)), closed=False))
        log.put(_record(0))
        deadline = time.monotonic() + 5.0
        while log.counts.get(mcap_log.SCENE, 0) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)  # the path went out before anyone listened
        client = FoxgloveClient(log.port)
        client.wait_for_channels([mcap_log.SCENE])
        client.subscribe([mcap_log.SCENE])
        client.start()
        deadline = time.monotonic() + 5.0
        i = 1
        while time.monotonic() < deadline and not any(
            b"path" in d for _, d in client.received(mcap_log.SCENE)
        ):
            log.put(_record(i))
            i += 1
            time.sleep(0.02)
        scenes = [d for _, d in client.received(mcap_log.SCENE)]
        assert any(b"path" in d and b"footprint" in d for d in scenes)
    finally:
        if client is not None:
            client.close()
        log.close()
    assert log.channels.resent >= 1  # the viewer's copy went out
    _, messages = read_back(path)
    in_file = [m.data for m in messages[mcap_log.SCENE]]
    assert sum(b"footprint" in d for d in in_file) == 1
    assert len(in_file) == log.counts[mcap_log.SCENE] == i + 1  # the static scene + a target each
    assert log.live_sent >= len(scenes)


def _encoder(node: int) -> can.Message:
    return can.Message(arbitration_id=node << 5 | 0x09, data=bytes(8), is_extended_id=False)


@pytest.mark.parametrize("before_finish", [(), (0,), (0, 1)])
def test_run_clock_tail_keeps_each_nodes_period_whichever_answers_came_before_finish(
    before_finish,
) -> None:
    """The answers to the last cycle may come before or after finish(), one node's on
    each side: every node's encoder estimates still step one period, never repeat."""
    period = 0.01
    clock = mcap_log.RunClock("sim", period)
    clock.start()
    stamps: dict[int, list[float]] = {0: [], 1: []}

    def receive(node: int) -> None:
        clock.on_rx(_encoder(node))
        stamps[node].append(clock.rx_time())

    for k in range(3):  # cycles at t = 0, 0.01, 0.02: their answers t + period
        clock.tx_time()
        clock.cycle(k * period)
        if k < 2:
            receive(0)
            receive(1)
    for node in before_finish:
        receive(node)
    clock.finish()
    for node in (0, 1):
        if node not in before_finish:
            receive(node)
    for _ in range(3):  # the shutdown's cycles: the plant's 10 ms grid
        receive(0)
        receive(1)
    for node in (0, 1):
        assert stamps[node] == pytest.approx([period * (i + 1) for i in range(6)]), node
