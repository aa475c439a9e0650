"""Typed encode/decode of ODrive CANSimple frames, with the project's DBC as the only layout.

Frame id = node_id << 5 | cmd_id (11-bit, standard frames). The DBC lists nodes 0–7 (so that
`cantools decode` reads our logs); the codec uses node 0's messages as the layout for any
node id 0–63. Every bit position, length, signedness, scale and float flag comes from the
DBC; this module only names the signals each typed message carries.

Frames are sent with the DLC the DBC declares (8 for every message but Estop, Reboot,
Clear_Errors and Enter_DFU_Mode, as in the official 0.6.10 DBC), so strict third-party
decoders accept them. On receive the codec is as lenient as the firmware: a frame is
decoded when its data covers every signal's bits (a 4-byte Set_Input_Torque from an older
host still counts), and BAD_DLC only when it does not.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from enum import Enum, IntEnum
from importlib import resources
from operator import attrgetter, itemgetter
from struct import error as _StructError
from typing import Any, ClassVar, NamedTuple

import can
import cantools

from diffbot_hw.protocol.frozen import fast_init, tuple_new

__all__ = [
    "BusVoltageCurrent",
    "CanSimpleCodec",
    "ClearErrors",
    "Cmd",
    "Decoded",
    "EncoderEstimates",
    "EnterDfuMode",
    "Estop",
    "FrameKind",
    "GetError",
    "HOST_NODE",
    "Heartbeat",
    "Iq",
    "MESSAGE_TYPES",
    "MAX_NODE_ID",
    "Powers",
    "Reboot",
    "SetAbsolutePosition",
    "SetAxisState",
    "SetControllerMode",
    "SetInputPos",
    "SetInputTorque",
    "SetInputVel",
    "SetLimits",
    "SetPosGain",
    "SetTrajAccelLimits",
    "SetTrajInertia",
    "SetTrajVelLimit",
    "SetVelGains",
    "Temperature",
    "Torques",
    "Version",
    "arbitration_id",
    "default_dbc_path",
    "split_id",
]

MAX_NODE_ID = 63
HOST_NODE = "Master"  # the DBC's name of the host (as in the official DBC); drives: ODrive_AxisN
_CMD_BITS = 5
_CMD_MASK = (1 << _CMD_BITS) - 1


class Cmd(IntEnum):
    """CANSimple command ids (low 5 bits of the frame id)."""

    GET_VERSION = 0x00
    HEARTBEAT = 0x01
    ESTOP = 0x02
    GET_ERROR = 0x03
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_POS = 0x0C
    SET_INPUT_VEL = 0x0D
    SET_INPUT_TORQUE = 0x0E
    SET_LIMITS = 0x0F
    SET_TRAJ_VEL_LIMIT = 0x11
    SET_TRAJ_ACCEL_LIMITS = 0x12
    SET_TRAJ_INERTIA = 0x13
    GET_IQ = 0x14
    GET_TEMPERATURE = 0x15
    REBOOT = 0x16
    GET_BUS_VOLTAGE_CURRENT = 0x17
    CLEAR_ERRORS = 0x18
    SET_ABSOLUTE_POSITION = 0x19
    SET_POS_GAIN = 0x1A
    SET_VEL_GAINS = 0x1B
    GET_TORQUES = 0x1C
    GET_POWERS = 0x1D
    ENTER_DFU_MODE = 0x1F


def arbitration_id(node_id: int, cmd: Cmd | int) -> int:
    """11-bit frame id of `cmd` for `node_id` (0..63)."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node id {node_id} outside 0..{MAX_NODE_ID}")
    return (node_id << _CMD_BITS) | (cmd & _CMD_MASK)  # (a Cmd & int is an int)


