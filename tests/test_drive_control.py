"""The emulated ODrive controller (sim/drive_control.py) against independent references: the
closed-form response of the continuous PI loop (matrix exponential), statics at rest, and
the firmware's stated limits and ramp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from diffbot_hw.protocol.codec import CanSimpleCodec
from diffbot_hw.protocol.enums import AxisError, ControlMode, InputMode
from sim.drive_control import (
    FIRMWARE_CONTROL_PERIOD,
    ControllerConfig,
    ThermalModel,
    ThermalParams,
    VelocityTorqueController,
    iq,
    powers,
    version,
)

VEL = ControlMode.VELOCITY_CONTROL
TORQUE = ControlMode.TORQUE_CONTROL


def run(ctrl, inertia, load, t_end, dt, vel0=0.0):
    """Rigid rotor: inertia [Nm/(rev/s²)] dv/dt = τ − load. Semi-implicit Euler."""
    v = vel0
    vs, taus = [], []
    for _ in range(round(t_end / dt)):
        out = ctrl.step(v, dt)
        assert out.error == 0
        v += (out.torque - load) / inertia * dt
        vs.append(v)
        taus.append(out.torque)
    return np.array(vs), np.array(taus)


def pi_reference(kp, ki, inertia, load, setpoint, t):
    """Closed-form response of J v' = kp (s − v) + I − L, I' = ki (s − v), from rest: the
    state x = [v, I] obeys x' = A x + b, so x(t) = e^{At} x0 + A^{-1}(e^{At} − 1) b."""
    a = np.array([[-kp / inertia, 1.0 / inertia], [-ki, 0.0]])
    b = np.array([(kp * setpoint - load) / inertia, ki * setpoint])
    out = []
    for ti in t:
        e = expm(a * ti)
        out.append(np.linalg.solve(a, (e - np.eye(2)) @ b)[0])
    return np.array(out)


def test_velocity_step_follows_the_continuous_pi_loop_and_settles_under_load():
    cfg = ControllerConfig(vel_gain=0.05, vel_integrator_gain=0.4, vel_limit=20.0)
    ctrl = VelocityTorqueController(cfg)
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_input_vel(5.0)
    inertia, load, dt = 0.002, 0.03, 1e-4  # load well inside T_lim = 10 A · 0.04 Nm/A
    v, tau = run(ctrl, inertia, load, 1.5, dt)
    t = dt * np.arange(1, v.size + 1)
    ref = pi_reference(0.05, 0.4, inertia, load, 5.0, t[::250])
    np.testing.assert_allclose(v[::250], ref, atol=0.02)
    # Settled: no steady error (the integrator holds the load), torque = load (statics).
    assert v[-1] == pytest.approx(5.0, abs=1e-3)
    assert ctrl.vel_integrator_torque == pytest.approx(load, abs=1e-4)
    assert tau[-1] == pytest.approx(load, abs=1e-4)


def test_torque_feed_forward_of_set_input_vel_adds_to_the_torque():
    ctrl = VelocityTorqueController(ControllerConfig(vel_gain=0.1, vel_limit=10.0))
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_input_vel(2.0, torque_ff=0.07)
    out = ctrl.step(2.0, 1e-3)  # on the setpoint: only the feed-forward
    assert out.torque == pytest.approx(0.07)
    ctrl.reset()
    ctrl.set_input_vel(2.0, torque_ff=0.07)
    out = ctrl.step(1.5, 1e-3)  # P term on top
    assert out.torque == pytest.approx(0.07 + 0.1 * 0.5)


def test_integrator_anti_windup_on_a_stalled_rotor():
    """Locked rotor, setpoint out of reach: a plain integrator would reach ki·e·t = 10 Nm;
    the firmware's decays whenever the torque clips, so it hovers where P + I = T_lim."""
    cfg = ControllerConfig(
        vel_gain=0.1, vel_integrator_gain=1.0, vel_limit=5.0, current_soft_max=5.0
    )
    ctrl = VelocityTorqueController(cfg)
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_input_vel(1.0)
    t_lim = 5.0 * 0.04
    dt = 1e-3
    for _ in range(10_000):
        out = ctrl.step(0.0, dt)
        assert abs(out.torque) <= t_lim + 1e-12
    # It saw-tooths below P + I = T_lim: one clipped step takes off 0.99**(dt/125 µs), then
    # it integrates back ki·e·dt per step. A plain integrator would be at 10 Nm.
    boundary = t_lim - 0.1 * 1.0
    low = boundary * 0.99 ** (dt / FIRMWARE_CONTROL_PERIOD) - 1.0 * dt
    assert low <= ctrl.vel_integrator_torque <= boundary + 1.0 * dt
    # Released (the rotor reaches the setpoint): the torque is the held integrator, inside
    # the limit at once: no windup to unwind.
    held = ctrl.vel_integrator_torque
    out = ctrl.step(1.0, dt)
    assert not out.limited and out.torque == pytest.approx(held)


