"""The IMU's J1939 codec against frames worked out by hand from the published scaling.

ARI: raw = (deg/s + 250) * 128; ACCS: raw = (m/s² + 320) / 0.01; both u16 little-endian.
Byte 6: FOM x (bits 0-1), y (2-3), z (4-5), reserved 11 (6-7); byte 7: latency, 0.5 ms/bit.
"""

from __future__ import annotations

import math

import can
import pytest

from diffbot_hw.protocol.j1939_imu import (
    PGN_ACCS,
    PGN_ARI,
    FigureOfMerit,
    ImuAccel,
    ImuCodec,
    ImuFrameKind,
    ImuRate,
    SignalStatus,
    j1939_id,
    split_j1939_id,
)

FOM = FigureOfMerit


@pytest.fixture(scope="module")
def codec() -> ImuCodec:
    return ImuCodec()


def frame(fid: int, data: bytes, *, extended: bool = True) -> can.Message:
    return can.Message(arbitration_id=fid, is_extended_id=extended, data=data, dlc=len(data))


def test_ids_by_hand():
    # priority 3 = 0b011 -> 0x0C000000; PGN 0xF02A -> 0x00F02A00; SA 0x80.
    assert j1939_id(3, PGN_ARI, 0x80) == 0x0CF02A80
    assert j1939_id(3, PGN_ACCS, 0x80) == 0x0CF02D80
    assert j1939_id(6, PGN_ARI, 0x2A) == 0x18F02A2A
    assert split_j1939_id(0x18F02A2A) == (6, PGN_ARI, 0x2A)
    # PDU1 (PF 0xEA < 240): the destination byte 0x17 is not part of the PGN.
    assert split_j1939_id(0x18EA1780) == (6, 0xEA00, 0x80)
    for bad in ((8, PGN_ARI, 0), (3, PGN_ARI, 256), (3, 0x40000, 0)):
        with pytest.raises(ValueError):
            j1939_id(*bad)


def test_encode_rate_by_hand(codec):
    # x 0 deg/s -> 32000 = 0x7D00; y -250 -> 0; z +10 -> 33280 = 0x8200;
    # FOM y degraded -> 0b01 << 2 = 0x04, | reserved 0xC0 = 0xC4; latency 5 ms -> 10 = 0x0A.
    msg = ImuRate(
        0.0,
        math.radians(-250.0),
        math.radians(10.0),
        fom=(FOM.FULLY_FUNCTIONAL, FOM.DEGRADED, FOM.FULLY_FUNCTIONAL),
        latency=0.005,
    )
    out = codec.encode(msg)
    assert out.is_extended_id
    assert out.arbitration_id == 0x0CF02A80
    assert bytes(out.data) == bytes([0x00, 0x7D, 0x00, 0x00, 0x00, 0x82, 0xC4, 0x0A])
    back = codec.decode(out)
    assert back.kind is ImuFrameKind.OK and back.pgn == PGN_ARI and back.source_address == 0x80
    assert back.msg.values == pytest.approx(msg.values, abs=1e-12)
    assert back.msg.fom == msg.fom and back.msg.latency == pytest.approx(0.005)


def test_rate_resolution_by_hand(codec):
    # 1.5 deg/s -> 251.5 * 128 = 32192 = 0x7DC0; -0.0078125 deg/s (one bit) -> 0x7CFF.
    out = codec.encode(ImuRate(math.radians(1.5), math.radians(-1 / 128), 0.0))
    assert bytes(out.data[:6]) == bytes([0xC0, 0x7D, 0xFF, 0x7C, 0x00, 0x7D])
    assert out.data[7] == 0xFF  # latency None: not available


def test_encode_accel_by_hand(codec):
    # 9.81 -> 32981 = 0x80D5; -0.5 -> 31950 = 0x7CCE; 0 -> 32000 = 0x7D00.
    out = codec.encode(ImuAccel(9.81, -0.5, 0.0))
    assert out.arbitration_id == 0x0CF02D80
    assert bytes(out.data) == bytes([0xD5, 0x80, 0xCE, 0x7C, 0x00, 0x7D, 0xC0, 0xFF])