def split_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit frame id."""
    return (arbitration_id >> _CMD_BITS) & MAX_NODE_ID, arbitration_id & _CMD_MASK


# Typed messages. SIGNALS names, in field order, the DBC signals each field carries; the
# layout of those signals is read from the DBC.


@dataclass(frozen=True, slots=True)
class Version:
    """Hardware and firmware version (answer to an RTR); protocol_version is 2 in 0.6."""

    protocol_version: int
    hw_version_major: int
    hw_version_minor: int
    hw_version_variant: int
    fw_version_major: int
    fw_version_minor: int
    fw_version_revision: int
    fw_version_unreleased: int
    CMD: ClassVar[Cmd] = Cmd.GET_VERSION
    SIGNALS: ClassVar[tuple[str, ...]] = (
        "Protocol_Version",
        "Hw_Version_Major",
        "Hw_Version_Minor",
        "Hw_Version_Variant",
        "Fw_Version_Major",
        "Fw_Version_Minor",
        "Fw_Version_Revision",
        "Fw_Version_Unreleased",
    )


@fast_init
@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Cyclic axis status (drive → host). Errors are AxisError bits, state an AxisState."""

    axis_error: int
    axis_state: int
    procedure_result: int
    trajectory_done: bool
    CMD: ClassVar[Cmd] = Cmd.HEARTBEAT
    SIGNALS: ClassVar[tuple[str, ...]] = (
        "Axis_Error",
        "Axis_State",
        "Procedure_Result",
        "Trajectory_Done_Flag",
    )


@dataclass(frozen=True, slots=True)
class Estop:
    """Emergency stop (host → drive); no payload."""

    CMD: ClassVar[Cmd] = Cmd.ESTOP
    SIGNALS: ClassVar[tuple[str, ...]] = ()


@fast_init
@dataclass(frozen=True, slots=True)
class GetError:
    """Answer to a Get_Error RTR: active errors and disarm reason, both AxisError bits."""

    active_errors: int
    disarm_reason: int
    CMD: ClassVar[Cmd] = Cmd.GET_ERROR
    SIGNALS: ClassVar[tuple[str, ...]] = ("Active_Errors", "Disarm_Reason")


@dataclass(frozen=True, slots=True)
class SetAxisState:
    """Request an AxisState (host → drive)."""

    requested_state: int
    CMD: ClassVar[Cmd] = Cmd.SET_AXIS_STATE
    SIGNALS: ClassVar[tuple[str, ...]] = ("Axis_Requested_State",)


@fast_init
@dataclass(frozen=True, slots=True)
class EncoderEstimates:
    """Encoder estimate at the motor: pos [rev], vel [rev/s] (drive → host, cyclic)."""

    pos: float
    vel: float
    CMD: ClassVar[Cmd] = Cmd.GET_ENCODER_ESTIMATES
    SIGNALS: ClassVar[tuple[str, ...]] = ("Pos_Estimate", "Vel_Estimate")


@dataclass(frozen=True, slots=True)
class SetControllerMode:
    """Select ControlMode and InputMode (host → drive)."""

    control_mode: int
    input_mode: int
    CMD: ClassVar[Cmd] = Cmd.SET_CONTROLLER_MODE
    SIGNALS: ClassVar[tuple[str, ...]] = ("Control_Mode", "Input_Mode")


@dataclass(frozen=True, slots=True)
class SetInputPos:
    """Position setpoint [rev] with feed-forward vel_ff [rev/s] and torque_ff [Nm]
    (host → drive). The feed-forwards travel as int16 with the firmware's default scale
    0.001, so they are rounded to 1e-3; beyond ±32.767 encoding raises OverflowError."""

    input_pos: float
    vel_ff: float = 0.0
    torque_ff: float = 0.0
    CMD: ClassVar[Cmd] = Cmd.SET_INPUT_POS
    SIGNALS: ClassVar[tuple[str, ...]] = ("Input_Pos", "Vel_FF", "Torque_FF")


@fast_init
@dataclass(frozen=True, slots=True)
class SetInputVel:
    """Velocity setpoint [rev/s] with torque feed-forward [Nm] (host → drive)."""

    vel: float
    torque_ff: float = 0.0
    CMD: ClassVar[Cmd] = Cmd.SET_INPUT_VEL
    SIGNALS: ClassVar[tuple[str, ...]] = ("Input_Vel", "Input_Torque_FF")


@fast_init
@dataclass(frozen=True, slots=True)
class SetInputTorque:
    """Torque setpoint at the motor [Nm] (host → drive)."""

    torque: float
    CMD: ClassVar[Cmd] = Cmd.SET_INPUT_TORQUE
    SIGNALS: ClassVar[tuple[str, ...]] = ("Input_Torque",)


