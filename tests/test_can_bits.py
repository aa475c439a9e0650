"""CAN frame bit lengths: CRC-15, bit stuffing and the worst-case bound (tools/candiag/bits.py).

References independent of the implementation: frames worked by hand (below), CRC by
polynomial long division over GF(2) (not the shift register), the codeword property of a
CRC, and an exhaustive search for the most stuff bits a sequence of a given length can need.
"""

from __future__ import annotations

import itertools

from hypothesis import given
from hypothesis import strategies as st

from tools.candiag.bits import (
    TAIL_BITS,
    crc15,
    destuff,
    frame_bits,
    frame_bits_of,
    stuff,
    stuff_count,
    unstuffed_length,
    worst_case_length,
)

GENERATOR = (1 << 15) | 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1


def crc_by_division(bits: list[int]) -> int:
    """Remainder of M(x) * x^15 divided by the generator, by schoolbook long division."""
    value = 0
    for b in bits:
        value = (value << 1) | b
    value <<= 15
    length = value.bit_length()
    for shift in range(length - 16, -1, -1):
        if value >> (shift + 15) & 1:
            value ^= GENERATOR << shift
    return value


def bits_of(text: str) -> list[int]:
    return [int(c) for c in text.replace(" ", "")]


def test_crc_of_a_frame_worked_by_hand():
    """Standard data frame, id 0x001, DLC 0, no data.

    Bits SOF..DLC (19): SOF 0 | id 000 0000 0001 | RTR 0 IDE 0 r0 0 | DLC 0000.
    As a polynomial the only set bit is the id's last bit, followed by 7 bits, so
    M(x) = x^7 and the CRC is x^7 * x^15 = x^22 mod G(x). With G = x^15 + 0x4599:
      x^15 = 0x4599
      x^16 = x * 0x4599 = 0x8B32 -> bit 15 set: 0x0B32 ^ 0x4599 = 0x4EAB
      x^17 = 0x9D56 -> 0x1D56 ^ 0x4599 = 0x58CF
      x^18 = 0xB19E -> 0x319E ^ 0x4599 = 0x7407
      x^19 = 0xE80E -> 0x680E ^ 0x4599 = 0x2D97
      x^20 = 0x5B2E (bit 15 clear)
      x^21 = 0xB65C -> 0x365C ^ 0x4599 = 0x73C5
      x^22 = 0xE78A -> 0x678A ^ 0x4599 = 0x2213
    """
    bits = frame_bits(0x001, b"")
    assert bits[:19] == bits_of("0 00000000001 000 0000")
    assert crc15(bits[:19]) == 0x2213
    assert bits[19:] == bits_of("010 0010 0001 0011")  # 0x2213 in 15 bits, MSB first


def test_crc_of_all_zero_frame_is_zero():
    """id 0, DLC 0: all 19 bits zero, and a CRC register cleared to 0 stays 0."""
    assert frame_bits(0x000, b"") == [0] * 34


def test_stuffing_of_the_frames_worked_by_hand():
    """id 0x001, DLC 0 (bits from the test above), stuffed SOF..CRC:

      0 0000 [1]  00000 ... first five zeros (SOF + 4 id bits) -> stuff 1
      00000 [1]           id bits 5..9 -> stuff 1
      0 1                 id bit 10, then the id's 1
      000 00 [1] 00       RTR IDE r0 and DLC 0000 give seven zeros -> stuff 1 after five
      010001000010011     CRC: its first 0 joins the two zeros left after the stuff
                          bit (a run of three); nowhere five equal bits -> no stuff
    -> 34 + 3 = 37 bits, + 13 tail bits = 50 on the wire.

    id 0, DLC 0: 34 zeros -> a stuff bit after every fifth: 6 stuff bits, 40 + 13 = 53.
    """
    bits = frame_bits(0x001, b"")
    expected = bits_of("00000 1 00000 1 0 1 00000 1 00 010001000010011")
    assert stuff(bits) == expected
    assert frame_bits_of(0x001, b"").exact == 50
    assert frame_bits_of(0x000, b"").exact == 53
    assert stuff_count([0] * 34) == 6


def test_stuff_bit_starts_the_next_run():
    """00000 11111 1: the stuff 1 after the zeros joins the four ones that follow."""
    assert stuff(bits_of("00000 1111 1")) == bits_of("00000 1 1111 0 1")


@given(st.lists(st.integers(0, 1), min_size=1, max_size=120))
def test_crc_matches_long_division(bits):
    assert crc15(bits) == crc_by_division(bits)


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_message_followed_by_its_crc_divides_evenly(ident, data):
    """A CRC codeword (message + CRC) has remainder 0: what a receiver checks."""
    bits = frame_bits(ident, data)
    assert crc15(bits) == 0


@given(
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
    st.booleans(),
    st.booleans(),
)
def test_stuffed_frames_are_valid_and_bounded(ident, data, extended, remote):
    if not extended:
        ident &= 0x7FF
    bits = frame_bits(ident, data, extended=extended, remote=remote)
    stuffed = stuff(bits)
    assert destuff(stuffed) == bits
    runs = [len(list(g)) for _, g in itertools.groupby(stuffed)]
    assert max(runs) <= 5
    n = 0 if remote else len(data)
    lengths = frame_bits_of(ident, data, extended=extended, remote=remote)
    assert len(bits) + TAIL_BITS == lengths.nominal == unstuffed_length(n, extended=extended)
    assert lengths.nominal <= lengths.exact <= lengths.worst


@given(
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
    st.booleans(),
    st.booleans(),
    st.integers(0, 15),
)
def test_fast_length_equals_the_bit_by_bit_reference(ident, data, extended, remote, dlc):
    """frame_bits_of (strings, byte-wise CRC) against frame_bits + stuff (lists, shift
    register), for data and remote frames of any DLC."""
    if not extended:
        ident &= 0x7FF
    if not remote:
        dlc = len(data)
    bits = frame_bits(ident, data, extended=extended, remote=remote, dlc=dlc)
    fast = frame_bits_of(ident, data, extended=extended, remote=remote, dlc=dlc)
    assert fast.exact == len(stuff(bits)) + TAIL_BITS


def test_worst_case_stuffing_bound_is_exact_for_short_sequences():
    """Exhaustive: the most stuff bits any sequence of L bits needs is floor((L - 1) / 4)."""
    for length in range(1, 17):
        most = max(stuff_count(seq) for seq in itertools.product((0, 1), repeat=length))
        assert most == (length - 1) // 4, length


def test_worst_case_lengths_of_classic_frames():
    """Standard frames: 8n + 47 + floor((34 + 8n - 1) / 4); extended: 8n + 67 +
    floor((54 + 8n - 1) / 4). 8 data bytes: 135 and 160 bits (IFS included)."""
    assert worst_case_length(8) == 135
    assert worst_case_length(0) == 55
    assert worst_case_length(8, extended=True) == 160
    assert worst_case_length(4) == 32 + 47 + (34 + 32 - 1) // 4


def test_remote_frame_carries_dlc_but_no_data():
    bits = frame_bits(0x01C, b"\xff" * 8, remote=True, dlc=8)
    assert len(bits) == 34
    assert bits[12] == 1  # RTR recessive
    assert bits[15:19] == [1, 0, 0, 0]  # DLC 8
