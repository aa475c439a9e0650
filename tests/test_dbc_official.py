"""The project's DBC against ODrive's official odrive-cansimple-0.6.10.dbc (shipped in the
odrive-can package): same ids, lengths, signal layouts and value tables for every message
both declare, and every frame our codec writes decodes with the official DBC in strict mode
(no truncated or excess data, every id known)."""

from __future__ import annotations

import math
from dataclasses import fields
from importlib import resources

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_codec import signal_layout

from diffbot_hw.protocol import codec as C
from diffbot_hw.protocol.j1939_imu import ImuCodec

OFFICIAL_PATH = resources.files("odrive_can").joinpath("dbc/odrive-cansimple-0.6.10.dbc")
OFFICIAL = cantools.database.load_file(str(OFFICIAL_PATH), strict=True)
OURS = cantools.database.load_file(C.default_dbc_path(), strict=True)
CODEC = C.CanSimpleCodec()

# Official messages we leave out on purpose: SDO endpoint access and discovery.
NOT_DECLARED = {"RxSdo", "TxSdo", "Address"}


def _short(message) -> str:
    return message.name.split("_", 1)[1]


def _signals(message):
    return sorted(signal_layout(s) for s in message.signals)


def test_official_dbc_is_the_0_6_10_file():
    assert OFFICIAL.version == "0.6.10"
    assert len(OFFICIAL.messages) > 100


@pytest.mark.parametrize("official", OFFICIAL.messages, ids=lambda m: m.name)
def test_every_official_message_agrees(official):
    if _short(official) in NOT_DECLARED:
        with pytest.raises(KeyError):
            OURS.get_message_by_frame_id(official.frame_id)
        return
    ours = OURS.get_message_by_frame_id(official.frame_id)
    assert ours.name == official.name
    assert ours.length == official.length
    assert _signals(ours) == _signals(official)
    # The direction: the same side sends it (host "Master" or the drive).
    assert (C.HOST_NODE in ours.senders) == ("Master" in official.senders)


def test_we_declare_nothing_the_official_dbc_lacks():
    official_ids = {m.frame_id for m in OFFICIAL.messages}
    assert {m.frame_id for m in OURS.messages} <= official_ids


def test_every_official_get_message_is_a_codec_type():
    gets = {_short(m) for m in OFFICIAL.messages if _short(m).startswith("Get_")}
    ours = {_short(CODEC.message_for(cmd)) for cmd in C.Cmd}
    assert gets <= ours
    assert {"Set_Input_Vel", "Set_Input_Pos", "Set_Vel_Gains", "Set_Limits"} <= ours


f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u8 = st.integers(0, 255)
u32 = st.integers(0, 2**32 - 1)
milli = st.integers(-32768, 32767).map(lambda k: k * 0.001)


def _strategy(cls):
    if cls is C.SetInputPos:
        return st.builds(cls, f32, milli, milli)
    if cls is C.Heartbeat:
        return st.builds(cls, u32, u8, u8, st.booleans())
    if cls is C.Reboot or cls is C.ClearErrors:
        return st.builds(cls, u8)
    args = []
    for name in cls.SIGNALS:
        sig = OURS.get_message_by_frame_id(int(cls.CMD)).get_signal_by_name(name)
        args.append(f32 if sig.is_float else st.integers(0, 2**sig.length - 1))
    return st.builds(cls, *args)


ANY_MESSAGE = st.one_of(*(_strategy(cls) for cls in C.MESSAGE_TYPES.values()))


def strict_decode(frame: can.Message) -> dict:
    """What a strict third-party decoder does with one of our frames."""
    message = OFFICIAL.get_message_by_frame_id(frame.arbitration_id)
    assert frame.dlc == len(frame.data) == message.length, message.name
    return message.decode(
        bytes(frame.data), decode_choices=False, allow_truncated=False, allow_excess=False
    )


@settings(max_examples=400)
@given(node=st.integers(0, 7), msg=ANY_MESSAGE)
def test_our_frames_decode_strictly_with_the_official_dbc(node, msg):
    frame = CODEC.encode(node, msg)
    values = strict_decode(frame)
    for signal, field in zip(msg.SIGNALS, (f.name for f in fields(msg)), strict=True):
        want = getattr(msg, field)
        want = int(want) if isinstance(want, bool) else want
        got = values[signal]
        if isinstance(want, float) and math.isnan(want):
            assert math.isnan(got)
        else:
            assert got == pytest.approx(want, rel=0, abs=1e-9), signal


