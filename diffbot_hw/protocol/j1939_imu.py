"""Typed encode/decode of the IMU's SAE J1939 frames, with j1939_imu.dbc as the only layout.

Two parameter groups, as vehicle CAN IMUs send them (DESIGN.md, "A gyro on the bus"):
  Angular Rate (ARI), PGN 61482 (0xF02A): rate x, y, z, u16 at 1/128 deg/s, offset -250.
  Acceleration Sensor (ACCS), PGN 61485 (0xF02D): x, y, z, u16 at 0.01 m/s², offset -320.
Bytes 6-7 of both: three 2-bit figures of merit (x, y, z; 0 fully functional, 1 degraded,
2 error, 3 not available), two reserved bits sent as 1s, and the measurement latency at
0.5 ms per bit.

29-bit id = priority << 26 | PGN << 8 | source address. The DBC lists the messages of
priority 3 from source address 0x80; the codec uses them as the layout for any priority and
any source address, and matches received ids by PGN and source address whatever their
priority (J1939 lets a network retune priorities).

J1939 reserves the top of every range: a 16-bit value 0xFB00-0xFDFF is reserved,
0xFE00-0xFEFF an error indicator and 0xFF00-0xFFFF "not available" (8-bit: 0xFB-0xFD,
0xFE, 0xFF). Decoding never turns those into numbers: the value is NaN and the axis's
`SignalStatus` says which it was. Encoding clamps finite values to the published range
(a saturated sensor reports its full scale) and sends NaN as "not available".

The API speaks SI: rates in rad/s, accelerations in m/s², latency in s. The DBC keeps the
published units (deg/s, m/s², ms), so `cantools decode` on a log shows what a J1939 tool
shows.
"""

from __future__ import annotations

import math
import struct
from enum import Enum, IntEnum
from importlib import resources
from typing import NamedTuple

import can
import cantools

from diffbot_hw.protocol.frozen import tuple_new

__all__ = [
    "DEFAULT_PRIORITY",
    "DEFAULT_SOURCE_ADDRESS",
    "FigureOfMerit",
    "ImuAccel",
    "ImuCodec",
    "ImuDecoded",
    "ImuFrameKind",
    "ImuRate",
    "PGN_ACCS",
    "PGN_ARI",
    "SignalStatus",
    "default_imu_dbc_path",
    "j1939_id",
    "signal_status",
    "split_j1939_id",
]

PGN_ARI = 0xF02A  # 61482
PGN_ACCS = 0xF02D  # 61485
DEFAULT_PRIORITY = 3
DEFAULT_SOURCE_ADDRESS = 0x80  # first address of J1939's self-configurable range
_LAYOUT_SOURCE_ADDRESS = 0x80  # the address the DBC's ids carry
_PDU2_MIN_PF = 240
_AXES = ("X", "Y", "Z")


def j1939_id(priority: int, pgn: int, source_address: int) -> int:
    """29-bit id priority << 26 | PGN << 8 | source address."""
    if not 0 <= priority <= 7:
        raise ValueError(f"J1939 priority {priority} outside 0..7")
    if not 0 <= pgn <= 0x3FFFF:
        raise ValueError(f"PGN {pgn} outside 0..0x3FFFF")
    if not 0 <= source_address <= 0xFF:
        raise ValueError(f"J1939 source address {source_address} outside 0..255")
    return (priority << 26) | (pgn << 8) | source_address


def split_j1939_id(arbitration_id: int) -> tuple[int, int, int]:
    """(priority, PGN, source address) of a 29-bit id. For a PDU1 (destination-specific,
    PF < 240) group the destination byte is not part of the PGN and is cleared."""
    priority = (arbitration_id >> 26) & 0x7
    pgn = (arbitration_id >> 8) & 0x3FFFF
    if (pgn >> 8) & 0xFF < _PDU2_MIN_PF:
        pgn &= 0x3FF00
    return priority, pgn, arbitration_id & 0xFF


class SignalStatus(IntEnum):
    """What a J1939 value slot carried."""

    VALID = 0
    ERROR = 1  # error indicator range (0xFExx, 0xFE)
    NOT_AVAILABLE = 2  # 0xFFxx, 0xFF
    RESERVED = 3  # 0xFB00-0xFDFF, 0xFB-0xFD: no transmitter should send it


class FigureOfMerit(IntEnum):
    """The sensor's own verdict on one axis (2-bit field)."""

    FULLY_FUNCTIONAL = 0
    DEGRADED = 1
    ERROR = 2
    NOT_AVAILABLE = 3