def test_saturated_integrator_decays_by_the_firmware_factor_per_control_period():
    ctrl = VelocityTorqueController(ControllerConfig(vel_gain=0.0, current_soft_max=1.0))
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_input_vel(1.0)
    ctrl.vel_integrator_torque = 5.0  # far above T_lim = 0.04 Nm
    dt = 10 * FIRMWARE_CONTROL_PERIOD
    out = ctrl.step(0.0, dt)
    assert out.limited and out.torque == pytest.approx(0.04)
    assert ctrl.vel_integrator_torque == pytest.approx(5.0 * 0.99**10, rel=1e-12)


def test_integrator_limit_and_reset_outside_velocity_mode():
    cfg = ControllerConfig(vel_gain=0.0, vel_integrator_gain=1.0, vel_integrator_limit=0.01)
    ctrl = VelocityTorqueController(cfg)
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_input_vel(1.0)
    for _ in range(100):
        ctrl.step(0.0, 1e-3)
    assert ctrl.vel_integrator_torque == pytest.approx(0.01)
    ctrl.set_controller_mode(TORQUE, InputMode.PASSTHROUGH)
    ctrl.step(0.0, 1e-3)
    assert ctrl.vel_integrator_torque == 0.0


def test_vel_ramp_rate_is_honoured_with_inertia_feed_forward():
    cfg = ControllerConfig(vel_gain=0.0, vel_integrator_gain=0.0, vel_ramp_rate=2.0, inertia=0.01)
    ctrl = VelocityTorqueController(cfg)
    ctrl.set_controller_mode(VEL, InputMode.VEL_RAMP)
    ctrl.set_input_vel(3.0, torque_ff=0.05)
    dt = 1e-3
    for k in range(1, 2001):
        out = ctrl.step(0.0, dt)
        expected = min(2.0 * k * dt, 3.0)
        assert ctrl.vel_setpoint == pytest.approx(expected, abs=1e-9)
        accel = 2.0 if 2.0 * k * dt <= 3.0 + 1e-9 else 0.0
        assert out.torque == pytest.approx(0.01 * accel + 0.05, abs=1e-6)
    # Down again at the same rate.
    ctrl.set_input_vel(-1.0)
    for _ in range(500):
        ctrl.step(0.0, dt)
    assert ctrl.vel_setpoint == pytest.approx(3.0 - 2.0 * 0.5, abs=1e-9)


def test_torque_ramp_rate_is_honoured():
    ctrl = VelocityTorqueController(ControllerConfig(torque_ramp_rate=0.5, vel_limit=100.0))
    ctrl.set_controller_mode(TORQUE, InputMode.TORQUE_RAMP)
    ctrl.set_input_torque(0.2)
    outs = [ctrl.step(0.0, 0.01).torque for _ in range(60)]
    assert outs[9] == pytest.approx(0.05) and outs[-1] == pytest.approx(0.2)
    assert all(b - a <= 0.5 * 0.01 + 1e-12 for a, b in zip(outs, outs[1:], strict=False))


def test_velocity_limit_caps_the_setpoint():
    cfg = ControllerConfig(vel_gain=0.05, vel_integrator_gain=0.4, vel_limit=2.0)
    ctrl = VelocityTorqueController(cfg)
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_input_vel(10.0)
    v, _ = run(ctrl, 0.002, 0.0, 2.0, 1e-4)
    assert v[-1] == pytest.approx(2.0, abs=1e-3)
    assert v.max() < 1.2 * 2.0  # never an overspeed fault on the way


def test_torque_and_current_limits():
    cfg = ControllerConfig(vel_gain=10.0, vel_limit=50.0, current_soft_max=10.0, torque_lim=0.3)
    ctrl = VelocityTorqueController(cfg)
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_input_vel(40.0)
    out = ctrl.step(0.0, 1e-3)
    assert out.limited and out.torque == pytest.approx(0.3)  # torque_lim < 10 A · 0.04
    ctrl.set_limits(vel_limit=50.0, current_limit=5.0)
    out = ctrl.step(0.0, 1e-3)
    assert out.torque == pytest.approx(5.0 * 0.04)  # the current limit through Kt
    ctrl.set_input_vel(-40.0)
    assert ctrl.step(0.0, 1e-3).torque == pytest.approx(-0.2)
    ctrl.set_limits(float("nan"), -1.0)  # ignored
    assert ctrl.vel_limit == 50.0 and ctrl.current_limit == 5.0


