"""GyroOdometry on synthetic wheels and gyro: circles of known radius, bias estimation,
slip flags, and the encoder fallback (against WheelOdometry). The plant runs are in
tests/test_sim_imu.py."""

from __future__ import annotations

import math
import random

import pytest

from diffbot_hw.odometry import GyroOdometry, GyroOdometryParams, Pose, WheelOdometry

W = 0.6
DT = 0.01


def drive(odo, steps, vl, vr, *, gyro=None, accel=None, pos=None):
    """Advance `odo` with constant wheel speeds vl, vr [m/s]; gyro(k, true_w) gives the
    gyro reading, accel(k) the accelerometer's. Returns the last state and wheel travel."""
    left, right = pos or (0.0, 0.0)
    state = None
    for k in range(steps):
        left += vl * DT
        right += vr * DT
        w_true = (vr - vl) / W
        g = None if gyro is None else gyro(k, w_true)
        a = None if accel is None else accel(k)
        state = odo.update(left, right, DT, g, a)
    return state, (left, right)


def test_circle_of_known_radius_with_biased_gyro():
    # Bias 0.02 rad/s (1.1 deg/s) would turn the circle by 0.2 rad in 10 s; estimated at
    # standstill first, it costs nothing. Circle: R = (w/2)(vr+vl)/(vr-vl) = 1.5 m.
    bias = 0.02
    odo = GyroOdometry(GyroOdometryParams(track=W))
    odo.update(0.0, 0.0, DT, bias)
    state, pos = drive(odo, 1000, 0.0, 0.0, gyro=lambda k, w: w + bias)
    assert state.still and state.bias == pytest.approx(bias, abs=1e-4)
    # The heading turns with the raw gyro only until standstill is confirmed; then that
    # turn (bias · still_time, 6 mrad) is taken back and the heading holds.
    assert abs(odo.pose.heading) < 0.01 * bias * odo.params.still_time
    odo.set_pose(Pose())
    vl, vr = 0.8, 1.2
    radius, w = 0.5 * W * (vr + vl) / (vr - vl), (vr - vl) / W
    state, _ = drive(odo, 1000, vl, vr, gyro=lambda k, w: w + bias, pos=pos)
    t = 10.0
    # A circle about (0, R) starting at the origin heading +x.
    x, y, a = radius * math.sin(w * t), radius * (1 - math.cos(w * t)), w * t
    p = odo.pose
    assert p.x == pytest.approx(x, abs=2e-3) and p.y == pytest.approx(y, abs=2e-3)
    assert math.remainder(p.heading - a, 2 * math.pi) == pytest.approx(0.0, abs=2e-3)
    assert not state.slip and state.gyro_used
    # Without the standstill estimate (nor the step detector, which the exact wheels of
    # this circle would let catch a bias this large) the same run ends 0.2 rad off.
    raw = GyroOdometry(GyroOdometryParams(track=W, bias_tau_moving=math.inf, step_threshold=0.0))
    drive(raw, 1000, vl, vr, gyro=lambda k, w: w + bias)
    assert abs(math.remainder(raw.pose.heading - a, 2 * math.pi)) > 0.15


def test_bias_estimate_converges_in_noise_and_tracks_a_drift():
    rng = random.Random(3)
    sigma = 0.01  # rad/s per sample: a noise density of 1e-3 rad/s/sqrt(Hz) at 100 Hz
    odo = GyroOdometry(GyroOdometryParams(track=W, bias_tau_still=1.0))
    bias = [0.01]

    def gyro(k, w):
        bias[0] += 2e-5  # a drift of 2e-3 rad/s per second
        return w + bias[0] + rng.gauss(0.0, sigma)

    state, _ = drive(odo, 1000, 0.0, 0.0, gyro=gyro)
    # A first-order tracker lags a ramp by slope * tau = 2e-3 rad/s; noise ~ sigma
    # * sqrt(dt / 2 tau) = 7e-4.
    assert state.bias == pytest.approx(bias[0] - 2e-3, abs=2.5e-3)
    assert abs(state.bias - bias[0]) < 5e-3
    # the raw gyro's turn before standstill was confirmed (3 mrad) is taken back
    assert abs(odo.pose.heading) < 3e-4


def test_bias_tracked_slowly_while_driving_straight():
    odo = GyroOdometry(GyroOdometryParams(track=W, bias_tau_moving=20.0))
    state, _ = drive(odo, 6000, 1.0, 1.0, gyro=lambda k, w: w + 0.01)
    # 60 s at tau 20 s: 1 - exp(-3) = 95 % of the way.
    assert state.bias == pytest.approx(0.01 * (1 - math.exp(-3)), rel=0.02)
    assert not state.slip


