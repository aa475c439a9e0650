"""Axis over a virtual bus against sim's emulated drives on a bench rig; clamping properties."""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
import time
from collections.abc import Iterator

import can
import pytest
from conftest import CODEC, wait_for
from drive_peer import DriveRig, FreeWheel, bench_drive
from hypothesis import given
from hypothesis import strategies as st

from diffbot_hw.bus import DriveBus
from diffbot_hw.fault import FaultKind
from diffbot_hw.motor import (
    Axis,
    AxisConfig,
    AxisErrorReported,
    AxisSample,
    AxisStateTimeout,
    Stamped,
)
from diffbot_hw.protocol import codec as C
from diffbot_hw.protocol.enums import AxisError, AxisState, ControlMode, InputMode
from diffbot_hw.torque_model import TorqueModel

_channels = itertools.count()


@pytest.fixture
def rig(request):
    """(drive_bus, peer, make_axis): a DriveBus and a DriveRig (emulated drives on free
    wheels) on a fresh virtual channel."""
    channel = f"motor-{next(_channels)}"
    nodes = [bench_drive(**spec) for spec in getattr(request, "param", [{"node_id": 1}])]
    peer_bus = can.Bus(interface="virtual", channel=channel)
    drive_bus = DriveBus(can.Bus(interface="virtual", channel=channel), CODEC, name=channel)
    drive_bus.start()
    peer = DriveRig(peer_bus, nodes, FreeWheel(inertia=0.1, damping=2.0), codec=CODEC).start()
    axes = []

    def make_axis(**kw):
        kw.setdefault("node_id", nodes[0].node_id)
        axis = Axis(drive_bus, AxisConfig(**kw))
        axes.append(axis)
        return axis

    yield drive_bus, peer, make_axis
    peer.stop()
    drive_bus.close()
    peer_bus.shutdown()


# ---- conversions against hand-worked statics/kinematics ---------------------------------


@contextlib.contextmanager
def offline_axis(**kw) -> Iterator[tuple[Axis, DriveBus, can.BusABC]]:
    """An Axis on a DriveBus that is not started (frames are fed with dispatch) and a
    listener for what it sends."""
    channel = f"offline-{next(_channels)}"
    drive_bus = DriveBus(can.Bus(interface="virtual", channel=channel), CODEC)
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        yield Axis(drive_bus, AxisConfig(**kw)), drive_bus, listener
    finally:
        drive_bus.close()
        listener.shutdown()


def _feed_encoder(drive_bus: DriveBus, node_id: int, pos: float, vel: float) -> None:
    drive_bus.dispatch(drive_bus.codec.encode(node_id, C.EncoderEstimates(pos, vel)))


def test_read_fills_every_field_by_name_and_the_sample_is_immutable():
    # read builds the sample's tuple by position: each field as named, against what the
    # axis received (distinct values, so that a swapped pair shows)
    with offline_axis(node_id=3, direction=-1) as (axis, drive_bus, _):
        for msg in (
            C.Heartbeat(0, AxisState.CLOSED_LOOP_CONTROL, 0, False),
            C.GetError(4, 5),
            C.Torques(0.25, 0.5),
            C.BusVoltageCurrent(24.0, 1.5),
            C.EncoderEstimates(2.0, 3.0),
        ):
            drive_bus.dispatch(drive_bus.codec.encode(3, msg), rx_time=1.0)
        drive_bus.dispatch(C.CanSimpleCodec().encode(3, C.EncoderEstimates(2.0, math.nan)))
        sample = axis.read(2.5)
        m = axis.drive.metres_per_turn
        window = axis.drive.torque_window(3.0 * m)
        expected = dict(
            node_id=3, time=2.5, encoder=axis.encoder, heartbeat=axis.heartbeat,
            errors=axis._errors, torques=axis._torques, bus_voltage_current=axis._bus_vi,
            fault=axis.fault, bad_frames=1, wheel_position=2.0 * m, wheel_speed=3.0 * m,
            torque_window=window, force_window=axis.drive.force_window_of(window),
        )  # fmt: skip
        assert sample._asdict() == expected and sample == AxisSample(**expected)
        assert sample.errors.value == C.GetError(4, 5) and sample.fault is not None
        assert sample.bus_voltage_current.value == C.BusVoltageCurrent(24.0, 1.5)
        assert sample.torques.value == C.Torques(0.25, 0.5)
        with pytest.raises(AttributeError):
            sample.time = 0.0  # type: ignore[misc]


