"""The IMU node: mounting rotation, judgement on receipt, staleness, and the bus listener."""

from __future__ import annotations

import math
import time
import uuid

import can
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from diffbot_hw.bus import DriveBus
from diffbot_hw.imu import ImuFaultKind, ImuNode, ImuParams, Mounting
from diffbot_hw.protocol.j1939_imu import (
    PGN_ARI,
    FigureOfMerit,
    ImuAccel,
    ImuCodec,
    ImuRate,
    SignalStatus,
    j1939_id,
)

SA = 0x42


def node(**kw) -> ImuNode:
    return ImuNode(ImuParams(source_address=SA, **kw))


def codec() -> ImuCodec:
    return ImuCodec(SA)


def test_rpy_matches_scipy():
    # Intrinsic z-y'-x'' (yaw, pitch, roll) = extrinsic x, y, z: R = Rz Ry Rx.
    for rpy in [(0.3, -0.2, 1.1), (math.pi, 0.0, 0.0), (0.0, 0.5, -2.0)]:
        ref = Rotation.from_euler("ZYX", rpy[::-1]).as_matrix()
        got = np.array(Mounting.from_rpy(*rpy).matrix)
        assert got == pytest.approx(ref, abs=1e-12)


def test_mounting_rejects_non_rotations():
    with pytest.raises(ValueError, match="orthonormal"):
        Mounting(((1, 0, 0), (0, 2, 0), (0, 0, 1)))
    with pytest.raises(ValueError, match="reflection"):
        Mounting(((1, 0, 0), (0, 1, 0), (0, 0, -1)))
    with pytest.raises(ValueError):
        Mounting.parse([1, 2])
    got = np.array(Mounting.parse([0, 0, 90]).matrix)
    assert got == pytest.approx(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]), abs=1e-12)


def test_params_from_mapping_names_the_key():
    p = ImuParams.from_mapping({"source_address": 0x80, "mounting": [180, 0, 0], "timeout": 0.1})
    assert p.mounting.matrix[2][2] == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="unknown key.*mountig"):
        ImuParams.from_mapping({"mountig": [0, 0, 0]})
    with pytest.raises(ValueError, match="imu.source_address"):
        ImuParams.from_mapping({"source_address": 300})
    with pytest.raises(ValueError, match="imu.timeout"):
        ImuParams.from_mapping({"timeout": 0})
    with pytest.raises(ValueError, match="imu.mounting"):
        ImuParams.from_mapping({"mounting": "up"})


def test_mounting_rotates_into_body():
    # Sensor mounted yawed +90 deg and upside down: sensor x = body y... see the matrix.
    m = Mounting.from_rpy(math.pi, 0.0, math.pi / 2)
    n = node(mounting=m)
    c = codec()
    n.receive(c.encode(ImuRate(0.1, -0.2, 0.5)), 1.0)
    n.receive(c.encode(ImuAccel(1.0, 2.0, -9.81)), 1.0)
    s = n.sample
    expect_rate = np.array(m.matrix) @ np.array([0.1, -0.2, 0.5])
    expect_acc = np.array(m.matrix) @ np.array([1.0, 2.0, -9.81])
    assert s.rate.body == pytest.approx(tuple(expect_rate), abs=1 / 128 * math.pi / 180)
    assert s.accel.body == pytest.approx(tuple(expect_acc), abs=0.006)
    # Upside down, a positive sensor z rate is a negative body yaw rate; gravity reads +z.
    assert s.yaw_rate == pytest.approx(-0.5, abs=1e-3)
    assert s.accel.body[2] == pytest.approx(9.81, abs=0.006)
    assert s.fault is None and n.fault(1.01) is None
    assert (s.rate_frames, s.accel_frames, s.bad_frames) == (1, 1, 0)