#: The status and figures of merit of a frame with every axis valid and fully functional:
#: the decoder returns these very tuples for such a frame (a receiver may test identity).
ALL_VALID = _VALID3 = (SignalStatus.VALID,) * 3
ALL_OK = _FOM_OK3 = (FigureOfMerit.FULLY_FUNCTIONAL,) * 3


class _Triad(NamedTuple):
    """What ARI and ACCS both carry: a value per sensor axis x, y, z (NaN where its status
    is not VALID), a figure of merit and a status per axis, and latency [s] or None (not
    available). A subclass names its PGN, its DBC signal prefix and its SI -> DBC scale.

    Immutable; a NamedTuple rather than a frozen dataclass: every IMU frame is one (the
    plant encodes two a cycle, the host decodes them), and one tuple costs ~1.6k
    instructions against ~6.3k for a frozen dataclass's six slot stores, even
    protocol.frozen.fast_init's (issue 14, bench/host_frames.py). Compared as tuples."""

    x: float
    y: float
    z: float
    fom: tuple[FigureOfMerit, FigureOfMerit, FigureOfMerit] = _FOM_OK3
    latency: float | None = None
    status: tuple[SignalStatus, SignalStatus, SignalStatus] = _VALID3

    @property
    def values(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)


class ImuRate(_Triad):
    """Angular rate about the sensor's x, y, z axes [rad/s] (ARI, PGN 61482)."""

    __slots__ = ()
    PGN = PGN_ARI
    PREFIX = "Rate"
    TO_DBC = 180.0 / math.pi  # rad/s -> deg/s


class ImuAccel(_Triad):
    """Specific force along the sensor's x, y, z axes [m/s²] (ACCS, PGN 61485): what an
    accelerometer measures, a − g, so a sensor at rest with z up reads +9.81 on z."""

    __slots__ = ()
    PGN = PGN_ACCS
    PREFIX = "Accel"
    TO_DBC = 1.0


class ImuFrameKind(Enum):
    """Classification of a received frame by the IMU codec."""

    OK = "ok"  # one of the IMU's groups from the configured source address
    OTHER = "other"  # standard id, another PGN or another source address
    RTR = "rtr"
    BAD_DLC = "bad_dlc"
    ERROR_FRAME = "error_frame"
    MALFORMED = "malformed"


class ImuDecoded(NamedTuple):
    """Result of ImuCodec.decode: pgn and source_address are -1 where the frame has none;
    msg is an ImuRate or ImuAccel for OK, else None."""

    kind: ImuFrameKind
    pgn: int
    source_address: int
    msg: ImuRate | ImuAccel | None


def default_imu_dbc_path() -> str:
    """Path of the IMU DBC shipped in this package."""
    return str(resources.files(__package__).joinpath("j1939_imu.dbc"))


def _status16(raw: int) -> SignalStatus:
    if raw < 0xFB00:
        return SignalStatus.VALID
    if raw >= 0xFF00:
        return SignalStatus.NOT_AVAILABLE
    if raw >= 0xFE00:
        return SignalStatus.ERROR
    return SignalStatus.RESERVED


def _status8(raw: int) -> SignalStatus:
    if raw <= 0xFA:
        return SignalStatus.VALID
    if raw == 0xFF:
        return SignalStatus.NOT_AVAILABLE
    if raw == 0xFE:
        return SignalStatus.ERROR
    return SignalStatus.RESERVED


def signal_status(raw: int, length: int) -> SignalStatus:
    """What a raw J1939 value of `length` bits (8 or 16) carried."""
    return _status16(raw) if length == 16 else _status8(raw)


_RAW16 = {SignalStatus.NOT_AVAILABLE: 0xFFFF, SignalStatus.ERROR: 0xFE00}
_RAW8 = {SignalStatus.NOT_AVAILABLE: 0xFF, SignalStatus.ERROR: 0xFE}


