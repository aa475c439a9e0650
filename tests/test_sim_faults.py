"""Each injected fault is visible on the bus: a faulted run is compared, frame by frame,
with the clean run of the same open-loop torque schedule (lockstep is deterministic, so
every difference is the fault's doing)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import can
import pytest

from diffbot_hw.protocol.codec import CanSimpleCodec, Cmd, FrameKind, SetAxisState, SetInputTorque
from diffbot_hw.protocol.enums import AxisError, AxisState
from sim.faults import Disarm, EncoderFreeze, FaultConfig, PayloadShift
from sim.imu import ImuConfig
from sim.plant import Plant
from sim.scenario import SimConfig

CODEC = CanSimpleCodec()
CYCLES = 60
_channels = itertools.count()


def _run(faults: FaultConfig, cycles: int = CYCLES):
    """Frames the host received, as (cycle, arbitration id, data bytes, decoded)."""
    channel = f"test-faults-{next(_channels)}"
    # The drives' frames only (their counts below); the IMU's faults: tests/test_sim_imu.py.
    cfg = replace(SimConfig(), lockstep_timeout=0.0, faults=faults, imu=ImuConfig(enabled=False))
    plant_bus = can.Bus(interface="virtual", channel=channel)
    host = can.Bus(interface="virtual", channel=channel)
    plant = Plant(cfg, plant_bus)
    out = []
    try:
        for node in (0, 1):
            host.send(CODEC.encode(node, SetAxisState(AxisState.CLOSED_LOOP_CONTROL)))
        for k in range(cycles):
            host.send(CODEC.encode(0, SetInputTorque(0.6)))
            host.send(CODEC.encode(1, SetInputTorque(-0.4)))
            plant.cycle_lockstep()
            while (f := host.recv(0)) is not None:
                out.append((k, f.arbitration_id, bytes(f.data), CODEC.decode(f)))
        commands = [a.counters.torque_commands for a in plant.axes]
    finally:
        plant.close()
        plant_bus.shutdown()
        host.shutdown()
    return out, commands


def _encoders(frames, node):
    return [
        (k, d.msg)
        for k, _, _, d in frames
        if d.node_id == node and d.cmd == Cmd.GET_ENCODER_ESTIMATES
    ]


@pytest.fixture(scope="module")
def clean():
    return _run(FaultConfig())[0]


def test_tx_loss(clean):
    frames, _ = _run(FaultConfig(loss_pct=20.0, seed=3))
    # 2 encoders per cycle + 2 heartbeats per 10 cycles = 132 frames clean.
    assert len(clean) == 2 * CYCLES + 2 * CYCLES // 10
    lost = 1 - len(frames) / len(clean)
    assert 0.10 < lost < 0.30  # binomial, n = 132, p = 0.2: +-2.9 sigma
    # What arrives is untouched (loss on the way out does not change the physics).
    assert set(f[:3] for f in frames) <= set(f[:3] for f in clean)


def test_rx_loss_drops_commands(clean):
    frames, commands = _run(FaultConfig(loss_pct=30.0, loss_direction="rx", seed=1))
    assert all(c < CYCLES for c in commands)  # the drives did not see every command
    # Lost commands are held over, so the wheels move differently than in the clean run.
    assert _encoders(frames, 0) != _encoders(clean, 0)


def test_delay(clean):
    frames, _ = _run(FaultConfig(delay=0.03))
    for node in (0, 1):
        ref = _encoders(clean, node)
        got = _encoders(frames, node)
        # Each frame leaves 3 cycles late, unchanged.
        assert [m for _, m in got] == [m for _, m in ref[: len(got)]]
        assert got[0][0] == ref[0][0] + 3
        assert len(got) == len(ref) - 3


def test_corruption_flips_one_bit(clean):
    frames, _ = _run(FaultConfig(corrupt_pct=10.0, seed=7))
    assert len(frames) == len(clean)
    differing = 0
    for (_, fid_a, data_a, _), (_, fid_b, data_b, _) in zip(clean, frames, strict=True):
        assert fid_a == fid_b
        flips = sum(bin(a ^ b).count("1") for a, b in zip(data_a, data_b, strict=True))
        assert flips in (0, 1)
        differing += flips
    assert 5 <= differing <= 25  # ~13 of 132


def test_encoder_freeze(clean):
    frames, _ = _run(FaultConfig(encoder_freeze=(EncoderFreeze(node=0, at=0.3),)))
    got = _encoders(frames, 0)
    ref = _encoders(clean, 0)
    after = [m for k, m in got if k >= 30]
    assert len({m.pos for m in after}) == 1 and all(m.vel == 0.0 for m in after)
    assert len({m.pos for k, m in ref if k >= 30}) > 20  # the wheel did keep turning
    assert got[:30] == ref[:30]
    assert _encoders(frames, 1) == _encoders(clean, 1)  # the other node is unaffected


def test_disarm(clean):
    frames, _ = _run(FaultConfig(disarm=(Disarm(node=1, at=0.25, error="DRV_FAULT"),)))
    hb = [(k, d.msg) for k, _, _, d in frames if d.node_id == 1 and d.cmd == Cmd.HEARTBEAT]
    before = [m for k, m in hb if 0 < k < 25]  # k = 0: sent before the arming request
    after = [m for k, m in hb if k >= 25]
    assert all(m.axis_state == AxisState.CLOSED_LOOP_CONTROL and m.axis_error == 0 for m in before)
    assert after and all(m.axis_state == AxisState.IDLE for m in after)
    assert all(m.axis_error & AxisError.DRV_FAULT for m in after)


def test_payload_shift(clean):
    frames, _ = _run(FaultConfig(payload_shift=(PayloadShift(at=0.3, dx=-0.3, dy=-0.2),)))
    got, ref = _encoders(frames, 0), _encoders(clean, 0)
    assert [m for k, m in got if k <= 30] == [m for k, m in ref if k <= 30]
    late = [(a.vel, b.vel) for (k, a), (_, b) in zip(got, ref, strict=True) if k >= 45]
    assert all(a != b for a, b in late)
    assert all(d.kind == FrameKind.OK for *_, d in frames)


def test_misbehaviours_are_declared_and_checked():
    from diffbot_hw.protocol.codec import CanSimpleCodec
    from diffbot_hw.protocol.enums import AxisError, AxisState
    from sim.drive import DriveParams
    from sim.faults import MisbehavingDrive, Misbehaviour

    with pytest.raises(ValueError, match="misbehaviour 'sulk'"):
        Misbehaviour("sulk")
    params = DriveParams(node_id=0, direction=1, watchdog_timeout=0.2)
    closed = AxisState.CLOSED_LOOP_CONTROL
    stuck = MisbehavingDrive(params, 0.2, 20.0, CanSimpleCodec(), how=Misbehaviour("stuck_closed"))
    stuck.request_state(closed, 0.0)
    stuck.request_state(AxisState.IDLE, 0.1)
    stuck.update(1.0)  # neither IDLE nor its watchdog takes it out
    assert stuck.state == closed
    late = MisbehavingDrive(params, 0.2, 20.0, CanSimpleCodec(), state_delay=0.05)
    late.request_state(closed, 0.0)
    late.update(0.04)
    assert late.state == AxisState.IDLE
    late.update(0.05)
    assert late.state == closed
    late.update(0.3)  # the emulated firmware's watchdog still runs
    assert late.state == AxisState.IDLE and late.disarm_reason == AxisError.WATCHDOG_TIMER_EXPIRED
