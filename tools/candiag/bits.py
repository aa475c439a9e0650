"""Bit-level length of classic CAN 2.0 frames on the wire: CRC-15, bit stuffing, bus time.

Facts from the CAN 2.0 specification (ISO 11898-1, classic frames):

- a data frame with a standard (11-bit) id is SOF(1) ID(11) RTR(1) IDE(1) r0(1) DLC(4)
  DATA(8n) CRC(15), then CRC delimiter(1) ACK slot(1) ACK delimiter(1) EOF(7) and the
  intermission IFS(3) before the next frame may start: 47 + 8n bits before stuffing;
- an extended (29-bit) frame is SOF(1) ID-A(11) SRR(1) IDE(1) ID-B(18) RTR(1) r1(1) r0(1)
  DLC(4) DATA(8n) CRC(15) + the same 13-bit tail: 67 + 8n bits;
- a remote (RTR) frame carries its DLC but no data field; dominant = 0, recessive = 1,
  RTR/SRR/IDE are recessive where the spec says so (RTR=1 on a remote frame, SRR=IDE=1
  on an extended frame), r0/r1 dominant;
- CRC-15 generator x^15+x^14+x^10+x^8+x^7+x^4+x^3+1 (0x4599), register cleared to 0,
  computed over the unstuffed bits SOF..end of data;
- after five equal bits in a row the transmitter inserts one bit of the opposite value;
  the stuff bit counts towards the next run. Stuffing covers SOF..end of CRC sequence;
  the tail from the CRC delimiter on is fixed-form and never stuffed.

Worst case: a stuffable region of g bits holds at most floor((g - 1) / 4) stuff bits
(the first stuff bit needs 5 equal bits, each further one 4 more, because a stuff bit
starts the next run), g = 34 + 8n standard, 54 + 8n extended — the bound used in
response-time analysis of CAN (Davis, Burns, Bril, Lukkien 2007).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import can

__all__ = [
    "CRC15_POLY",
    "FrameBits",
    "TAIL_BITS",
    "crc15",
    "frame_bits",
    "frame_bits_of",
    "stuff",
    "stuff_count",
    "unstuffed_length",
    "worst_case_length",
    "destuff",
]

CRC15_POLY = 0x4599
TAIL_BITS = 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, intermission


def _int_bits(value: int, width: int) -> list[int]:
    """`value` as `width` bits, most significant first (the order CAN transmits)."""
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def crc15(bits: Iterable[int]) -> int:
    """CAN CRC-15 of an unstuffed bit sequence, as the spec's shift-register procedure."""
    reg = 0
    for bit in bits:
        nxt = (bit & 1) ^ ((reg >> 14) & 1)
        reg = (reg << 1) & 0x7FFF
        if nxt:
            reg ^= CRC15_POLY
    return reg


class _Run:
    """The count of equal bits in a row that transmitter and receiver both keep (a stuff
    bit counts: it starts the next run)."""

    __slots__ = ("bit", "length")

    def __init__(self) -> None:
        self.bit = -1
        self.length = 0

    def add(self, bit: int) -> bool:
        """Count ``bit``; True when it is the fifth equal bit in a row (a stuff bit is due)."""
        if bit == self.bit:
            self.length += 1
        else:
            self.bit, self.length = bit, 1
        return self.length == 5


def stuff(bits: Sequence[int]) -> list[int]:
    """Insert a complementary bit after every run of five equal bits (stuff bits included)."""
    out: list[int] = []
    run = _Run()
    for bit in bits:
        out.append(bit)
        if run.add(bit):
            out.append(1 - bit)
            run.add(1 - bit)
    return out


def destuff(bits: Sequence[int]) -> list[int]:
    """Inverse of :func:`stuff` (as a receiver does it); raises on a stuff-rule violation."""
    out: list[int] = []
    run = _Run()
    stuff_due = False
    for bit in bits:
        if stuff_due:
            if bit == run.bit:
                raise ValueError("stuff error: six equal bits in a row")
            run.add(bit)
            stuff_due = False
            continue
        out.append(bit)
        stuff_due = run.add(bit)
    return out


def stuff_count(bits: Sequence[int]) -> int:
    """Number of stuff bits the transmitter inserts into `bits`."""
    return len(stuff(bits)) - len(bits)


def _checked(
    arbitration_id: int, data: bytes, extended: bool, remote: bool, dlc: int | None
) -> tuple[bytes, int, int]:
    """(data field, DLC, RTR bit) of a classic CAN frame; ValueError for what no classic
    frame can carry. ``dlc`` defaults to len(data); a remote frame has no data field."""
    if dlc is None:
        dlc = len(data)
    if not 0 <= dlc <= 15:
        raise ValueError(f"DLC {dlc} outside 0..15")
    if remote:
        data = b""
    elif len(data) > 8:
        raise ValueError("classic CAN carries at most 8 data bytes")
    if not 0 <= arbitration_id < 1 << (29 if extended else 11):
        kind = "extended" if extended else "standard"
        raise ValueError(f"{kind} id 0x{arbitration_id:x} out of range")
    return data, dlc, 1 if remote else 0