def test_decode_hand_written_accel(codec):
    data = bytes([0x00, 0x7D, 0x64, 0x7D, 0xD5, 0x80, 0xE0, 0x02])
    # y 0x7D64 = 32100 -> +1.00; z 0x80D5 -> 9.81; byte 6 0xE0: z FOM 0b10 (error).
    d = codec.decode(frame(0x0CF02D80, data))
    assert d.kind is ImuFrameKind.OK and d.pgn == PGN_ACCS
    assert d.msg.values == pytest.approx((0.0, 1.0, 9.81), abs=1e-9)
    assert d.msg.fom == (FOM.FULLY_FUNCTIONAL, FOM.FULLY_FUNCTIONAL, FOM.ERROR)
    assert d.msg.latency == pytest.approx(0.001)
    assert d.msg.status == (SignalStatus.VALID,) * 3


def test_out_of_range_is_clamped_to_full_scale(codec):
    # Full scale is raw 0xFAFF: 0xFAFF / 128 - 250 = 251.9921875 deg/s; 642.55 - 320 m/s².
    out = codec.encode(ImuRate(math.radians(300.0), math.radians(-1000.0), math.inf))
    assert bytes(out.data[:6]) == bytes([0xFF, 0xFA, 0x00, 0x00, 0xFF, 0xFA])
    out = codec.encode(ImuAccel(400.0, -400.0, 1e9, latency=1.0))
    assert bytes(out.data[:6]) == bytes([0xFF, 0xFA, 0x00, 0x00, 0xFF, 0xFA])
    assert out.data[7] == 250  # latency clamped to 125 ms
    d = codec.decode(frame(0x0CF02A80, bytes([0xFF, 0xFA, 0, 0, 0, 0x7D, 0xC0, 0])))
    assert d.msg.x == pytest.approx(math.radians(251.9921875))
    assert d.msg.status[0] is SignalStatus.VALID


def test_not_available_and_error_are_sent_explicitly(codec):
    msg = ImuRate(
        math.nan,
        0.1,
        0.2,
        status=(SignalStatus.VALID, SignalStatus.ERROR, SignalStatus.NOT_AVAILABLE),
    )
    out = codec.encode(msg)
    assert bytes(out.data[:6]) == bytes([0xFF, 0xFF, 0x00, 0xFE, 0xFF, 0xFF])


def test_reserved_ranges_decode_to_nan_with_a_status(codec):
    # x 0xFFFF not available, y 0xFE12 error indicator, z 0xFC00 reserved; latency 0xFE error.
    data = bytes([0xFF, 0xFF, 0x12, 0xFE, 0x00, 0xFC, 0xFF, 0xFE])
    d = codec.decode(frame(0x0CF02A80, data))
    assert d.kind is ImuFrameKind.OK
    assert d.msg.status == (
        SignalStatus.NOT_AVAILABLE,
        SignalStatus.ERROR,
        SignalStatus.RESERVED,
    )
    assert all(math.isnan(v) for v in d.msg.values)
    assert d.msg.fom == (FOM.NOT_AVAILABLE,) * 3
    assert d.msg.latency is None
    # The first 0xFBxx value is already reserved; the one below is the top valid value.
    d = codec.decode(frame(0x0CF02A80, bytes([0x00, 0xFB, 0xFF, 0xFA, 0, 0x7D, 0xC0, 0])))
    assert d.msg.status[:2] == (SignalStatus.RESERVED, SignalStatus.VALID)


def test_match_any_priority_only_own_source_address():
    codec = ImuCodec(source_address=0x2A, priority=6)
    assert codec.rate_id == 0x18F02A2A and codec.accel_id == 0x18F02D2A
    data = bytes([0x00, 0x7D] * 3 + [0xC0, 0x00])
    for prio in range(8):
        f = frame(j1939_id(prio, PGN_ARI, 0x2A), data)
        assert codec.match(f) == PGN_ARI
        assert codec.decode(f).kind is ImuFrameKind.OK
    assert codec.match(frame(j1939_id(3, PGN_ACCS, 0x2A), data)) == PGN_ACCS
    other_sa = frame(j1939_id(3, PGN_ARI, 0x2B), data)
    assert codec.match(other_sa) is None
    assert codec.decode(other_sa).kind is ImuFrameKind.OTHER
    assert codec.match(frame(0x02A, data, extended=False)) is None
    assert codec.decode(frame(0x02A, data, extended=False)).kind is ImuFrameKind.OTHER
    assert codec.match(frame(j1939_id(3, 0xF02B, 0x2A), data)) is None