def test_not_available_matters_only_on_axes_the_body_needs():
    n = node()
    c = codec()
    # x not available: body yaw (z) does not need it; body x becomes NaN.
    assert n.receive(c.encode(ImuRate(math.nan, 0.0, 0.3)), 1.0) is None
    assert n.sample.yaw_rate == pytest.approx(0.3, abs=1e-3)
    assert math.isnan(n.sample.rate.body[0])
    f = n.receive(c.encode(ImuRate(0.0, 0.0, math.nan)), 1.01)
    assert f.kind is ImuFaultKind.NOT_AVAILABLE and f.source_address == SA
    # The last good reading is kept, the verdict names the fault.
    assert n.sample.yaw_rate == pytest.approx(0.3, abs=1e-3)
    assert n.sample.rate.time == 1.0
    assert n.fault(1.02).kind is ImuFaultKind.NOT_AVAILABLE
    status = (SignalStatus.VALID, SignalStatus.VALID, SignalStatus.ERROR)
    f = n.receive(c.encode(ImuRate(0.0, 0.0, 0.1, status=status)), 1.02)
    assert f.kind is ImuFaultKind.SENSOR_ERROR
    fom = (FigureOfMerit.FULLY_FUNCTIONAL,) * 2 + (FigureOfMerit.ERROR,)
    assert n.receive(c.encode(ImuRate(0.0, 0.0, 0.1, fom=fom)), 1.03).kind is (
        ImuFaultKind.SENSOR_ERROR
    )
    fom = (FigureOfMerit.FULLY_FUNCTIONAL,) * 2 + (FigureOfMerit.DEGRADED,)
    assert n.receive(c.encode(ImuRate(0.0, 0.0, 0.1, fom=fom)), 1.04) is None
    assert n.fault(1.05) is None
    assert n.sample.bad_frames == 3
    # An acceleration fault does not hide a good rate.
    assert n.receive(c.encode(ImuAccel(math.nan, 0.0, 9.8)), 1.05).kind is (
        ImuFaultKind.NOT_AVAILABLE
    )
    assert n.fault(1.06) is None and n.sample.accel_fault is not None


def test_implausible_and_saturated_values_are_rejected():
    n = node(max_rate=3.0, max_accel=30.0)
    c = codec()
    n.receive(c.encode(ImuRate(0.0, 0.0, 1.0)), 1.0)
    assert n.receive(c.encode(ImuRate(0.0, 0.0, 3.2)), 1.01).kind is ImuFaultKind.IMPLAUSIBLE
    # A saturated sensor sends full scale (252 deg/s = 4.4 rad/s) on any axis.
    f = n.receive(c.encode(ImuRate(10.0, 0.0, 0.0)), 1.02)
    assert f.kind is ImuFaultKind.IMPLAUSIBLE
    assert n.sample.yaw_rate == pytest.approx(1.0, abs=1e-3)
    assert n.receive(c.encode(ImuAccel(0.0, 35.0, 9.8)), 1.03).kind is ImuFaultKind.IMPLAUSIBLE
    assert n.sample.accel is None


def test_staleness_at_read_and_reported_latency():
    n = node(timeout=0.05)
    c = codec()
    assert n.fault(0.0).kind is ImuFaultKind.NO_DATA
    n.receive(c.encode(ImuRate(0.0, 0.0, 0.2)), 10.0)
    assert n.fault(10.049) is None
    assert n.fault(10.051).kind is ImuFaultKind.STALE
    assert n.sample.rate_age(10.05) == pytest.approx(0.05)
    f = n.receive(c.encode(ImuRate(0.0, 0.0, 0.2, latency=0.08)), 10.06)
    assert f.kind is ImuFaultKind.STALE
    n.receive(c.encode(ImuRate(0.0, 0.0, 0.2, latency=0.004)), 10.07)
    assert n.sample.rate.measured_at == pytest.approx(10.066)


def test_short_and_foreign_frames():
    n = node()
    c = codec()
    good = c.encode(ImuRate(0.0, 0.0, 0.2))
    short = can.Message(
        arbitration_id=good.arbitration_id, is_extended_id=True, data=good.data[:5], dlc=5
    )
    assert n.receive(short, 1.0).kind is ImuFaultKind.BAD_DLC
    other = can.Message(
        arbitration_id=j1939_id(3, PGN_ARI, SA + 1), is_extended_id=True, data=good.data
    )
    n.on_frame(other, None, 1.0)
    n.on_frame(can.Message(arbitration_id=0x21, data=bytes(8)), None, 1.0)
    assert n.sample.rate is None and n.sample.bad_frames == 1


def test_listens_on_a_drive_bus():
    channel = f"imu-{uuid.uuid4().hex[:8]}"
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    c = codec()
    try:
        with DriveBus(rx, name="imu-test") as bus:
            n = node().attach(bus)
            # A higher priority than the codec's default is still the IMU's frame.
            f = c.encode(ImuRate(0.0, 0.0, -0.7))
            f.arbitration_id = j1939_id(2, PGN_ARI, SA)
            tx.send(f)
            tx.send(c.encode(ImuAccel(0.5, 0.0, 9.81)))
            deadline = time.monotonic() + 2.0
            while n.sample.accel is None and time.monotonic() < deadline:
                time.sleep(0.005)
            s = n.sample
            assert s.yaw_rate == pytest.approx(-0.7, abs=1e-3)
            assert s.accel_x == pytest.approx(0.5, abs=0.006)
            assert s.rate.time <= bus.clock()
            # The CANSimple side counts them as extended frames, nothing worse.
            counts = bus.counters()
            assert counts["extended_id"] == 2 and counts["handler_failed"] == 0
    finally:
        tx.shutdown()


