"""GyroOdometry against the plant's ground truth: the whole chain of the robot side (CANSimple
encoder frames, the J1939 IMU frames of the plant's emulated IMU with its default bias,
noise and scale error, ImuNode, GyroOdometry) on a circle, and on a figure-eight on a
low-friction floor where one wheel is made to spin.

The test plays the host: wheel-speed P control in lockstep (no controller, no daemon).
Frames published at the start of cycle k describe the plant at t_k, which is the ground
truth captured at the end of cycle k - 1.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

import can
import pytest

from diffbot_hw.imu import ImuNode
from diffbot_hw.odometry import GyroOdometry, GyroOdometryParams, WheelOdometry
from diffbot_hw.protocol.codec import (
    CanSimpleCodec,
    Cmd,
    FrameKind,
    SetAxisState,
    SetInputTorque,
)
from diffbot_hw.protocol.enums import AxisState
from sim.plant import Plant
from sim.scenario import SimConfig
from sim.world import WorldParams

CODEC = CanSimpleCodec()
_channels = itertools.count()
DT = 0.01


@dataclass
class Run:
    truth: dict = field(default_factory=dict)  # t -> GroundTruth
    rows: list = field(default_factory=list)  # (t, gyro state, wheel pose)


def _drive(
    cfg: SimConfig,
    schedule,
    seconds: float,
    params: GyroOdometryParams,
    gain: float = 150.0,
    max_force: float = 50.0,
) -> Run:
    """Run the plant for `seconds`; schedule(t) -> (left, right) wheel speed targets [m/s]
    (P control: gain [N per m/s], forces within ±max_force [N], gentle enough not to spin
    the wheels) or (left, right, "force") for raw wheel forces [N]."""
    channel = f"test-gyro-odo-{next(_channels)}"
    cfg = replace(cfg, lockstep_timeout=0.0)
    plant_bus = can.Bus(interface="virtual", channel=channel)
    host = can.Bus(interface="virtual", channel=channel)
    run = Run()
    plant = Plant(cfg, plant_bus, on_cycle=lambda g: run.truth.__setitem__(round(g.t, 6), g))
    run.truth[0.0] = plant.truth
    r, n = cfg.robot.wheel_radius, cfg.robot.gear_ratio
    dirs = (cfg.left.direction, cfg.right.direction)
    node = ImuNode()
    odo = GyroOdometry(params)
    wheel = WheelOdometry(params.track)
    pos = [None, None]
    vel = [0.0, 0.0]
    try:
        for i in (0, 1):
            host.send(CODEC.encode(i, SetAxisState(AxisState.CLOSED_LOOP_CONTROL)))
        for k in range(round(seconds / DT)):
            t = k * DT
            target = schedule(t)
            for i in (0, 1):
                if len(target) == 3:
                    force = target[i]
                else:
                    force = max(-max_force, min(max_force, gain * (target[i] - vel[i])))
                host.send(CODEC.encode(i, SetInputTorque(force * r / n * dirs[i])))
            plant.cycle_lockstep()
            while (f := host.recv(0)) is not None:
                if f.is_extended_id:
                    node.receive(f, t)
                    continue
                d = CODEC.decode(f)
                if d.kind is FrameKind.OK and d.cmd == Cmd.GET_ENCODER_ESTIMATES:
                    scale = 2 * math.pi * r / n * dirs[d.node_id]
                    pos[d.node_id] = d.msg.pos * scale
                    vel[d.node_id] = d.msg.vel * scale
            if None in pos:
                continue
            s = node.sample
            state = odo.update(pos[0], pos[1], DT, s.yaw_rate, s.accel_x, s.accel_y)
            run.rows.append((t, state, wheel.update(pos[0], pos[1])))
    finally:
        plant.close()
        plant_bus.shutdown()
        host.shutdown()
    return run


def _errors(run: Run, t0: float = 0.0):
    """Per row after t0: (position error [m], heading error [rad]) of gyro and wheel odometry
    against the truth at the time the frames describe (start pose subtracted)."""
    g0 = run.truth[0.0]
    c, s = math.cos(g0.heading), math.sin(g0.heading)
    out = []
    for t, state, wp in run.rows:
        if t < t0:
            continue
        g = run.truth[round(t, 6)]
        # Truth in the start frame (odometry starts at the origin, heading 0).
        dx, dy = g.x - g0.x, g.y - g0.y
        tx, ty = c * dx + s * dy, -s * dx + c * dy
        ta = g.heading - g0.heading
        gyro = (
            math.hypot(state.pose.x - tx, state.pose.y - ty),
            abs(math.remainder(state.pose.heading - ta, 2 * math.pi)),
        )
        whl = (math.hypot(wp.x - tx, wp.y - ty), abs(math.remainder(wp.heading - ta, 2 * math.pi)))
        out.append((t, gyro, whl, state))
    return out


def test_circle_against_the_plant_truth():
    """Two seconds still (the bias is learnt), a one-second ramp, then about one lap of a
    circle. The plant's IMU has a 0.004 rad/s yaw bias (plus a random walk), 0.2 % scale
    error and noise: the gyro heading may be off by that scale times the rotation plus what
    is left of the bias (below 1e-3 rad/s) times the time."""

    def schedule(t):
        k = min(1.0, max(0.0, t - 2.0))
        return (1.0 * k, 1.6 * k)

    run = _drive(SimConfig(), schedule, 9.0, GyroOdometryParams(), gain=300.0, max_force=150.0)
    errs = _errors(run)
    bias = run.rows[round(1.99 / DT)][1].bias
    assert bias == pytest.approx(0.004, abs=1.5e-3)
    rotation = 0.0
    prev = run.truth[0.0].heading
    for t, (pos_err, head_err), _, state in errs:
        g = run.truth[round(t, 6)]
        rotation += abs(math.remainder(g.heading - prev, 2 * math.pi))
        prev = g.heading
        assert head_err <= 0.0025 * rotation + 1e-3 * t + 2e-3, (t, head_err, rotation)
        assert pos_err < 0.04, (t, pos_err)
        assert not state.slip, t
    assert rotation > 5.0  # most of a lap


SPINS = ((5.0, 5.4), (10.0, 10.4))
SLIPPERY = SimConfig(world=WorldParams(ground_friction=0.2))


def _eight(t):
    if t < 2.0:
        return (0.0, 0.0)
    left_lobe = t < 7.5
    for a, b in SPINS:
        if a <= t < b:
            # The inner wheel pushed with 300 N: it spins.
            return (300.0, 40.0, "force") if left_lobe else (40.0, 300.0, "force")
    return (0.6, 1.0) if left_lobe else (1.0, 0.6)


def test_figure_eight_with_a_spinning_wheel_on_a_slippery_floor():
    """mu = 0.5 (ground 0.2 x tyre 2.5). A left lobe, then a right lobe; in each, the inner
    wheel is given 300 N for 0.4 s: it spins, and the robot skids sideways. Wheel odometry
    takes the spin for a turn; the gyro does not, the slip flag marks those stretches only,
    and while it is up the accelerometer carries the velocity."""
    run = _drive(SLIPPERY, _eight, 12.5, GyroOdometryParams())
    spins = SPINS
    errs = _errors(run)
    flagged = [e[0] for e in errs if e[3].slip]
    for t in flagged:
        assert any(a <= t <= b + 0.6 for a, b in spins), t
    for a, b in spins:
        assert sum(a <= t <= b for t in flagged) > 30
    assert max(e[1][0] for e in errs) < 0.08  # position, all along
    assert max(e[1][1] for e in errs) < 0.02  # heading
    gyro_pos, (wheel_pos, wheel_head) = errs[-1][1][0], errs[-1][2]
    assert wheel_head > 1.0 and wheel_pos > 0.4  # the encoders are fooled
    assert gyro_pos < wheel_pos / 5


def test_heading_from_the_wheels_unless_slipping_on_the_plant():
    """The same figure-eight with heading = "wheels_unless_slip": the wheels' heading while
    they grip (no gyro scale error), the gyro's while one spins."""
    run = _drive(SLIPPERY, _eight, 12.5, GyroOdometryParams(heading="wheels_unless_slip"))
    errs = _errors(run)
    assert max(e[1][1] for e in errs) < 0.01
    assert max(e[1][0] for e in errs) < 0.05
    assert errs[-1][2][1] > 1.0  # plain wheel odometry, for contrast