def test_torque_mode_velocity_limit_fades_the_torque():
    ctrl = VelocityTorqueController(ControllerConfig(vel_gain=0.2, vel_limit=3.0))
    ctrl.set_controller_mode(TORQUE, InputMode.PASSTHROUGH)
    ctrl.set_input_torque(0.3)
    assert ctrl.step(0.0, 1e-3).torque == pytest.approx(0.3)
    assert ctrl.step(2.5, 1e-3).torque == pytest.approx(0.2 * 0.5)
    assert ctrl.step(3.0, 1e-3).torque == pytest.approx(0.0)
    assert ctrl.step(3.4, 1e-3).torque == pytest.approx(-0.2 * 0.4)  # pushed back
    ctrl.set_input_torque(-0.3)
    assert ctrl.step(2.0, 1e-3).torque == pytest.approx(-0.3)  # braking is never limited


def test_overspeed_is_a_velocity_limit_violation():
    ctrl = VelocityTorqueController(ControllerConfig(vel_limit=2.0))
    ctrl.set_controller_mode(TORQUE, InputMode.PASSTHROUGH)
    assert ctrl.step(2.39, 1e-3).error == 0
    out = ctrl.step(-2.41, 1e-3)
    assert out.error == AxisError.VELOCITY_LIMIT_VIOLATION and out.torque == 0.0


@pytest.mark.parametrize(
    "control,inp",
    [
        (ControlMode.POSITION_CONTROL, InputMode.PASSTHROUGH),
        (ControlMode.VOLTAGE_CONTROL, InputMode.PASSTHROUGH),
        (VEL, InputMode.TRAP_TRAJ),
        (VEL, InputMode.POS_FILTER),
        (7, InputMode.PASSTHROUGH),
    ],
)
def test_modes_not_emulated_are_refused_with_bad_config(control, inp):
    ctrl = VelocityTorqueController()
    assert ctrl.set_controller_mode(control, inp) == AxisError.BAD_CONFIG
    out = ctrl.step(0.0, 1e-3)
    assert out.error == AxisError.BAD_CONFIG and out.torque == 0.0
    assert ctrl.set_controller_mode(VEL, InputMode.VEL_RAMP) == 0


def test_gains_from_set_vel_gains():
    ctrl = VelocityTorqueController(ControllerConfig(vel_limit=10.0))
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_vel_gains(0.3, 0.0)
    ctrl.set_input_vel(1.0)
    assert ctrl.step(0.5, 1e-3).torque == pytest.approx(0.15)
    ctrl.set_vel_gains(float("inf"), -2.0)  # ignored
    assert (ctrl.vel_gain, ctrl.vel_integrator_gain) == (0.3, 0.0)


def test_reset_on_arming_clears_every_command():
    ctrl = VelocityTorqueController(ControllerConfig(vel_limit=10.0))
    ctrl.set_controller_mode(VEL, InputMode.PASSTHROUGH)
    ctrl.set_input_vel(3.0, 0.1)
    for _ in range(10):
        ctrl.step(0.0, 1e-3)
    ctrl.reset()
    assert ctrl.step(0.0, 1e-3).torque == 0.0


def test_iq_and_powers_from_the_motor_model():
    got = iq(torque_command=0.2, torque_applied=0.15, torque_constant=0.05)
    assert (got.setpoint, got.measured) == pytest.approx((4.0, 3.0))
    # Motoring at 10 rev/s with 0.15 Nm: mechanical 0.15 · 2π · 10; copper 1.5 · 0.1 · 3².
    p = powers(0.15, 10.0, 0.05, 0.1)
    assert p.mechanical == pytest.approx(0.15 * 20 * math.pi)
    assert p.electrical - p.mechanical == pytest.approx(1.35)
    # Braking: mechanical power negative, losses still drawn.
    p = powers(-0.15, 10.0, 0.05, 0.1)
    assert p.mechanical < 0 and p.electrical == pytest.approx(p.mechanical + 1.35)


def test_thermal_model_settles_at_the_static_rise_with_its_time_constant():
    params = ThermalParams(ambient=20.0, motor_resistance=2.0, motor_time_constant=100.0)
    model = ThermalModel(params)
    current, resistance = 10.0, 0.1  # copper loss 1.5 · 0.1 · 100 = 15 W → +30 K
    for _ in range(100):
        model.step(current, resistance, 1.0)
    assert model.motor == pytest.approx(20.0 + 30.0 * (1 - math.exp(-1.0)), rel=1e-9)
    for _ in range(2000):
        model.step(current, resistance, 1.0)
    assert model.motor == pytest.approx(50.0, abs=1e-6)
    reading = model.reading()
    assert reading.motor == model.motor and reading.fet > 20.0