def test_reading_gives_a_cycle_only_fresh_good_values():
    n = node(timeout=0.05)
    c = codec()
    r = n.reading(0.0)
    assert (r.yaw_rate, r.accel_x, r.accel_y) == (None, None, None)
    assert r.fault.kind is ImuFaultKind.NO_DATA
    n.receive(c.encode(ImuRate(0.0, 0.0, 0.25)), 1.0)
    n.receive(c.encode(ImuAccel(0.5, -0.25, 9.81)), 1.0)
    r = n.reading(1.02)
    assert r.fault is None
    assert r.yaw_rate == pytest.approx(0.25, abs=1e-3)
    assert (r.accel_x, r.accel_y) == pytest.approx((0.5, -0.25), abs=0.006)
    # A bad rate frame: no yaw rate this cycle, the fault named; accelerations still fresh.
    n.receive(c.encode(ImuRate(0.0, 0.0, math.nan)), 1.03)
    r = n.reading(1.04)
    assert r.yaw_rate is None and r.fault.kind is ImuFaultKind.NOT_AVAILABLE
    assert r.accel_x is not None
    # Silence: everything goes stale, and staleness is the verdict.
    r = n.reading(1.2)
    assert (r.yaw_rate, r.accel_x, r.accel_y) == (None, None, None)
    assert r.fault.kind is ImuFaultKind.STALE
    n.receive(c.encode(ImuRate(0.0, 0.0, 0.25)), 1.19)
    r = n.reading(1.2)
    assert r.fault is None and r.yaw_rate is not None and r.accel_x is None


def test_a_nan_body_component_is_not_a_value_and_inputs_are_the_reading():
    """A body component the mounting could not form (NaN) reaches the cycle as None, the
    other components of the frame as they are; the loop's tuple (inputs) is the reading's
    fields, and fault() its fault, at every state and age."""
    from diffbot_hw.imu import ImuReading, ImuSample

    n = node(timeout=0.05)
    samples = [
        ImuSample(),
        ImuSample(rate=ImuReading((0.0, 0.0, math.nan), 1.0, None, None)),
        ImuSample(
            rate=ImuReading((0.1, 0.2, 0.3), 1.0, None, None),
            accel=ImuReading((0.5, math.nan, 9.81), 1.0, None, None),
        ),
        ImuSample(accel=ImuReading((math.nan, -0.25, 9.81), 1.0, None, None)),
    ]
    expected = [
        {1.0: (None, None, None)},
        {1.0: (None, None, None), 1.06: (None, None, None)},
        {1.0: (0.3, 0.5, None), 1.04: (0.3, 0.5, None), 1.06: (None, None, None)},
        {1.0: (None, None, -0.25)},
    ]
    for sample, values in zip(samples, expected, strict=True):
        n._sample = sample
        for now, want in values.items():
            r = n.reading(now)
            assert (r.yaw_rate, r.accel_x, r.accel_y) == want, (sample, now)
            assert n.inputs(now) == (r.yaw_rate, r.accel_x, r.accel_y, r.fault)
            assert n.fault(now) == r.fault
            assert (r.fault is None) == (sample.rate is not None and now - 1.0 <= 0.05)


def test_written_out_sample_swaps_carry_every_field() -> None:
    """The hot path's _with_rate/_with_accel equal ImuSample._replace on a sample whose
    every field differs from its default (a field added to ImuSample and not to them
    would come back at its default, or raise)."""
    import dataclasses

    from diffbot_hw.imu import ImuFault, ImuReading, ImuSample, _with_accel, _with_rate

    def reading(t: float) -> ImuReading:
        return ImuReading(body=(1.0, 2.0, 3.0), time=t, latency=None, raw=None)

    fault = ImuFault(ImuFaultKind.IMPLAUSIBLE, 0x80, "x", 0.5)
    fields = set(ImuSample._fields)
    s = ImuSample(
        rate=reading(0.1),
        accel=reading(0.2),
        rate_fault=fault,
        accel_fault=dataclasses.replace(fault, detail="y"),
        rate_frames=3,
        accel_frames=4,
        bad_frames=5,
        latched=dataclasses.replace(fault, detail="z"),  # three faults: a swap shows
    )
    assert all(getattr(s, n) != getattr(ImuSample(), n) for n in fields)
    new = reading(0.3)
    assert _with_rate(s, new) == s._replace(rate=new, rate_fault=None, rate_frames=4)
    assert _with_accel(s, new) == s._replace(accel=new, accel_fault=None, accel_frames=5)
    assert type(_with_rate(s, new)) is type(_with_accel(s, new)) is ImuSample