@dataclass(frozen=True, slots=True)
class SetLimits:
    """Velocity limit [rev/s] and current limit [A] (host → drive)."""

    vel_limit: float
    current_limit: float
    CMD: ClassVar[Cmd] = Cmd.SET_LIMITS
    SIGNALS: ClassVar[tuple[str, ...]] = ("Velocity_Limit", "Current_Limit")


@dataclass(frozen=True, slots=True)
class SetTrajVelLimit:
    """Trapezoidal-trajectory velocity limit [rev/s] (host → drive)."""

    vel_limit: float
    CMD: ClassVar[Cmd] = Cmd.SET_TRAJ_VEL_LIMIT
    SIGNALS: ClassVar[tuple[str, ...]] = ("Traj_Vel_Limit",)


@dataclass(frozen=True, slots=True)
class SetTrajAccelLimits:
    """Trapezoidal-trajectory acceleration and deceleration limits [rev/s²] (host → drive)."""

    accel_limit: float
    decel_limit: float
    CMD: ClassVar[Cmd] = Cmd.SET_TRAJ_ACCEL_LIMITS
    SIGNALS: ClassVar[tuple[str, ...]] = ("Traj_Accel_Limit", "Traj_Decel_Limit")


@dataclass(frozen=True, slots=True)
class SetTrajInertia:
    """Load inertia [Nm/(rev/s²)] for the trajectory's torque feed-forward (host → drive)."""

    inertia: float
    CMD: ClassVar[Cmd] = Cmd.SET_TRAJ_INERTIA
    SIGNALS: ClassVar[tuple[str, ...]] = ("Traj_Inertia",)


@dataclass(frozen=True, slots=True)
class Iq:
    """Quadrature current setpoint and measurement [A] (answer to an RTR)."""

    setpoint: float
    measured: float
    CMD: ClassVar[Cmd] = Cmd.GET_IQ
    SIGNALS: ClassVar[tuple[str, ...]] = ("Iq_Setpoint", "Iq_Measured")


@dataclass(frozen=True, slots=True)
class Temperature:
    """Inverter (FET) and motor temperature [°C] (answer to an RTR)."""

    fet: float
    motor: float
    CMD: ClassVar[Cmd] = Cmd.GET_TEMPERATURE
    SIGNALS: ClassVar[tuple[str, ...]] = ("FET_Temperature", "Motor_Temperature")


@dataclass(frozen=True, slots=True)
class Reboot:
    """Reboot or configuration action, a RebootAction (host → drive)."""

    action: int = 0
    CMD: ClassVar[Cmd] = Cmd.REBOOT
    SIGNALS: ClassVar[tuple[str, ...]] = ("Action",)


@fast_init
@dataclass(frozen=True, slots=True)
class BusVoltageCurrent:
    """DC bus voltage [V] and current [A] (answer to an RTR)."""

    voltage: float
    current: float
    CMD: ClassVar[Cmd] = Cmd.GET_BUS_VOLTAGE_CURRENT
    SIGNALS: ClassVar[tuple[str, ...]] = ("Bus_Voltage", "Bus_Current")


@dataclass(frozen=True, slots=True)
class ClearErrors:
    """Clear active errors; identify=1 also blinks the drive's LED (host → drive)."""

    identify: int = 0
    CMD: ClassVar[Cmd] = Cmd.CLEAR_ERRORS
    SIGNALS: ClassVar[tuple[str, ...]] = ("Identify",)


@dataclass(frozen=True, slots=True)
class SetAbsolutePosition:
    """Set the position estimate to `position` [rev] (host → drive)."""

    position: float
    CMD: ClassVar[Cmd] = Cmd.SET_ABSOLUTE_POSITION
    SIGNALS: ClassVar[tuple[str, ...]] = ("Position",)


@dataclass(frozen=True, slots=True)
class SetPosGain:
    """Position controller gain [(rev/s)/rev] (host → drive)."""

    pos_gain: float
    CMD: ClassVar[Cmd] = Cmd.SET_POS_GAIN
    SIGNALS: ClassVar[tuple[str, ...]] = ("Pos_Gain",)


