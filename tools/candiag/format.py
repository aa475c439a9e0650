"""Human-readable and candump-compatible text for CAN frames, decoded with the project's DBC.

The codec classifies each frame (OK, RTR, BAD_DLC, ...); the signal names, units and bit
layout shown come from the DBC message of that command, so what the tools print is what
`cantools decode` would print for the same log. 29-bit frames of the J1939 IMU (Angular
Rate, Acceleration Sensor; diffbot_hw/protocol/j1939_imu.dbc) are decoded from any source
address and shown with that address in place of a node id; J1939's "not available",
error and reserved values are named, not printed as numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import can

from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, FrameKind
from diffbot_hw.protocol.enums import (
    AxisState,
    ControlMode,
    InputMode,
    ProcedureResult,
    RebootAction,
    error_names,
)
from diffbot_hw.protocol.j1939_imu import (
    PGN_ACCS,
    PGN_ARI,
    FigureOfMerit,
    ImuCodec,
    ImuDecoded,
    ImuFrameKind,
    SignalStatus,
    signal_status,
)

__all__ = [
    "CAN_ERR_BUSERROR",
    "CAN_ERR_FLAG",
    "FrameText",
    "error_counters",
    "error_frame_classes",
    "errors_text",
    "raw_line",
    "state_name",
]

# SocketCAN error frame classes (linux/can/error.h): the id of an error frame says what went
# wrong; python-can passes it through as the error frame's arbitration_id.
CAN_ERR_FLAG = 0x20000000
CAN_ERR_BUSERROR = 0x00000080
_ERROR_CLASSES = (
    (0x001, "TX_TIMEOUT"),
    (0x002, "LOST_ARBITRATION"),
    (0x004, "CONTROLLER"),
    (0x008, "PROTOCOL_VIOLATION"),
    (0x010, "TRANSCEIVER"),
    (0x020, "NO_ACK"),
    (0x040, "BUS_OFF"),
    (0x080, "BUS_ERROR"),
    (0x100, "RESTARTED"),
    (0x200, "COUNTERS"),
)
CAN_ERR_CNT = 0x200  # data[6], data[7] carry the controller's TX/RX error counters

_ENUM_SIGNALS: dict[str, type[IntEnum]] = {
    "Axis_State": AxisState,
    "Axis_Requested_State": AxisState,
    "Procedure_Result": ProcedureResult,
    "Control_Mode": ControlMode,
    "Input_Mode": InputMode,
    "Action": RebootAction,
}
_ERROR_SIGNALS = frozenset({"Axis_Error", "Active_Errors", "Disarm_Reason"})


def state_name(state: int | None) -> str:
    """AxisState name of a heartbeat's state, or the number when the firmware's is unknown."""
    if state is None:
        return "-"
    try:
        return AxisState(state).name
    except ValueError:
        return str(state)


def errors_text(bits: int | None) -> str:
    """Error word as names joined by '|', 'none' when clear."""
    if bits is None:
        return "-"
    names = error_names(bits)
    return "|".join(names) if names else "none"


def error_frame_classes(frame: can.Message) -> list[str]:
    """SocketCAN error classes named in an error frame's id (empty when none is set)."""
    fid = frame.arbitration_id & 0x1FFFFFFF
    return [name for bit, name in _ERROR_CLASSES if fid & bit]


def error_counters(frame: can.Message) -> tuple[int, int] | None:
    """(TX, RX) error counters of the controller when the error frame carries them."""
    if frame.arbitration_id & CAN_ERR_CNT and len(frame.data) >= 8:
        return frame.data[6], frame.data[7]
    return None


def raw_line(frame: can.Message, channel: str | None = None) -> str:
    """One frame as `candump -L` prints it: `(sec.usec) chan ID#DATA`.

    Remote frames are `ID#R<dlc>`; error frames are CAN_ERR_FLAG | their class bits with
    their data, as candump writes them (tools.candiag.source.iter_log reads them back; plain
    python-can recognises only those with the bus-error bit).
    """
    chan = channel or frame.channel or "can0"
    if isinstance(chan, int) or (isinstance(chan, str) and chan.isdigit()):
        chan = f"can{chan}"
    chan = str(chan).replace(" ", "_")
    ts = frame.timestamp or 0.0
    if frame.is_error_frame:
        fid = CAN_ERR_FLAG | (frame.arbitration_id & 0x1FFFFFFF)
        return f"({ts:.6f}) {chan} {fid:08X}#{bytes(frame.data).hex().upper()}"
    ident = f"{frame.arbitration_id:08X}" if frame.is_extended_id else f"{frame.arbitration_id:03X}"
    if frame.is_remote_frame:
        body = f"R{frame.dlc}" if frame.dlc else "R"
    else:
        body = bytes(frame.data).hex().upper()
    return f"({ts:.6f}) {chan} {ident}#{body}"


