"""The plant's emulated IMU against PyBullet's own body velocities and against kinematics,
its error model (noise density, bias, random walk, scale) and its faults, all read back
through the robot side's J1939 codec and IMU node."""

from __future__ import annotations

import math
import statistics
from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest
from conftest import pybullet_floor

from diffbot_hw.imu import ImuNode, ImuParams, Mounting
from diffbot_hw.protocol.j1939_imu import ImuCodec
from sim.imu import ImuBiasStep, ImuConfig, ImuEmulator, ImuSilence, ImuStuck
from sim.robot import RobotParams, SimRobot, state_from_raw
from sim.scenario import SimConfig

G = 9.81
IDEAL = ImuConfig(
    gyro_noise_density=0.0,
    gyro_bias=(0.0, 0.0, 0.0),
    gyro_bias_walk=0.0,
    gyro_scale_error=0.0,
    accel_noise_density=0.0,
    accel_bias=(0.0, 0.0, 0.0),
    accel_bias_walk=0.0,
    accel_scale_error=0.0,
)
RPY = (10.0, -5.0, 90.0)  # a sensor mounted yawed and tilted


@pytest.fixture()
def robot():
    with pybullet_floor(G) as (cid, _):
        yield SimRobot(cid, RobotParams(), (0.5, -0.2, 0.3))


def _speed_control(robot: SimRobot, targets, steps: int, imu=None, every: int = 2):
    """Wheel speeds [rad/s] to `targets` by a P controller; `imu.frames` every `every`
    physics steps; returns what the IMU sent and the raw state at each sample."""
    cid = robot.client
    out = []
    for k in range(steps):
        _, speeds = robot.wheel_states()
        tau = [40.0 * (t - s) for t, s in zip(targets, speeds, strict=True)]
        robot.apply_wheel_torques(*(max(-60.0, min(60.0, x)) for x in tau))
        pb.stepSimulation(physicsClientId=cid)
        if imu is not None and (k + 1) % every == 0:
            t = (k + 1) * 0.005
            raw = robot.raw_state()
            out.append((t, imu.frames(t, raw), raw, imu.last))
    return out


def test_gyro_is_pybullets_body_rate_through_any_mounting(robot):
    """A turning run: every sample's rates, in the sensor's axes, are PyBullet's base
    angular velocity (getBaseVelocity) rotated into the sensor frame; the node on the
    robot side, told the same mounting, recovers the body yaw rate to one LSB."""
    cfg = replace(IDEAL, mounting_rpy_deg=RPY)
    emu = ImuEmulator(cfg)
    node = ImuNode(ImuParams(mounting=Mounting.parse(list(RPY)), max_rate=8.0))
    cid = robot.client
    m = Mounting.from_rpy(*(math.radians(a) for a in RPY)).matrix
    lsb = math.radians(1 / 128)
    yaw_rates = []
    for k in range(300):
        _, speeds = robot.wheel_states()
        target = (2.0 + 3.0 * math.sin(0.02 * k), 6.0)  # turning left, varying
        tau = [40.0 * (t - s) for t, s in zip(target, speeds, strict=True)]
        robot.apply_wheel_torques(*(max(-60.0, min(60.0, x)) for x in tau))
        pb.stepSimulation(physicsClientId=cid)
        if k % 2:
            continue
        frames = emu.frames(k * 0.005, robot.raw_state())
        _, orn = pb.getBasePositionAndOrientation(robot.body, physicsClientId=cid)
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        _, w = pb.getBaseVelocity(robot.body, physicsClientId=cid)
        w_body = rot.T @ np.array(w)
        w_sensor = np.array(m).T @ w_body
        assert emu.last.rate == pytest.approx(tuple(w_sensor), abs=1e-12)
        for f in frames:
            node.receive(f, k * 0.005)
        assert node.sample.yaw_rate == pytest.approx(w_body[2], abs=2 * lsb)
        yaw_rates.append(w_body[2])
    assert max(yaw_rates) > 1.0  # it did turn


