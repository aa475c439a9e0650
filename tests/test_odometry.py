"""Wheel odometry against the unicycle ODE (scipy) and circles of known radius."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from diffbot_hw.odometry import Pose, WheelOdometry, wrap_angle

W = 0.6


def unicycle(t, s, vl, vr):
    # Wheel 1 (left) at y=+w/2, wheel 2 (right) at y=-w/2: v = (vl+vr)/2, ω = (vr-vl)/w.
    v = 0.5 * (vl(t) + vr(t))
    w = (vr(t) - vl(t)) / W
    return [v * math.cos(s[2]), v * math.sin(s[2]), w]


def reference(vl, vr, t_end, pose0=(0.0, 0.0, 0.0)):
    sol = solve_ivp(
        unicycle,
        (0.0, t_end),
        list(pose0),
        args=(vl, vr),
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        max_step=0.01,
    )
    return sol.y[:, -1]


def assert_pose(pose: Pose, ref, tol):
    assert pose.x == pytest.approx(ref[0], abs=tol)
    assert pose.y == pytest.approx(ref[1], abs=tol)
    assert abs(wrap_angle(pose.heading - ref[2])) < tol


def test_piecewise_constant_speeds_are_integrated_exactly():
    # Constant wheel speeds within each 10 ms step: every step is an exact arc, so the
    # odometry must agree with the ODE to integration accuracy, not to O(dt).
    rng = np.random.default_rng(3)
    dt, n = 0.01, 300
    speeds = rng.uniform(-2.0, 2.0, size=(n, 2))
    speeds[50:80] = [[1.0, 1.0]] * 30  # a straight stretch
    speeds[100:130] = [[-0.7, 0.7]] * 30  # spin in place

    odo = WheelOdometry(W)
    left = right = 0.0
    odo.update(left, right)
    pose = None
    for k in range(n):
        left += speeds[k, 0] * dt
        right += speeds[k, 1] * dt
        pose = odo.update(left, right)
    # Integrate the ODE piece by piece (no step straddles a discontinuity).
    state = np.zeros(3)
    for k in range(n):
        sol = solve_ivp(
            unicycle,
            (0.0, dt),
            state,
            args=(lambda t, k=k: speeds[k, 0], lambda t, k=k: speeds[k, 1]),
            method="DOP853",
            rtol=1e-12,
            atol=1e-13,
        )
        state = sol.y[:, -1]
    assert_pose(pose, state, 1e-9)


def test_smooth_speeds_converge_to_the_ode():
    def vl(t):
        return 1.0 + 0.5 * math.cos(t)

    def vr(t):
        return 1.0 + 0.5 * math.cos(t) + 0.4 * math.sin(1.3 * t)

    def pos_l(t):
        return t + 0.5 * math.sin(t)

    def pos_r(t):
        return t + 0.5 * math.sin(t) + 0.4 / 1.3 * (1 - math.cos(1.3 * t))

    t_end = 8.0
    ref = reference(vl, vr, t_end)
    errors = []
    for dt in (0.04, 0.01):
        odo = WheelOdometry(W)
        odo.update(0.0, 0.0)
        for k in range(1, round(t_end / dt) + 1):
            pose = odo.update(pos_l(k * dt), pos_r(k * dt))
        errors.append(math.hypot(pose.x - ref[0], pose.y - ref[1]))
    assert errors[1] < 2e-4
    assert errors[1] < errors[0] / 8  # second order in dt


@pytest.mark.parametrize("vl,vr", [(1.0, 2.0), (2.0, 1.0), (-1.0, 0.5), (0.3, -0.3)])
def test_circle_of_known_radius(vl, vr):
    # Constant speeds: a circle of radius R = (w/2)(vl+vr)/(vr-vl) centred at (0, R).
    omega = (vr - vl) / W
    radius = 0.5 * W * (vl + vr) / (vr - vl)
    period = 2 * math.pi / abs(omega)
    odo = WheelOdometry(W)
    odo.update(0.0, 0.0)
    steps = 37  # deliberately coarse: arcs are exact whatever the step
    for k in range(1, steps + 1):
        t = period * k / steps
        pose = odo.update(vl * t, vr * t)
        assert math.hypot(pose.x, pose.y - radius) == pytest.approx(abs(radius), abs=1e-9)
        assert abs(wrap_angle(pose.heading - omega * t)) < 1e-9
    assert pose.x == pytest.approx(0.0, abs=1e-9) and pose.y == pytest.approx(0.0, abs=1e-9)


def test_straight_line_limit_and_tiny_turns():
    odo = WheelOdometry(W, Pose(1.0, 2.0, math.pi / 3))
    odo.update(5.0, 5.0)
    pose = odo.update(7.0, 7.0)
    assert (pose.x, pose.y) == pytest.approx((1.0 + 1.0, 2.0 + 2.0 * math.sin(math.pi / 3)))
    # Nearly straight: the arc and its series must agree with the ODE.
    odo = WheelOdometry(W)
    odo.update(0.0, 0.0)
    pose = odo.update(1.0, 1.0 + 1e-7)
    ref = reference(lambda t: 1.0, lambda t: 1.0 + 1e-7, 1.0)
    assert_pose(pose, ref, 1e-12)


@given(
    steps=st.lists(st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)), min_size=1, max_size=20)
)
def test_heading_wrapped_and_matches_wheel_difference(steps):
    odo = WheelOdometry(W)
    odo.update(0.0, 0.0)
    left = right = 0.0
    for dl, dr in steps:
        left += dl
        right += dr
        pose = odo.update(left, right)
        assert -math.pi < pose.heading <= math.pi
    assert abs(wrap_angle(pose.heading - (right - left) / W)) < 1e-9


def test_wrap_angle():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-0.5) == -0.5
    assert wrap_angle(2 * math.pi + 0.25) == pytest.approx(0.25)


def test_reset_and_set_keep_the_wheel_baseline():
    odo = WheelOdometry(W)
    assert odo.update(10.0, 10.0) == Pose()  # first reading is the baseline
    odo.update(11.0, 11.0)
    assert odo.pose.x == pytest.approx(1.0)
    odo.reset()
    assert odo.pose == Pose()
    assert odo.update(12.0, 12.0).x == pytest.approx(1.0)  # only the motion since reset
    odo.set_pose(Pose(5.0, -1.0, 4.0))
    assert odo.pose.heading == pytest.approx(4.0 - 2 * math.pi)
    assert odo.update(12.0, 12.0) == odo.pose
    odo.reset(Pose(0.0, 0.0, 0.0), forget_wheels=True)
    assert odo.update(0.0, 0.0) == Pose()  # encoders restarted: new baseline, no jump
    with pytest.raises(ValueError):
        odo.update(math.nan, 0.0)
    with pytest.raises(ValueError):
        odo.set_pose(Pose(math.inf, 0.0, 0.0))
    with pytest.raises(ValueError):
        WheelOdometry(0.0)