@dataclass(frozen=True, slots=True)
class SetVelGains:
    """Velocity controller gains: vel_gain [Nm/(rev/s)], vel_integrator_gain [Nm/rev]
    (host → drive)."""

    vel_gain: float
    vel_integrator_gain: float
    CMD: ClassVar[Cmd] = Cmd.SET_VEL_GAINS
    SIGNALS: ClassVar[tuple[str, ...]] = ("Vel_Gain", "Vel_Integrator_Gain")


@fast_init
@dataclass(frozen=True, slots=True)
class Torques:
    """Torque target and estimate at the motor [Nm] (answer to an RTR)."""

    target: float
    estimate: float
    CMD: ClassVar[Cmd] = Cmd.GET_TORQUES
    SIGNALS: ClassVar[tuple[str, ...]] = ("Torque_Target", "Torque_Estimate")


@dataclass(frozen=True, slots=True)
class Powers:
    """Electrical input and mechanical output power of the motor [W] (answer to an RTR)."""

    electrical: float
    mechanical: float
    CMD: ClassVar[Cmd] = Cmd.GET_POWERS
    SIGNALS: ClassVar[tuple[str, ...]] = ("Electrical_Power", "Mechanical_Power")


@dataclass(frozen=True, slots=True)
class EnterDfuMode:
    """Enter the firmware-update mode (host → drive); no payload."""

    CMD: ClassVar[Cmd] = Cmd.ENTER_DFU_MODE
    SIGNALS: ClassVar[tuple[str, ...]] = ()


MESSAGE_TYPES: dict[Cmd, type] = {
    cls.CMD: cls
    for cls in (
        Version,
        Heartbeat,
        Estop,
        GetError,
        SetAxisState,
        EncoderEstimates,
        SetControllerMode,
        SetInputPos,
        SetInputVel,
        SetInputTorque,
        SetLimits,
        SetTrajVelLimit,
        SetTrajAccelLimits,
        SetTrajInertia,
        Iq,
        Temperature,
        Reboot,
        BusVoltageCurrent,
        ClearErrors,
        SetAbsolutePosition,
        SetPosGain,
        SetVelGains,
        Torques,
        Powers,
        EnterDfuMode,
    )
}


class FrameKind(Enum):
    """Classification of a received frame."""

    OK = "ok"
    RTR = "rtr"
    UNKNOWN_CMD = "unknown_cmd"
    BAD_DLC = "bad_dlc"
    NON_FINITE = "non_finite"
    EXTENDED_ID = "extended_id"
    ERROR_FRAME = "error_frame"
    MALFORMED = "malformed"  # anything else cantools could not decode


class Decoded(NamedTuple):
    """Result of CanSimpleCodec.decode.

    node_id and cmd are -1 for error frames and extended-id frames (no CANSimple id).
    msg is the typed message for OK and NON_FINITE (filled in for diagnosis), else None.
    """

    kind: FrameKind
    node_id: int
    cmd: int
    msg: Any


def default_dbc_path() -> str:
    """Path of the DBC shipped in this package."""
    return str(resources.files(__package__).joinpath("cansimple.dbc"))


@functools.lru_cache(maxsize=8)
def _load_database(path: str) -> cantools.database.Database:
    # Parsing the DBC takes ~0.1 s; codecs in one process share it (read only).
    return cantools.database.load_file(path, strict=True)


