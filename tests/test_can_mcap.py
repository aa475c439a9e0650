"""`diffbot-can record x.mcap` and `--log x.mcap` for dump, busload and scan.

The MCAP file must hold what python-can's own logs hold: the same frames, at the same
times, so that every tool reads the same figures from either (the busload case is the
hand-computed one of test_can_tools: ten DLC-0 frames 0.1 s apart at 1000 bit/s).
"""

from __future__ import annotations

import re

import can
import pytest
from test_can_peer import fresh_channel, plant, scripted_drives  # noqa: F401  (fixture)
from test_can_tools import assert_ten_heartbeats_busload
from test_mcap_log import read_back

from diffbot_hw import mcap_log
from diffbot_hw.mcap_log import FoxgloveLog, read_frames
from diffbot_hw.protocol.j1939_imu import ImuCodec
from tools.can_cli import main


def write_mcap(path, frames: list[tuple[float, can.Message]]) -> str:
    log = FoxgloveLog(path, flush_interval=10)
    for t, frame in frames:
        log.frame("rx", t, frame)
    log.close()
    return str(path)


def test_record_to_mcap_from_the_plant_reads_back(plant, tmp_path, capsys):  # noqa: F811
    channel, _ = plant
    path = tmp_path / "rec.mcap"
    argv = ["record", "-i", "virtual", "-c", channel, "--duration", "0.3", str(path)]
    assert main(argv) == 0
    m = re.search(r"recorded (\d+) frames", capsys.readouterr().out)
    channels, messages = read_back(path)
    assert channels[mcap_log.CAN_RX] == ("json", "diffbot.CanFrame", "jsonschema")
    assert int(m.group(1)) == len(messages[mcap_log.CAN_RX]) > 20
    frames = list(read_frames(path))
    assert len(frames) == len(messages[mcap_log.CAN_RX])
    drive_ids = {f.arbitration_id for f in frames if not f.is_extended_id}
    imu_ids = {f.arbitration_id for f in frames if f.is_extended_id}
    assert {0x009, 0x029} <= drive_ids <= {0x001, 0x009, 0x021, 0x029}
    # The plant's J1939 IMU (ARI and ACCS from source address 0x80) is on the bus too.
    assert imu_ids == {ImuCodec().rate_id, ImuCodec().accel_id}
    times = [f.timestamp for f in frames]
    assert times == sorted(times) and times[-1] - times[0] == pytest.approx(0.3, abs=0.1)
    assert main(["dump", "--log", str(path), "--message", "heartbeat"]) == 0
    assert "Axis_State=" in capsys.readouterr().out
    assert main(["scan", "--log", str(path)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^\s+0\s+IDLE", out, re.M) and re.search(r"^\s+1\s+IDLE", out, re.M)


def test_busload_of_an_mcap_log_matches_the_hand_computed_figures(tmp_path, capsys):
    frames = [
        (1.0 + 0.1 * i, can.Message(arbitration_id=0x001, is_extended_id=False, dlc=0))
        for i in range(10)
    ]
    assert_ten_heartbeats_busload(write_mcap(tmp_path / "l.mcap", frames), capsys)


def test_frames_round_trip_with_their_flags(tmp_path):
    sent = [
        can.Message(arbitration_id=0x18F02A80, is_extended_id=True, data=bytes(range(8))),
        can.Message(arbitration_id=0x029, is_extended_id=False, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x20000004, is_error_frame=True, data=bytes(8)),
    ]
    log = write_mcap(tmp_path / "f.mcap", [(2.0 + i, f) for i, f in enumerate(sent)])
    back = list(read_frames(log))
    assert len(back) == 3
    for a, b in zip(sent, back, strict=True):
        assert a.equals(b, timestamp_delta=None, check_channel=False, check_direction=False)
    assert [f.timestamp for f in back] == [2.0, 3.0, 4.0]


def test_not_an_mcap_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not mcap")
    assert main(["dump", "--log", str(bad)]) != 0
    err = capsys.readouterr().err
    assert "bad.mcap" in err and "Traceback" not in err
