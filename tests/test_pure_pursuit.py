"""The pure-pursuit baseline (controller.pure_pursuit) on the independent rigid-body plant.

References are geometry read off the plant's state (|y| for a line along x, |r - R| for
a circle), the pure-pursuit arc of a circle (the circle itself) and the PI loop's own
definition under saturation; bounds were measured first and given a margin (noted).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.feasibility import FeasibilityCase
from controller.follower import RobotState, WheelLimits
from controller.params import SETUP_B_SPEED, SpeedProfile
from controller.path import BezierPath, figure_eight
from controller.pure_pursuit import PurePursuitFollower, PurePursuitParams, WheelPI
from controller.spatial import Inertia
from sim.rigid_body import PlantParams, RigidBodyPlant

DT = 0.01
K = 4.0 * (math.sqrt(2.0) - 1.0) / 3.0  # cubic Bezier quarter circle


def circle(radius: float) -> BezierPath:
    """Counter-clockwise circle about the origin from (R, 0), four cubic quarters."""
    segs = []
    for q in range(4):
        a0, a1 = q * math.pi / 2, (q + 1) * math.pi / 2
        p0 = np.array([math.cos(a0), math.sin(a0)]) * radius
        p3 = np.array([math.cos(a1), math.sin(a1)]) * radius
        t0 = np.array([-math.sin(a0), math.cos(a0)]) * radius * K
        t1 = np.array([-math.sin(a1), math.cos(a1)]) * radius * K
        segs.append([p0, p0 + t0, p3 - t1, p3])
    segs[-1][3] = segs[0][0]
    return BezierPath(np.array(segs), True)


def line(length: float) -> BezierPath:
    return BezierPath(
        np.array([[[0.0, 0.0], [length / 3, 0.0], [2 * length / 3, 0.0], [length, 0.0]]]), False
    )


def run(
    path: BezierPath,
    params: PurePursuitParams,
    plant: RigidBodyPlant,
    duration: float,
    stop: float | None = None,
    record: bool = False,
):
    pp = PurePursuitFollower(path, params)
    if stop is not None:
        pp.set_stop(stop, 0.5)
    rows = []
    t = 0.0
    while t < duration - 1e-9:
        st_ = plant.state
        (lo1, hi1), (lo2, hi2) = plant.motor_limits()
        lim = WheelLimits(lo1, hi1, lo2, hi2)
        cmd = pp.step(RobotState(st_.t, st_.x, st_.y, st_.heading, st_.v, st_.omega), lim, DT)
        if record:
            rows.append((st_, lim, cmd, pp.integrators))
        plant.step(cmd.f_left, cmd.f_right, DT)
        t = plant.state.t
    return pp, rows


def test_follows_a_straight_line_from_an_offset():
    params = PurePursuitParams(drive_velocity=False, speed=SpeedProfile(1.0, 0.0))
    plant = RigidBodyPlant(PlantParams(rolling_coeff=0.01), x=0.0, y=0.4, heading=0.0)
    _, rows = run(line(30.0), params, plant, 15.0, record=True)
    st_ = plant.state
    # Measured: |y| 1e-6 m, |heading| 1e-6 rad, v 1.000002 m/s after 15 s.
    assert abs(st_.y) < 1e-3
    assert abs(st_.heading) < 1e-3
    assert abs(st_.v - 1.0) < 1e-3  # integral action against the rolling resistance
    # It converges without crossing far to the other side (overshoot measured 5.0 cm).
    assert min(r[0].y for r in rows) > -0.08


def test_follows_a_circle_at_its_curvature():
    radius = 3.0
    path = circle(radius)
    params = PurePursuitParams(drive_velocity=False, speed=SpeedProfile(1.0, 0.0))
    plant = RigidBodyPlant(PlantParams(rolling_coeff=0.01), x=radius, y=0.0, heading=math.pi / 2)
    pp, rows = run(path, params, plant, 40.0, record=True)
    late = [r[0] for r in rows if r[0].t > 10.0]
    radial = [abs(math.hypot(s.x, s.y) - radius) for s in late]
    # Measured: 0.7 mm (the lookahead point lies on the circle, so the arc is the circle;
    # what is left is the PI loops' lag); bound 5 mm.
    assert max(radial) < 5e-3
    # omega = v / R on the circle (within the radial error's share).
    w = np.mean([s.omega for s in late])
    v = np.mean([s.v for s in late])
    assert w == pytest.approx(v / radius, rel=0.03)
    # 40 s at 1 m/s is 2.1 laps of 18.85 m.
    assert pp.laps == 2


def test_curvature_regulation_slows_on_a_tight_circle():
    # On a circle the pure-pursuit arc through a lookahead point on the circle is the
    # circle itself: kappa = 1/R, so below r_min the speed is v R / r_min (Nav2's rule).
    radius, r_min = 0.6, 0.9
    params = PurePursuitParams(drive_velocity=False, speed=SpeedProfile(1.0, 0.0), min_radius=r_min)
    plant = RigidBodyPlant(PlantParams(), x=radius, y=0.0, heading=math.pi / 2)
    _, rows = run(circle(radius), params, plant, 20.0, record=True)
    late = [r for r in rows if r[0].t > 8.0]
    v_cmd = np.mean([r[2].v_cmd for r in late])
    assert v_cmd == pytest.approx(radius / r_min, rel=0.05)
    assert np.mean([r[0].v for r in late]) == pytest.approx(radius / r_min, rel=0.05)


def test_stops_at_the_end_of_an_open_path():
    params = PurePursuitParams(drive_velocity=False, speed=SpeedProfile(1.0, 0.0))
    plant = RigidBodyPlant(PlantParams(rolling_coeff=0.01), x=0.0, y=0.0, heading=0.0)
    run(line(6.0), params, plant, 14.0, stop=6.0)
    st_ = plant.state
    assert abs(st_.v) < 0.02
    assert st_.x == pytest.approx(6.0, abs=0.15)
    # No swing round the end point (the path is extended along its end tangent).
    assert abs(st_.heading) < 0.05 and abs(st_.y) < 0.02


def test_commands_stay_inside_the_wheel_limits_and_report_saturation():
    # Setup B's speed with 80 N motors (setup B's 150 N saturate only ~6 cycles here).
    params = PurePursuitParams(drive_velocity=False, speed=SETUP_B_SPEED)
    path = figure_eight()
    start = path.at(0.0)
    plant = RigidBodyPlant(
        PlantParams(f_stall=80.0, rolling_coeff=0.01), x=start.x, y=start.y, heading=start.alpha
    )
    _, rows = run(path, params, plant, 12.0, record=True)
    n_sat = 0
    for _st, lim, cmd, (i1, i2) in rows:
        assert lim.left_lo <= cmd.f_left <= lim.left_hi
        assert lim.right_lo <= cmd.f_right <= lim.right_hi
        # Anti-windup: the integrators never hold more than the window allows.
        assert lim.left_lo <= i1 <= lim.left_hi
        assert lim.right_lo <= i2 <= lim.right_hi
        at = (
            min(cmd.f_left - lim.left_lo, lim.left_hi - cmd.f_left) < 1e-6
            or min(cmd.f_right - lim.right_lo, lim.right_hi - cmd.f_right) < 1e-6
        )
        assert (cmd.case is FeasibilityCase.SATURATED) == at
        n_sat += at
        assert cmd.tau_env == 0.0 and cmd.fx_env == 0.0
    assert n_sat > 10  # the scenario does saturate


SMALL_EIGHT = figure_eight(n_segments=16)


@settings(max_examples=150, deadline=None)
@given(
    x=st.floats(-6, 6), y=st.floats(-3, 3), h=st.floats(-math.pi, math.pi),
    v=st.floats(-3, 3), w=st.floats(-4, 4), lo=st.floats(-400, 0), hi=st.floats(0, 400),
    t=st.floats(0, 100),
)  # fmt: skip
def test_any_state_gives_a_command_inside_the_limits(x, y, h, v, w, lo, hi, t):
    pp = PurePursuitFollower(SMALL_EIGHT, PurePursuitParams(drive_velocity=False))
    lim = WheelLimits(lo, hi, 0.5 * lo, 0.5 * hi)
    for k in range(3):
        cmd = pp.step(RobotState(t + k * DT, x, y, h, v, w), lim, DT)
        assert math.isfinite(cmd.f_left) and math.isfinite(cmd.f_right)
        assert lo <= cmd.f_left <= hi
        assert 0.5 * lo <= cmd.f_right <= 0.5 * hi


def test_non_finite_state_gives_zero_force():
    pp = PurePursuitFollower(line(5.0))
    cmd = pp.step(RobotState(0.0, math.nan, 0.0, 0.0, 0.0, 0.0), WheelLimits(10, 20, -5, 5), DT)
    assert (cmd.f_left, cmd.f_right) == (10.0, 0.0)


def test_pi_saturates_and_recovers_without_windup():
    kp, ki, lo, hi = 200.0, 2000.0, -100.0, 100.0
    pi = WheelPI(kp, ki)
    # 5 s of an error the motor cannot remove: output pinned at the limit.
    for _ in range(500):
        u = pi.step(1.0, 0.0, lo, hi, DT)
        assert u == hi
    assert pi.integral <= hi
    # A naive integrator would hold ki * 1.0 * 5 s = 10 kN and stay saturated for
    # ~5 s after the error reverses; this one leaves the limit on the first step.
    u = pi.step(0.0, 0.1, lo, hi, DT)
    assert u < hi
    assert u == pytest.approx(-kp * 0.1 + pi.integral)
    # Unsaturated, it is a plain PI: u = kp e + ki * sum(e dt).
    pi = WheelPI(kp, ki)
    total = 0.0
    for e in (0.01, 0.02, -0.005, 0.03):
        total += ki * e * DT
        u = pi.step(e, 0.0, lo, hi, DT)
        assert u == pytest.approx(kp * e + total)


def test_pi_integrates_out_of_saturation_when_the_error_helps():
    pi = WheelPI(0.0, 1000.0)
    pi.integral = 100.0
    # Output at +100 (the limit) while the error is negative: integration must proceed.
    u = pi.step(-1.0, 0.0, -100.0, 100.0, DT)
    assert u == pytest.approx(90.0)


def test_the_branch_at_a_crossing_follows_the_heading():
    path = figure_eight()
    a = path.at(0.0)
    lim = WheelLimits(-300, 300, -300, 300)
    pp = PurePursuitFollower(path)
    cmd = pp.step(RobotState(0.0, 0.0, 0.0, a.alpha, 0.0, 0.0), lim, DT)
    assert min(cmd.s, path.length - cmd.s) < 0.05
    other = path.at(0.5 * path.length)  # the other branch through (0, 0)
    assert math.hypot(other.x, other.y) < 1e-3
    pp = PurePursuitFollower(path)
    cmd = pp.step(RobotState(0.0, 0.0, 0.0, other.alpha, 0.0, 0.0), lim, DT)
    assert abs(cmd.s - 0.5 * path.length) < 0.05


def test_inertia_estimate_is_ignored():
    path = figure_eight()
    lim = WheelLimits(-300, 300, -300, 300)
    out = []
    for inertia in (Inertia(), Inertia(m=10.0, I_o=2.0, x_o=0.5, y_o=-0.4)):
        pp = PurePursuitFollower(path, PurePursuitParams(drive_velocity=False), inertia)
        pp.set_inertia(inertia)
        out.append([pp.step(RobotState(k * DT, 0.1, 0.0, 0.7, 0.5, 0.1), lim, DT).f_left
                    for k in range(5)])  # fmt: skip
    assert out[0] == out[1]


def test_params_validation():
    with pytest.raises(ValueError):
        PurePursuitParams(kp=-1.0)
    with pytest.raises(ValueError):
        PurePursuitParams(min_lookahead=2.0, max_lookahead=1.0)
    with pytest.raises(ValueError):
        PurePursuitParams(y_left=-0.3, y_right=0.3)
    with pytest.raises(ValueError):
        PurePursuitParams(lookahead_time=math.inf)


def test_turns_round_when_the_path_lies_behind():
    # Facing away from the path direction: kappa of a point straight behind is 0, so plain
    # pure pursuit would drive away; rotate-to-heading turns on the spot first.
    params = PurePursuitParams(drive_velocity=False, speed=SpeedProfile(1.0, 0.0))
    plant = RigidBodyPlant(PlantParams(rolling_coeff=0.01), x=3.0, y=0.05, heading=math.pi)
    _, rows = run(line(30.0), params, plant, 15.0, record=True)
    st_ = plant.state
    assert max(abs(r[0].x - 3.0) for r in rows[:100]) < 0.3  # turned near where it stood
    assert st_.x > 12.0
    assert abs(st_.y) < 0.02 and abs(st_.heading) < 0.02


def _ideal_velocity_drives(plant: RigidBodyPlant, cmd, gain: float = 4000.0):
    """A stiff velocity loop at the wheel (independent of the controller): force towards
    the commanded wheel speed, clipped to the plant's motor window."""
    st_ = plant.state
    (lo1, hi1), (lo2, hi2) = plant.motor_limits()
    y = 0.3
    v1, v2 = st_.v - st_.omega * y, st_.v + st_.omega * y
    f1 = min(max(gain * (cmd.speed_left - v1), lo1), hi1)
    f2 = min(max(gain * (cmd.speed_right - v2), lo2), hi2)
    return f1, f2