def test_conversions_default_robot():
    with offline_axis(node_id=1) as (axis, drive_bus, listener):
        # 20 motor rev/s = 1 wheel rev/s = 2π·0.2 m/s; 100 N at r=0.2 is 20 Nm at the wheel,
        # 1 Nm at the motor through a 20:1 gear.
        assert axis.turns_to_metres(20.0) == pytest.approx(2 * math.pi * 0.2)
        assert axis.force_to_torque(100.0) == pytest.approx(1.0)
        assert axis.torque_to_force(1.0) == pytest.approx(100.0)
        assert axis.metres_to_turns(2 * math.pi * 0.2) == pytest.approx(20.0)
        assert axis.wheel_speed() is None and axis.read().force_window == (0.0, 0.0)
        _feed_encoder(drive_bus, 1, 40.0, 20.0)
        assert axis.wheel_speed() == pytest.approx(2 * math.pi * 0.2)
        fb = axis.read()
        assert fb.wheel_position == pytest.approx(4 * math.pi * 0.2)
        assert fb.wheel_speed == axis.wheel_speed() and fb.encoder.value.pos == 40.0


def test_conversions_mirrored_motor():
    with offline_axis(node_id=2, direction=-1, gear_ratio=10.0, wheel_radius=0.1) as (
        axis,
        drive_bus,
        listener,
    ):
        assert axis.turns_to_metres(10.0) == pytest.approx(-2 * math.pi * 0.1)
        assert axis.force_to_torque(50.0) == pytest.approx(-0.5)
        _feed_encoder(drive_bus, 2, 0.0, -10.0)
        v = axis.wheel_speed()
        assert v == pytest.approx(2 * math.pi * 0.1)
        # Forward motion at v: the window in force is eq. 33 at +v; mapped to torque the
        # sign flips, so forward force needs negative motor torque.
        lo_f, hi_f = TorqueModel(300.0, 5.0).window(v)
        lo, hi = axis.read().torque_window
        assert (lo, hi) == pytest.approx((max(-3.0, -hi_f * 0.01), min(3.0, -lo_f * 0.01)))


@pytest.mark.parametrize(
    "kw",
    [
        {"node_id": 64},
        {"node_id": 1, "direction": 0},
        {"node_id": 1, "gear_ratio": 0.0},
        {"node_id": 1, "torque_limit": math.nan},
        {"node_id": 1, "wheel_radius": -0.2},
    ],
)
def test_bad_axis_config(kw):
    with pytest.raises(ValueError):
        AxisConfig(**kw)


# ---- property: every torque sent is finite, inside the window and the absolute limit ----

f32_ok = st.floats(-1e4, 1e4, allow_nan=False, width=32)