class _Group:
    """One parameter group: its cantools Message, value/FOM/latency signals and type, and
    (where the DBC's layout allows one) the struct fast path compiled from those signals."""

    __slots__ = (
        "cls", "message", "values", "foms", "latency", "reserved", "lo", "hi",
        "fast", "scales", "offsets", "fom_shifts", "fom_mask", "reserved_bits", "lat_scale",
        "lat_offset", "lat_lo", "lat_hi", "to_si", "to_dbc", "length",
    )  # fmt: skip

    def __init__(self, cls: type, message: cantools.database.Message) -> None:
        self.cls = cls
        self.message = message
        self.length = message.length  # (a cantools property: read once, not per frame)
        p = cls.PREFIX
        by_name = {s.name: s for s in message.signals}
        try:
            self.values = tuple(by_name[f"{p}_{a}"] for a in _AXES)
            self.foms = tuple(by_name[f"{p}_{a}_FOM"] for a in _AXES)
            self.latency = by_name[f"{p}_Latency"]
            self.reserved = by_name[f"{p}_Reserved"]
        except KeyError as exc:
            raise ValueError(f"DBC message {message.name} lacks signal {exc}") from None
        self.lo = tuple(float(s.minimum) for s in self.values)
        self.hi = tuple(float(s.maximum) for s in self.values)
        self.to_dbc = cls.TO_DBC
        self.to_si = 1.0 / cls.TO_DBC
        self.scales = tuple(s.conversion.scale for s in self.values)
        self.offsets = tuple(s.conversion.offset for s in self.values)
        lat = self.latency
        self.lat_scale, self.lat_offset = lat.conversion.scale, lat.conversion.offset
        self.lat_lo, self.lat_hi = float(lat.minimum), float(lat.maximum)
        self.fom_shifts = tuple(s.start - 48 for s in self.foms)
        self.fom_mask = sum(3 << k for k in self.fom_shifts)
        self.reserved_bits = 3 << (self.reserved.start - 48)
        # Every frame of the IMU goes through encode (plant) and decode (host): cantools'
        # generic bit packing cost ~15 us a frame, struct ~2 (tests/test_j1939_imu_fast.py
        # checks the two agree bit for bit on this DBC).
        self.fast = _fast_layout(message, self.values, self.foms, self.reserved, lat)


# Bytes 0-5: three u16 values; byte 6: three 2-bit figures of merit and 2 reserved bits;
# byte 7: the u8 latency. The DBC must say exactly that for the fast path to be used.
_FAST = struct.Struct("<HHHBB")


def _fast_layout(message, values, foms, reserved, latency) -> struct.Struct | None:
    """_FAST if `message`'s signals lay out as it does (little-endian, unsigned, integer
    scaling handled by the caller), else None (cantools then encodes and decodes)."""
    sigs = (*values, *foms, reserved, latency)
    if message.length != _FAST.size or len(message.signals) != len(sigs):
        return None
    if any(s.byte_order != "little_endian" or s.is_signed or s.is_float for s in sigs):
        return None
    if [(s.start, s.length) for s in values] != [(0, 16), (16, 16), (32, 16)]:
        return None
    bits = sorted((s.start, s.length) for s in (*foms, reserved))
    if [length for _, length in bits] != [2] * 4 or [b for b, _ in bits] != [48, 50, 52, 54]:
        return None
    if (latency.start, latency.length) != (56, 8):
        return None
    return _FAST


_FOM_BY_VALUE = tuple(FigureOfMerit(i) for i in range(4))
_VALID = SignalStatus.VALID


def _raw16(value: float, status: SignalStatus, group: _Group, i: int) -> int:
    """Axis i's raw u16 on the fast path: the indicator its status asks for, "not
    available" for NaN, else the value clamped to the published range and scaled as
    cantools converts ((scaled - offset) / scale, rounded)."""
    if status is not _VALID and status in _RAW16:
        return _RAW16[status]
    if math.isnan(value):
        return 0xFFFF
    scaled = value * group.to_dbc
    lo, hi = group.lo[i], group.hi[i]
    scaled = lo if lo > scaled else scaled  # max(scaled, lo)
    scaled = hi if hi < scaled else scaled  # min(scaled, hi)
    return round((scaled - group.offsets[i]) / group.scales[i])  # (round of a float: an int)


_OK = ImuFrameKind.OK
_Message = can.Message