def test_spinning_wheel_is_slip_and_does_not_turn_the_gyro_heading():
    # Straight at 1 m/s; the right wheel spins up to 3 m/s for 0.5 s (its encoder says so,
    # the body goes straight).
    odo = GyroOdometry(GyroOdometryParams(track=W))
    wheel = WheelOdometry(W)
    left = right = 0.0
    flags = []
    for k in range(300):
        spin = 100 <= k < 150
        left += 1.0 * DT
        right += (3.0 if spin else 1.0) * DT
        s = odo.update(left, right, DT, 0.0, 0.0)
        wheel.update(left, right)
        flags.append(s.slip)
    assert not any(flags[:100])
    assert all(flags[110:150])
    assert not any(flags[190:])  # hold of 0.3 s after the last excess, then clear
    assert odo.pose.heading == pytest.approx(0.0, abs=1e-12)
    assert abs(wheel.pose.heading) > 1.0  # 1 m of extra travel over 0.6 m track
    # Distance: 2.99 m (the first update only sets the baseline). The wheels' mean says
    # 3.49 m; while flagged the accelerometer (0: constant speed) carries the speed on
    # (the first step or two before the flag rises still count the mean: 1 cm each).
    assert odo.pose.x == pytest.approx(2.99, abs=0.03) and odo.pose.y == pytest.approx(0.0)
    slower = GyroOdometry(GyroOdometryParams(track=W, slip_distance="slower_wheel"))
    left = right = 0.0
    for k in range(300):
        left += 1.0 * DT
        right += (3.0 if 100 <= k < 150 else 1.0) * DT
        slower.update(left, right, DT, 0.0, None)
    assert slower.pose.x == pytest.approx(2.99, abs=0.03)
    mean = GyroOdometry(GyroOdometryParams(track=W, slip_distance="mean"))
    left = right = 0.0
    for k in range(300):
        left += 1.0 * DT
        right += (3.0 if 100 <= k < 150 else 1.0) * DT
        mean.update(left, right, DT, 0.0, 0.0)
    assert mean.pose.x == pytest.approx(3.49, abs=1e-9)


def test_spin_up_on_both_wheels_is_seen_by_the_accelerometer():
    # Both wheels accelerate at 10 m/s² for 0.2 s, the body at 1 m/s² (the IMU's reading).
    odo = GyroOdometry(GyroOdometryParams(track=W))
    left = right = 0.0
    v = 0.5
    slip = []
    for k in range(200):
        a_wheel = 10.0 if 50 <= k < 70 else 0.0
        v += a_wheel * DT
        left += v * DT
        right += v * DT
        s = odo.update(left, right, DT, 0.0, 1.0 if 50 <= k < 70 else 0.0)
        slip.append(s.slip)
    assert not any(slip[:50]) and any(slip[55:70])
    assert abs(s.rate_error) < 1e-12  # the yaw check saw nothing


def test_honest_acceleration_is_not_slip():
    odo = GyroOdometry(GyroOdometryParams(track=W, imu_position=(0.1, 0.05)))
    rng = random.Random(1)
    left = right = 0.0
    v, w, dw = 0.2, 0.0, 0.5
    for _ in range(400):
        a = 1.0
        v += a * DT
        w += dw * DT
        vl, vr = v - 0.5 * W * w, v + 0.5 * W * w
        left += vl * DT
        right += vr * DT
        # Reading at (0.1, 0.05) in {B}: a_x − ω² x − ω̇ y, plus noise.
        f = a - w * w * 0.1 - dw * 0.05 + rng.gauss(0.0, 0.05)
        s = odo.update(left, right, DT, w + rng.gauss(0.0, 0.01), f)
        assert not s.slip, s
    assert s.accel_error == pytest.approx(0.0, abs=0.3)


def test_without_gyro_it_is_wheel_odometry():
    rng = random.Random(7)
    odo = GyroOdometry(GyroOdometryParams(track=W))
    ref = WheelOdometry(W)
    left = right = 0.0
    for _ in range(500):
        left += rng.uniform(0.0, 0.02)
        right += rng.uniform(0.0, 0.02)
        s = odo.update(left, right, DT, None, None)
        ref.update(left, right)
    assert not s.gyro_used and not s.slip
    assert odo.pose.x == pytest.approx(ref.pose.x, abs=1e-12)
    assert odo.pose.y == pytest.approx(ref.pose.y, abs=1e-12)
    assert odo.pose.heading == pytest.approx(ref.pose.heading, abs=1e-12)
    odo.update(left, right, DT, math.nan, math.inf)  # non-finite readings are missing