@given(
    request_nm=st.one_of(st.floats(-1e6, 1e6), st.sampled_from([0.0, -0.0, 1e-30, 3.0])),
    vel=st.floats(-2e3, 2e3, width=32),
    direction=st.sampled_from([1, -1]),
    gear=st.floats(1.0, 100.0),
    radius=st.floats(0.02, 1.0),
    stall=st.floats(1.0, 2000.0),
    v_max=st.floats(0.1, 20.0),
    limit=st.floats(0.01, 50.0),
    as_force=st.booleans(),
)
def test_every_torque_sent_is_inside_window_and_limit(
    request_nm, vel, direction, gear, radius, stall, v_max, limit, as_force
):
    with offline_axis(
        node_id=5,
        direction=direction,
        gear_ratio=gear,
        wheel_radius=radius,
        stall_force=stall,
        no_load_speed=v_max,
        torque_limit=limit,
    ) as (axis, drive_bus, listener):
        _feed_encoder(drive_bus, 5, 0.0, vel)
        k = radius / gear * direction  # Nm per N
        sample = axis.read()
        if as_force:
            cmd = axis.write(request_nm / k, sample)
        else:
            cmd = axis.write_torque(request_nm, sample)
        assert cmd.sent
        frame = listener.recv(1.0)
        decoded = CODEC.decode(frame)
        assert decoded.kind is C.FrameKind.OK and decoded.node_id == 5
        sent = decoded.msg.torque
        assert sent == cmd.torque and math.isfinite(sent)
        assert abs(sent) <= limit
        # Window at the measured wheel speed, computed here from the encoder frame.
        v = vel * 2 * math.pi * radius / gear * direction
        lo_f, hi_f = TorqueModel(stall, v_max).window(v)
        lo, hi = sorted((lo_f * k, hi_f * k))
        lo, hi = max(lo, -limit), min(hi, limit)
        if lo <= hi:
            if not lo <= sent <= hi:
                # Only allowed when the window holds no float32: a single point, and the
                # value sent is its float32 neighbour with the smaller magnitude.
                assert lo == pytest.approx(hi, rel=1e-12, abs=1e-300)
                assert abs(sent) < abs(lo) and sent == pytest.approx(lo, rel=1.2e-7)
            if lo < request_nm < hi and not as_force:
                assert sent == pytest.approx(request_nm, rel=6e-8, abs=1e-44)
        else:
            # Window wholly outside ±limit: the limit bound nearest to it.
            assert sent == pytest.approx(-limit if hi < -limit else limit, rel=1.2e-7)
            assert abs(sent) <= limit
        assert listener.recv(0.0) is None  # exactly one frame per command


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_torque_refused_nothing_sent(bad):
    with offline_axis(node_id=3) as (axis, drive_bus, listener):
        _feed_encoder(drive_bus, 3, 0.0, 0.0)
        with pytest.raises(ValueError):
            axis.set_torque(bad)
        with pytest.raises(ValueError):
            axis.write(bad, axis.read())
        assert listener.recv(0.05) is None
        assert drive_bus.counters()["tx_sent"] == 0


def test_no_feedback_means_zero_torque():
    with offline_axis(node_id=3) as (axis, drive_bus, listener):
        cmd = axis.set_torque(2.0)
        assert cmd.torque == 0.0 and (cmd.lo, cmd.hi) == (0.0, 0.0)


# ---- commands and confirmations against the scripted drive ------------------------------


def test_commands_reach_the_drive(rig):
    drive_bus, peer, make_axis = rig
    axis = make_axis()
    assert wait_for(lambda: axis.encoder is not None and axis.heartbeat is not None)
    assert axis.clear_errors(identify=True)
    assert axis.set_controller_mode(ControlMode.TORQUE_CONTROL, InputMode.PASSTHROUGH)
    assert axis.set_limits(30.0, 12.5)
    cmd = axis.set_torque(1.25)
    assert cmd.sent and cmd.torque == 1.25 and cmd.force == pytest.approx(125.0)
    assert axis.reboot()
    assert wait_for(lambda: peer.messages(1, C.Reboot))
    # The drive is silent while it reboots, then heartbeats IDLE again.
    assert wait_for(lambda: peer.by_node[1].counters.reboots == 1)
    assert wait_for(lambda: not peer.by_node[1].rebooting)
    assert peer.messages(1, C.ClearErrors) == [C.ClearErrors(1)]
    assert peer.messages(1, C.SetControllerMode) == [C.SetControllerMode(1, 1)]
    assert peer.messages(1, C.SetLimits) == [C.SetLimits(30.0, 12.5)]
    assert peer.messages(1, C.SetInputTorque) == [C.SetInputTorque(1.25)]
    assert axis.estop()
    assert wait_for(lambda: axis.heartbeat.value.axis_error & AxisError.ESTOP_REQUESTED)
    assert wait_for(lambda: axis.fault is not None)
    assert axis.fault.kind is FaultKind.AXIS_ERROR and "ESTOP_REQUESTED" in str(axis.fault)


def test_request_state_confirmed(rig):
    drive_bus, peer, make_axis = rig
    axis = make_axis()
    peer.by_node[1].state_delay = 0.05
    hb = axis.request_state(AxisState.CLOSED_LOOP_CONTROL, timeout=1.0)
    assert hb.axis_state == AxisState.CLOSED_LOOP_CONTROL
    assert peer.by_node[1].state == AxisState.CLOSED_LOOP_CONTROL
    assert axis.read().judge(0.5, 0.5) is None
    assert axis.idle(timeout=1.0)
    assert peer.by_node[1].state == AxisState.IDLE and peer.by_node[1].input_torque == 0.0