def test_bad_frames_never_raise(codec):
    assert codec.decode(frame(0x0CF02A80, bytes(6))).kind is ImuFrameKind.BAD_DLC
    rtr = can.Message(arbitration_id=0x0CF02A80, is_extended_id=True, is_remote_frame=True, dlc=8)
    assert codec.decode(rtr).kind is ImuFrameKind.RTR
    err = can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8))
    assert codec.decode(err).kind is ImuFrameKind.ERROR_FRAME
    weird = can.Message(arbitration_id=0x0CF02A80, is_extended_id=True, data=None)
    weird.data = None  # a broken driver
    assert codec.decode(weird).kind is ImuFrameKind.MALFORMED


def test_the_dbc_is_the_layout(codec):
    # cantools, reading the same file on its own, agrees with the typed decode.
    import cantools

    db = cantools.database.load_file(codec.dbc_path)
    data = bytes([0xC0, 0x7D, 0xFF, 0x7C, 0x00, 0x82, 0xC0, 0x0A])
    scaled = db.decode_message(0x0CF02A80, data)
    assert scaled["Rate_X"] == pytest.approx(1.5) and scaled["Rate_Z"] == pytest.approx(10.0)
    assert scaled["Rate_Latency"] == pytest.approx(5.0)
    typed = codec.decode(frame(0x0CF02A80, data)).msg
    assert math.degrees(typed.z) == pytest.approx(scaled["Rate_Z"])


def test_tools_may_decode_any_source_address(codec):
    f = frame(j1939_id(6, PGN_ACCS, 0x13), bytes([0x00, 0x7D] * 3 + [0xC0, 0xFF]))
    assert codec.decode(f).kind is ImuFrameKind.OTHER
    d = codec.decode(f, any_source=True)
    assert d.kind is ImuFrameKind.OK and d.source_address == 0x13 and d.msg.x == 0.0


def test_decode_remembers_its_own_ids_and_decodes_them_as_the_first_time():
    # decode keeps the ids of its groups from its source address that it met (any
    # priority): every frame decodes as by a codec that never saw one, in either mode
    data = bytes([0x00, 0x7D] * 3 + [0xC0, 0x00])
    ids = [
        j1939_id(p, pgn, sa)
        for p in range(8)
        for pgn in (PGN_ARI, PGN_ACCS, 0xF02B)
        for sa in (0x2A, 0x2B)
    ]
    seen, fresh = ImuCodec(source_address=0x2A), ImuCodec(source_address=0x2A)
    for fid in ids * 2:
        for f in (
            frame(fid, data),
            frame(fid, data[:6]),
            can.Message(arbitration_id=fid, is_extended_id=True, is_remote_frame=True, dlc=8),
        ):
            for any_source in (False, True):
                fresh._own.clear()
                assert seen.decode(f, any_source=any_source) == fresh.decode(
                    f, any_source=any_source
                )
    assert len(seen._own) == 16  # two groups at eight priorities; no other source's


def test_the_triads_are_immutable_records_of_their_own_type(codec):
    import pickle

    for msg in (ImuRate(0.5, -0.25, 0.125, latency=0.002), ImuAccel(1.0, 2.0, 9.75)):
        back = codec.decode(codec.encode(msg)).msg
        assert type(back) is type(msg) and back.PGN == msg.PGN
        assert back._fields == ("x", "y", "z", "fom", "latency", "status")
        assert back.values == (back.x, back.y, back.z)
        assert repr(back).startswith(f"{type(msg).__name__}(x=")
        copy = pickle.loads(pickle.dumps(back))
        assert copy == back and type(copy) is type(msg)
        with pytest.raises(AttributeError):
            back.x = 0.0  # type: ignore[misc]
        assert not hasattr(back, "__dict__")