class ImuCodec:
    """Encode ImuRate/ImuAccel to 29-bit frames from `source_address` and decode received
    frames back, with the DBC as the layout and scaling."""

    def __init__(
        self,
        source_address: int = DEFAULT_SOURCE_ADDRESS,
        *,
        priority: int = DEFAULT_PRIORITY,
        dbc_path: str | None = None,
    ) -> None:
        j1939_id(priority, PGN_ARI, source_address)  # validates both
        self.source_address = int(source_address)
        self.priority = int(priority)
        self.dbc_path = dbc_path or default_imu_dbc_path()
        self.database = cantools.database.load_file(self.dbc_path, strict=True)
        self._groups: dict[int, _Group] = {}
        for cls in (ImuRate, ImuAccel):
            fid = j1939_id(DEFAULT_PRIORITY, cls.PGN, _LAYOUT_SOURCE_ADDRESS)
            try:
                message = self.database.get_message_by_frame_id(fid)
            except KeyError:
                raise ValueError(f"{self.dbc_path}: no message for PGN 0x{cls.PGN:04X}") from None
            self._groups[cls.PGN] = _Group(cls, message)
        self.rate_id = self.id_for(PGN_ARI)
        self.accel_id = self.id_for(PGN_ACCS)
        self._ids = {PGN_ARI: self.rate_id, PGN_ACCS: self.accel_id}
        # The ids of this codec's groups from its source address met so far (any priority:
        # at most 8 per group) -> (group, PGN, source address), as split_j1939_id found them.
        self._own: dict[int, tuple[_Group, int, int]] = {}

    def id_for(self, pgn: int, source_address: int | None = None) -> int:
        """29-bit id of `pgn` from `source_address` (default: the codec's) at its priority."""
        sa = self.source_address if source_address is None else source_address
        return j1939_id(self.priority, pgn, sa)

    def message_for(self, pgn: int) -> cantools.database.Message:
        """The cantools Message that lays out `pgn` (PGN_ARI or PGN_ACCS)."""
        return self._groups[pgn].message

    def match(self, frame: can.Message) -> int | None:
        """PGN_ARI or PGN_ACCS if `frame` is one of the IMU's groups from the codec's source
        address, at any priority; else None."""
        if not frame.is_extended_id or frame.is_error_frame:
            return None
        fid = frame.arbitration_id
        if fid & 0xFF != self.source_address:
            return None
        pgn = (fid >> 8) & 0x3FFFF
        return pgn if pgn in self._groups else None

    def encode(self, msg: ImuRate | ImuAccel) -> can.Message:
        """Extended frame carrying `msg` from the codec's source address.

        Finite values are clamped to the published range; NaN is sent as "not available";
        a status of ERROR or NOT_AVAILABLE sends that indicator whatever the value.
        latency None is "not available", else clamped to 0..125 ms."""
        group = self._groups[msg.PGN]
        if group.fast is not None:
            data = self._encode_fast(group, msg)
            # can.Message's parameters in order (timestamp, arbitration_id, is_extended_id,
            # is_remote_frame, is_error_frame, channel, dlc, data): keywords cost a third
            # more, on two frames a cycle
            return _Message(0.0, self._ids[msg.PGN], True, False, False, None, 8, data)
        raw: dict[str, int] = {}
        for i, sig in enumerate(group.values):
            value = msg.values[i]
            status = msg.status[i]
            if status in _RAW16:
                raw[sig.name] = _RAW16[status]
            elif math.isnan(value):
                raw[sig.name] = _RAW16[SignalStatus.NOT_AVAILABLE]
            else:
                scaled = min(max(value * msg.TO_DBC, group.lo[i]), group.hi[i])
                raw[sig.name] = int(sig.conversion.numeric_scaled_to_raw(scaled))
        for sig, fom in zip(group.foms, msg.fom, strict=True):
            raw[sig.name] = int(fom)
        raw[group.reserved.name] = 3
        lat = group.latency
        if msg.latency is None or math.isnan(msg.latency):
            raw[lat.name] = _RAW8[SignalStatus.NOT_AVAILABLE]
        else:
            ms = min(max(msg.latency * 1000.0, float(lat.minimum)), float(lat.maximum))
            raw[lat.name] = int(lat.conversion.numeric_scaled_to_raw(ms))
        # Not strict: the J1939 indicators (0xFExx, 0xFFxx) lie outside the physical range.
        data = group.message.encode(raw, scaling=False, strict=False)
        return can.Message(
            arbitration_id=self.id_for(msg.PGN), is_extended_id=True, data=data, dlc=len(data)
        )

    def decode(self, frame: can.Message, *, any_source: bool = False) -> ImuDecoded:
        """Classify and decode one received frame. Never raises. any_source: accept the
        IMU's groups from every source address (diagnostic tools looking for IMUs)."""
        try:
            if frame.is_error_frame:
                return ImuDecoded(ImuFrameKind.ERROR_FRAME, -1, -1, None)
            if not frame.is_extended_id:
                return ImuDecoded(ImuFrameKind.OTHER, -1, -1, None)
            fid = frame.arbitration_id
            own = self._own.get(fid)
            if own is not None:
                group, pgn, sa = own
            else:
                _, pgn, sa = split_j1939_id(fid)
                group = self._groups.get(pgn)
                if group is None or (sa != self.source_address and not any_source):
                    return ImuDecoded(ImuFrameKind.OTHER, pgn, sa, None)
                if sa == self.source_address:
                    self._own[fid] = (group, pgn, sa)
            if frame.is_remote_frame:
                return ImuDecoded(ImuFrameKind.RTR, pgn, sa, None)
            data = frame.data
            if len(data) < group.length:
                return ImuDecoded(ImuFrameKind.BAD_DLC, pgn, sa, None)
            if group.fast is not None:  # (struct reads the frame's buffer in place)
                # ImuDecoded(...) without its generated __new__ (a Python call around this
                # very tuple.__new__): every frame of the IMU comes here.
                msg = self._decode_fast(group, data)
                return tuple_new(ImuDecoded, (_OK, pgn, sa, msg))
            data = bytes(data)
            raw = group.message.decode_simple(
                data[: group.message.length], decode_choices=False, scaling=False
            )
            return ImuDecoded(ImuFrameKind.OK, pgn, sa, self._typed(group, raw))
        except Exception:  # the receive path must never raise
            return ImuDecoded(ImuFrameKind.MALFORMED, -1, -1, None)

    @staticmethod
    def _encode_fast(group: _Group, msg: ImuRate | ImuAccel) -> bytes:
        """encode's bytes by struct: the same clamping and rounding as cantools' conversion
        ((scaled - offset) / scale, rounded) on the DBC's scale and offset. The three
        axes written out (the plant sends two frames a cycle)."""
        status = msg.status
        foms = msg.fom
        shifts = group.fom_shifts
        # (an IntEnum shifts as its int)
        bits = group.reserved_bits | foms[0] << shifts[0] | foms[1] << shifts[1]
        bits |= foms[2] << shifts[2]
        lat = msg.latency
        if lat is None or math.isnan(lat):
            lat_raw = 0xFF
        else:
            ms = lat * 1000.0
            ms = group.lat_lo if group.lat_lo > ms else ms  # max(ms, lat_lo)
            ms = group.lat_hi if group.lat_hi < ms else ms  # min(ms, lat_hi)
            lat_raw = round((ms - group.lat_offset) / group.lat_scale)  # (an int)
        return group.fast.pack(
            _raw16(msg.x, status[0], group, 0),
            _raw16(msg.y, status[1], group, 1),
            _raw16(msg.z, status[2], group, 2),
            bits,
            lat_raw,
        )

    @staticmethod
    def _decode_fast(group: _Group, data: bytes | bytearray) -> ImuRate | ImuAccel:
        """_typed of a struct unpack: raw * scale + offset, as cantools scales."""
        r0, r1, r2, bits, lat_raw = group.fast.unpack_from(data)
        to_si = group.to_si
        sc, off = group.scales, group.offsets
        if r0 < 0xFB00 and r1 < 0xFB00 and r2 < 0xFB00:
            status = _VALID3
            x = (r0 * sc[0] + off[0]) * to_si
            y = (r1 * sc[1] + off[1]) * to_si
            z = (r2 * sc[2] + off[2]) * to_si
        else:
            status = (_status16(r0), _status16(r1), _status16(r2))
            x, y, z = (
                (r * sc[i] + off[i]) * to_si if status[i] is SignalStatus.VALID else math.nan
                for i, r in enumerate((r0, r1, r2))
            )
        sh = group.fom_shifts
        fom = (
            _FOM_OK3
            if bits & group.fom_mask == 0
            else tuple(_FOM_BY_VALUE[(bits >> sh[k]) & 3] for k in range(3))
        )
        latency = (
            (lat_raw * group.lat_scale + group.lat_offset) / 1000.0 if lat_raw <= 0xFA else None
        )
        # group.cls(x, y, z, fom, latency, status) without its generated __new__
        return tuple_new(group.cls, (x, y, z, fom, latency, status))

    @staticmethod
    def _typed(group: _Group, raw: dict) -> ImuRate | ImuAccel:
        values = []
        status = []
        to_si = 1.0 / group.cls.TO_DBC
        for sig in group.values:
            r = int(raw[sig.name])
            st = _status16(r)
            status.append(st)
            valid = st is SignalStatus.VALID
            values.append(sig.conversion.raw_to_scaled(r, False) * to_si if valid else math.nan)
        fom = tuple(FigureOfMerit(int(raw[s.name])) for s in group.foms)
        lat_raw = int(raw[group.latency.name])
        latency = (
            group.latency.conversion.raw_to_scaled(lat_raw, False) / 1000.0
            if _status8(lat_raw) is SignalStatus.VALID
            else None
        )
        return group.cls(values[0], values[1], values[2], fom, latency, tuple(status))