def _closed_loop_refused(make_axis) -> tuple[Axis, AxisStateTimeout]:
    """A new axis of the rig and the AxisStateTimeout of its CLOSED_LOOP_CONTROL request
    (0.2 s), which the rig's drive must not confirm."""
    axis = make_axis()
    with pytest.raises(AxisStateTimeout) as info:
        axis.request_state(AxisState.CLOSED_LOOP_CONTROL, timeout=0.2)
    return axis, info.value


@pytest.mark.parametrize("rig", [[{"node_id": 4, "behaviour": "silent"}]], indirect=True)
def test_drive_that_never_answers(rig):
    drive_bus, peer, make_axis = rig
    axis, timeout = _closed_loop_refused(make_axis)
    text = str(timeout)
    assert "node 4" in text and "CLOSED_LOOP_CONTROL" in text and "no heartbeat" in text
    assert timeout.stayed is None
    assert axis.fetch(C.Cmd.GET_TORQUES, timeout=0.05) is None
    fault = axis.read().judge(1.0, 1.0)
    assert fault.kind is FaultKind.NO_FEEDBACK and str(fault) == "node 4: no heartbeat received"
    assert not axis.idle(timeout=0.1)


@pytest.mark.parametrize("rig", [[{"node_id": 6, "behaviour": "refuse"}]], indirect=True)
def test_drive_that_stays_idle_names_the_state(rig):
    drive_bus, peer, make_axis = rig
    _, timeout = _closed_loop_refused(make_axis)
    assert timeout.stayed == AxisState.IDLE
    assert "node 6" in str(timeout) and "stayed in IDLE" in str(timeout)


@pytest.mark.parametrize(
    "rig",
    [[{"node_id": 2, "behaviour": "error", "error_bits": AxisError.DRV_FAULT | 0x80}]],
    indirect=True,
)
def test_drive_that_reports_an_error(rig):
    drive_bus, peer, make_axis = rig
    axis = make_axis()
    with pytest.raises(AxisErrorReported) as info:
        axis.request_state(AxisState.CLOSED_LOOP_CONTROL, timeout=1.0)
    assert info.value.names == ["DRV_FAULT", "0x80"]
    assert "node 2" in str(info.value) and "DRV_FAULT" in str(info.value)
    assert info.value.state == AxisState.IDLE
    # IDLE is still reachable with the error present; clearing it lets the fault go away.
    axis.request_state(AxisState.IDLE, timeout=1.0)
    axis.clear_errors()
    assert axis.fault is not None and axis.fault.kind is FaultKind.AXIS_ERROR
    assert wait_for(lambda: axis.heartbeat.value.axis_error == 0)
    assert axis.fault is not None, "a fault stays latched until cleared"
    axis.clear_faults()
    time.sleep(0.05)  # heartbeats without the error arrive: nothing new is latched
    assert axis.read().fault is None
    errors = axis.fetch(C.Cmd.GET_ERROR, timeout=1.0)
    assert errors is not None and errors.value == C.GetError(0, 0)


@pytest.mark.parametrize(
    "rig",
    [
        [
            {
                "node_id": 3,
                "behaviour": "drop",
                "drop_after": 0.1,
                "drop_error": AxisError.WATCHDOG_TIMER_EXPIRED,
            }
        ]
    ],
    indirect=True,
)
def test_drive_that_drops_to_idle(rig):
    drive_bus, peer, make_axis = rig
    axis = make_axis()
    axis.request_state(AxisState.CLOSED_LOOP_CONTROL, timeout=1.0)
    assert axis.expected_state == AxisState.CLOSED_LOOP_CONTROL
    assert wait_for(lambda: axis.state == AxisState.IDLE)
    fault = axis.read().fault
    assert fault is not None and fault.kind is FaultKind.AXIS_ERROR and fault.node == 3
    assert "WATCHDOG_TIMER_EXPIRED" in fault.detail


@pytest.mark.parametrize(
    "rig", [[{"node_id": 3, "behaviour": "drop", "drop_after": 0.1}]], indirect=True
)
def test_silent_drop_to_idle_is_a_fault(rig):
    drive_bus, peer, make_axis = rig
    axis = make_axis()
    axis.request_state(AxisState.CLOSED_LOOP_CONTROL, timeout=1.0)
    assert wait_for(lambda: axis.state == AxisState.IDLE)
    fault = axis.read().fault
    assert fault.kind is FaultKind.UNEXPECTED_STATE
    assert str(fault) == "node 3: axis in IDLE, expected CLOSED_LOOP_CONTROL"


