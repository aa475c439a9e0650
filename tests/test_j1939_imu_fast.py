"""The IMU codec's struct fast path agrees with cantools on j1939_imu.dbc, bit for bit.

The fast path is compiled from the DBC's signals (diffbot_hw.protocol.j1939_imu._Group);
here its encode and decode are compared with the generic cantools path of the same codec
(the layout switched off) over random payloads and values, including J1939's indicator
ranges, NaN, infinities, the clamps and every figure of merit.
"""

from __future__ import annotations

import math
import random
import struct

import can
import pytest

from diffbot_hw.protocol.j1939_imu import (
    PGN_ACCS,
    PGN_ARI,
    FigureOfMerit,
    ImuAccel,
    ImuCodec,
    ImuRate,
    SignalStatus,
)

FAST = ImuCodec()
SLOW = ImuCodec()
for _group in SLOW._groups.values():
    _group.fast = None


def _bits(v):
    """Comparable form (NaN == NaN, -0.0 != 0.0; enums by value and type)."""
    if isinstance(v, float):
        return struct.pack("<d", v)
    if isinstance(v, tuple):
        return tuple(_bits(x) for x in v)
    return (type(v).__name__, v)


def _fields(msg):
    return (type(msg).__name__, _bits(msg.values), _bits(msg.fom), _bits(msg.latency),
            _bits(msg.status))  # fmt: skip


def test_the_dbc_gives_both_groups_a_fast_layout():
    for pgn in (PGN_ARI, PGN_ACCS):
        assert FAST._groups[pgn].fast is not None
        assert FAST._groups[pgn].fast.size == FAST.message_for(pgn).length


@pytest.mark.parametrize("pgn", [PGN_ARI, PGN_ACCS], ids=["ARI", "ACCS"])
def test_decode_matches_cantools_on_random_payloads(pgn):
    rng = random.Random(pgn)
    fid = FAST.id_for(pgn)
    edges = [0, 1, 0x7D00, 0xFAFF, 0xFB00, 0xFDFF, 0xFE00, 0xFEFF, 0xFF00, 0xFFFF]
    for k in range(3000):
        if k < 400:
            vals = [rng.choice(edges) for _ in range(3)]
            b6 = rng.getrandbits(8)
            b7 = rng.choice([0, 1, 0xFA, 0xFB, 0xFD, 0xFE, 0xFF, rng.getrandbits(8)])
            data = struct.pack("<HHHBB", *vals, b6, b7)
        else:
            data = bytes(rng.getrandbits(8) for _ in range(8))
        frame = can.Message(arbitration_id=fid, is_extended_id=True, data=data)
        got, ref = FAST.decode(frame), SLOW.decode(frame)
        assert got.kind is ref.kind and got.pgn == ref.pgn
        assert _fields(got.msg) == _fields(ref.msg), data.hex()


def _values(rng, cls):
    full = 252.0 * math.pi / 180.0 if cls is ImuRate else 323.0
    pick = rng.random()
    if pick < 0.1:
        return rng.choice([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e300])
    if pick < 0.2:
        return rng.choice([-1, 1]) * full * rng.uniform(0.99, 1.01)
    return rng.uniform(-full, full)


@pytest.mark.parametrize("cls", [ImuRate, ImuAccel], ids=lambda c: c.__name__)
def test_encode_matches_cantools(cls):
    rng = random.Random(11)
    foms = list(FigureOfMerit)
    statuses = list(SignalStatus)
    for k in range(3000):
        fom = tuple(rng.choice(foms) for _ in range(3))
        status = (
            tuple(rng.choice(statuses) for _ in range(3))
            if k % 5 == 0
            else (SignalStatus.VALID,) * 3
        )
        latency = rng.choice(
            [None, math.nan, -0.001, 0.0, 0.0002, 0.00025, 0.0125, 0.125, 0.2, rng.random() * 0.13]
        )
        msg = cls(*(_values(rng, cls) for _ in range(3)), fom, latency, status)
        a, b = FAST.encode(msg), SLOW.encode(msg)
        assert bytes(a.data) == bytes(b.data), msg
        assert (a.arbitration_id, a.is_extended_id, a.dlc) == (
            b.arbitration_id,
            b.is_extended_id,
            b.dlc,
        )


def test_round_trip_through_the_fast_path_is_the_cantools_round_trip():
    rng = random.Random(3)
    for _ in range(500):
        msg = ImuRate(*(rng.uniform(-4.0, 4.0) for _ in range(3)), latency=rng.random() * 0.1)
        fast = FAST.decode(FAST.encode(msg))
        slow = SLOW.decode(SLOW.encode(msg))
        assert _fields(fast.msg) == _fields(slow.msg)


_MESSAGE_SLOTS = [s for s in can.Message.__slots__ if s != "__weakref__"]


def test_encode_builds_the_frame_the_keyword_constructor_builds():
    # the fast path passes can.Message's parameters by position: every attribute as with
    # keywords (the cantools path's frame, built with keywords, is the reference)
    for msg in (ImuRate(0.1, -0.2, 0.3), ImuAccel(1.0, 2.0, 9.81, latency=0.004)):
        frame, ref = FAST.encode(msg), SLOW.encode(msg)
        assert type(frame.data) is bytearray
        assert {s: getattr(frame, s) for s in _MESSAGE_SLOTS} == {
            s: getattr(ref, s) for s in _MESSAGE_SLOTS
        }