def test_accelerometer_sees_centripetal_acceleration_and_gravity(robot):
    """On a steady circle the sensor's point moves with constant speed in {B}, so its
    acceleration is ω × v_p: (−ω v_py, ω v_px) with v_p = (v − ω p_y, lat + ω p_x) in {B};
    an accelerometer adds +g upwards (specific force)."""
    cfg = replace(IDEAL, position=(0.2, 0.1, 0.3))
    emu = ImuEmulator(cfg)
    samples = _speed_control(robot, (4.0, 8.0), 800, emu)
    px, py, _ = cfg.position
    for _t, _frames, raw, meas in samples[-100:]:
        s = state_from_raw(raw)
        w = s.omega
        vpx, vpy = s.v - w * py, s.lateral + w * px
        expect = (-w * vpy, w * vpx, G)
        assert meas.accel_body == pytest.approx(expect, abs=0.05)
    assert expect[1] > 1.0  # a real centripetal term (1.2 m/s at 1.44 rad/s)


def test_level_sensor_at_rest_reads_gravity_in_its_axes(robot):
    cfg = replace(IDEAL, mounting_rpy_deg=RPY)
    emu = ImuEmulator(cfg)
    samples = _speed_control(robot, (0.0, 0.0), 400, emu)
    m = np.array(Mounting.from_rpy(*(math.radians(a) for a in RPY)).matrix)
    s = state_from_raw(samples[-1][2])
    assert abs(s.v) < 1e-3 and emu.last is samples[-1][3]
    assert emu.last.accel == pytest.approx(tuple(m.T @ np.array([0.0, 0.0, G])), abs=2e-3)
    # Through the wire and the node's mounting: +g up in {B}.
    node = ImuNode(ImuParams(mounting=Mounting.parse(list(RPY))))
    for f in samples[-1][1]:
        node.receive(f, 1.0)
    assert node.sample.accel.body == pytest.approx((0.0, 0.0, G), abs=0.01)


def _spinning_raw(t: float, w: float = 0.5) -> tuple:
    """A synthetic raw state: level, yawing at w about the origin (COM at the origin)."""
    yaw = w * t
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return (((0.0, 0.0, 0.3), q), ((0.0, 0.0, 0.0), (0.0, 0.0, w)), (), (0.0, 0.0, 0.3))


def test_noise_density_bias_walk_and_scale():
    cfg = replace(
        IDEAL,
        position=(0.0, 0.0, 0.3),
        gyro_noise_density=1e-3,
        gyro_bias=(0.01, -0.02, 0.03),
        gyro_scale_error=0.01,
        accel_bias=(0.1, 0.0, 0.0),
        seed=5,
    )
    emu = ImuEmulator(cfg)
    z = [emu.measure(k * 0.01, _spinning_raw(k * 0.01)).rate[2] for k in range(4000)]
    # 100 Hz: per-sample sigma = 1e-3 / sqrt(0.01) = 0.01 rad/s (4000 samples: ±2.2 %).
    assert statistics.pstdev(z) == pytest.approx(0.01, rel=0.08)
    assert statistics.fmean(z) == pytest.approx(1.01 * 0.5 + 0.03, abs=5e-4)
    assert emu.last.accel == pytest.approx((0.1, 0.0, G), abs=1e-9)
    # Random walk: after n samples the bias spread is walk * sqrt(n dt).
    walks = []
    for seed in range(40):
        e = ImuEmulator(replace(IDEAL, gyro_bias_walk=1e-3, seed=seed))
        for k in range(200):
            r = e.measure(k * 0.01, _spinning_raw(k * 0.01, 0.0))
        walks.append(r.rate[2])
    # 40 walks: the spread of their standard deviation is about 11 %.
    assert statistics.pstdev(walks) == pytest.approx(1e-3 * math.sqrt(2.0), rel=0.35)