def test_rtr_feedback(rig):
    drive_bus, peer, make_axis = rig
    axis = make_axis()
    axis.request_state(AxisState.CLOSED_LOOP_CONTROL, timeout=1.0)
    axis.set_torque(-0.5)
    assert wait_for(lambda: peer.by_node[1].input_torque == -0.5)
    # Get_Torques' target is the controller's output of its latest step.
    got = []
    assert wait_for(
        lambda: got.append(t := axis.fetch(C.Cmd.GET_TORQUES, timeout=1.0)) or t.value.target != 0.0
    )
    torques = got[-1]
    assert isinstance(torques, Stamped)
    # The free wheel settles at -5 rad/s (-1 m/s), where the true motor's window
    # (300 N stall, 5 m/s no-load: 240 N = 2.4 N m) does not bind: all of it is delivered.
    assert torques.value.target == -0.5 and torques.value.estimate == pytest.approx(-0.5)
    vi = axis.fetch(C.Cmd.GET_BUS_VOLTAGE_CURRENT, timeout=1.0)
    # Motoring: the bus supplies at least the copper loss 3/2 R Iq^2, Iq = 0.5 / 0.05 A.
    assert vi.value.voltage == 24.0
    assert vi.value.current >= 1.5 * 0.05 * 10.0**2 / 24.0 * (1 - 1e-6)
    sample = axis.read()
    assert sample.bus_voltage_current is vi
    assert sample.time - vi.time < 1.0
    assert axis.request(C.Cmd.GET_TORQUES)
    with pytest.raises(ValueError):
        axis.fetch(C.Cmd.SET_INPUT_TORQUE)


def test_feedback_ages_and_encoder_callback(rig):
    drive_bus, peer, make_axis = rig
    seen = []
    axis = make_axis()
    axis.on_encoder = lambda ax, st_: seen.append((ax.node_id, st_.value))
    # Spun backwards by hand: the callback sees the wheel turn back and slow down.
    peer.turn(1, -2.0)
    assert wait_for(lambda: len(seen) > 3 and seen[-1][1].vel < -1.0 and seen[-1][1].pos < 0.0)
    sample = axis.read()
    assert 0.0 <= sample.encoder_age < 0.5 and 0.0 <= sample.heartbeat_age < 0.5
    assert sample.judge(0.5, 0.5) is None
    peer.stop()
    time.sleep(0.12)
    fault = axis.read().judge(0.1, 0.1)
    assert fault is not None and fault.kind is FaultKind.NO_FEEDBACK and "old" in str(fault)


def test_corrupt_frame_of_own_node_is_a_fault(rig):
    drive_bus, peer, make_axis = rig
    axis = make_axis()
    assert wait_for(lambda: axis.heartbeat is not None and axis.encoder is not None)
    before = axis.encoder
    nan_frame = can.Message(
        arbitration_id=1 << 5 | 9, is_extended_id=False, data=bytes.fromhex("0000c07f0000c07f")
    )
    drive_bus.dispatch(nan_frame)
    sample = axis.read()
    assert sample.bad_frames == 1
    assert sample.fault.kind is FaultKind.CORRUPT_FRAME and "corrupt" in str(sample.fault)
    assert axis.encoder is not None and math.isfinite(axis.encoder.value.vel)
    assert before is not None
    axis.clear_faults()
    assert axis.read().fault is None