class _Layout:
    """Per-command cache: the cantools Message of node 0 and how to map it to a type."""

    __slots__ = (
        "cls",
        "message",
        "length",
        "min_length",
        "signals",
        "getter",
        "float_fields",
        "field_names",
        "pairs",
        "from_drive",
        "single",
        "is_bool_last",
        "struct",
        "encode_fast",
        "attrs",
    )

    def __init__(self, cls: type, message: cantools.database.Message) -> None:
        self.cls = cls
        self.message = message
        self.length = message.length
        # Bytes the signals occupy (all little-endian): what a received frame must carry.
        self.min_length = max(((s.start + s.length + 7) // 8 for s in message.signals), default=0)
        self.signals = cls.SIGNALS
        names = [s.name for s in message.signals]
        if sorted(names) != sorted(self.signals):
            raise ValueError(
                f"DBC message {message.name} has signals {names}, "
                f"{cls.__name__} expects {list(self.signals)}"
            )
        by_name = {s.name: s for s in message.signals}
        self.field_names = tuple(f.name for f in fields(cls))
        self.pairs = tuple(zip(self.signals, self.field_names, strict=True))
        self.float_fields = tuple(i for i, s in enumerate(self.signals) if by_name[s].is_float)
        self.single = len(self.signals) == 1
        self.getter = itemgetter(*self.signals) if self.signals else None
        # A message the drive sends (Get_*, heartbeat) may be requested with an RTR frame.
        self.from_drive = any(s != HOST_NODE for s in message.senders)
        self.is_bool_last = cls is Heartbeat
        # The hot frames (encoder estimates, torque commands) skip cantools' generic
        # bit packing: a struct layout compiled from the same DBC signals, where they
        # allow one (checked against cantools in tests/test_codec_fast.py).
        self.struct = _struct_layout(message, self.signals)
        self.encode_fast = self.struct is not None and all(
            by_name[s].is_float for s in self.signals
        )
        self.attrs = attrgetter(*(f for _, f in self.pairs)) if self.pairs else None


_STRUCT_CODES = {(8, False): "B", (16, False): "H", (32, False): "I",
                 (8, True): "b", (16, True): "h", (32, True): "i"}  # fmt: skip


def _struct_layout(message: cantools.database.Message, order: tuple[str, ...]):
    """A struct.Struct packing `message`'s signals in `order`, or None where the DBC's
    layout is not one: every signal little-endian, byte-aligned, 8/16/32 bits (32-bit
    IEEE floats), scale 1, offset 0, not overlapping; gaps and the tail become padding."""
    import struct

    if not order:
        return None
    by_name = {s.name: s for s in message.signals}
    spans = []
    for name in order:
        sig = by_name[name]
        if (
            sig.byte_order != "little_endian"
            or sig.start % 8
            or sig.scale != 1
            or sig.offset != 0
            or sig.multiplexer_ids
            or sig.is_multiplexer
        ):
            return None
        if sig.is_float:
            if sig.length != 32:
                return None
            code = "f"
        else:
            code = _STRUCT_CODES.get((sig.length, bool(sig.is_signed)))
            if code is None:
                return None
        spans.append((sig.start // 8, sig.length // 8, code))
    # struct packs fields in format order, which must be the byte order of the frame; the
    # fields are then read back in `order`, so they must already be ascending there.
    if [b for b, _, _ in spans] != sorted(b for b, _, _ in spans):
        return None
    fmt, pos = "<", 0
    for byte, size, code in spans:
        if byte < pos:
            return None  # overlapping signals
        fmt += "x" * (byte - pos) + code
        pos = byte + size
    if pos > message.length:
        return None
    fmt += "x" * (message.length - pos)
    return struct.Struct(fmt)


_EXTENDED_DECODED = Decoded(FrameKind.EXTENDED_ID, -1, -1, None)
_OK = FrameKind.OK
_isfinite = math.isfinite
_Message = can.Message


class CanSimpleCodec:
    """Encode typed messages to python-can frames and decode frames back, from the DBC."""

    def __init__(self, dbc_path: str | None = None) -> None:
        self.dbc_path = dbc_path or default_dbc_path()
        self.database = _load_database(self.dbc_path)
        self._layouts: dict[int, _Layout] = {}
        for cmd, cls in MESSAGE_TYPES.items():
            try:
                message = self.database.get_message_by_frame_id(arbitration_id(0, cmd))
            except KeyError:
                raise ValueError(f"{self.dbc_path}: no node-0 message for {cmd.name}") from None
            self._layouts[int(cmd)] = _Layout(cls, message)
        # decode's look-up: the layout of each 5-bit command id, None for an unknown one
        self._by_cmd: tuple[_Layout | None, ...] = tuple(
            self._layouts.get(c) for c in range(_CMD_MASK + 1)
        )
        #: Command ids only the host sends (commands, as opposed to the drive's messages).
        self.host_commands: frozenset[int] = frozenset(
            c for c, layout in self._layouts.items() if not layout.from_drive
        )

    def message_for(self, cmd: Cmd | int) -> cantools.database.Message:
        """Node 0's cantools Message for `cmd` (the layout used for every node)."""
        return self._layouts[int(cmd)].message

    def encode(self, node_id: int, msg: Any) -> can.Message:
        """Standard 11-bit frame carrying `msg` for `node_id`.

        Non-finite floats are encoded as given: the codec is also used to inject faults;
        refusing them is the sender's job (see motor.Axis).
        """
        cmd = msg.CMD
        layout = self._layouts[cmd]  # (an IntEnum hashes as its int)
        data = None
        if layout.encode_fast:
            values = layout.attrs(msg)
            try:
                data = (
                    layout.struct.pack(*values) if not layout.single else layout.struct.pack(values)
                )
            except (OverflowError, TypeError, ValueError, _StructError):
                data = None  # beyond float32 or not a number: cantools' own handling
        if data is None and layout.signals:
            values = {s: getattr(msg, f) for s, f in layout.pairs}
            data = layout.message.encode(values, strict=False)
        elif data is None:
            data = b""
        # can.Message's parameters in order (timestamp, arbitration_id, is_extended_id,
        # is_remote_frame, is_error_frame, channel, dlc, data): keywords cost a third more
        # on the frames every cycle sends.
        fid = arbitration_id(node_id, cmd)
        return _Message(0.0, fid, False, False, False, None, len(data), data)

    def request(self, node_id: int, cmd: Cmd) -> can.Message:
        """RTR frame asking `node_id` for a message the drive sends (Get_*, heartbeat)."""
        layout = self._layouts.get(int(cmd))
        if layout is None or not layout.from_drive:
            raise ValueError(f"{cmd!r} is not a message the drive answers on request")
        return can.Message(
            arbitration_id=arbitration_id(node_id, cmd),
            is_extended_id=False,
            is_remote_frame=True,
            dlc=layout.length,
        )

    def decode(self, frame: can.Message) -> Decoded:
        """Classify and decode one received frame. Never raises."""
        try:
            if frame.is_error_frame:
                return Decoded(FrameKind.ERROR_FRAME, -1, -1, None)
            if frame.is_extended_id:
                return _EXTENDED_DECODED  # (immutable: one for every such frame)
            fid = frame.arbitration_id
            node_id = (fid >> _CMD_BITS) & MAX_NODE_ID
            cmd = fid & _CMD_MASK
            layout = self._by_cmd[cmd]  # (cmd has 5 bits: every index is there)
            if layout is None:
                return Decoded(FrameKind.UNKNOWN_CMD, node_id, cmd, None)
            if frame.is_remote_frame:
                return Decoded(FrameKind.RTR, node_id, cmd, None)
            data = frame.data
            if len(data) < layout.length:
                if len(data) < layout.min_length:
                    return Decoded(FrameKind.BAD_DLC, node_id, cmd, None)
                data = bytes(data).ljust(layout.length, b"\0")
            struct = layout.struct
            if struct is not None:
                args = struct.unpack_from(data)
            else:
                getter = layout.getter
                if getter is None:  # no signals (and so no struct layout either)
                    return Decoded(FrameKind.OK, node_id, cmd, layout.cls())
                values = layout.message.decode_simple(data, decode_choices=False)
                args = (getter(values),) if layout.single else getter(values)
            if layout.is_bool_last:
                msg = layout.cls(args[0], args[1], args[2], bool(args[3]))
            else:
                msg = layout.cls(*args)
            for i in layout.float_fields:
                if not _isfinite(args[i]):
                    return Decoded(FrameKind.NON_FINITE, node_id, cmd, msg)
            # Decoded(...) without its generated __new__ (a Python call around this very
            # tuple.__new__): every frame of every cycle, both ends of the bus, comes here.
            return tuple_new(Decoded, (_OK, node_id, cmd, msg))
        except Exception:  # the receive path must never raise
            nid, cmd = (-1, -1)
            try:
                nid, cmd = split_id(int(frame.arbitration_id))
            except Exception:
                pass
            return Decoded(FrameKind.MALFORMED, nid, cmd, None)