def frame_bits(
    arbitration_id: int,
    data: bytes = b"",
    *,
    extended: bool = False,
    remote: bool = False,
    dlc: int | None = None,
) -> list[int]:
    """Unstuffed bits SOF..end of CRC of a classic CAN frame (dominant 0, recessive 1).

    `dlc` defaults to len(data); a remote frame sends its DLC but no data field.
    """
    data, dlc, rtr = _checked(arbitration_id, data, extended, remote, dlc)
    bits = [0]  # SOF
    if extended:
        bits += _int_bits(arbitration_id >> 18, 11)
        bits += [1, 1]  # SRR, IDE
        bits += _int_bits(arbitration_id & 0x3FFFF, 18)
        bits += [rtr, 0, 0]  # RTR, r1, r0
    else:
        bits += _int_bits(arbitration_id, 11)
        bits += [rtr, 0, 0]  # RTR, IDE, r0
    bits += _int_bits(dlc, 4)
    for byte in data:
        bits += _int_bits(byte, 8)
    bits += _int_bits(crc15(bits), 15)
    return bits


def unstuffed_length(n_data: int, *, extended: bool = False) -> int:
    """Bits on the wire of a frame with n_data data bytes before stuffing, IFS included."""
    return (54 if extended else 34) + 8 * n_data + TAIL_BITS


def worst_case_length(n_data: int, *, extended: bool = False) -> int:
    """Upper bound of the on-wire length with the maximum number of stuff bits, IFS included."""
    g = (54 if extended else 34) + 8 * n_data
    return g + TAIL_BITS + (g - 1) // 4


@dataclass(frozen=True, slots=True)
class FrameBits:
    """On-wire length of one frame [bits], IFS included."""

    exact: int  # with the stuff bits this frame's actual content needs
    worst: int  # with the worst-case number of stuff bits for its size
    nominal: int  # without stuffing


def _crc15_table() -> tuple[int, ...]:
    """T[x]: register after shifting 8 zero bits into the register (x << 7) (byte-wise CRC)."""
    table = []
    for x in range(256):
        reg = x << 7
        for _ in range(8):
            top = (reg >> 14) & 1
            reg = (reg << 1) & 0x7FFF
            if top:
                reg ^= CRC15_POLY
        table.append(reg)
    return tuple(table)


_CRC_TABLE = _crc15_table()


def _stuff_bits_in(text: str) -> int:
    """Stuff bits a transmitter inserts into `text` ('0'/'1'); same rule as stuff()."""
    count = 0
    run = 0
    last = ""
    for c in text:
        if c == last:
            run += 1
            if run == 5:
                count += 1
                last = "1" if c == "0" else "0"  # the stuff bit starts the next run
                run = 1
        else:
            last = c
            run = 1
    return count


def frame_bits_of(
    arbitration_id: int,
    data: bytes,
    *,
    extended: bool = False,
    remote: bool = False,
    dlc: int | None = None,
) -> FrameBits:
    """Exact, worst-case and unstuffed on-wire lengths of one frame.

    The same bits as frame_bits() and the same stuffing as stuff(), computed on strings
    with a byte-wise CRC so that the monitor can afford it for every frame of a busy bus
    (tests check it against the bit-by-bit reference).
    """
    data, dlc, rtr = _checked(arbitration_id, data, extended, remote, dlc)
    if extended:
        # SOF 0, ID-A, SRR 1, IDE 1, ID-B, RTR, r1 0, r0 0, DLC
        head = (
            (arbitration_id >> 18) << 27
            | 0b11 << 25
            | (arbitration_id & 0x3FFFF) << 7
            | rtr << 6
            | dlc
        )
        n_head = 39
    else:
        head = arbitration_id << 7 | rtr << 6 | dlc  # SOF 0 on top, IDE 0, r0 0
        n_head = 19
    reg = 0
    for i in range(n_head - 1, -1, -1):
        top = ((head >> i) & 1) ^ ((reg >> 14) & 1)
        reg = (reg << 1) & 0x7FFF
        if top:
            reg ^= CRC15_POLY
    for byte in data:
        reg = ((reg << 8) & 0x7FFF) ^ _CRC_TABLE[((reg >> 7) ^ byte) & 0xFF]
    n = len(data)
    text = format(head, f"0{n_head}b")
    if n:
        text += format(int.from_bytes(data, "big"), f"0{8 * n}b")
    text += format(reg, "015b")
    return FrameBits(
        exact=len(text) + _stuff_bits_in(text) + TAIL_BITS,
        worst=worst_case_length(n, extended=extended),
        nominal=unstuffed_length(n, extended=extended),
    )


def message_bits(frame: can.Message) -> FrameBits:
    """:func:`frame_bits_of` a received python-can frame (busload, monitor). Only the first
    8 data bytes and a DLC of at most 15 are on a classic CAN wire, whatever the interface
    reports."""
    return frame_bits_of(
        frame.arbitration_id,
        bytes(frame.data[:8]),
        extended=frame.is_extended_id,
        remote=frame.is_remote_frame,
        dlc=min(frame.dlc, 15),
    )