def test_thermal_model_integrates_exactly_when_the_step_changes():
    # The model caches its exp(-dt/τ) factors per dt: a step of another length must use
    # its own. Exact integration makes the split of the time irrelevant.
    params = ThermalParams(ambient=20.0, motor_resistance=2.0, motor_time_constant=100.0)
    model = ThermalModel(params)
    for dt, n in ((1.0, 50), (0.5, 100), (2.0, 25)):
        for _ in range(n):
            model.step(10.0, 0.1, dt)
    assert model.motor == pytest.approx(20.0 + 30.0 * (1 - math.exp(-150.0 / 100.0)), rel=1e-9)


def test_version_answers_as_firmware_0_6_10():
    v = version()
    assert v.protocol_version == 2
    assert (v.fw_version_major, v.fw_version_minor, v.fw_version_revision) == (0, 6, 10)
    codec = CanSimpleCodec()
    assert codec.decode(codec.encode(0, v)).msg == v


def _reference_step(ctrl: VelocityTorqueController, vel_estimate: float, dt: float):
    """VelocityTorqueController.step as the module docstring states it, with builtin
    min/max for every clamp (the written-out branches must give the same floats)."""
    c = ctrl.config
    ctrl._update_setpoints(dt)
    vel_lim = ctrl.vel_limit
    vel_des = (
        min(vel_lim, max(-vel_lim, ctrl.vel_setpoint))
        if c.enable_vel_limit
        else (ctrl.vel_setpoint)
    )
    if c.enable_overspeed_error and abs(vel_estimate) > c.vel_limit_tolerance * vel_lim:
        ctrl.torque = 0.0
        return (0.0, False, int(AxisError.VELOCITY_LIMIT_VIOLATION))
    velocity_mode = ctrl.control_mode == VEL
    v_err = vel_des - vel_estimate
    torque = ctrl.torque_setpoint
    if velocity_mode:
        torque += ctrl.vel_gain * v_err + ctrl.vel_integrator_torque
    elif c.enable_torque_mode_vel_limit:
        t_max = (vel_lim - vel_estimate) * ctrl.vel_gain
        t_min = (-vel_lim - vel_estimate) * ctrl.vel_gain
        torque = min(t_max, max(t_min, torque))
    t_lim = min(c.torque_lim, ctrl.current_limit * c.torque_constant)
    limited = False
    if torque > t_lim:
        torque, limited = t_lim, True
    elif torque < -t_lim:
        torque, limited = -t_lim, True
    if not velocity_mode:
        ctrl.vel_integrator_torque = 0.0
    else:
        if limited:
            ctrl.vel_integrator_torque *= 0.99 ** (dt / FIRMWARE_CONTROL_PERIOD)
        else:
            ctrl.vel_integrator_torque += ctrl.vel_integrator_gain * dt * v_err
        i_lim = c.vel_integrator_limit
        ctrl.vel_integrator_torque = min(i_lim, max(-i_lim, ctrl.vel_integrator_torque))
    ctrl.torque = torque
    return (torque, limited, 0)


def _bits(x: float) -> object:
    return "nan" if x != x else (x, math.copysign(1.0, x))  # -0.0 and 0.0 differ


@pytest.mark.parametrize("mode", [VEL, TORQUE])
def test_step_clamps_are_the_builtin_min_max_bit_for_bit(mode):
    """step's clamps, written as branches, against min/max on random and edge values:
    signed zeros, infinities, NaN, values on the limits (ties)."""
    import random

    rnd = random.Random(4)
    edge = [0.0, -0.0, 1.0, -1.0, 2.0, -2.0, math.inf, -math.inf, math.nan, 0.3, 40.0]
    for k in range(400):
        cfg = ControllerConfig(
            control_mode=mode,
            vel_limit=rnd.choice([0.0, 2.0, 1.0, 50.0]),
            vel_integrator_limit=rnd.choice([math.inf, 0.0, 0.5]),
            torque_lim=rnd.choice([math.inf, 1.0, 0.0]),
            vel_limit_tolerance=rnd.choice([1.0, 1.2, math.inf]),
            current_soft_max=rnd.choice([10.0, 0.0, 25.0]),
        )
        fast, ref = VelocityTorqueController(cfg), VelocityTorqueController(cfg)
        for _ in range(6):
            vel = rnd.choice(edge) if k % 2 else rnd.uniform(-3.0, 3.0)
            inp = rnd.choice(edge) if k % 3 == 0 else rnd.uniform(-60.0, 60.0)
            ff = rnd.choice(edge) if k % 5 == 0 else 0.1 * inp
            for c in (fast, ref):
                c.set_input_vel(inp, ff)
            out = fast.step(vel, 0.005)
            want = _reference_step(ref, vel, 0.005)
            got = (out.torque, out.limited, out.error)
            assert (_bits(got[0]), got[1:]) == (_bits(want[0]), want[1:]), (k, vel, inp)
            assert _bits(fast.vel_integrator_torque) == _bits(ref.vel_integrator_torque)