def test_bad_input():
    odo = GyroOdometry()
    with pytest.raises(ValueError):
        odo.update(math.nan, 0.0, DT)
    with pytest.raises(ValueError):
        odo.update(0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        GyroOdometryParams(slip_rate=0.0)
    with pytest.raises(ValueError):
        GyroOdometryParams(bias=0.5)


def test_heading_from_the_wheels_unless_slipping():
    # A gyro reading 1 % high: on a grip floor the wheels' heading is exact and is used;
    # when a wheel spins, the gyro's.
    p = GyroOdometryParams(track=W, heading="wheels_unless_slip")
    odo = GyroOdometry(p)
    state, pos = drive(odo, 500, 0.8, 1.2, gyro=lambda k, w: 1.01 * w)
    w = (1.2 - 0.8) / W
    assert odo.pose.heading == pytest.approx(math.remainder(w * 4.99, 2 * math.pi), abs=1e-9)
    assert not state.gyro_used and not state.slip
    before = odo.pose.heading
    left, right = pos
    for _ in range(30):  # the right wheel spins: +2 m/s, the body goes straight
        left += 1.0 * DT
        right += 3.0 * DT
        state = odo.update(left, right, DT, 0.0, 0.0)
    assert state.slip and state.gyro_used
    # Until the flag rises (a step or two) the wheels' heading still counts.
    assert abs(odo.pose.heading - before) < 0.1
    with pytest.raises(ValueError, match="heading"):
        GyroOdometryParams(heading="compass")


def test_wheel_speeds_stand_in_for_travel_and_non_finite_ones_are_none():
    """Speeds given (AxisSample.wheel_speed) are the comparison's; speeds equal to the
    travel per dt give every state the travel gives (moving, standstill, bias, slip,
    scale and step detector, pose), and a non-finite pair counts as none given."""
    rng = random.Random(3)
    p = GyroOdometryParams(track=W, scale_tau=600.0, scale_prior=60.0, scale=1.0019)
    plain, given, bad = GyroOdometry(p), GyroOdometry(p), GyroOdometry(p)
    left = right = 0.0
    seen = set()
    for k in range(1500):
        # standing, then turning with a spinning wheel now and then, then straight
        vl, vr = (0.0, 0.0) if k < 100 else (0.6, 0.9) if k < 900 else (0.7, 0.7)
        if k % 200 == 150:
            vr += 2.0
        dl, dr = vl * DT, vr * DT
        left, right = left + dl, right + dr
        g = (vr - vl) / W + 0.003 + rng.gauss(0.0, 0.002)
        a = rng.gauss(0.0, 0.05)
        s0 = plain.update(left, right, DT, g, a)
        s1 = given.update(left, right, DT, g, a, wheel_speeds=(dl / DT, dr / DT))
        s2 = bad.update(left, right, DT, g, a, wheel_speeds=(math.nan, 0.5))
        assert s2 == s0
        for name in ("still", "slip", "gyro_used"):
            assert getattr(s1, name) == getattr(s0, name), (k, name)
        for name in ("speed", "wheel_yaw_rate", "bias", "scale", "yaw_rate"):
            assert getattr(s1, name) == pytest.approx(getattr(s0, name), rel=1e-9, abs=1e-12)
        assert s1.pose.x == pytest.approx(s0.pose.x, abs=1e-9)
        assert s1.pose.heading == pytest.approx(s0.pose.heading, abs=1e-9)
        seen |= {n for n in ("still", "slip") if getattr(s0, n)}
    assert seen == {"still", "slip"} and s0.scale != 1.0019  # every branch above ran


def test_each_state_field_holds_its_own_value():
    """update builds its GyroOdometryState positionally (protocol.frozen.tuple_new): each
    named field must hold its own quantity, standing (still after still_time, the bias
    learnt, the heading held) and moving (the wheels' speed and yaw rate, the gyro's less
    bias over scale), with an accelerometer every other update."""
    g = GyroOdometry(GyroOdometryParams(track=W, scale=1.001))
    left = right = 0.0
    for k in range(400):
        vl, vr = (0.0, 0.0) if k < 200 else (0.4, 0.7)
        left, right = left + vl * DT, right + vr * DT
        gyro = (vr - vl) / W + 0.01
        s = g.update(left, right, DT, gyro, 0.0 if k % 2 else None)
        if k == 0:
            continue  # the first update only sets the travel's start
        assert type(s.pose) is Pose and s.pose == g.pose
        assert (s.bias, s.scale) == (g.bias, g.scale) == (s.bias, 1.001)
        assert [type(s.still), type(s.slip), type(s.gyro_used)] == [bool] * 3
        assert not s.slip and s.lateral == 0.0 and s.bias_step == 0.0
        assert s.disagree_for == 0.0
        if k >= 3:  # the first accelerometer sample only seeds the filter
            assert math.isnan(s.accel_error) == (k % 2 == 0)  # measured with accel_x only
        standing = 30 <= k < 200  # still_time = 0.3 s
        assert s.still == standing and s.gyro_used == (not standing)
        if standing:
            assert s.yaw_rate == 0.0 and s.bias == pytest.approx(0.01, rel=1e-6)
        if k >= 201:
            assert s.speed == pytest.approx(0.55, rel=1e-9)
            assert s.wheel_yaw_rate == pytest.approx(0.3 / W, rel=1e-9)
            assert s.yaw_rate == pytest.approx((gyro - s.bias) / 1.001, rel=1e-12)
            assert math.isfinite(s.rate_error) and s.rate_error != 0.0