def test_rate_and_faults():
    cfg = replace(
        IDEAL,
        rate_hz=50.0,
        silence=(ImuSilence(1.0, 0.5),),
        stuck=(ImuStuck(2.0),),
        bias_step=(ImuBiasStep(1.6, gyro=(0.0, 0.0, 0.05)),),
    )
    emu = ImuEmulator(cfg)
    codec = ImuCodec()
    sent = []
    for k in range(300):  # 3 s, called every 10 ms
        t = k * 0.01
        for f in emu.frames(t, _spinning_raw(t, 0.4)):
            sent.append((t, f))
    rate = [(t, codec.decode(f).msg) for t, f in sent if f.arbitration_id == codec.rate_id]
    times = [t for t, _ in rate]
    # 50 Hz: one sample every other call; none in [1.0, 1.5).
    assert times[:3] == pytest.approx([0.0, 0.02, 0.04])
    assert not any(1.0 - 1e-9 <= t < 1.5 - 1e-9 for t in times)
    assert len(times) == 150 - 25
    before = [m.z for t, m in rate if 1.5 <= t < 1.6 - 1e-9]
    after = [m.z for t, m in rate if 1.6 - 1e-9 <= t < 2.0 - 1e-9]
    assert statistics.fmean(after) - statistics.fmean(before) == pytest.approx(0.05, abs=3e-4)
    stuck = [f.data for t, f in sent if t >= 2.0 - 1e-9]
    assert len(set(bytes(d) for d in stuck)) == 2  # one rate and one accel frame, repeated
    assert len(stuck) == 100


def test_config_is_checked():
    with pytest.raises(ValueError, match="rate_hz"):
        ImuConfig(rate_hz=0.0)
    with pytest.raises(ValueError, match="position"):
        ImuConfig(position=(0.0, 0.0))
    with pytest.raises(ValueError):
        ImuConfig(source_address=256)


# ---- the plant carries it ------------------------------------------------------------------


def _plant_frames(cfg: SimConfig, cycles: int):
    import can

    from sim.plant import Plant

    channel = f"test-sim-imu-{id(cfg)}-{cycles}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    host = can.Bus(interface="virtual", channel=channel)
    plant = Plant(replace(cfg, lockstep_timeout=0.0), plant_bus)
    got = []
    try:
        for _ in range(cycles):
            plant.cycle_lockstep()
            while (f := host.recv(0)) is not None:
                got.append((plant.time, f))
        return got, plant.imu
    finally:
        plant.close()
        plant_bus.shutdown()
        host.shutdown()


def test_default_plant_carries_an_imu_and_no_imu_removes_it(tmp_path, monkeypatch):
    from sim.cli import config_from_args, parse_args

    monkeypatch.chdir(tmp_path)  # no config/sim.toml here: defaults
    frames, imu = _plant_frames(config_from_args(parse_args([])), 50)
    codec = ImuCodec()
    rate = [f for _, f in frames if f.is_extended_id and f.arbitration_id == codec.rate_id]
    accel = [f for _, f in frames if f.is_extended_id and f.arbitration_id == codec.accel_id]
    assert len(rate) == len(accel) == 50  # 100 Hz over 50 cycles of 10 ms
    assert imu is not None and imu.frames_sent == 100
    # At rest on a level floor: gravity up, yaw rate = the default bias (0.004 rad/s).
    node = ImuNode()
    for f in rate[-5:] + accel[-5:]:
        node.receive(f, 0.0)
    assert node.sample.accel.body[2] == pytest.approx(G, abs=0.15)
    assert node.sample.yaw_rate == pytest.approx(0.004, abs=0.003)
    frames, imu = _plant_frames(config_from_args(parse_args(["--no-imu"])), 20)
    assert imu is None and not any(f.is_extended_id for _, f in frames)
    assert config_from_args(parse_args([])).imu.seed == 0
    assert config_from_args(parse_args(["--imu-seed", "4"])).imu.seed == 4


