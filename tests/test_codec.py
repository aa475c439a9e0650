"""CANSimple codec: DBC consistency, wire format against struct, classification of bad frames."""

import math
import struct
import subprocess
import sys

import can
import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from diffbot_hw.protocol import codec as C
from diffbot_hw.protocol.enums import (
    AxisError,
    AxisState,
    ControlMode,
    InputMode,
    ProcedureResult,
    RebootAction,
    error_names,
)

CODEC = C.CanSimpleCodec()
DB = cantools.database.load_file(C.default_dbc_path())

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u32 = st.integers(0, 2**32 - 1)
u8 = st.integers(0, 255)
node = st.integers(0, 63)

# Independent reference: the CANSimple wire layout written with struct (little-endian),
# padded to the 8 bytes the official 0.6.10 DBC declares (Estop, Reboot, Clear_Errors and
# Enter_DFU_Mode keep their 0/1-byte length).
STRUCT_REF = {
    C.Version: lambda m: struct.pack(
        "<8B",
        m.protocol_version,
        m.hw_version_major,
        m.hw_version_minor,
        m.hw_version_variant,
        m.fw_version_major,
        m.fw_version_minor,
        m.fw_version_revision,
        m.fw_version_unreleased,
    ),
    C.Heartbeat: lambda m: struct.pack(
        "<IBBBx", m.axis_error, m.axis_state, m.procedure_result, int(m.trajectory_done)
    ),
    C.Estop: lambda m: b"",
    C.GetError: lambda m: struct.pack("<II", m.active_errors, m.disarm_reason),
    C.SetAxisState: lambda m: struct.pack("<I4x", m.requested_state),
    C.EncoderEstimates: lambda m: struct.pack("<ff", m.pos, m.vel),
    C.SetControllerMode: lambda m: struct.pack("<II", m.control_mode, m.input_mode),
    C.SetInputPos: lambda m: struct.pack(
        "<fhh", m.input_pos, round(m.vel_ff * 1000), round(m.torque_ff * 1000)
    ),
    C.SetInputVel: lambda m: struct.pack("<ff", m.vel, m.torque_ff),
    C.SetInputTorque: lambda m: struct.pack("<f4x", m.torque),
    C.SetLimits: lambda m: struct.pack("<ff", m.vel_limit, m.current_limit),
    C.SetTrajVelLimit: lambda m: struct.pack("<f4x", m.vel_limit),
    C.SetTrajAccelLimits: lambda m: struct.pack("<ff", m.accel_limit, m.decel_limit),
    C.SetTrajInertia: lambda m: struct.pack("<f4x", m.inertia),
    C.Iq: lambda m: struct.pack("<ff", m.setpoint, m.measured),
    C.Temperature: lambda m: struct.pack("<ff", m.fet, m.motor),
    C.Reboot: lambda m: struct.pack("<B", m.action),
    C.BusVoltageCurrent: lambda m: struct.pack("<ff", m.voltage, m.current),
    C.ClearErrors: lambda m: struct.pack("<B", m.identify),
    C.SetAbsolutePosition: lambda m: struct.pack("<f4x", m.position),
    C.SetPosGain: lambda m: struct.pack("<f4x", m.pos_gain),
    C.SetVelGains: lambda m: struct.pack("<ff", m.vel_gain, m.vel_integrator_gain),
    C.Torques: lambda m: struct.pack("<ff", m.target, m.estimate),
    C.Powers: lambda m: struct.pack("<ff", m.electrical, m.mechanical),
    C.EnterDfuMode: lambda m: b"",
}

# Feed-forwards of Set_Input_Pos are int16 with scale 0.001: a raw value times the scale
# (what a decoder returns) round-trips.
milli = st.integers(-32768, 32767).map(lambda k: k * 0.001)  # raw int16 times the scale