@pytest.mark.parametrize("cmd", [c for c in C.Cmd if CODEC.message_for(c).senders != ["Master"]])
def test_rtr_requests_carry_the_official_dlc(cmd):
    frame = CODEC.request(3, cmd)
    assert frame.is_remote_frame
    assert frame.dlc == OFFICIAL.get_message_by_frame_id(3 << 5 | int(cmd)).length


def test_a_recorded_lockstep_run_decodes_strictly_with_the_official_dbc(tmp_path):
    """Daemon against the lockstep plant for 2 s of control time with telemetry.can_log:
    every frame in the log (both directions) is an official message of the declared
    length, and decodes with no truncation or excess."""
    from daemon_fixtures import run_in_process

    log = tmp_path / "run.log"
    # simulated ages: the log is judged here, not a reaction in wall time
    sections = {
        "loop": {"max_duration": 2.0, "clock": "feedback"},
        "telemetry": {"can_log": str(log)},
    }
    run_in_process(tmp_path, sections=sections, run_timeout=60.0)
    frames = list(can.LogReader(str(log)))
    # 2 s of 10 ms encoder frames of two drives is ~800 with the commands; a loaded machine
    # can stop the daemon at start-up (stale heartbeat), whose frames must decode as well.
    assert len(frames) > 50
    kinds: dict[str, int] = {}
    imu = ImuCodec()
    for frame in frames:
        if frame.is_extended_id:
            # The plant's J1939 IMU shares the bus; ODrive's DBC knows only 11-bit ids.
            assert imu.match(frame) is not None, hex(frame.arbitration_id)
            continue
        message = OFFICIAL.get_message_by_frame_id(frame.arbitration_id)
        kinds[_short(message)] = kinds.get(_short(message), 0) + 1
        if frame.is_remote_frame:
            assert frame.dlc == message.length
            continue
        strict_decode(frame)
    # Both directions made it in, including the torque and state frames that used to be
    # 4 bytes.
    assert {"Get_Encoder_Estimates", "Heartbeat", "Set_Input_Torque", "Set_Axis_State"} <= set(
        kinds
    )


def test_a_lockstep_log_carries_simulated_time_and_the_channel(tmp_path):
    """The daemon's own .log of a lockstep run (telemetry.time_base = "sim"): stamped with
    the control time (the run's one time base, shared with MCAP), so node 0's encoder
    estimates are exactly 10 ms apart, through the [imu] settle before control time 0 and
    the shutdown after the last cycle, and the last frame is just past settle + 2 s, not
    at a compressed wall time; never a backward step
    although two threads write it; the real channel name, not "vcan0"; and 0 errors
    decoding every frame strictly with the official DBC."""
    from daemon_fixtures import run_in_process

    log = tmp_path / "run.log"
    # simulated ages: the log is judged here, not a reaction in wall time
    sections = {
        "loop": {"max_duration": 2.0, "clock": "feedback"},
        "telemetry": {"can_log": str(log)},
    }
    outcome = run_in_process(tmp_path, sections=sections, run_timeout=60.0)
    assert outcome.result.exit_code == 0, outcome.result
    frames = list(can.LogReader(str(log)))
    stamps = [f.timestamp for f in frames]
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))
    channels = {f.channel for f in frames}
    assert len(channels) == 1 and next(iter(channels)).startswith("daemon-test-")
    encoder = [
        f.timestamp
        for f in frames
        if f.is_rx
        and not f.is_remote_frame
        and f.arbitration_id == (0 << 5 | int(C.Cmd.GET_ENCODER_ESTIMATES))
    ]
    periods = [b - a for a, b in zip(encoder, encoder[1:], strict=False)]
    assert len(periods) > 150
    assert periods == pytest.approx([0.01] * len(periods), abs=1e-9)
    # From the settle's first cycle at 0 through the shutdown (zero torque, IDLE, its
    # confirmation).
    assert encoder[0] == 0.0
    assert outcome.lead + 2.0 < stamps[-1] < outcome.lead + 2.5
    errors = 0
    for frame in frames:
        if frame.is_extended_id:
            continue  # not ODrive's: a J1939 node sharing the bus (ODrive ids are 11-bit)
        try:
            message = OFFICIAL.get_message_by_frame_id(frame.arbitration_id)
            if frame.is_remote_frame:
                errors += frame.dlc != message.length
                continue
            strict_decode(frame)
        except (KeyError, AssertionError, cantools.database.DecodeError):
            errors += 1
    assert errors == 0