def test_imu_from_toml_and_cli_faults(tmp_path, monkeypatch):
    from sim.cli import config_from_args, parse_args
    from sim.scenario import config_from_dict

    cfg = config_from_dict(
        {
            "imu": {
                "source_address": 0x31,
                "rate_hz": 50.0,
                "mounting_rpy_deg": [0.0, 0.0, 180.0],
                "silence": [{"at": 1.0, "duration": 2.0}],
                "bias_step": [{"at": 3.0, "gyro": [0.0, 0.0, 0.01]}],
            }
        }
    )
    assert cfg.imu.source_address == 0x31 and cfg.imu.rate_hz == 50.0
    assert cfg.imu.silence == (ImuSilence(1.0, 2.0),)
    assert cfg.imu.bias_step == (ImuBiasStep(3.0, gyro=(0.0, 0.0, 0.01)),)
    with pytest.raises(ValueError, match="imu"):
        config_from_dict({"imu": {"rate": 100.0}})
    with pytest.raises(ValueError, match="imu.silence"):
        config_from_dict({"imu": {"silence": [{"when": 1.0}]}})
    assert config_from_dict({"imu": {"enabled": False}}).imu.enabled is False
    monkeypatch.chdir(tmp_path)
    args = parse_args(["--imu-silence", "2", "--imu-stuck", "4:0.5", "--imu-bias-step", "5:0.02"])
    imu = config_from_args(args).imu
    assert imu.silence == (ImuSilence(2.0, math.inf),)
    assert imu.stuck == (ImuStuck(4.0, 0.5),)
    assert imu.bias_step == (ImuBiasStep(5.0, gyro=(0.0, 0.0, 0.02)),)


def test_on_a_slope_the_accelerometer_sees_tilted_gravity():
    from sim.world import WorldParams

    slope = math.radians(5.0)
    cfg = replace(SimConfig(world=WorldParams(slope=slope)), imu=IDEAL, start=(0.0, 0.0, 0.0))
    frames, _ = _plant_frames(cfg, 30)
    node = ImuNode()
    for _, f in frames:
        if f.is_extended_id:
            node.receive(f, 0.0)
    # The floor stays flat in PyBullet and gravity tilts downhill along world -x; the idle
    # robot, heading +x, rolls back slowly, its wheels carrying nothing: a_x = -g sin(b)
    # and a specific force (a - g) of 0 along x; z keeps g cos(b).
    acc = node.sample.accel.body
    assert acc[2] == pytest.approx(G * math.cos(slope), abs=0.02)
    assert abs(acc[0]) < 0.1


def test_batched_normals_are_the_draws_of_random_gauss():
    """sim.imu._normals (the emulator's noise, batched) against random.gauss itself."""
    import random

    from sim.imu import _normals

    a, b = random.Random(5), random.Random(5)
    for n in (1, 12, 3, 0, 7, 6, 9, 1, 1):
        assert _normals(a, n) == [b.gauss(0.0, 1.0) for _ in range(n)]
    assert a.random() == b.random()  # the streams end in step


def test_emulator_noise_is_random_gauss_noise_in_the_documented_order():
    """The emulated IMU's reading against a by-hand model drawing with random.gauss."""
    import random

    from sim.imu import ImuConfig, ImuEmulator

    cfg = ImuConfig(seed=9, accel_bias_walk=0.0)  # one stream without draws: the skip
    emu = ImuEmulator(cfg)
    rng = random.Random(9)
    dt = 1.0 / cfg.rate_hz
    gb, ab = list(cfg.gyro_bias), list(cfg.accel_bias)
    raw = (((0, 0, 0.1), (0.0, 0.0, 0.0, 1.0)), ((0.0, 0.0, 0.0), (0.0, 0.0, 0.2)), None, (0, 0, 0))
    for k in range(5):
        m = emu.measure(k * dt, raw)
        for i in range(3):
            gb[i] += rng.gauss(0.0, cfg.gyro_bias_walk * math.sqrt(dt))
        noise_g = [rng.gauss(0.0, cfg.gyro_noise_density / math.sqrt(dt)) for _ in range(3)]
        noise_a = [rng.gauss(0.0, cfg.accel_noise_density / math.sqrt(dt)) for _ in range(3)]
        kg = 1.0 + cfg.gyro_scale_error
        assert m.rate[2] == pytest.approx(kg * 0.2 + gb[2] + noise_g[2], abs=1e-12)
        assert m.rate[0] == pytest.approx(gb[0] + noise_g[0], abs=1e-12)
        assert m.accel[0] == pytest.approx(ab[0] + noise_a[0], abs=1e-9)


def _mul(m, v):
    return tuple(m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3))