def test_velocity_mode_commands_wheel_speeds_of_the_twist_on_a_circle():
    # On a circle of radius R at speed v the wheel speeds are v (1 -+ y/R): the reference
    # is the circle's own geometry, the drives an ideal velocity loop outside the controller.
    radius, speed = 2.0, 0.8
    path = circle(radius)
    params = PurePursuitParams(speed=SpeedProfile(speed, 0.0), min_radius=0.5)
    assert params.drive_velocity  # the default: the drives' velocity mode
    pp = PurePursuitFollower(path, params)
    plant = RigidBodyPlant(PlantParams(rolling_coeff=0.01), x=radius, y=0.0, heading=math.pi / 2)
    lim = WheelLimits(-300, 300, -300, 300)
    errs, cmds = [], []
    while plant.state.t < 15.0:
        st_ = plant.state
        cmd = pp.step(RobotState(st_.t, st_.x, st_.y, st_.heading, st_.v, st_.omega), lim, DT)
        assert (cmd.f_left, cmd.f_right) == (0.0, 0.0)  # no feed-forward force
        plant.step(*_ideal_velocity_drives(plant, cmd), DT)
        if st_.t > 8.0:
            errs.append(abs(math.hypot(st_.x, st_.y) - radius))
            cmds.append((cmd.speed_left, cmd.speed_right))
    assert max(errs) < 0.01  # measured 0.0008 m
    left, right = np.mean(cmds, axis=0)
    # counter-clockwise: the left wheel (y = +0.3) is on the inside
    assert left == pytest.approx(speed * (1 - 0.3 / radius), abs=0.02)
    assert right == pytest.approx(speed * (1 + 0.3 / radius), abs=0.02)


def test_velocity_mode_non_finite_state_commands_zero_speed():
    pp = PurePursuitFollower(line(5.0))
    cmd = pp.step(RobotState(0.0, math.nan, 0.0, 0.0, 0.0, 0.0), WheelLimits(10, 20, -5, 5), DT)
    assert (cmd.speed_left, cmd.speed_right) == (0.0, 0.0)
    assert (cmd.f_left, cmd.f_right) == (10.0, 0.0)


def test_pi_variant_commands_no_speeds():
    pp = PurePursuitFollower(line(5.0), PurePursuitParams(drive_velocity=False))
    cmd = pp.step(RobotState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), WheelLimits(-9, 9, -9, 9), DT)
    assert math.isnan(cmd.speed_left) and math.isnan(cmd.speed_right)
    assert not pp.drive_velocity