MESSAGES = st.one_of(
    st.builds(C.Version, u8, u8, u8, u8, u8, u8, u8, u8),
    st.builds(C.Heartbeat, u32, u8, u8, st.booleans()),
    st.builds(C.Estop),
    st.builds(C.GetError, u32, u32),
    st.builds(C.SetAxisState, u32),
    st.builds(C.EncoderEstimates, f32, f32),
    st.builds(C.SetControllerMode, u32, u32),
    st.builds(C.SetInputPos, f32, milli, milli),
    st.builds(C.SetInputVel, f32, f32),
    st.builds(C.SetInputTorque, f32),
    st.builds(C.SetLimits, f32, f32),
    st.builds(C.SetTrajVelLimit, f32),
    st.builds(C.SetTrajAccelLimits, f32, f32),
    st.builds(C.SetTrajInertia, f32),
    st.builds(C.Iq, f32, f32),
    st.builds(C.Temperature, f32, f32),
    st.builds(C.Reboot, u8),
    st.builds(C.BusVoltageCurrent, f32, f32),
    st.builds(C.ClearErrors, u8),
    st.builds(C.SetAbsolutePosition, f32),
    st.builds(C.SetPosGain, f32),
    st.builds(C.SetVelGains, f32, f32),
    st.builds(C.Torques, f32, f32),
    st.builds(C.Powers, f32, f32),
    st.builds(C.EnterDfuMode),
)


def test_struct_reference_covers_every_message():
    assert set(STRUCT_REF) == set(C.MESSAGE_TYPES.values())


def test_every_cmd_has_a_type_and_a_dbc_message():
    assert set(C.MESSAGE_TYPES) == set(C.Cmd)
    for cmd, cls in C.MESSAGE_TYPES.items():
        assert cls.CMD is cmd
        msg = DB.get_message_by_frame_id(int(cmd))
        assert sorted(s.name for s in msg.signals) == sorted(cls.SIGNALS)


def signal_layout(s) -> tuple:
    """Everything that places and scales a cantools signal on the wire, and its choices."""
    return (
        s.name,
        s.start,
        s.length,
        s.byte_order,
        s.is_signed,
        s.is_float,
        s.scale,
        s.offset,
        dict(s.choices or {}),
    )


def _layout(message):
    signals = [(*signal_layout(s), s.unit) for s in message.signals]
    return (message.length, message.name.split("_", 1)[1], signals)


@pytest.mark.parametrize("n", range(1, 8))
def test_nodes_1_to_7_have_node_0_layouts(n):
    for cmd in C.Cmd:
        m0 = DB.get_message_by_frame_id(int(cmd))
        mn = DB.get_message_by_frame_id(n << 5 | int(cmd))
        assert m0.name.startswith("Axis0_") and mn.name == m0.name.replace("Axis0_", f"Axis{n}_")
        assert _layout(mn) == _layout(m0)
    assert len([m for m in DB.messages if m.name.startswith(f"Axis{n}_")]) == len(C.Cmd)


def test_dbc_lists_exactly_nodes_0_to_7():
    ids = sorted(m.frame_id for m in DB.messages)
    assert ids == sorted(n << 5 | int(c) for n in range(8) for c in C.Cmd)


@pytest.mark.parametrize(
    "signal,enum,name",
    [
        ("Axis_State", AxisState, str),
        ("Axis_Requested_State", AxisState, str),
        ("Procedure_Result", ProcedureResult, str),
        ("Control_Mode", ControlMode, str),
        ("Input_Mode", InputMode, str),
        ("Action", RebootAction, str.lower),  # the official DBC spells these lower case
        ("Axis_Error", AxisError, str),
        ("Active_Errors", AxisError, str),
        ("Disarm_Reason", AxisError, str),
    ],
)
def test_val_tables_agree_with_enums(signal, enum, name):
    tables = [s.choices for m in DB.messages for s in m.signals if s.name == signal]
    assert len(tables) == 8
    members = [enum(0)] + list(enum) if issubclass(enum, AxisError) else list(enum)
    for choices in tables:
        assert {int(k): str(v) for k, v in choices.items()} == {
            int(e): name(e.name) for e in members
        }


def test_contract_values():
    assert AxisState.IDLE == 1 and AxisState.CLOSED_LOOP_CONTROL == 8
    assert AxisState.SENSORLESS_CONTROL == 5
    assert ControlMode.TORQUE_CONTROL == 1 and InputMode.PASSTHROUGH == 1
    assert ControlMode.VELOCITY_CONTROL == 2 and InputMode.VEL_RAMP == 2
    assert ProcedureResult.NOT_CONVERGING == 15
    assert AxisError.ESTOP_REQUESTED == 0x2000000


