"""diffbot-can scan, dump, busload, record, replay and latency through the entry point.

Live tests run against sim's plant (PyBullet robot with emulated ODrive drives, nodes 0
and 1) on a python-can virtual channel in this process; log tests use hand-written
candump logs whose expected figures are worked out in the docstrings.
"""

from __future__ import annotations

import re
import struct
import threading
import time

import can
import pytest
from test_can_peer import fresh_channel, plant, scripted_drives  # noqa: F401  (fixture)

from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, Heartbeat, SetInputTorque
from diffbot_hw.protocol.j1939_imu import PGN_ACCS, PGN_ARI, ImuCodec, ImuFrameKind
from tools.can_cli import build_parser, main

SUBCOMMANDS = ["dump", "monitor", "busload", "scan", "send", "record", "replay", "latency"]


def bus_args(channel: str) -> list[str]:
    return ["-i", "virtual", "-c", channel]


def write_log(path, lines: list[str]) -> str:
    path.write_text("".join(line + "\n" for line in lines))
    return str(path)


def f32hex(*values: float) -> str:
    return struct.pack(f"<{len(values)}f", *values).hex().upper()


# ---- help and errors --------------------------------------------------------------------


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_command_has_help_with_examples(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"] if command != "send" else ["send", "torque", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out
    assert f"diffbot-can {command}" in out


def test_top_level_help_lists_every_command():
    text = build_parser().format_help()
    for command in SUBCOMMANDS:
        assert command in text


SOCKETCAN = ["-i", "socketcan", "-c", "can0"]


@pytest.mark.parametrize(
    "argv",
    [
        ["scan", *SOCKETCAN],
        ["dump", *SOCKETCAN, "--duration", "0.1"],
        ["monitor", *SOCKETCAN, "--once"],
        ["busload", *SOCKETCAN],
        ["latency", *SOCKETCAN],
        ["record", *SOCKETCAN, "x.log"],
        ["replay", *SOCKETCAN, "x.log"],
        ["send", "get", *SOCKETCAN, "--node", "0", "error"],
        [
            "send",
            "torque",
            *SOCKETCAN,
            "--node",
            "0",
            "--torque",
            "0.1",
            "--duration",
            "1",
            "--yes",
        ],
    ],
)
def test_unopenable_bus_gives_one_line_and_status_1(argv, capsys, tmp_path, monkeypatch):
    """No SocketCAN in this kernel: socketcan can0 cannot be opened."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x.log").write_text("(1.0) can0 001#0000000001000000\n")
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "cannot open" in err and "socketcan" in err


@pytest.mark.parametrize("value", ["0", "-500000"])
def test_busload_refuses_a_bitrate_that_is_not_positive(value, capsys, tmp_path):
    """-b 0 used to mean the 1 Mbit/s default, silently."""
    log = write_log(tmp_path / "x.log", ["(1.0) can0 001#0000000001000000"])
    with pytest.raises(SystemExit) as exc:
        main(["busload", "--log", log, "-b", value])
    assert exc.value.code == 2
    assert "must be a positive bitrate" in capsys.readouterr().err


def test_busload_refuses_a_zero_bitrate_from_the_environment(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("DIFFBOT_CAN_BITRATE", "0")
    log = write_log(tmp_path / "x.log", ["(1.0) can0 001#0000000001000000"])
    assert main(["busload", "--log", log, "-i", "virtual", "-c", "x"]) == 2
    assert "DIFFBOT_CAN_BITRATE must be a positive bitrate" in capsys.readouterr().err


def test_remote_channel_must_be_a_url(capsys):
    assert main(["scan", "-i", "remote", "-c", "can0"]) == 1
    assert "ws://" in capsys.readouterr().err


# ---- scan ---------------------------------------------------------------------------------


def test_scan_lists_the_plant_drives(plant, capsys):  # noqa: F811
    channel, _ = plant
    assert main(["scan", *bus_args(channel)]) == 0
    out = capsys.readouterr().out
    drives, imus = out.split(" drive(s) ")
    rows = {int(m.group(1)): m.group(2) for m in re.finditer(r"^\s+(\d+)\s+(\S+)", drives, re.M)}
    assert rows == {0: "IDLE", 1: "IDLE"}
    assert "2 drive(s)" in out
    # The plant's IMU at source address 128: both messages at some rate, gravity on z.
    imu = re.search(r"^\s+128\s+(\d+)\s+(\d+)\s+\S+\s+(\S+)$", imus, re.M)
    assert imu and int(imu.group(1)) > 0 and int(imu.group(2)) > 0
    assert float(imu.group(3).split("/")[2]) == pytest.approx(9.81, abs=0.2)
    assert "1 IMU(s)" in imus


def test_scan_reports_errors_by_name(plant, capsys):  # noqa: F811
    channel, _ = plant
    codec = CanSimpleCodec()
    from diffbot_hw.protocol.codec import ClearErrors, Estop

    with can.Bus(interface="virtual", channel=channel) as bus:
        bus.send(codec.encode(1, Estop()))
        time.sleep(0.05)
        try:
            assert main(["scan", *bus_args(channel)]) == 0
        finally:
            bus.send(codec.encode(1, ClearErrors()))
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if re.match(r"\s+1\s", ln))
    assert "ESTOP_REQUESTED" in line
    assert "ESTOP_REQUESTED / ESTOP_REQUESTED" in line  # from the Get_Error answer


def test_scan_with_no_drive_fails(capsys):
    assert main(["scan", *bus_args(fresh_channel()), "--timeout", "0.2"]) == 1
    err = capsys.readouterr().err
    assert "no drive answered" in err and err.count("\n") == 1


def test_scan_probe_finds_drives_with_slow_heartbeats(capsys):
    """Scripted drives with a 30 s heartbeat: after their first one, only a heartbeat RTR
    to every node id finds them."""
    channel = fresh_channel()
    with scripted_drives(channel, nodes=(4, 9), heartbeat_period=30.0):
        time.sleep(0.2)
        assert main(["scan", *bus_args(channel), "--timeout", "0.3"]) == 1
        capsys.readouterr()
        assert main(["scan", *bus_args(channel), "--timeout", "0.3", "--probe"]) == 0
    out = capsys.readouterr().out
    assert re.findall(r"^\s+(\d+)\s+IDLE", out, re.M) == ["4", "9"]


def test_scan_of_a_log(tmp_path, capsys):
    hb = "0000000208010100"  # axis_error 0x02000000 ESTOP_REQUESTED, state 8, result 1
    log = write_log(
        tmp_path / "hb.log",
        [f"(1.000000) can0 061#{hb}", f"(1.100000) can0 061#{hb}"],
    )
    assert main(["scan", "--log", log]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^\s+3\s+CLOSED_LOOP_CONTROL\s+ESTOP_REQUESTED\s+BUSY\s+100\b", out, re.M)


# ---- dump -----------------------------------------------------------------------------------


def test_dump_decodes_a_hand_written_log(tmp_path, capsys):
    """0x009 = node 0 << 5 | 0x09 encoder estimates; 00 00 80 3F is 1.0f, 00 00 00 C0 -2.0f.
    0x021 = node 1 heartbeat: errors 0, state 8, procedure 0, trajectory done 1."""
    log = write_log(
        tmp_path / "a.log",
        [
            "(10.000000) can0 009#0000803F000000C0",
            "(10.002500) can0 021#0000000008000100",
            "(10.003000) can0 03C#R8",
            "(10.004000) can0 02E#00002040",
            "(10.005000) can0 009#0000803F",
        ],
    )
    assert main(["dump", "--log", log]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 5
    assert re.fullmatch(
        r"\s+0\.000000\s+0x009\s+node 0\s+Get_Encoder_Estimates\s+"
        r"Pos_Estimate=1 rev\s+Vel_Estimate=-2 rev/s",
        lines[0],
    )
    assert "0.002500" in lines[1] and "node 1" in lines[1]
    assert "Axis_Error=none" in lines[1] and "Axis_State=CLOSED_LOOP_CONTROL" in lines[1]
    assert "Get_Torques" in lines[2] and "RTR request" in lines[2] and "node 1" in lines[2]
    assert "Set_Input_Torque" in lines[3] and "Input_Torque=2.5 Nm" in lines[3]
    assert "BAD DLC" in lines[4]


def test_dump_filters_by_node_and_message(tmp_path, capsys):
    log = write_log(
        tmp_path / "b.log",
        [
            "(1.0) can0 009#0000803F000000C0",
            "(1.1) can0 001#0000000001000000",
            "(1.2) can0 029#0000803F000000C0",
            "(1.3) can0 021#0000000001000000",
        ],
    )
    assert main(["dump", "--log", log, "--node", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and all("node 1" in ln for ln in lines)
    assert main(["dump", "--log", log, "--message", "heartbeat"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and all("Heartbeat" in ln for ln in lines)
    assert main(["dump", "--log", log, "-n", "0", "-m", "Axis0_Get_Encoder_Estimates"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and "0x009" in lines[0]
    assert main(["dump", "--log", log, "-m", "nonsense"]) == 2


def test_dump_live_from_the_plant_shows_error_frames_and_raw_round_trips(
    plant,  # noqa: F811
    tmp_path,
    capsys,
):
    channel, _ = plant
    done = threading.Event()

    def inject():
        # Repeated until the dump ends: it opens its bus only after loading the DBC.
        with can.Bus(interface="virtual", channel=channel) as bus:
            while not done.wait(0.05):
                bus.send(can.Message(is_error_frame=True, arbitration_id=0x020, dlc=8))

    t = threading.Thread(target=inject)
    t.start()
    try:
        assert main(["dump", *bus_args(channel), "--duration", "0.5"]) == 0
    finally:
        done.set()
        t.join()
    out = capsys.readouterr().out.splitlines()
    assert any("ERROR FRAME" in ln and "NO_ACK" in ln for ln in out)
    ari = [ln for ln in out if re.search(r"0x0CF02A80  imu 128 ARI ", ln)]
    accs = [ln for ln in out if re.search(r"0x0CF02D80  imu 128 ACCS ", ln)]
    assert ari and all("Rate_Z=" in ln and "deg/s" in ln for ln in ari)
    assert accs and all(re.search(r"Accel_Z=9\.\d+ m/s\^2", ln) for ln in accs)
    enc = [ln for ln in out if "Get_Encoder_Estimates" in ln]
    assert {re.search(r"node (\d)", ln).group(1) for ln in enc} == {"0", "1"}
    assert all("Pos_Estimate=" in ln and "rev/s" in ln for ln in enc)

    assert main(["dump", *bus_args(channel), "--duration", "0.3", "--raw"]) == 0
    raw = capsys.readouterr().out
    path = tmp_path / "raw.log"
    path.write_text(raw)
    frames = list(can.LogReader(str(path)))
    assert len(frames) == len(raw.splitlines()) > 20
    codec = CanSimpleCodec()
    imu = ImuCodec()
    decoded = [codec.decode(f) for f in frames if not f.is_extended_id]
    assert {d.cmd for d in decoded} >= {Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES}
    assert all(d.kind.value == "ok" for d in decoded)
    # The plant's IMU: Angular Rate and Acceleration Sensor frames from source address 0x80.
    imu_frames = [imu.decode(f) for f in frames if f.is_extended_id]
    assert imu_frames and all(d.kind is ImuFrameKind.OK for d in imu_frames)
    assert {d.pgn for d in imu_frames} == {PGN_ARI, PGN_ACCS}


def test_dump_shows_controller_error_counters(tmp_path, capsys):
    """SocketCAN error frame: class CONTROLLER|COUNTERS (0x204), data[1] 0x10 (RX passive),
    TX error counter 0x60 = 96 and RX error counter 0x81 = 129 in data[6], data[7]."""
    log = write_log(tmp_path / "e.log", ["(2.0) can0 20000284#0010000000006081"])
    assert main(["dump", "--log", log]) == 0
    line = capsys.readouterr().out.strip()
    assert "ERROR FRAME  CONTROLLER,BUS_ERROR,COUNTERS  tec=96 rec=129" in line


def test_dump_count_and_absolute_time(tmp_path, capsys):
    log = write_log(
        tmp_path / "c.log", [f"(5.{i}00000) can0 001#0000000001000000" for i in range(5)]
    )
    assert main(["dump", "--log", log, "--count", "2", "--absolute"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and lines[1].split()[0] == "5.100000"


# ---- busload ----------------------------------------------------------------------------------


def test_busload_of_a_hand_written_log(tmp_path, capsys):
    """Ten frames id 0x001 DLC 0, 0.1 s apart (0.9 s span), at 1000 bit/s.

    That frame is 50 bits on the wire exactly and 55 in the worst case (see
    test_can_bits.py), so load = 10 * 50 / (1000 * 0.9) = 55.56 % and the worst case
    10 * 55 / 900 = 61.11 %. Its message is node 0's Heartbeat, cut to DLC 0.
    """
    log = write_log(tmp_path / "l.log", [f"(0.{i}00000) can0 001#" for i in range(10)])
    assert_ten_heartbeats_busload(log, capsys)


def assert_ten_heartbeats_busload(log: str, capsys) -> None:
    """busload of the log of test_busload_of_a_hand_written_log, in any log format."""
    assert main(["busload", "--log", log, "--bitrate", "1000"]) == 0
    out = capsys.readouterr().out
    row = next(ln for ln in out.splitlines() if ln.strip().startswith("0x001"))
    fields = row.split()
    assert fields[:3] == ["0x001", "0", "Heartbeat"]
    assert int(fields[3]) == 10
    assert float(fields[5]) == 50.0 and float(fields[6]) == 55.0
    assert float(fields[7]) == pytest.approx(55.56, abs=0.01)
    assert float(fields[8]) == pytest.approx(61.11, abs=0.01)
    assert "over 0.900 s" in out


def test_busload_live_on_the_plant(plant, capsys):  # noqa: F811
    """Every frame on the plant's bus has 8 data bytes. A drive's (11-bit id): 111 bits
    unstuffed, at most 135 with stuffing (98 stuffable bits, one stuff bit per 4 after the
    first); the IMU's (29-bit id, 20 more header bits: SRR, IDE, 18 id bits): 131 and 160
    (118 stuffable). The load lies between those sums over the span at 1 Mbit/s."""
    channel, _ = plant
    assert main(["busload", *bus_args(channel), "--duration", "0.6", "-b", "1000000"]) == 0
    out = capsys.readouterr().out
    span = float(re.search(r"bus load over (\S+) s", out).group(1))
    rows = [
        ln.split() for ln in out.splitlines() if re.match(r"\s*(0x[0-9A-F]{3}|[0-9A-F]{8})\s", ln)
    ]
    std = sum(int(r[3]) for r in rows if r[0].startswith("0x"))
    ext = sum(int(r[3]) for r in rows if not r[0].startswith("0x"))
    names = {(r[0], r[1], r[2]) for r in rows if not r[0].startswith("0x")}
    assert names == {("0CF02A80", "128", "ARI"), ("0CF02D80", "128", "ACCS")}
    total = next(ln for ln in out.splitlines() if ln.strip().startswith("total"))
    fields = total.split()
    frames, load, worst = int(fields[1]), float(fields[-2]), float(fields[-1])
    assert frames == std + ext and std > 30 and ext > 30
    assert (std * 111 + ext * 131) / (1e6 * span) * 100 - 0.01 <= load <= worst
    assert worst == pytest.approx((std * 135 + ext * 160) / (1e6 * span) * 100, abs=0.01)


# ---- record / replay --------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_record_from_the_plant_reads_back(plant, tmp_path, capsys, suffix):  # noqa: F811
    channel, _ = plant
    path = tmp_path / f"rec{suffix}"
    assert main(["record", *bus_args(channel), "--duration", "0.3", str(path)]) == 0
    m = re.search(r"recorded (\d+) frames", capsys.readouterr().out)
    frames = list(can.LogReader(str(path)))
    assert int(m.group(1)) == len(frames) > 20
    ids = {f.arbitration_id for f in frames}
    imu = {0x0CF02A80, 0x0CF02D80}  # the plant's J1939 IMU
    assert ids <= {0x001, 0x009, 0x021, 0x029} | imu and {0x009, 0x029} | imu <= ids
    assert all(f.is_extended_id == (f.arbitration_id in imu) for f in frames)
    assert main(["dump", "--log", str(path), "--message", "heartbeat"]) == 0
    assert "Axis_State=" in capsys.readouterr().out


def _replayed(log, *options: str) -> list[can.Message]:
    """``diffbot-can replay`` of ``log`` onto a fresh virtual channel (it must exit 0): the
    frames a second node received, in order."""
    channel = fresh_channel()
    got: list[can.Message] = []
    done = threading.Event()
    with can.Bus(interface="virtual", channel=channel) as bus:

        def listen() -> None:
            # Until the replay has returned and the queue is drained.
            while (f := bus.recv(0.02)) is not None or not done.is_set():
                if f is not None:
                    got.append(f)

        t = threading.Thread(target=listen)
        t.start()
        try:
            assert main(["replay", *bus_args(channel), str(log), *options]) == 0
        finally:
            done.set()
            t.join()
    return got


def test_replay_keeps_timing_and_skips_host_commands(tmp_path, capsys):
    """Heartbeats at 0, 0.1, 0.25 s and a torque command between: only the heartbeats go
    out (a replay must not command motors), never earlier than their recorded offsets."""
    codec = CanSimpleCodec()
    hb = codec.encode(0, Heartbeat(0, 1, 0, True)).data.hex().upper()
    torque = codec.encode(0, SetInputTorque(1.0)).data.hex().upper()
    log = write_log(
        tmp_path / "r.log",
        [
            f"(100.000000) can0 001#{hb}",
            f"(100.050000) can0 00E#{torque}",
            f"(100.100000) can0 001#{hb}",
            f"(100.250000) can0 001#{hb}",
        ],
    )
    got = _replayed(log)
    assert "replayed 3 frames" in capsys.readouterr().out
    assert [f.arbitration_id for f in got] == [0x001, 0x001, 0x001]
    # The virtual bus stamps each frame when it is sent. Sleeping can only make a replay
    # late, never early (1 ms for clock granularity); load may make it later still.
    sent = [f.timestamp for f in got]
    assert sent[1] - sent[0] >= 0.100 - 0.001
    assert sent[2] - sent[0] >= 0.250 - 0.001


def test_replay_with_commands_idles_the_commanded_node(tmp_path, capsys):
    codec = CanSimpleCodec()
    torque = codec.encode(2, SetInputTorque(1.0)).data.hex().upper()
    log = write_log(tmp_path / "w.log", [f"(1.0) can0 04E#{torque}", "(1.01) can0 047#08000000"])
    decoded = [codec.decode(f) for f in _replayed(log, "--with-commands")]
    msgs = [type(d.msg).__name__ for d in decoded]
    assert msgs == ["SetInputTorque", "SetAxisState", "SetInputTorque", "SetAxisState"]
    assert decoded[2].msg.torque == 0.0 and decoded[3].msg.requested_state == 1
    assert "idled node(s) [2]" in capsys.readouterr().out


# ---- latency ------------------------------------------------------------------------------------


@pytest.mark.parametrize("shuffled", [False, True])
def test_latency_of_a_hand_written_log(tmp_path, capsys, shuffled):
    """Encoder frames of node 0 every 10 ms, each answered 2 ms later by a torque command:
    feedback -> command 2 ms, command -> feedback 8 ms, encoder period 10 ms. One RTR for
    Get_Torques answered 0.5 ms later."""
    enc = f32hex(0.0, 0.0)
    tq = f32hex(0.1)
    lines = []
    for k in range(20):
        t = 1.0 + 0.01 * k
        lines.append(f"({t:.6f}) can0 009#{enc}")
        lines.append(f"({t + 0.002:.6f}) can0 00E#{tq}")
    lines.append("(1.300000) can0 01C#R8")
    lines.append(f"(1.300500) can0 01C#{f32hex(0.1, 0.1)}")
    if shuffled:
        # As a daemon's log may be: what it sent written before what it had received.
        for k in range(0, 40, 2):
            lines[k], lines[k + 1] = lines[k + 1], lines[k]
    log = write_log(tmp_path / "lat.log", lines)
    assert main(["latency", "--log", log]) == 0
    out = capsys.readouterr().out
    rows = {}
    for ln in out.splitlines()[1:]:
        m = re.match(r"\s*0\s+(.+?)\s{2,}(\d+)\s+(\S+)\s+(\S+)\s+(\S+)", ln)
        rows[m.group(1)] = (int(m.group(2)), *map(float, m.groups()[2:]))
    assert rows["encoder period"][0] == 19
    assert rows["encoder period"][1:] == pytest.approx((10.0, 10.0, 10.0), abs=1e-3)
    assert rows["feedback -> command"][0] == 20
    assert rows["feedback -> command"][1] == pytest.approx(2.0, abs=1e-3)
    assert rows["command -> feedback"][0] == 19
    assert rows["command -> feedback"][1] == pytest.approx(8.0, abs=1e-3)
    assert rows["request -> answer"] == pytest.approx((1, 0.5, 0.5, 0.5), abs=1e-3)


def test_latency_live_on_the_plant(plant, capsys):  # noqa: F811
    channel, _ = plant
    assert main(["latency", *bus_args(channel), "--duration", "0.6", "--probe", "20"]) == 0
    out = capsys.readouterr().out
    for node in (0, 1):
        for label in ("encoder period", "heartbeat period", "request -> answer"):
            assert re.search(rf"^\s+{node}\s+{re.escape(label)}\s+\d+", out, re.M), (node, label)


def test_latency_without_drives_fails(capsys):
    assert main(["latency", *bus_args(fresh_channel()), "--duration", "0.2"]) == 1
    assert "no drive feedback" in capsys.readouterr().err


def test_busload_live_windows(plant, capsys):  # noqa: F811
    channel, _ = plant
    status = main(["busload", *bus_args(channel), "--duration", "0.8", "--window", "0.3"])
    assert status == 0
    reports = capsys.readouterr().out.split("bus load over ")
    # two full windows, then the total over the whole run
    assert len(reports) == 4
    assert float(reports[-1].split()[0]) >= 0.8
    for report in reports[1:]:
        assert re.search(r"Get_Encoder_Estimates", report)


def test_dump_shows_foreign_and_corrupt_frames(tmp_path, capsys):
    """An extended-id frame, a non-finite float (00 00 C0 7F is a float32 NaN) and an
    unknown command 0x1E are printed, never dropped."""
    log = write_log(
        tmp_path / "x.log",
        [
            "(1.0) can0 18FF0001#0102",
            "(1.1) can0 009#0000C07F00000000",
            "(1.2) can0 01E#00",
        ],
    )
    assert main(["dump", "--log", log]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "0x18FF0001" in lines[0] and "extended id" in lines[0]
    assert "Pos_Estimate=nan rev" in lines[1] and "NON-FINITE" in lines[1]
    assert "unknown command" in lines[2] and "cmd_0x1e" in lines[2]


def test_record_refuses_an_unknown_format(plant, tmp_path, capsys):  # noqa: F811
    channel, _ = plant
    assert main(["record", *bus_args(channel), "--duration", "0.1", str(tmp_path / "x.pcap")]) == 2
    err = capsys.readouterr().err
    assert "'file'" in err and "unknown CAN log format '.pcap'" in err and ".blf" in err
    assert not (tmp_path / "x.pcap").exists()


def test_record_keeps_the_log_when_the_bus_goes_away(tmp_path, capsys, monkeypatch):
    """A remote server that closes mid-recording (the plant's run ended): the frames so far
    are written and closed, one error line, exit 1, no traceback."""
    from tools.candiag import record

    codec = CanSimpleCodec()

    def dying(_bus, _duration):
        for _ in range(3):
            yield codec.encode(0, Heartbeat(0, 1, 0, True))
        raise OSError("socket closed after 3 frames")

    monkeypatch.setattr(record, "iter_live", dying)
    path = tmp_path / "cut.log"
    assert main(["record", "-i", "virtual", "-c", fresh_channel(), str(path)]) == 1
    out, err = capsys.readouterr()
    assert "recorded 3 frames" in out
    assert err.count("\n") == 1 and "socket closed after 3 frames" in err
    assert len(list(can.LogReader(str(path)))) == 3


@pytest.mark.parametrize("suffix", [".csv", ".trc", ".db", ".txt", ".log.gz"])
def test_record_writes_every_python_can_format(plant, tmp_path, capsys, suffix):  # noqa: F811
    channel, _ = plant
    path = tmp_path / f"rec{suffix}"
    assert main(["record", *bus_args(channel), "--count", "10", str(path)]) == 0
    assert "recorded 10 frames" in capsys.readouterr().out
    if suffix != ".txt":  # python-can has no reader for its printer format
        assert len(list(can.LogReader(str(path)))) == 10
    else:
        assert len(path.read_text().splitlines()) == 10


def test_record_on_the_feedback_time_base_names_the_channel(plant, tmp_path, capsys):  # noqa: F811
    """--time-base feedback: 10 ms per encoder frame of the first node heard, whatever the
    wall clock does; the candump log says the real channel, not vcan0; stamps never go
    back."""
    channel, _ = plant
    path = tmp_path / "rec.log"
    args = ["record", *bus_args(channel), "--duration", "0.4", "--time-base", "feedback"]
    assert main([*args, str(path)]) == 0
    text = path.read_text()
    assert f" {channel} " in text and "vcan0" not in text
    frames = list(can.LogReader(str(path)))
    stamps = [f.timestamp for f in frames]
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
    node0 = [f.timestamp for f in frames if f.arbitration_id == 0x009]
    node1 = [f.timestamp for f in frames if f.arbitration_id == 0x029]
    assert len(node0) > 10
    first_node = node0 if frames[0].arbitration_id != 0x029 else node1
    steps = [round(b - a, 6) for a, b in zip(first_node, first_node[1:], strict=False)]
    assert set(steps) == {0.01}


def test_missing_log_is_one_line(capsys, tmp_path):
    assert main(["dump", "--log", str(tmp_path / "none.log")]) == 1
    assert "log file not found" in capsys.readouterr().err


def test_raw_lines_read_back_with_python_can(tmp_path):
    """candump -L text of an error frame (class NO_ACK), an RTR with DLC 8 and a data
    frame reads back to the same frames (python-can's LogReader, error frames rebuilt
    from their candump line)."""
    from tools.candiag.format import raw_line
    from tools.candiag.source import iter_log

    frames = [
        can.Message(timestamp=1.5, is_error_frame=True, arbitration_id=0x020, dlc=8),
        can.Message(timestamp=1.6, arbitration_id=0x01C, is_extended_id=False,
                    is_remote_frame=True, dlc=8),
        can.Message(timestamp=1.7, arbitration_id=0x009, is_extended_id=False,
                    data=bytes.fromhex("0000803F000000C0")),
    ]  # fmt: skip
    lines = [raw_line(f, "can0") for f in frames]
    assert lines[1] == "(1.600000) can0 01C#R8"
    assert lines[2] == "(1.700000) can0 009#0000803F000000C0"
    assert lines[0] == "(1.500000) can0 20000020#"
    back = list(iter_log(write_log(tmp_path / "raw.log", lines)))
    assert back[0].is_error_frame and back[0].arbitration_id == 0x020
    assert back[1].is_remote_frame and back[1].dlc == 8 and back[1].arbitration_id == 0x01C
    assert bytes(back[2].data) == bytes(frames[2].data) and back[2].timestamp == 1.7


def test_message_names_by_unique_part(tmp_path, capsys):
    log = write_log(
        tmp_path / "n.log", ["(1.0) can0 009#0000803F000000C0", "(1.1) can0 00E#00002040"]
    )
    assert main(["dump", "--log", log, "-m", "encoder"]) == 0
    assert "Get_Encoder_Estimates" in capsys.readouterr().out
    assert main(["dump", "--log", log, "-m", "input_torque"]) == 0
    assert "Set_Input_Torque" in capsys.readouterr().out
    assert main(["dump", "--log", log, "-m", "torque"]) == 2
    assert "ambiguous: Set_Input_Torque, Get_Torques" in capsys.readouterr().err
    # A whole name without its Set_/Get_ prefix is exact, though another name contains it.
    limits = write_log(tmp_path / "l.log", [f"(1.0) can0 00F#{f32hex(10.0, 20.0)}"])
    assert main(["dump", "--log", limits, "-m", "limits"]) == 0
    assert "Set_Limits" in capsys.readouterr().out
    assert main(["dump", "--log", limits, "-m", "vel"]) == 2
    assert "ambiguous" in capsys.readouterr().err


@pytest.mark.socketcan
def test_scan_and_dump_on_vcan0(capsys):
    """The plant's drives on SocketCAN vcan0 (skipped where the kernel has none)."""
    try:
        bus = can.Bus(interface="socketcan", channel="vcan0")
    except Exception as exc:  # noqa: BLE001 - any failure means no vcan0 here
        pytest.skip(f"no SocketCAN vcan0: {exc}")
    from sim.plant import Plant
    from sim.scenario import SimConfig

    plant_obj = Plant(SimConfig(mode="realtime"), bus)
    plant_obj.start()
    try:
        assert main(["scan", "-i", "socketcan", "-c", "vcan0"]) == 0
        assert "2 drive(s) on socketcan:vcan0" in capsys.readouterr().out
        assert main(["dump", "-i", "socketcan", "-c", "vcan0", "--count", "10"]) == 0
        assert len(capsys.readouterr().out.splitlines()) == 10
    finally:
        plant_obj.stop()
        plant_obj.close()
        bus.shutdown()