def test_feedback_reads_are_consistent_under_concurrent_updates():
    # The reader thread swaps whole snapshots: a reader never sees pos of one frame with
    # vel of another. Frames carry (k, -k); every read must satisfy pos == -vel.
    channel = f"consistency-{next(_channels)}"
    drive_bus = DriveBus(can.Bus(interface="virtual", channel=channel), CODEC).start()
    peer = can.Bus(interface="virtual", channel=channel)
    axis = Axis(drive_bus, AxisConfig(node_id=1))
    try:
        frames = [CODEC.encode(1, C.EncoderEstimates(float(k), float(-k))) for k in range(3000)]
        sender = threading.Thread(target=lambda: [peer.send(f) for f in frames])
        sender.start()
        reads = 0
        last_pos = -1.0
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            fb = axis.read()
            if fb.encoder is not None:
                assert fb.encoder.value.pos == -fb.encoder.value.vel
                assert fb.wheel_speed == pytest.approx(-axis.turns_to_metres(fb.encoder.value.pos))
                assert fb.encoder.value.pos >= last_pos  # in order, never from the past
                last_pos = fb.encoder.value.pos
                reads += 1
            if not sender.is_alive() and drive_bus.counters()["routed"] >= 3000:
                break
        sender.join()
        assert reads > 10 and axis.encoder.value.pos == 2999.0
    finally:
        drive_bus.close()
        peer.shutdown()


# ---- the boundary: one sample per cycle, frames judged on receipt ----------------------


def test_write_clamps_against_the_samples_window_not_a_later_frame():
    with offline_axis(node_id=1) as (axis, drive_bus, listener):
        _feed_encoder(drive_bus, 1, 0.0, 0.0)  # standing: stall, 300 N = ±3.0 Nm
        sample = axis.read()
        # A later frame at 4 m/s (of 5 m/s no-load): eq. 33 leaves 60 N = 0.6 Nm forward.
        _feed_encoder(drive_bus, 1, 0.0, 4.0 / (2 * math.pi * 0.2 / 20.0))
        assert axis.read().torque_window[1] == pytest.approx(0.6)
        cmd = axis.write(250.0, sample)  # 2.5 Nm
        assert (cmd.lo, cmd.hi) == sample.torque_window == (-3.0, 3.0)
        assert cmd.torque == pytest.approx(2.5) and cmd.force == pytest.approx(250.0)
        assert CODEC.decode(listener.recv(1.0)).msg.torque == cmd.torque


def _rev_per_s(metres_per_s: float) -> float:
    return metres_per_s / (2 * math.pi * 0.2 / 20.0)


@pytest.mark.parametrize(
    "bad, what",
    [
        ((0.0, 1e6), "wheel speed"),  # 1e6 rev/s
        ((1e30, 0.0), "position jumped"),
        ((0.0, _rev_per_s(7.6)), "wheel speed"),  # just beyond 1.5 x 5 m/s
    ],
)
def test_impossible_encoder_frame_stays_latched_behind_a_good_one(bad, what):
    with offline_axis(node_id=1) as (axis, drive_bus, listener):
        t0 = 100.0
        encode = drive_bus.codec.encode
        drive_bus.dispatch(encode(1, C.EncoderEstimates(0.0, 0.0)), t0)
        drive_bus.dispatch(encode(1, C.EncoderEstimates(*bad)), t0 + 0.01)
        drive_bus.dispatch(encode(1, C.EncoderEstimates(0.0, 0.0)), t0 + 0.02)
        sample = axis.read(now=t0 + 0.021)
        assert sample.encoder.value == C.EncoderEstimates(0.0, 0.0)  # the good one is latest
        assert sample.fault is not None and sample.fault.kind is FaultKind.IMPLAUSIBLE
        assert sample.fault.time == t0 + 0.01 and what in sample.fault.detail
        assert sample.judge(1.0, 1.0) is sample.fault


def test_plausible_motion_is_not_a_fault():
    with offline_axis(node_id=1) as (axis, drive_bus, listener):
        v = _rev_per_s(7.4)  # under 1.5 x no-load, moving for real
        for k in range(50):
            # Frames 10 ms apart on the drive, some arriving bunched (1 ms apart).
            t = 50.0 + k * (0.001 if k % 5 else 0.01)
            drive_bus.dispatch(drive_bus.codec.encode(1, C.EncoderEstimates(k * v * 0.01, v)), t)
        assert axis.read().fault is None


def test_bad_length_frame_of_own_node_is_latched():
    with offline_axis(node_id=1) as (axis, drive_bus, listener):
        short = can.Message(arbitration_id=1 << 5 | 9, is_extended_id=False, data=b"\x00\x00")
        drive_bus.dispatch(short)
        _feed_encoder(drive_bus, 1, 0.0, 0.0)
        fault = axis.read().fault
        assert fault.kind is FaultKind.CORRUPT_FRAME and "bad_dlc" in fault.detail