@dataclass(frozen=True, slots=True)
class _Signal:
    name: str
    unit: str
    is_float: bool


_IMU_STATUS_TEXT = {
    SignalStatus.NOT_AVAILABLE: "n/a",
    SignalStatus.ERROR: "error",
    SignalStatus.RESERVED: "reserved",
}


class FrameText:
    """Names and decoded-signal text of CANSimple and J1939 IMU frames, from the DBCs."""

    def __init__(self, codec: CanSimpleCodec, imu: ImuCodec | None = None) -> None:
        self.codec = codec
        self.imu = imu or ImuCodec()
        # "Imu_ARI" -> "ARI"
        self._imu_names = {
            pgn: self.imu.message_for(pgn).name.split("_", 1)[1] for pgn in (PGN_ARI, PGN_ACCS)
        }
        self._names: dict[int, str] = {}
        self._signals: dict[int, tuple[_Signal, ...]] = {}
        for cmd in Cmd:
            message = codec.message_for(cmd)
            # DBC names are per node ("Axis0_Heartbeat"); the node is printed separately.
            self._names[int(cmd)] = message.name.split("_", 1)[1]
            self._signals[int(cmd)] = tuple(
                _Signal(s.name, s.unit or "", bool(s.is_float)) for s in message.signals
            )

    @property
    def message_names(self) -> list[str]:
        """All message names without the node prefix, e.g. 'Heartbeat', 'Get_Torques'."""
        return list(self._names.values())

    def message_name(self, cmd: int) -> str:
        return self._names.get(cmd, f"cmd_0x{cmd:02x}" if cmd >= 0 else "?")

    def cmd_of(self, name: str) -> int:
        """Command id of a message name; case-insensitive, 'Axis0_' prefix and numbers allowed."""
        key = name.strip().lower()
        if key.startswith("axis") and "_" in key:
            key = key.split("_", 1)[1]
        for cmd, n in self._names.items():
            low = n.lower()
            # "limits" is Set_Limits even though Set_Traj_Accel_Limits also contains it.
            if key in (low, low.removeprefix("get_"), low.removeprefix("set_")):
                return cmd
        try:
            return int(key, 0)
        except ValueError:
            pass
        # A unique part of a name is enough ("encoder"); an ambiguous one ("torque") is an
        # error that names the candidates.
        hits = [cmd for cmd, n in self._names.items() if key and key in n.lower()]
        if len(hits) == 1:
            return hits[0]
        if hits:
            names = ", ".join(self._names[c] for c in hits)
            raise ValueError(f"message {name!r} is ambiguous: {names}")
        known = ", ".join(self._names.values())
        raise ValueError(f"unknown message {name!r}; known: {known}")

    @property
    def imu_message_names(self) -> list[str]:
        """The IMU's message names: 'ARI', 'ACCS'."""
        return list(self._imu_names.values())

    def imu_message_name(self, pgn: int) -> str:
        return self._imu_names.get(pgn, f"pgn_0x{pgn:05x}")

    def imu_pgns_of(self, name: str) -> set[int] | None:
        """PGNs a message name selects ('ari', 'Imu_ACCS', 'imu' for both), else None."""
        key = name.strip().lower().removeprefix("imu_")
        if key == "imu":
            return set(self._imu_names)
        hits = {pgn for pgn, n in self._imu_names.items() if n.lower() == key}
        return hits or None

    def imu_of(self, frame: can.Message) -> ImuDecoded | None:
        """The IMU decode of a 29-bit frame of one of its groups (any source address)."""
        if not frame.is_extended_id or frame.is_error_frame:
            return None
        d = self.imu.decode(frame, any_source=True)
        return None if d.kind in (ImuFrameKind.OTHER, ImuFrameKind.MALFORMED) else d

    def imu_signals(self, frame: can.Message, pgn: int) -> list[tuple[str, str]]:
        """(signal name, text) of an IMU data frame, decoded by its DBC; reserved bits left
        out, J1939's indicator values named."""
        message = self.imu.message_for(pgn)
        raw = message.decode_simple(
            bytes(frame.data[: message.length]), decode_choices=False, scaling=False
        )
        out = []
        for sig in message.signals:
            if sig.name.endswith("_Reserved"):
                continue
            r = int(raw[sig.name])
            if sig.name.endswith("_FOM"):
                out.append((sig.name, FigureOfMerit(r).name))
                continue
            status = signal_status(r, sig.length)
            if status is SignalStatus.VALID:
                value = sig.conversion.raw_to_scaled(r, False)
                text = f"{value:.6g} {sig.unit}" if sig.unit else f"{value:.6g}"
            else:
                text = _IMU_STATUS_TEXT[status]
            out.append((sig.name, text))
        return out

    def signals(self, frame: can.Message, cmd: int) -> list[tuple[str, str]]:
        """(signal name, value with unit) of a data frame of `cmd`, decoded by the DBC."""
        message = self.codec.message_for(cmd)
        # A frame the codec accepted may be shorter than the declared DLC (an older host's
        # 4-byte Set_Input_Torque): its signals are all there, pad the unused tail.
        data = bytes(frame.data[: message.length]).ljust(message.length, b"\0")
        values = message.decode_simple(data, decode_choices=False)
        out = []
        for sig in self._signals[cmd]:
            out.append((sig.name, self._value_text(sig, values[sig.name])))
        return out

    @staticmethod
    def _value_text(sig: _Signal, value: float | int) -> str:
        if sig.name in _ERROR_SIGNALS:
            return errors_text(int(value))
        enum = _ENUM_SIGNALS.get(sig.name)
        if enum is not None:
            try:
                return enum(int(value)).name
            except ValueError:
                return str(int(value))
        if sig.is_float:
            text = f"{value:.6g}" if math.isfinite(value) else str(value)
        else:
            text = str(int(value))
        return f"{text} {sig.unit}" if sig.unit else text

    def line(self, frame: can.Message, t0: float = 0.0) -> str:
        """One decoded frame: time, id, node, message, signals with units."""
        t = (frame.timestamp or 0.0) - t0
        if frame.is_error_frame:
            classes = ",".join(error_frame_classes(frame)) or "unspecified"
            data = bytes(frame.data).hex(" ").upper()
            counters = error_counters(frame)
            tec_rec = f"  tec={counters[0]} rec={counters[1]}" if counters else ""
            return f"{t:12.6f}  ERROR FRAME  {classes}{tec_rec}  data={data or '-'}"
        d = self.codec.decode(frame)
        ident = (
            f"0x{frame.arbitration_id:08X}"
            if frame.is_extended_id
            else f"0x{frame.arbitration_id:03X}"
        )
        if d.kind is FrameKind.EXTENDED_ID:
            imu = self.imu_of(frame)
            data = bytes(frame.data).hex(" ").upper()
            if imu is None:
                return f"{t:12.6f}  {ident}  extended id (not CANSimple)  [{frame.dlc}] {data}"
            name = self.imu_message_name(imu.pgn)
            head = f"{t:12.6f}  {ident}  imu {imu.source_address:<3d} {name:<23s}"
            if imu.kind is ImuFrameKind.RTR:
                return f"{head} RTR request [{frame.dlc}]"
            if imu.kind is ImuFrameKind.BAD_DLC:
                return f"{head} !BAD DLC {frame.dlc}: {data}"
            body = "  ".join(f"{n}={v}" for n, v in self.imu_signals(frame, imu.pgn))
            return f"{head} {body}".rstrip()
        name = self.message_name(d.cmd)
        head = f"{t:12.6f}  {ident}  node {d.node_id:<2d} {name:<24s}"
        if d.kind is FrameKind.RTR:
            return f"{head} RTR request [{frame.dlc}]"
        if d.kind in (FrameKind.OK, FrameKind.NON_FINITE):
            body = "  ".join(f"{n}={v}" for n, v in self.signals(frame, d.cmd))
            if d.kind is FrameKind.NON_FINITE:
                body += "  !NON-FINITE"
            return f"{head} {body}".rstrip()
        data = bytes(frame.data).hex(" ").upper()
        if d.kind is FrameKind.BAD_DLC:
            return f"{head} !BAD DLC {frame.dlc}: {data}"
        if d.kind is FrameKind.UNKNOWN_CMD:
            return f"{head} !unknown command [{frame.dlc}] {data}"
        return f"{head} !{d.kind.value} [{frame.dlc}] {data}"