def test_error_names():
    assert error_names(0) == []
    assert error_names(0x1 | 0x2000000) == ["INITIALIZING", "ESTOP_REQUESTED"]
    assert error_names(0x80 | 0x20) == ["DRV_FAULT", "0x80"]
    assert error_names(0x80000000) == ["0x80000000"]


def test_ids():
    assert C.arbitration_id(3, C.Cmd.GET_ENCODER_ESTIMATES) == 0x69
    assert C.split_id(0x69) == (3, 9)
    assert C.arbitration_id(63, C.Cmd.GET_TORQUES) == 0x7FC
    with pytest.raises(ValueError):
        C.arbitration_id(64, C.Cmd.HEARTBEAT)


@given(n=node, msg=MESSAGES)
def test_encode_matches_struct_and_round_trips(n, msg):
    frame = CODEC.encode(n, msg)
    assert not frame.is_extended_id and not frame.is_remote_frame
    assert frame.arbitration_id == n << 5 | int(msg.CMD)
    assert bytes(frame.data) == STRUCT_REF[type(msg)](msg)
    assert frame.dlc == len(frame.data)
    out = CODEC.decode(frame)
    assert out == C.Decoded(C.FrameKind.OK, n, int(msg.CMD), msg)


_MESSAGE_SLOTS = [s for s in can.Message.__slots__ if s != "__weakref__"]


@given(n=node, msg=MESSAGES)
def test_encode_builds_the_frame_the_keyword_constructor_builds(n, msg):
    # encode passes can.Message's parameters by position: every attribute as with keywords
    frame = CODEC.encode(n, msg)
    data = bytes(frame.data)
    ref = can.Message(
        arbitration_id=n << 5 | int(msg.CMD), is_extended_id=False, data=data, dlc=len(data)
    )
    assert type(frame.data) is bytearray
    assert {s: getattr(frame, s) for s in _MESSAGE_SLOTS} == {
        s: getattr(ref, s) for s in _MESSAGE_SLOTS
    }


def test_arbitration_id_takes_a_cmd_or_its_int():
    for cmd in C.Cmd:
        assert C.arbitration_id(5, cmd) == C.arbitration_id(5, int(cmd)) == 5 << 5 | cmd.value
        assert type(C.arbitration_id(5, cmd)) is int


@given(n=node, msg=MESSAGES)
def test_decode_of_struct_bytes(n, msg):
    # Decoding does not depend on our own encoder: bytes from the struct reference.
    data = STRUCT_REF[type(msg)](msg)
    frame = can.Message(arbitration_id=n << 5 | int(msg.CMD), is_extended_id=False, data=data)
    out = CODEC.decode(frame)
    assert out.kind is C.FrameKind.OK and out.msg == msg


def test_heartbeat_types():
    out = CODEC.decode(CODEC.encode(5, C.Heartbeat(0x101, 8, 0, True)))
    assert out.msg.trajectory_done is True
    assert (
        isinstance(out.msg.axis_state, int) and out.msg.axis_state == AxisState.CLOSED_LOOP_CONTROL
    )


def test_rtr_request_and_decode():
    frame = CODEC.request(2, C.Cmd.GET_TORQUES)
    assert frame.is_remote_frame and frame.arbitration_id == 2 << 5 | 0x1C and frame.dlc == 8
    assert CODEC.decode(frame) == C.Decoded(C.FrameKind.RTR, 2, 0x1C, None)
    for cmd in (
        C.Cmd.GET_ENCODER_ESTIMATES,
        C.Cmd.GET_BUS_VOLTAGE_CURRENT,
        C.Cmd.GET_ERROR,
        C.Cmd.HEARTBEAT,
    ):
        assert CODEC.request(1, cmd).is_remote_frame
    with pytest.raises(ValueError):
        CODEC.request(1, C.Cmd.SET_INPUT_TORQUE)