def _mul_t(m, v):
    return tuple(m[0][i] * v[0] + m[1][i] * v[1] + m[2][i] * v[2] for i in range(3))


def _reference_measure(emu: ImuEmulator, now: float, raw: tuple):
    """ImuEmulator.measure as matrix-helper calls on tuples (the general form of the
    written-out hot path), acting on `emu`'s state and random stream."""
    import random

    from sim.imu import ImuMeasurement, _quat_matrix

    (_, q), (v, w), _, offset = raw
    rot = _quat_matrix(q)
    d = tuple(emu._p[i] - offset[i] for i in range(3))
    r = _mul(rot, d)
    vp = (
        v[0] + w[1] * r[2] - w[2] * r[1],
        v[1] + w[2] * r[0] - w[0] * r[2],
        v[2] + w[0] * r[1] - w[1] * r[0],
    )
    prev = emu._prev
    if prev is None or now - prev[0] <= 1e-9:
        a = (0.0, 0.0, 0.0)
    else:
        a = tuple((vp[i] - prev[1][i]) / (now - prev[0]) for i in range(3))
    emu._prev = (now, vp)
    rate_body = _mul_t(rot, w)
    accel_body = _mul_t(rot, tuple(a[i] - emu._g[i] for i in range(3)))
    while emu._steps and emu._steps[0].at <= now + 1e-9:
        step = emu._steps.pop(0)
        for k in range(3):
            emu._gyro_bias[k] += step.gyro[k]
            emu._accel_bias[k] += step.accel[k]
    rng: random.Random = emu._rng
    (wg, wa), (ng, na), (kg, ka) = emu._walk, emu._noise, emu._scale
    gb, ab = emu._gyro_bias, emu._accel_bias
    for k in range(3):
        gb[k] += rng.gauss(0.0, wg) if wg else 0.0
        ab[k] += rng.gauss(0.0, wa) if wa else 0.0
    rs, fs = _mul(emu._mt, rate_body), _mul(emu._mt, accel_body)
    rate = tuple(kg * rs[k] + gb[k] + (rng.gauss(0.0, ng) if ng else 0.0) for k in range(3))
    accel = tuple(ka * fs[k] + ab[k] + (rng.gauss(0.0, na) if na else 0.0) for k in range(3))
    return ImuMeasurement(now, rate_body, accel_body, rate, accel)


@pytest.mark.parametrize(("walk", "accel_noise"), [(2e-5, 1e-3), (0.0, 1e-3), (2e-5, 0.0)])
def test_written_out_measure_is_the_matrix_form_bit_for_bit(walk, accel_noise):
    """ImuEmulator.measure (written out on local floats) against the same model as
    matrix-helper calls with random.gauss: the same floats, exactly, sample by sample,
    with a tilted mounting, bias steps, noise, and a walk or a noise of sigma 0 (skipped
    draws)."""
    import random

    cfg = ImuConfig(
        seed=3,
        mounting_rpy_deg=RPY,
        position=(0.05, -0.02, 0.3),
        gyro_bias_walk=walk,
        accel_noise_density=accel_noise,
        bias_step=(ImuBiasStep(0.05, gyro=(0.01, 0.0, -0.02), accel=(0.0, 0.3, 0.0)),),
    )
    fast, ref = ImuEmulator(cfg, gravity=(0.1, -0.2, -9.8)), ImuEmulator(cfg, (0.1, -0.2, -9.8))
    rnd = random.Random(11)
    for k in range(40):
        q = np.array([rnd.uniform(-1, 1) for _ in range(4)])
        q /= np.linalg.norm(q)
        raw = (
            ((0.0, 0.0, 0.1), tuple(float(x) for x in q)),
            (
                tuple(rnd.uniform(-1, 1) for _ in range(3)),
                tuple(rnd.uniform(-2, 2) for _ in range(3)),
            ),
            None,
            (0.01, -0.003, 0.02),
        )
        now = k * 0.01 if k != 7 else 0.06  # once a repeated time: no differencing window
        assert fast.measure(now, raw) == _reference_measure(ref, now, raw), k
    assert fast._rng.random() == ref._rng.random()  # the streams end in step