def test_classification():
    unknown = can.Message(arbitration_id=1 << 5 | 0x1E, is_extended_id=False, data=bytes(8))
    assert CODEC.decode(unknown).kind is C.FrameKind.UNKNOWN_CMD
    short = can.Message(arbitration_id=1 << 5 | 0x09, is_extended_id=False, data=bytes(7))
    assert CODEC.decode(short) == C.Decoded(C.FrameKind.BAD_DLC, 1, 9, None)
    longer = can.Message(
        arbitration_id=1 << 5 | 0x0E, is_extended_id=False, data=struct.pack("<f", 0.5) + bytes(4)
    )
    assert CODEC.decode(longer).msg == C.SetInputTorque(0.5)
    # Shorter than the declared 8 but covering the signal (an older host): decoded, as the
    # firmware does; shorter than the signal: BAD_DLC.
    legacy = can.Message(
        arbitration_id=1 << 5 | 0x0E, is_extended_id=False, data=struct.pack("<f", -0.25)
    )
    assert CODEC.decode(legacy).msg == C.SetInputTorque(-0.25)
    cut = can.Message(arbitration_id=1 << 5 | 0x0E, is_extended_id=False, data=bytes(3))
    assert CODEC.decode(cut).kind is C.FrameKind.BAD_DLC
    hb6 = can.Message(arbitration_id=1 << 5 | 0x01, is_extended_id=False, data=bytes(6))
    assert CODEC.decode(hb6).kind is C.FrameKind.BAD_DLC
    ext = can.Message(arbitration_id=0x69, is_extended_id=True, data=bytes(8))
    assert CODEC.decode(ext).kind is C.FrameKind.EXTENDED_ID
    err = can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8))
    assert CODEC.decode(err).kind is C.FrameKind.ERROR_FRAME


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats(bad):
    frame = can.Message(
        arbitration_id=4 << 5 | 9, is_extended_id=False, data=struct.pack("<ff", 1.0, bad)
    )
    out = CODEC.decode(frame)
    assert out.kind is C.FrameKind.NON_FINITE and out.node_id == 4
    assert out.msg.pos == 1.0 and (math.isnan(out.msg.vel) or math.isinf(out.msg.vel))


@given(
    fid=st.integers(0, 0x7FF),
    data=st.binary(max_size=8),
    rtr=st.booleans(),
    ext=st.booleans(),
    err=st.booleans(),
)
def test_decode_never_raises(fid, data, rtr, ext, err):
    frame = can.Message(
        arbitration_id=fid,
        is_extended_id=ext,
        is_remote_frame=rtr,
        is_error_frame=err,
        data=None if rtr else data,
        dlc=len(data),
    )
    out = CODEC.decode(frame)
    assert isinstance(out.kind, C.FrameKind)
    if out.kind in (C.FrameKind.OK, C.FrameKind.NON_FINITE):
        assert out.msg.CMD == out.cmd and out.node_id == fid >> 5


def test_decode_garbage_object_is_malformed():
    class Weird:
        is_error_frame = False
        is_extended_id = False
        is_remote_frame = False
        arbitration_id = 9
        data = None

    assert CODEC.decode(Weird()).kind is C.FrameKind.MALFORMED


def test_cantools_cli_reads_our_candump_line():
    line = (
        "  vcan0  069   [8]  00 00 C0 3F 00 00 00 C0\n  vcan0  021   [8]  00 00 00 00 08 00 01 00\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", C.default_dbc_path()],
        input=line,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert "Axis3_Get_Encoder_Estimates" in out
    assert "Pos_Estimate: 1.5 rev" in out and "Vel_Estimate: -2.0 rev/s" in out
    assert "Axis1_Heartbeat" in out and "Axis_State: CLOSED_LOOP_CONTROL" in out
    assert "Trajectory_Done_Flag: 1" in out


def test_set_input_pos_feed_forwards_are_int16_milli_units():
    """Vel_FF / Torque_FF: int16 × 0.001 (official layout). Every 7th raw value (and both
    ends) encodes to itself and decodes to raw × 0.001; beyond ±32.767 encoding refuses."""
    for k in [*range(-32768, 32768, 7), 32767]:
        frame = CODEC.encode(0, C.SetInputPos(1.0, k * 0.001, -k * 0.001 if k > -32768 else 0.0))
        _, vel_raw, torque_raw = struct.unpack("<fhh", bytes(frame.data))
        assert vel_raw == k and torque_raw == (-k if k > -32768 else 0)
        assert CODEC.decode(frame).msg.vel_ff == k * 0.001
    with pytest.raises(OverflowError):
        CODEC.encode(0, C.SetInputPos(0.0, 40.0, 0.0))
